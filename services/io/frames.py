"""Assemble stereo frames: left/right images paired by stamp, with their camera_info, pose and labels.

One :class:`FrameAssembler` makes every frame the pipeline sees: ``terrain train`` and ``terrain eval recording``
drive it over a recording (:func:`read_stereo_frames`; ours, or another robot's bag, its inputs at the root or
renamed with ``--remap``), the ``features`` service over what the bus delivers. It is fed camera_info,
``tf_static``, odometry or ``/tf`` and images (raw ``sensor_msgs/Image`` or compressed png/jpeg) in arrival order,
and gives back each frame once it is complete, or its refusal with a named reason: images that never make a frame
are counted, not silently lost. What a frame waits for, and when it is given up, is a :class:`FramePolicy`; which
of a recording's topics it takes, an :class:`InputPlan`.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Collection, Iterable, Iterator, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.features.frame import StereoInput
from pipeline.sensors.camera import PinholeCamera
from schemas import codec
from schemas import topics as T
from services.errors import RecordingError
from services.io.camera_images import camera_image, message_pixels
from services.io.frame_groups import DEFAULT_TOLERANCE_NS, INFOS, LEFT, RECTIFIED, RIGHT
from services.io.poses import OK, WAIT, CameraPose, RoverPoses
from services.io.recording_reader import open_recording
from services.io.rectification import Rectification, Unrectifiable, rectification, stereo_rectification
from services.runtime.topic_names import relative_topic

log = logging.getLogger(__name__)

IMAGE_TYPES = {"sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"}
#: Every (relative) topic a :class:`FrameAssembler` takes.
FRAME_TOPICS = (*LEFT, *RIGHT, T.LEFT_LABELS, *INFOS, T.ODOM, T.TF, T.TF_STATIC)

#: Refusal reasons: the right image never came within the tolerance; the calibration (or a required pose) never
#: came; the left and right images differ in size; the rover pose is too far from the image stamp (a gap in the
#: odometry or ``/tf`` wider than the interpolation limit, or past its ends by more than the extrapolation limit).
UNPAIRED, INCOMPLETE, MISMATCHED, NO_POSE = "unpaired", "incomplete", "mismatched", "no_pose"
#: ... and a left image carrying the stamp of another frame's (a camera or driver that does not stamp its images:
#: its frames would be merged, one image placed with another frame's pose).
DUPLICATE_STAMP = "duplicate_stamp"
#: ... and a calibration that cannot give a rectified pair (unknown distortion model, R not a rotation, P no camera
#: matrix or without a baseline, maps that leave most of the image out): the detail says which.
UNRECTIFIABLE = "unrectifiable"
#: ... and an image (or a calibration) larger than the pipeline is built for (``FramePolicy.max_image_pixels``):
#: refused from the size its message says (``width`` x ``height``, or a compressed image's JPEG/PNG header) before
#: it is decoded; the detail names the size and the limit.
TOO_LARGE = "too_large"
STAMPS_KEPT = 1024  # left image stamps remembered for the duplicate check
TIME_JUMP_NS = 10_000_000_000
"""An image this much older than the newest image (of either camera) is from after a jump back in time: it starts a
new epoch, in which alone it pairs (as a transform this much older than the newest starts its history again:
``pipeline.sensors.transforms.TransformBuffer``'s cache)."""
CALIBRATIONS_KEPT = 16  # camera_infos kept per camera: each frame in flight is taken with its own
LIMIT_KEY = "[features] max_image_pixels"  # the config key that sets FramePolicy.max_image_pixels, for messages
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}  # start-of-frame markers (not DHT, JPG, DAC)
_JPEG_STANDALONE = frozenset({0x01, *range(0xD0, 0xD9)})  # markers without a length: TEM, RSTn, SOI


# ------------------------------------------------------------------------------------------------ image sizes


def encoded_size(data: Any) -> tuple[int, int] | None:
    """(width, height) of a PNG or JPEG from its header, without decoding it; None when ``data`` is neither (or
    its header is cut short).

    Parameters
    ----------
    data : bytes-like or uint8 array
        The compressed image (``sensor_msgs/CompressedImage.data``).

    Returns
    -------
    tuple of int or None
        PNG: the ``IHDR`` chunk's width and height; JPEG: those of the first start-of-frame segment (baseline,
        progressive, lossless ...), the segments before it skipped by their lengths.
    """
    buf = memoryview(
        np.ascontiguousarray(
            np.frombuffer(data, np.uint8) if not isinstance(data, np.ndarray) else data.reshape(-1).view(np.uint8)
        )
    ).cast("B")
    if bytes(buf[:8]) == _PNG_SIGNATURE and len(buf) >= 24 and bytes(buf[12:16]) == b"IHDR":
        return int.from_bytes(buf[16:20], "big"), int.from_bytes(buf[20:24], "big")
    if bytes(buf[:2]) != b"\xff\xd8":
        return None
    return _jpeg_size(buf)


