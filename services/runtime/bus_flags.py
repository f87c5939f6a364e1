"""Command-line flags every zenoh service shares (``--zenoh-config``, ``--connect``, ``--listen``, ``--mode``,
``--namespace``) and the :class:`~services.runtime.bus.BusOptions` they make."""

from __future__ import annotations

import argparse
from pathlib import Path

from schemas import topics as T
from services.runtime.bus import BusOptions

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
"""Where a service looks for the router when given neither ``--connect`` nor ``--zenoh-config``."""
PEER_LISTEN = "tcp/127.0.0.1:0"
"""What a peer listens on when given ``--mode peer`` without ``--listen`` or ``--zenoh-config`` (zenoh's own peer
default, ``tcp/[::]:0``, is every interface; DESIGN §7: nothing listens beyond loopback unless asked)."""


def add_bus_arguments(parser: argparse.ArgumentParser, *, connect_flag: str = "--connect") -> None:
    """Add the common service flags to ``parser`` (a subcommand's parser).

    Parameters
    ----------
    connect_flag : str
        Name of the endpoint flag; ``view`` uses ``--zenoh-connect`` because its ``--connect`` is the Rerun URL.
    parser : argparse.ArgumentParser
        Gets ``--zenoh-config FILE``, ``--connect ENDPOINT`` (repeatable), ``--listen ENDPOINT`` (repeatable),
        ``--mode client|peer`` and ``--namespace NS``.
    """
    g = parser.add_argument_group("zenoh")
    g.add_argument("--zenoh-config", type=Path, metavar="FILE",
                   help="zenoh JSON5 configuration (access control, TLS, user/password ...); the flags below "
                   "override it where given")
    g.add_argument(connect_flag, dest="zenoh_connect", action="append", default=[], metavar="ENDPOINT",
                   help=f"zenoh endpoint to connect to, e.g. {DEFAULT_ROUTER} (repeatable; default: {DEFAULT_ROUTER} "
                   "unless --zenoh-config or --listen is given)")
    g.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="zenoh endpoint to listen on (peer mode), e.g. tcp/127.0.0.1:7448 (repeatable)")
    g.add_argument("--mode", choices=("client", "peer"), default=None,
                   help="zenoh session mode (default: client when connecting to a router, else peer)")
    g.add_argument("--namespace", default=T.DEFAULT_NAMESPACE,
                   help=f"topic namespace (default: {T.DEFAULT_NAMESPACE})")


def bus_options(args: argparse.Namespace) -> BusOptions:
    """The :class:`BusOptions` of parsed common flags (see :func:`add_bus_arguments`).

    Without ``--connect``, ``--listen`` and ``--zenoh-config`` a service connects to :data:`DEFAULT_ROUTER` as a
    client; with ``--connect`` only, the mode defaults to client; with ``--listen``, to peer. A peer given no
    ``--listen`` (and no ``--zenoh-config``) listens on :data:`PEER_LISTEN`, loopback only.

    Raises
    ------
    FileNotFoundError
        If ``--zenoh-config`` names a missing file.
    """
    config = getattr(args, "zenoh_config", None)
    if config is not None and not Path(config).is_file():
        raise FileNotFoundError(f"--zenoh-config {config}: no such file")
    connect = tuple(getattr(args, "zenoh_connect", None) or ())
    listen = tuple(getattr(args, "listen", None) or ())
    mode = getattr(args, "mode", None)
    if not connect and not listen and config is None:
        connect = (DEFAULT_ROUTER,)
    if mode is None and config is None:
        mode = "peer" if listen else "client"
    if mode == "peer" and not listen and config is None:
        listen = (PEER_LISTEN,)
    namespace = getattr(args, "namespace", T.DEFAULT_NAMESPACE)
    T.topic("x", namespace)  # validates the namespace (ValueError naming it)
    return BusOptions(namespace=namespace, zenoh_config=config, mode=mode, connect=connect, listen=listen)
