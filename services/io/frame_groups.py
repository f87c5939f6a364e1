"""Group a recording's messages into frames by header stamp, whatever their log times, for replay.

A frame is a left image and what belongs with it: the right image, camera_infos, labels and depth whose stamps are
within the tolerance of its stamp (approximate-time matching, as ROS's message_filters do), and the rover poses
(odometry, ``/tf``) up to the first one at or after its stamp, so that the pose at the image stamp can be
interpolated as soon as the frame has arrived. ``tf_static`` and other topics go with the oldest frame still open.
Real recorders log each message when it was received (milliseconds after its stamp, each topic with its own delay
and rate), so a frame is closed once the recording's log time has passed its stamp by ``horizon_ns`` and every
pose stream has reached its stamp, or by ``pose_horizon_ns`` whatever came. Frames come out in stamp order. A
recording with its left image on several topics (``image_raw`` and ``image_rect_color``) anchors its frames on the
most preferred one it has for that frame (the order of :data:`LEFT`); the others ride along with the frame of their
stamp, and a frame whose image came on a less preferred topic only is a frame all the same.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from schemas import topics as T
from services.runtime.node import Envelope

LEFT = (
    T.LEFT_IMAGE,
    T.LEFT_IMAGE_COMPRESSED,
    T.LEFT_IMAGE_RECT_COLOR,
    T.LEFT_IMAGE_RECT_COLOR_COMPRESSED,
    T.LEFT_IMAGE_RECT,
    T.LEFT_IMAGE_RECT_COMPRESSED,
)
"""A left image topic, most preferred first: image_raw (raw, then compressed), then the already rectified ones
(colour first: the pipeline is RGB)."""
RIGHT = (
    T.RIGHT_IMAGE,
    T.RIGHT_IMAGE_COMPRESSED,
    T.RIGHT_IMAGE_RECT_COLOR,
    T.RIGHT_IMAGE_RECT_COLOR_COMPRESSED,
    T.RIGHT_IMAGE_RECT,
    T.RIGHT_IMAGE_RECT_COMPRESSED,
)
"""A right image topic, most preferred first (as :data:`LEFT`)."""
RECTIFIED = frozenset((*LEFT[2:], *RIGHT[2:]))
"""The image topics that come rectified already (``stereo_image_proc``'s ``image_rect[_color]``)."""
INFOS = (T.LEFT_CAMERA_INFO, T.RIGHT_CAMERA_INFO)
DEFAULT_TOLERANCE_NS = 5_000_000
"""Left/right pairing tolerance of recordings, as ``[features] sync_tolerance_ms`` (a stereo head's two images carry
one stamp; unsynchronised cameras need more)."""

MATCHED = (*RIGHT, *INFOS, T.LEFT_LABELS, T.LEFT_DEPTH)
"""Topics that join the frame of the nearest left image stamp within the tolerance."""
POSES = (T.ODOM, T.TF)
_FIRST = (*INFOS, T.TF_STATIC, *POSES)

HORIZON_NS = 500_000_000
"""How long after a frame's stamp its messages may still be logged (receive delay, jitter)."""
POSE_HORIZON_NS = 1_500_000_000
"""How long after a frame's stamp its closing pose may still come (a 1 Hz odometry, plus the receive delay)."""


def _priority(topic: str) -> int:
    """Calibration and poses before images: a consumer has what it needs when the image arrives."""
    return 0 if topic in _FIRST else 1


@dataclass
class GroupedFrame:
    """One frame of a recording: its stamp, its envelopes (calibration and poses first) and its sequence.

    ``anchored`` is False for a group of messages with no left image (a recording's tail of odometry, a camera-less
    recording): no stage answers it, so lockstep replay does not wait for it.
    """

    stamp_ns: int
    sequence: int
    envelopes: list[Envelope]
    anchored: bool = True


@dataclass
class _Open:
    stamp_ns: int
    envelopes: list[Envelope] = field(default_factory=list)
    anchor: int = 0  # the rank in LEFT of the left image topic that opened it


@dataclass
class _Loose:
    stamp_ns: int
    log_time_ns: int
    envelope: Envelope


class FrameGrouper:
    """Frames from messages fed in log-time order (:meth:`add`), then :meth:`flush` at the end.

    Parameters
    ----------
    tolerance_ns : int
        Largest |stamp − left image stamp| of a right image, camera_info or label image of the frame.
    horizon_ns, pose_horizon_ns : int
        See the module docstring.
    """

    def __init__(
        self, *, tolerance_ns: int = 5_000_000, horizon_ns: int = HORIZON_NS, pose_horizon_ns: int = POSE_HORIZON_NS
    ) -> None:
        if tolerance_ns < 0 or horizon_ns < 0 or pose_horizon_ns < horizon_ns:
            raise ValueError("tolerance_ns, horizon_ns >= 0 and pose_horizon_ns >= horizon_ns required")
        self.tolerance_ns, self.horizon_ns, self.pose_horizon_ns = tolerance_ns, horizon_ns, pose_horizon_ns
        self.open: list[_Open] = []  # by stamp
        self.matched: list[_Loose] = []  # right images, infos, labels whose left image has not come
        self.other: list[_Loose] = []  # poses, tf_static, other topics while no frame is open
        self.loose_first: int | None = None  # the earliest log time in matched + other (None: both empty)
        self.latest_pose: dict[str, int] = {}  # pose stream -> latest stamp seen
        self.cursor = None
        self.sequence = 0

    def add(self, env: Envelope, stamp_ns: int | None, log_time_ns: int) -> list[GroupedFrame]:
        """Take one message (relative topic, its header stamp or None, its log time); the frames it closes. A stamp
        of 0 (unset) groups by the log time, and such a right image or camera_info goes with the oldest open frame;
        frame assembly then refuses the repeated stamps with the reason."""
        self.cursor = log_time_ns if self.cursor is None else max(self.cursor, log_time_ns)
        closed = self._close(final=False)
        stamp = stamp_ns or log_time_ns  # no header, or a driver that leaves it at 0: grouped by when it came
        if env.topic in LEFT:
            self._open_frame(stamp, env)
        elif env.topic in MATCHED and stamp_ns:
            self._match(_Loose(stamp, log_time_ns, env))
        else:
            if env.topic in POSES:
                self.latest_pose[env.topic] = max(stamp, self.latest_pose.get(env.topic, stamp))
            if self.open:
                self.open[0].envelopes.append(env)
            else:
                self._keep(self.other, _Loose(stamp, log_time_ns, env))
        return closed

    def flush(self) -> list[GroupedFrame]:
        """The end of the recording: every frame still open, then what no frame took."""
        return self._close(final=True)

    # ---- placing messages

    def _open_frame(self, stamp: int, env: Envelope) -> None:
        """A left image opens the frame of its stamp, or joins the one the same image on another topic opened (the
        more preferred of the two anchors it: image_rect beside image_raw rides along, per frame)."""
        rank = LEFT.index(env.topic)
        same = [f for f in self.open if f.anchor != rank and abs(f.stamp_ns - stamp) <= self.tolerance_ns]
        if same:
            same[0].envelopes.append(env)
            same[0].anchor = min(same[0].anchor, rank)
            return
        frame = _Open(stamp, [env], rank)
        i = next((k for k, f in enumerate(self.open) if f.stamp_ns > stamp), len(self.open))
        self.open.insert(i, frame)
        if i == 0:  # the oldest open frame takes what waited for one
            frame.envelopes += [item.envelope for item in self.other]
            self.other.clear()
        waiting = [m for m in self.matched if abs(m.stamp_ns - stamp) <= self.tolerance_ns]
        frame.envelopes += [m.envelope for m in waiting]
        self.matched = [m for m in self.matched if abs(m.stamp_ns - stamp) > self.tolerance_ns]
        self._rescan()

    def _match(self, item: _Loose) -> None:
        """A right image (camera_info, labels, a left image on a less preferred topic) joins the open frame of the
        nearest stamp within the tolerance, else waits for its left image."""
        near = [f for f in self.open if abs(f.stamp_ns - item.stamp_ns) <= self.tolerance_ns]
        if near:
            min(near, key=lambda f: abs(f.stamp_ns - item.stamp_ns)).envelopes.append(item.envelope)
        else:
            self._keep(self.matched, item)

    def _keep(self, loose: list[_Loose], item: _Loose) -> None:
        """``item`` waits in ``loose`` (matched or other)."""
        loose.append(item)
        self.loose_first = item.log_time_ns if self.loose_first is None else min(self.loose_first, item.log_time_ns)

    def _rescan(self) -> None:
        """The earliest waiting log time again, after some of matched or other left (once a frame, not a message)."""
        self.loose_first = min((m.log_time_ns for m in (*self.matched, *self.other)), default=None)

    # ---- closing frames

    def _ready(self, frame: _Open) -> bool:
        waited = self.cursor - frame.stamp_ns
        poses_in = all(latest >= frame.stamp_ns for latest in self.latest_pose.values())
        return (waited >= self.horizon_ns and poses_in) or waited >= self.pose_horizon_ns

    def _close(self, *, final: bool) -> list[GroupedFrame]:
        closed = []
        while self.open and (final or self._ready(self.open[0])):
            frame = self.open.pop(0)
            # what can no longer match a later left image goes with this frame (the assembler counts it unpaired)
            stale = [m for m in self.matched if final or m.stamp_ns <= frame.stamp_ns + self.tolerance_ns]
            self.matched = [m for m in self.matched if m not in stale]
            self._rescan()
            frame.envelopes += [m.envelope for m in stale]
            closed.append(self._grouped(frame.stamp_ns, frame.envelopes, anchored=True))
        first = self.loose_first  # sorted only when they go: this runs for every message
        if first is not None and not self.open and (final or self.cursor - first >= self.pose_horizon_ns):
            loose = sorted(self.matched + self.other, key=lambda m: m.log_time_ns)
            self.matched, self.other, self.loose_first = [], [], None
            closed.append(self._grouped(loose[0].stamp_ns, [m.envelope for m in loose], anchored=False))
        return closed

    def _grouped(self, stamp_ns: int, envelopes: list[Envelope], *, anchored: bool) -> GroupedFrame:
        envelopes.sort(key=lambda e: _priority(e.topic))
        for e in envelopes:
            e.sequence = self.sequence
        frame = GroupedFrame(stamp_ns, self.sequence, envelopes, anchored)
        if anchored:
            self.sequence += 1
        return frame
