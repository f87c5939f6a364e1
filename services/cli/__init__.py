"""The ``terrain`` command line: every command's flags, with its code imported only when the command runs.

The parser is built from the argparse-level modules of this package (:mod:`~services.cli.streaming`,
:mod:`~services.cli.evaluation`, :mod:`~services.cli.results`, :mod:`~services.cli.bench`,
:mod:`~services.cli.tools`), which import no numpy, zenoh or scikit-learn: ``terrain --help`` and
``terrain COMMAND --help`` answer at once. Each command's function is named as ``"module:function"`` and imported
when it runs (:class:`~services.cli.flags.Lazy`).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from collections.abc import Sequence

from pipeline.errors import PipelineError
from schemas.errors import SchemaError
from services.cli import batch, bench, evaluation, results, streaming, tools
from services.cli.flags import Parser
from services.errors import TerrainError
from services.runtime.numerics import cap_numpy_simd
from services.runtime.signals import guard_orphan, stop_with_parent

log = logging.getLogger("terrain")

GROUPS = (streaming, evaluation, results, batch, bench, tools)
"""The command groups, in the order ``terrain --help`` lists them."""


def build_parser() -> argparse.ArgumentParser:
    """The ``terrain`` argument parser with every subcommand registered (no command's code is imported)."""
    parser = Parser(
        prog="terrain",
        description="Vision-based terrain classification and classifier fusion for planetary rovers "
        "(after Halatci, MIT 2006).",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for group in GROUPS:
        group.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``terrain``; returns the process exit status."""
    cap_numpy_simd()  # before any command imports numpy: the same bits on AVX2 and AVX-512 machines
    guard_orphan()  # a service whose supervisor is already gone stops here, before any command's code loads
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING - 10 * min(args.verbose, 2), format="%(levelname)s %(name)s: %(message)s")
    stop_with_parent()
    # SIGTERM (timeout, docker stop, systemd) as Ctrl-C: cleanup runs (a service's own handler sets its stop event)
    previous = signal.signal(signal.SIGTERM, signal.default_int_handler) if _main_thread() else None
    try:
        return int(args.func(args) or 0)
    except USER_ERRORS as exc:  # bad input, not a bug: one line naming the file/key, no traceback
        print(f"terrain {args.command}: error: {one_line(exc)}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # `terrain info x | head`: the reader went away
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print(f"terrain {args.command}: interrupted", file=sys.stderr)
        return 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


USER_ERRORS = (TerrainError, PipelineError, SchemaError, ValueError, OSError)
"""What ``main`` reports as a one-line error with exit status 2: the roots of each package's user errors (bad
recordings, configs, bundles, devices, services that keep failing, missing openssl) and bad values and paths.
Anything else is a bug and keeps its traceback."""


def one_line(exc: BaseException) -> str:
    """The message of ``exc`` on one line (some libraries put newlines in theirs)."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    if isinstance(exc, OSError) and exc.filename and str(exc.filename) not in text:
        text = f"{exc.filename}: {text}"
    return text


if __name__ == "__main__":
    sys.exit(main())
