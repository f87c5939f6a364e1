"""The recorder's clock: a message's log time (its header stamp, read from the bytes when it can be), the ``tf`` an
odometry states, and health re-stamped on the data clock.

One clock: log time is the message's header stamp (for ``tf2_msgs/TFMessage`` the first transform's stamp), and
publish time is the log time too (the recording's clock, the camera's on a live run; the source's wall time each
message carries stays on the bus, where latency is measured).

``/tf`` from odometry: an odometry message (``nav_msgs/Odometry``) is also written as the ``tf`` transform it
states (``odom`` → ``base_link`` at its stamp, :func:`schemas.geometry.odometry_transform`), at the same log time,
once per (parent, child, stamp), unless the run has delivered a ``tf`` transform for that parent → child pair (a
foreign ``/tf`` passes through as it came, and from then on that pair is not derived), so that Foxglove and RViz
place ``base_link``, and through ``tf_static`` the cameras, in ``odom`` (:class:`OdometryTf`).
"""

from __future__ import annotations

import logging
from collections import OrderedDict

from schemas import codec
from schemas import topics as T
from schemas.geometry import odometry_transform, tf_message
from services.runtime.node import Envelope, out

log = logging.getLogger(__name__)


def _stamp_ns(msg: object) -> int | None:
    header = getattr(msg, "header", None)
    if header is None or not hasattr(header, "stamp"):
        return None
    return codec.stamp_ns(header)


def stamp_of(env: Envelope) -> int | None:
    """The header stamp of ``env`` in ns (TFMessage: its first transform's); None when it has none, it is negative,
    or the payload does not decode (warned).

    The stamp is read from the bytes when the type has a header in front (nothing decoded: the wheels' IMU alone
    are 400 messages a second).
    """
    if env.msg is None and env.data is not None:
        stamp = codec.header_stamp_ns(env.data, env.typename)
        if stamp is not None:
            return stamp if stamp >= 0 else None
    try:
        msg = env.decode()
    except Exception as exc:  # record what arrived, even if we cannot read it
        log.warning(
            "record: %s: cannot decode %s (%s); recording it at the recording's clock", env.topic, env.typename, exc
        )
        return None
    stamp = _stamp_ns(msg)
    if stamp is None and env.typename == "tf2_msgs/msg/TFMessage" and len(msg.transforms):
        stamp = _stamp_ns(msg.transforms[0])
    return stamp if stamp is not None and stamp >= 0 else None


def log_time_ns(env: Envelope, received_ns: int) -> int:
    """The header stamp of ``env`` (:func:`stamp_of`), else ``received_ns``."""
    stamp = stamp_of(env)
    return received_ns if stamp is None else stamp


ODOMETRY = T.TOPIC_TYPES[T.ODOM]
TF_MESSAGE = T.TOPIC_TYPES[T.TF]


DERIVED_KEPT = 4096
"""(parent, child, stamp) of the ``tf`` derived last, kept to derive each one once (a re-sent frame's odometry
derives nothing): over an hour of a 1 Hz traverse, over two minutes of a 30 Hz camera."""


class OdometryTf:
    """The ``tf`` envelopes that recorded odometry states, for the parent → child pairs no ``tf`` has delivered,
    one per (parent, child, stamp): an odometry recorded again (a lockstep re-send, a restarted source) derives no
    second ``tf`` at a stamp (tf2's ``TF_REPEATED_DATA``)."""

    def __init__(self) -> None:
        self.delivered: set[tuple[str, str]] = set()  # (parent, child) pairs a tf message of the run carried
        self.derived: OrderedDict[tuple[str, str, int], None] = OrderedDict()  # the latest DERIVED_KEPT

    def derive(self, env: Envelope) -> Envelope | None:
        """The ``tf`` envelope stating ``env``'s pose when it is an odometry of an undelivered pair at a stamp not
        derived yet, else None; a ``tf`` envelope's pairs are noted. A payload that does not decode derives
        nothing."""
        if env.typename not in (ODOMETRY, TF_MESSAGE):
            return None
        try:
            msg = env.decode()
        except Exception:  # log_time_ns has already said so; it is recorded as received
            return None
        if env.typename == TF_MESSAGE:
            self.delivered.update((t.header.frame_id, t.child_frame_id) for t in msg.transforms)
            return None
        if (msg.header.frame_id, msg.child_frame_id) in self.delivered:
            return None
        key = (msg.header.frame_id, msg.child_frame_id, codec.stamp_ns(msg.header))
        if key in self.derived:
            return None
        self.derived[key] = None
        if len(self.derived) > DERIVED_KEPT:
            self.derived.popitem(last=False)
        return out(T.TF, tf_message([odometry_transform(msg)]), env.sequence, env.source_time)


def health_on_the_clock(env: Envelope, t: int) -> bytes:
    """The bytes of a health message to record at log time ``t``: re-encoded with its header stamped ``t`` (the one
    message the recorder re-encodes), so the header stamps of the topic, whose services each stamp their own data
    clock (0 for one that has seen no data yet: its ``starting`` health), run with the log time: no timeline of the
    recording reaches back to 1970 or runs backwards (Rerun's ros2_timestamp). What the stamp was stays in the
    message's ``data_clock_ns`` value, the wall time in ``wall_time``."""
    data = env.encode()
    if t <= 0 or codec.header_stamp_ns(data, env.typename) in (None, t):
        return data
    try:
        msg = codec.decode(data, env.typename)
    except Exception:  # recorded as it came: the recorder has said why
        return data
    msg.header.stamp = codec.header(t, msg.header.frame_id).stamp
    return codec.encode(msg)