def _jpeg_size(buf: memoryview) -> tuple[int, int] | None:
    """(width, height) of the first start-of-frame segment of a JPEG (``buf`` starts with SOI), or None."""
    i, n = 2, len(buf)
    while i + 4 <= n:
        if buf[i] != 0xFF:
            return None
        marker = buf[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in _JPEG_STANDALONE:
            i += 2
            continue
        length = int.from_bytes(buf[i + 2 : i + 4], "big")
        if marker in _JPEG_SOF:
            if i + 9 > n:
                return None
            return int.from_bytes(buf[i + 7 : i + 9], "big"), int.from_bytes(buf[i + 5 : i + 7], "big")
        if marker == 0xD9 or length < 2:  # EOI before any frame, or a broken length
            return None
        i += 2 + length
    return None


def image_size(msg: Any, typename: str) -> tuple[int, int] | None:
    """(width, height) an image message says it has, read without decoding its pixels: a ``sensor_msgs/Image``'s
    ``width`` and ``height``, a ``CompressedImage``'s JPEG/PNG header (:func:`encoded_size`; None when it has
    none that is readable, e.g. a ``compressedDepth`` image)."""
    if typename == "sensor_msgs/msg/CompressedImage":
        return encoded_size(msg.data)
    return int(msg.width), int(msg.height)


def size_problem(width: int, height: int, limit: int | None, what: str = "") -> str | None:
    """Why a ``width`` x ``height`` image is refused by ``limit`` pixels (None: it is not, or no limit), e.g.
    ``"6000x4000 = 24.0 MP > [features] max_image_pixels 3.0 MP"``; ``what`` goes first (``"camera_info says "``)."""
    if limit is None or width * height <= limit:
        return None
    return f"{what}{width}x{height} = {width * height / 1e6:.1f} MP > {LIMIT_KEY} {limit / 1e6:.1f} MP"


# ------------------------------------------------------------------------------------------------ assembly


@dataclass(frozen=True)
class FramePolicy:
    """How frames are assembled: what pairs, what a frame waits for, and when it is given up.

    A frame (a left image) waits for its right image (in stereo), both camera_infos, and as set here for the
    rover pose up to its stamp (odometry, else ``/tf``), its camera's ``tf_static`` mount and its labels. Each input
    comes in stamp order on its own topic, so a later message on that topic means the awaited one will not come: a
    right image later than the tolerance refuses the frame as unpaired, a later label image lets it go on without
    labels. A frame is given up when more than ``max_pending`` frames wait, when it has waited ``max_wait_s`` and
    the input is idle (:meth:`FrameAssembler.expire`), and at the end of a stream.

    Attributes
    ----------
    stereo : bool
        Pair each left image with a right image; False: mono frames (``right = None``, baseline 0).
    tolerance_ns : int
        Largest |right − left| (and |labels − left|) stamp difference [ns] of one frame (approximate-time pairing).
    max_pending : int
        Frames that may wait; beyond, the oldest is given up.
    wait_for_pose, wait_for_mount : bool
        A frame waits for a rover pose (odometry or ``/tf``) at or after its stamp / the ``tf_static`` transform of
        its camera's frame.
    require_pose : bool
        A frame given up without what it waited for of its pose is refused; else it takes the rover pose as far as
        it is known (the identity when there is none, counted ``without_pose``) and the identity mount.
    wait_for_labels : bool
        A frame waits for its label image.
    max_gap_ns, max_extrapolation_ns : int
        The pose is interpolated between rover poses at most ``max_gap_ns`` apart, and held at most
        ``max_extrapolation_ns`` past the first or last one; beyond, the frame is refused (``no_pose``).
    max_wait_s : float or None
        Wall-clock seconds a frame may wait while no input comes (None: no limit, as offline).
    max_image_pixels : int or None
        Largest width x height of an image (and of a camera_info's size); a larger left image ends its frame as
        :data:`TOO_LARGE` before it is decoded, a larger right or label image is not kept (counted unpaired), and a
        larger calibration is never rectified (None: no limit, as offline).
    """

    stereo: bool = True
    tolerance_ns: int = 0
    max_pending: int = 128
    wait_for_pose: bool = True
    wait_for_mount: bool = True
    require_pose: bool = True
    wait_for_labels: bool = False
    max_gap_ns: int = 1_000_000_000
    max_extrapolation_ns: int = 100_000_000
    max_wait_s: float | None = None
    max_image_pixels: int | None = None

    def __post_init__(self) -> None:
        if self.tolerance_ns < 0:
            raise ValueError(f"tolerance_ns must be >= 0, got {self.tolerance_ns}")
        if self.max_pending < 1:
            raise ValueError(f"max_pending must be >= 1, got {self.max_pending}")
        if self.max_gap_ns <= 0 or self.max_extrapolation_ns < 0:
            raise ValueError("max_gap_ns must be > 0 and max_extrapolation_ns >= 0")
        if self.max_wait_s is not None and not self.max_wait_s > 0:
            raise ValueError(f"max_wait_s must be > 0 (or None), got {self.max_wait_s}")
        if self.max_image_pixels is not None and self.max_image_pixels < 1:
            raise ValueError(f"max_image_pixels must be >= 1 (or None), got {self.max_image_pixels}")


@dataclass
class FrameStats:
    """What assembling frames saw: frames made, images that made no frame, frames without a pose, frames whose
    images disagree, and (from a recording) its metadata."""

    frames: int = 0
    unpaired: int = 0
    without_pose: int = 0
    bad: int = 0
    metadata: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Assembled:
    """A complete frame, with the publish time of its left image, its camera's frame id and, when its left image was
    rectified here, the left camera_info it was rectified with (as received; None: the image came rectified, on an
    ``image_rect`` topic or with an already rectified calibration)."""

    frame: StereoInput
    source_time: float
    frame_id: str
    camera_info: Any = None


@dataclass(frozen=True)
class Refusal:
    """A frame given up: ``reason`` is :data:`UNPAIRED`, :data:`INCOMPLETE`, :data:`MISMATCHED`, :data:`NO_POSE`,
    :data:`DUPLICATE_STAMP`, :data:`UNRECTIFIABLE` or :data:`TOO_LARGE`,
    ``detail`` says what happened (``"left image at ... ns never paired with a right image within 5 ms"``),
    ``source_time`` is its left image's publish time."""

    sequence: int
    stamp_ns: int
    reason: str
    detail: str
    source_time: float = 0.0


@dataclass
class _Image:
    stamp_ns: int
    sequence: int
    source_time: float
    image: np.ndarray
    arrived: float = field(default_factory=time.monotonic)
    rectified: bool = False  # came on an image_rect topic: not remapped again
    rank: int = 0  # of its topic among its side's (LEFT, RIGHT: most preferred first)
    epoch: int = 0  # how often the images' time went back before it (a looped replay's pass): pairs only within one


class FrameAssembler:
    """Stereo frames from camera_info, ``tf_static``, odometry or ``/tf`` and left/right (and label) images, fed in
    arrival order (:meth:`add`); see :class:`FramePolicy` for what a frame waits for.

    A frame's pose is the rover pose interpolated at its stamp composed with its camera's mount (base_link → the
    camera_info's frame, from ``tf_static``): :class:`services.io.poses.RoverPoses`. Its camera and baseline come
    from the camera_infos, as ``stereo_image_proc`` takes them: each image is rectified with its own camera_info's
    rectifier (:func:`services.io.rectification.rectification`, built once per calibration; an already rectified one
    passes through untouched), the frame carries the rectified left camera (``P[:3, :3]``), the baseline
    ``-P_right[0, 3] / P_right[0, 0]`` and the rectified camera's pose (the camera pose composed with ``Rᵀ``:
    ``x_rect = R x_cam``); label images are rectified nearest-neighbour. Frames are given back in the order of
    their left images.
    """

    def __init__(self, policy: FramePolicy | None = None, *, stats: FrameStats | None = None) -> None:
        self.policy = policy or FramePolicy()
        self.stats = stats if stats is not None else FrameStats()
        self.infos: dict[str, Any] = {}  # the latest camera_info of each camera
        self.info_log: dict[str, deque] = {t: deque(maxlen=CALIBRATIONS_KEPT) for t in INFOS}
        self.camera: PinholeCamera | None = None  # the rectified left camera of the latest calibration
        self.baseline = 0.0
        self._rig: tuple[Any, Any, Rectification | None, Rectification | None, str] | None = None
        self.poses = RoverPoses(
            max_gap_ns=self.policy.max_gap_ns, max_extrapolation_ns=self.policy.max_extrapolation_ns
        )
        self.lefts: list[_Image] = []
        self.left_stamps: dict[int, int] = {}  # stamp -> the sequence of the first left image with it
        self._newest_left: tuple[int, int] | None = None  # (stamp, sequence) of the latest left image
        self.rights: list[_Image] = []
        self.labels: list[_Image] = []
        # the images' clock: (newest stamp, epoch, the newest stamp of the epoch before or None)
        self._clock: tuple[int, int, int | None] | None = None

    @property
    def pending(self) -> int:
        """Frames (left images) waiting."""
        return len(self.lefts)

    # ---- inputs

    def add(
        self, topic: str, typename: str, msg: Any, *, sequence: int = 0, source_time: float = 0.0
    ) -> list[Assembled | Refusal]:
        """Take one decoded message on a relative ``topic`` (one of :data:`FRAME_TOPICS`); return the frames it
        completes and those it gives up, oldest first.

        ``sequence`` and ``source_time`` are the frame's, for an image.

        Raises
        ------
        schemas.errors.SchemaError, ValueError
            Naming topic and field, for input the pipeline cannot use (it is not kept).
        """
        if topic in INFOS:
            self._camera_info(topic, msg)
        elif topic == T.TF_STATIC:
            self.poses.add_tf_static(msg, topic)
        elif topic == T.TF:
            self.poses.add_tf(msg, topic)
        elif topic == T.ODOM:
            self.poses.add_odometry(msg, topic)
        elif topic in (*LEFT, *RIGHT, T.LEFT_LABELS) and (why := self._too_large(msg, typename)) is not None:
            return self._refuse_image(topic, msg, why, sequence, source_time)
        elif topic in (*LEFT, *RIGHT) and not self._preferred(topic, msg, sequence):
            return []
        elif topic in LEFT and (refusal := self._duplicate(msg, sequence, source_time)) is not None:
            return [refusal, *self._decide(flushing=False)]
        elif topic in (*LEFT, *RIGHT, T.LEFT_LABELS):
            self._image(topic, typename, msg, sequence, source_time)
        else:
            raise ValueError(f"{topic}: not an input of frame assembly ({', '.join(FRAME_TOPICS)})")
        return self._decide(flushing=False)

    def flush(self) -> list[Assembled | Refusal]:
        """The end of the stream: decide every waiting frame; images left without a frame are counted unpaired."""
        decided = self._decide(flushing=True)
        self.stats.unpaired += len(self.rights) + len(self.labels)
        self.rights.clear()
        self.labels.clear()
        return decided

    def expire(self, now: float | None = None) -> list[Assembled | Refusal]:
        """Give up the frames that have waited ``max_wait_s`` (wall clock, ``time.monotonic``), oldest first.

        Called while no input comes: in lockstep nothing more arrives for a frame until it is answered, so a pose
        or an image that never comes must end the frame (refused, naming what it waited for), not hang it.
        """
        if self.policy.max_wait_s is None:
            return []
        now = time.monotonic() if now is None else now
        decided = []
        while self.lefts and now - self.lefts[0].arrived >= self.policy.max_wait_s:
            decided.append(self._outcome(self.lefts[0], given_up=True))
        self._trim()
        return decided

    def _too_large(self, msg: Any, typename: str) -> str | None:
        """Why an image message is larger than ``max_image_pixels`` (its size as its header says), else None."""
        if self.policy.max_image_pixels is None:
            return None
        size = image_size(msg, typename)
        return None if size is None else size_problem(*size, self.policy.max_image_pixels)

    def _refuse_image(
        self, topic: str, msg: Any, why: str, sequence: int, source_time: float
    ) -> list[Assembled | Refusal]:
        """An image larger than the limit, not decoded: a left one ends its frame (:data:`TOO_LARGE`), a right or
        label one is not kept; counted unpaired either way."""
        self.stats.unpaired += 1
        stamp = codec.stamp_ns(msg.header)
        if topic not in LEFT:
            log.debug("%s: image at %d ns not kept: %s", topic, stamp, why)
            return self._decide(flushing=False)
        return [Refusal(sequence, stamp, TOO_LARGE, f"{topic}: {why}", source_time), *self._decide(flushing=False)]

    def _calibration_too_large(self, left: _Image) -> str | None:
        """Why a camera_info of the frame of ``left`` says a size beyond ``max_image_pixels`` (its maps are never
        built)."""
        for topic, info in zip(INFOS, self._frame_infos(left), strict=True):
            if info is not None and (
                why := size_problem(int(info.width), int(info.height), self.policy.max_image_pixels, f"{topic} says ")
            ):
                return why
        return None

    def _camera_info(self, topic: str, msg: Any) -> None:
        if size_problem(int(msg.width), int(msg.height), self.policy.max_image_pixels) is None:
            try:  # refuses a k or size that is no camera's before keeping it; what cannot rectify ends its frames
                rectification(msg, topic=topic)
            except Unrectifiable:
                pass
        # else its frames are refused as too large (_calibration_too_large): its maps are never built
        self.infos[topic] = msg
        self.info_log[topic].append(msg)

    def _info_at(self, topic: str, stamp_ns: int) -> Any | None:
        """The camera_info of ``topic`` an image stamped ``stamp_ns`` is taken with: the latest kept one stamped at
        or before it (or within the tolerance after it), as a driver publishes one with each image, or once at
        the start; the latest when every kept one is later. Frames in flight whose calibrations differ (imported
        images of different sizes) each get their own, not the newest frame's."""
        limit = stamp_ns + self.policy.tolerance_ns
        for info in reversed(self.info_log[topic]):
            if codec.stamp_ns(info.header) <= limit:
                return info
        return self.infos.get(topic)

    def _disagrees_with_calibration(self, left: _Image, right: _Image | None) -> str | None:
        """Why an image of the frame of ``left`` is not the size its camera_info says, else None."""
        for image, side, info in zip((left, right), (LEFT, RIGHT), self._frame_infos(left), strict=True):
            if image is None or info is None or not (info.width and info.height):
                continue
            if image.image.shape[:2] != (info.height, info.width):
                info_topic = T.LEFT_CAMERA_INFO if side is LEFT else T.RIGHT_CAMERA_INFO
                return (
                    f"{side[image.rank]}: image is {image.image.shape[1]}x{image.image.shape[0]} but "
                    f"{info_topic} says {info.width}x{info.height} (fields width, height)"
                )
        return None

    def _own_calibration_in(self, left: _Image) -> bool:
        """Whether the frame of ``left`` has had its own left camera_info (stamped at it, within the tolerance) or
        one of a later frame (camera_infos come in stamp order: its own can come no more)."""
        earliest = left.stamp_ns - self.policy.tolerance_ns
        return any(codec.stamp_ns(info.header) >= earliest for info in self.info_log[T.LEFT_CAMERA_INFO])

    def _frame_infos(self, left: _Image) -> tuple[Any, Any | None]:
        """(left, right) camera_info of the frame of ``left`` (right None in mono)."""
        right = self._info_at(T.RIGHT_CAMERA_INFO, left.stamp_ns) if self.policy.stereo else None
        return self._info_at(T.LEFT_CAMERA_INFO, left.stamp_ns), right

    def _rectification(self, left: Any, right: Any | None) -> tuple[Rectification | None, Rectification | None, str]:
        """(left, right) rectification of a frame's camera_infos (right None in mono) and "", or (None, None, why
        the calibration cannot give a rectified pair); cached while the camera_infos are the same messages."""
        if self._rig is not None and self._rig[0] is left and self._rig[1] is right:
            return self._rig[2:]
        try:
            rect_l, rect_r, baseline = stereo_rectification(left, right)
            problem = ""
            self.camera, self.baseline = rect_l.camera, baseline
        except Unrectifiable as exc:
            rect_l, rect_r, problem = None, None, exc.detail
        self._rig = (left, right, rect_l, rect_r, problem)
        return rect_l, rect_r, problem

    def _preferred(self, topic: str, msg: Any, sequence: int) -> bool:
        """Whether to keep an image: False when an image of its stamp (a left one: of its frame, the same sequence)
        waits on a more preferred topic of its side (image_raw beside image_rect: the order of
        :data:`~services.io.frame_groups.LEFT`); one on a more preferred topic replaces those waiting on the others.
        Decided per frame, so a stream whose images come on another topic from some frame on loses none."""
        side = LEFT if topic in LEFT else RIGHT
        rank, stamp = side.index(topic), codec.stamp_ns(msg.header)
        images = self.lefts if side is LEFT else self.rights

        def same(i: _Image) -> bool:
            return abs(i.stamp_ns - stamp) <= self.policy.tolerance_ns and (side is RIGHT or i.sequence == sequence)

        if any(same(i) and i.rank < rank for i in images):
            log.debug(
                "%s: ignored, the image of its stamp came on %s", topic, side[min(i.rank for i in images if same(i))]
            )
            return False
        images[:] = [i for i in images if not (same(i) and i.rank > rank)]
        return True

    def _duplicate(self, msg: Any, sequence: int, source_time: float) -> Refusal | None:
        """The refusal of a left image whose stamp another frame (another sequence) has, else None; a re-sent frame
        (same sequence) is no duplicate, and time going back at a later sequence (a looped replay, another
        recording) starts the check again."""
        stamp = codec.stamp_ns(msg.header)
        if self._newest_left is not None and stamp < self._newest_left[0] and sequence > self._newest_left[1]:
            self.left_stamps.clear()
        if self._newest_left is None or stamp >= self._newest_left[0] or not self.left_stamps:
            self._newest_left = (stamp, sequence)
        first = self.left_stamps.setdefault(stamp, sequence)
        while len(self.left_stamps) > STAMPS_KEPT:
            del self.left_stamps[next(iter(self.left_stamps))]
        if first == sequence:
            return None
        self.stats.unpaired += 1
        return Refusal(
            sequence, stamp, DUPLICATE_STAMP, f"left image stamped {stamp} ns, as frame {first} is", source_time
        )

    def _image(self, topic: str, typename: str, msg: Any, sequence: int, source_time: float) -> None:
        stamp = codec.stamp_ns(msg.header)
        if topic == T.LEFT_LABELS:
            pixels = message_pixels(msg, typename, topic)
            self.labels.append(_Image(stamp, sequence, source_time, pixels, epoch=self._epoch(stamp)))
            return
        image = camera_image(msg, typename, topic)
        if (why := size_problem(image.shape[1], image.shape[0], self.policy.max_image_pixels)) is not None:
            raise ValueError(f"{topic}: {why} (its compressed header gave no size: refused once decoded)")
        side = LEFT if topic in LEFT else RIGHT
        (self.lefts if side is LEFT else self.rights).append(
            _Image(
                stamp,
                sequence,
                source_time,
                image,
                rectified=topic in RECTIFIED,
                rank=side.index(topic),
                epoch=self._epoch(stamp),
            )
        )

    def _epoch(self, stamp_ns: int) -> int:
        """The epoch of an image at ``stamp_ns``, on one clock for every camera: one more than the last when it is
        more than :data:`TIME_JUMP_NS` before the newest image (time went back: a looped replay's next pass, a
        restarted recording); the last one's when it is as far after the newest but not after the previous
        epoch's end (the other camera's last images of the previous pass, which zenoh may deliver after this
        pass's first: it orders per key only). Images pair only within one epoch: a right image of the previous pass
        says nothing of this one's."""
        if self._clock is None:
            self._clock = (stamp_ns, 0, None)
        newest, epoch, before = self._clock
        if stamp_ns < newest - TIME_JUMP_NS:
            self._clock = (stamp_ns, epoch + 1, newest)
            return epoch + 1
        if before is not None and newest + TIME_JUMP_NS < stamp_ns <= before + TIME_JUMP_NS:
            return epoch - 1
        self._clock = (max(newest, stamp_ns), epoch, before)
        return epoch

    # ---- what a frame waits for

    def _missing_calibration(self) -> list[str]:
        wanted = INFOS if self.policy.stereo else (T.LEFT_CAMERA_INFO,)
        return [t for t in wanted if t not in self.infos]

    def _camera_pose(self, left: _Image, *, final: bool) -> CameraPose:
        """The left camera's pose at the frame's stamp (the left camera_info must be in)."""
        return self.poses.camera_pose(
            self._camera_frame(left),
            left.stamp_ns,
            wait_for_pose=self.policy.wait_for_pose,
            wait_for_mount=self.policy.wait_for_mount,
            final=final,
        )

    def _labels_pending(self, left: _Image) -> bool:
        """Waiting for labels that may still come: none within the tolerance, and none later either."""
        earliest = left.stamp_ns - self.policy.tolerance_ns
        return self.policy.wait_for_labels and not any(lb.stamp_ns >= earliest for lb in self.labels)

    def waiting_for(self) -> str:
        """What the oldest waiting frame still waits for, other than its right image ("" when nothing)."""
        if not self.lefts:
            return ""
        left = self.lefts[0]
        missing = self._missing_calibration()
        if not missing and (pose := self._camera_pose(left, final=False)).status == WAIT:
            missing.append(pose.detail)
        if self._labels_pending(left):
            missing.append(T.LEFT_LABELS)
        return ", ".join(missing)

    # ---- deciding

    def _decide(self, *, flushing: bool) -> list[Assembled | Refusal]:
        decided = []
        while self.lefts:
            outcome = self._outcome(self.lefts[0], given_up=flushing or len(self.lefts) > self.policy.max_pending)
            if outcome is None:
                break
            decided.append(outcome)
        self._trim()
        return decided

    def _outcome(self, left: _Image, *, given_up: bool) -> Assembled | Refusal | None:
        """The oldest frame's outcome (it leaves the queue), or None while it waits."""
        calibration = self._missing_calibration()
        pose = None if calibration else self._camera_pose(left, final=given_up)
        waiting = calibration or pose.status == WAIT or self._labels_pending(left)
        if waiting and not given_up:
            return None
        if calibration:
            return self._refuse(INCOMPLETE, f"no {', '.join(calibration)} for it")
        if pose.status != OK:
            if self.policy.require_pose:
                return (
                    self._refuse(INCOMPLETE, f"no {pose.detail} for it")
                    if pose.status == WAIT
                    else self._refuse(NO_POSE, f"no pose at {left.stamp_ns} ns: {pose.detail}")
                )
            pose = self.poses.fallback(self._camera_frame(left), left.stamp_ns)
            if pose.status != OK:
                pose = CameraPose(OK, np.eye(4), posed=False)
        right = None
        if self.policy.stereo:
            right = self._match(self.rights, left)
            if right is None:
                if not (given_up or self._later_right_came(left)):
                    return None
                return self._refuse(
                    UNPAIRED,
                    f"left image at {left.stamp_ns} ns never paired with a right image within "
                    f"{self.policy.tolerance_ns / 1e6:g} ms",
                )
        too_large = self._calibration_too_large(left) is not None  # refused as such below, whatever its size
        if not too_large and (why := self._disagrees_with_calibration(left, right)) is not None:
            if not (given_up or self._own_calibration_in(left)):  # its own camera_info may be on its way
                return None
            self.lefts.pop(0)
            self._take(self.rights, right)
            self.stats.bad += 1
            return Refusal(left.sequence, left.stamp_ns, MISMATCHED, why, left.source_time)
        self.lefts.pop(0)
        labels = self._take(self.labels, self._match(self.labels, left))
        if right is not None:
            self._take(self.rights, right)
            if right.image.shape != left.image.shape:
                self.stats.bad += 1
                return Refusal(
                    left.sequence,
                    left.stamp_ns,
                    MISMATCHED,
                    f"left {left.image.shape[1]}x{left.image.shape[0]} and right "
                    f"{right.image.shape[1]}x{right.image.shape[0]} images differ in size",
                    left.source_time,
                )
        if (why := self._calibration_too_large(left)) is not None:
            self.stats.unpaired += 1
            return Refusal(left.sequence, left.stamp_ns, TOO_LARGE, why, left.source_time)
        if problem := self._rectification(*self._frame_infos(left))[2]:
            self.stats.unpaired += 1
            return Refusal(left.sequence, left.stamp_ns, UNRECTIFIABLE, problem, left.source_time)
        return self._assembled(left, right, labels, pose)

    def _refuse(self, reason: str, detail: str) -> Refusal:
        """Give up the oldest frame; its left image is counted unpaired."""
        left = self.lefts.pop(0)
        self.stats.unpaired += 1
        return Refusal(left.sequence, left.stamp_ns, reason, detail, left.source_time)

    def _match(self, images: list[_Image], left: _Image) -> _Image | None:
        """The first of ``images`` of ``left``'s epoch within the tolerance of it."""
        tolerance = self.policy.tolerance_ns
        return next((i for i in images if i.epoch == left.epoch and abs(i.stamp_ns - left.stamp_ns) <= tolerance), None)

    def _take(self, images: list[_Image], match: _Image | None) -> np.ndarray | None:
        """Remove ``match`` from ``images`` with those not after it (the older ones, and those of an earlier epoch,
        counted unpaired: they can pair no more); its image."""
        if match is None:
            return None
        keep = [i for i in images if (i.epoch, i.stamp_ns) > (match.epoch, match.stamp_ns)]
        self.stats.unpaired += len(images) - len(keep) - 1
        images[:] = keep
        return match.image

    def _camera_frame(self, left: _Image) -> str:
        """The left camera's frame (the camera_info's of the frame of ``left``, a leading ``/`` of ROS 1 names
        dropped)."""
        return self._frame_infos(left)[0].header.frame_id.strip("/")

    def _assembled(self, left: _Image, right: _Image | None, labels: np.ndarray | None, pose: CameraPose) -> Assembled:
        info, right_info = self._frame_infos(left)
        rect_l, rect_r, _ = self._rectification(info, right_info)
        if not pose.posed:
            self.stats.without_pose += 1
        left_image, right_image, camera_to_world = left.image, None if right is None else right.image, pose.matrix
        if rect_l.rectifier is not None:  # image_rect topics come rectified: only the camera and pose change
            camera_to_world = camera_to_world @ rect_l.camera_from_rectified
            if not left.rectified:
                left_image = rect_l.rectifier.rectify(left_image)
                if labels is not None and labels.shape[:2] == left_image.shape[:2]:  # in the raw image's pixels
                    labels = rect_l.rectifier.rectify_labels(labels)
        if right is not None and not right.rectified and rect_r is not None and rect_r.rectifier is not None:
            right_image = rect_r.rectifier.rectify(right_image)
        frame = StereoInput(
            left.sequence,
            left.stamp_ns,
            left_image,
            right_image,
            rect_l.camera,
            self.baseline if right is not None else 0.0,
            camera_to_world,
            labels,
        )
        self.stats.frames += 1
        remapped = rect_l.rectifier is not None and not left.rectified
        return Assembled(frame, left.source_time, info.header.frame_id, info if remapped else None)

    def _later_right_came(self, left: _Image) -> bool:
        """Whether a right image after ``left``'s came in its epoch (each camera's images come in order: its own is
        lost). One of another epoch (a looped replay's previous pass) says nothing of the right image on its way."""
        low = left.stamp_ns + self.policy.tolerance_ns
        return any(r.epoch == left.epoch and r.stamp_ns > low for r in self.rights)

    def _trim(self) -> None:
        """Beyond ``max_pending`` right (label) images, forget those no waiting frame can use (the newest
        ``max_pending`` when none waits), counted unpaired."""
        for images in (self.rights, self.labels):
            if len(images) <= self.policy.max_pending:
                continue
            if self.lefts:
                oldest = (self.lefts[0].epoch, self.lefts[0].stamp_ns - self.policy.tolerance_ns)
                keep = [i for i in images if (i.epoch, i.stamp_ns) >= oldest]
            else:
                keep = images[-self.policy.max_pending :]
            self.stats.unpaired += len(images) - len(keep)
            images[:] = keep


# ------------------------------------------------------------------------------------------------ recordings


def recording_policy(
    topics: Collection[str], *, max_pending: int = 32, tolerance_ns: int = DEFAULT_TOLERANCE_NS
) -> FramePolicy:
    """How a recording's frames are assembled, from the (relative) topics it has: stereo when it has a right image
    topic, paired within ``tolerance_ns``; a frame waits for the rover pose (odometry, else ``/tf``) and the mount
    only when the recording has them, and for labels when it has a labels topic; without a pose it takes the
    identity (counted ``without_pose``)."""
    return FramePolicy(
        stereo=bool(set(RIGHT) & set(topics)),
        tolerance_ns=tolerance_ns,
        max_pending=max_pending,
        wait_for_pose=T.ODOM in topics or T.TF in topics,
        wait_for_mount=T.TF_STATIC in topics,
        require_pose=False,
        wait_for_labels=T.LEFT_LABELS in topics,
    )


def recording_namespace(topics: Iterable[str], namespace: str = T.DEFAULT_NAMESPACE) -> str:
    """The namespace a recording's camera topics are under: ``namespace`` when a left image topic is under it, ""
    when one is at the root (``/stereo/left/image_raw``, another robot's bag), else ``namespace``."""
    names = set(topics)
    if any(T.topic(k, namespace) in names for k in LEFT):
        return namespace
    return "" if any(k in names for k in LEFT) else namespace


_TYPES = {
    **{k: IMAGE_TYPES for k in (*LEFT, *RIGHT, T.LEFT_LABELS)},
    **{k: {T.TOPIC_TYPES[k]} for k in INFOS},
    T.ODOM: {T.TOPIC_TYPES[T.ODOM]},
    T.TF: {T.TOPIC_TYPES[T.TF]},
    T.TF_STATIC: {T.TOPIC_TYPES[T.TF_STATIC]},
}


@dataclass(frozen=True)
class InputPlan:
    """What frame assembly takes from a recording: recording topic -> relative input topic, for one left and at most
    one right image topic (image_raw preferred over image_rect, raw over compressed: the order of
    :data:`~services.io.frame_groups.LEFT`), the camera_infos, the pose source and labels.

    Attributes
    ----------
    namespace : str
        The namespace the camera topics are under ("" at the root).
    inputs : dict of str -> str
        Recording topic -> relative topic the assembler takes it as.
    ignored : tuple of str
        The recording's other topics.
    """

    namespace: str
    inputs: dict[str, str]
    ignored: tuple[str, ...]

    def topic(self, *relative: str) -> str | None:
        """The recording topic taken as the first of ``relative`` it has, or None."""
        by_role = {rel: t for t, rel in self.inputs.items()}
        return next((by_role[r] for r in relative if r in by_role), None)

    @property
    def pose_source(self) -> str | None:
        """``odom`` (odometry, preferred), ``tf`` (``/tf`` without odometry) or None."""
        return next((r for r in (T.ODOM, T.TF) if r in self.inputs.values()), None)

    def policy(self, **kwargs: Any) -> FramePolicy:
        """:func:`recording_policy` of the inputs."""
        return recording_policy(set(self.inputs.values()), **kwargs)


def input_plan(types: Mapping[str, str], namespace: str = T.DEFAULT_NAMESPACE) -> InputPlan:
    """The :class:`InputPlan` of a recording whose topics are ``{topic: typename}``: topics under ``namespace`` (or
    at the root, :func:`recording_namespace`) whose type the pipeline takes; odometry, when there, is the pose
    source and ``/tf`` is then not read."""
    namespace = recording_namespace(types, namespace)
    candidates = {t: rel for t, rel in relative_topics(types, namespace).items() if types[t] in _TYPES[rel]}
    roles = set(candidates.values())
    skip = {T.TF} if T.ODOM in roles else set()
    for side in (LEFT, RIGHT):  # one image topic per side: the most preferred the recording has
        taken = next((t for t in side if t in roles), None)
        skip |= {t for t in side if t != taken}
    inputs = {t: rel for t, rel in candidates.items() if rel not in skip}
    return InputPlan(namespace, inputs, tuple(sorted(t for t in types if t not in inputs)))


def relative_topics(topics: Iterable[str], namespace: str) -> dict[str, str]:
    """Recording topic → the relative name the assembler takes (:func:`~services.runtime.topic_names.relative_topic`),
    for the topics it takes (``tf_static`` and ``tf`` also under any other namespace)."""
    out = {}
    for t in topics:
        if (rel := relative_topic(t, namespace)) in FRAME_TOPICS:
            out[t] = rel
        elif t.endswith("/" + T.TF_STATIC) or t.endswith("/" + T.TF):
            out[t] = t.rsplit("/", 1)[1]
    return out


def read_stereo_frames(
    path: str | Path,
    *,
    namespace: str = T.DEFAULT_NAMESPACE,
    remap: Mapping[str, str] | None = None,
    start_ns: int | None = None,
    end_ns: int | None = None,
    stats: FrameStats | None = None,
) -> Iterator[StereoInput]:
    """Yield one :class:`~pipeline.features.frame.StereoInput` per left image that has what the pipeline needs.

    The recording's messages go through a :class:`FrameAssembler` in log-time order with :func:`recording_policy`
    (what the ``features`` service does with what the bus delivers): a frame needs the left image, its camera_info
    and (in stereo) the right image within the tolerance; the pose is the rover's (odometry, else ``/tf``,
    interpolated at the stamp) composed with ``tf_static`` base_link → the camera's frame, or the identity when the
    recording has neither. Topics are taken under ``namespace``, or at the root when the camera is there.
    Mono recordings (no right image topic) give frames with ``right = None``. Frames are numbered in order from 0;
    refused ones are logged and counted in ``stats``.

    Raises
    ------
    RecordingError
        When the recording has no left image topic.
    schemas.errors.SchemaError, ValueError
        For a message the pipeline cannot use (naming topic and field).
    """
    stats = stats if stats is not None else FrameStats()
    rec = open_recording(path, start_ns=start_ns, end_ns=end_ns, remap=remap)
    summary = rec.summary()
    stats.metadata = {name: dict(values) for name, values in summary.metadata}
    plan = input_plan({t: s.typename for t, s in summary.topics.items()}, namespace)
    relative = plan.inputs
    if not set(LEFT) & set(relative.values()):
        left_topics = sorted(T.topic(k, namespace) for k in LEFT)
        raise RecordingError(
            f"no left image topic ({' or '.join(left_topics)}); topics are "
            f"{', '.join(sorted(summary.topics))} — use --remap",
            path=path,
        )
    assembler = FrameAssembler(plan.policy(), stats=stats)
    sequence = 0
    for outcome in _outcomes(rec.messages(), relative, assembler):
        if isinstance(outcome, Refusal):
            log.warning("%s: frame at %d ns skipped: %s", path, outcome.stamp_ns, outcome.detail)
            continue
        yield replace(outcome.frame, sequence=sequence)
        sequence += 1
    if stats.unpaired:
        log.warning("%s: %d images never paired into a frame", path, stats.unpaired)


def _outcomes(
    messages: Iterable[Any], relative: Mapping[str, str], assembler: FrameAssembler
) -> Iterator[Assembled | Refusal]:
    """Feed a recording's messages (log-time order) to ``assembler``, then flush it: every outcome in order."""
    lefts = 0
    for m in messages:
        topic = relative.get(m.topic)
        if topic is None or (topic in (*LEFT, *RIGHT, T.LEFT_LABELS) and m.typename not in IMAGE_TYPES):
            continue
        if topic in LEFT:
            lefts += 1
        yield from assembler.add(topic, m.typename, m.decode(), sequence=lefts - 1)
    yield from assembler.flush()
