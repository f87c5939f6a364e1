"""``capture`` service: a live stereo camera → zenoh, publishing per frame what ``replay`` publishes.

Per frame, calibration first: ``stereo/{left,right}/camera_info`` (the right one's P carries −fx·baseline [m]),
``tf_static`` (first frame only: base_link → both optical frames from ``--mast-*``/``--pitch-deg``), ``odom``
(``--odom static``: the rover standing at the origin; ``none`` when the rover publishes its own), then the images
(``stereo/{left,right}/image_raw/compressed`` JPEG like the bundled recordings, or raw ``image_raw`` with
``--raw``). Sequence = the device's frame counter (so gaps are drops), source time = the publish wall time, header
stamp = the camera's timestamp. A STOC head in disparity mode sends the left image and ``stereo/disparity``.

Live behaviour: the grab thread puts frames into a bounded queue (``--queue``, default 1) where the newest frame
wins; stale frames are dropped and counted. Health goes on ``diagnostics`` each second (a DiagnosticArray like every
service's: grabbed, published, dropped, lost, reopened). A camera that disappears is reported and re-opened.

``--device ros`` relays a ROS 2 stereo driver bridged into zenoh instead: zenoh-bridge-ros2dds publishes a ROS 2
topic ``/camera/left/image_raw`` on the key ``camera/left/image_raw`` (the leading ``/`` dropped, the bridge's own
``namespace`` setting prefixed if it has one), with the CDR payload of the DDS sample and **no** terrain attachment.
The relay subscribes to the bridge keys, takes the payload as it is (already ROS 2 CDR with its encapsulation
header) and re-publishes it on our topic with our attachment: the type from ``schemas.topics`` of the destination
topic, sequence = a counter over distinct header stamps, source time = now. ``--remap FROM=TO`` replaces the
default key mapping (``camera/{left,right}/{image_raw,camera_info}`` → ours).
"""

from __future__ import annotations

import argparse
import logging
import math
import queue
import sys
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline.sensors.camera import PinholeCamera
from pipeline.sensors.stereo import OPTICAL_TO_BODY
from schemas import codec
from schemas import topics as T
from schemas.geometry import tf_message
from schemas.images import compressed_image_msg, image_msg
from services.io.camera_info import camera_info_for
from services.io.pose_messages import odometry_msg, transform_stamped
from services.nodes.devices import DeviceError, DeviceLost, EndOfStream, StereoFrame
from services.runtime.bus import DIAGNOSTICS_PERIOD_S
from services.runtime.node import Envelope, NodeStats, diagnostics_envelope, new_source_id, out
from services.runtime.signals import stop_on_signals

log = logging.getLogger(__name__)

LEFT_FRAME, RIGHT_FRAME = "left_camera_optical_frame", "right_camera_optical_frame"
JPEG_QUALITY = 90
STATIC_ODOM_COVARIANCE: tuple[float, ...] = (1e-6,) * 6
"""Pose variances of ``--odom static`` (x, y, z in m², roll, pitch, yaw in rad²): 1 mm and 1 mrad standard
deviations, a rover standing still at the origin; small but not zero, which ROS tools read as "not known"."""
DEFAULT_BRIDGE_REMAP: dict[str, str] = {
    "camera/left/image_raw": T.LEFT_IMAGE,
    "camera/right/image_raw": T.RIGHT_IMAGE,
    "camera/left/camera_info": T.LEFT_CAMERA_INFO,
    "camera/right/camera_info": T.RIGHT_CAMERA_INFO,
}
"""Bridge key → our topic for ``--device ros`` (a ROS 2 stereo driver under ``/camera``)."""


# ------------------------------------------------------------------------------------------------ frames → messages


@dataclass(frozen=True)
class Mount:
    """Where the left camera sits on the rover: ``mast_x`` forward, ``mast_height`` up [m], pitched down [deg]."""

    mast_x: float = 0.0
    mast_height: float = 0.63
    pitch_deg: float = 15.0

    def base_to_optical(self, side: str, baseline: float) -> np.ndarray:
        """(4, 4) base_link ← ``<side>_camera_optical_frame`` (the rig centred on base_link's x axis)."""
        p = math.radians(self.pitch_deg)
        pitch = np.array([[math.cos(p), 0.0, math.sin(p)], [0.0, 1.0, 0.0], [-math.sin(p), 0.0, math.cos(p)]])
        m = np.eye(4)
        m[:3, :3] = pitch @ OPTICAL_TO_BODY
        m[:3, 3] = (self.mast_x, (0.5 if side == "left" else -0.5) * baseline, self.mast_height)
        return m


@dataclass(frozen=True)
class Calibration:
    """Both eyes' CameraInfo-like dicts (k, d, r, p, width, height), e.g. from ``SvsCalibration.camera_infos()``."""

    left: Mapping[str, Any]
    right: Mapping[str, Any]

    def __post_init__(self) -> None:
        p = np.asarray(self.right["p"], dtype=np.float64).reshape(3, 4)
        if not (p[0, 0] > 0 and p[0, 3] < 0):
            raise ValueError(f"right camera P must have P[0, 3] = -fx * baseline < 0, got {p[0].tolist()}")

    @property
    def baseline(self) -> float:
        p = np.asarray(self.right["p"], dtype=np.float64).reshape(3, 4)
        return float(-p[0, 3] / p[0, 0])

    @property
    def size(self) -> tuple[int, int]:
        return int(self.left["width"]), int(self.left["height"])

    def messages(self, stamp_ns: int) -> tuple[Any, Any]:
        """(left, right) ``sensor_msgs/CameraInfo`` stamped ``stamp_ns``."""
        msgs = []
        for info, frame in ((self.left, LEFT_FRAME), (self.right, RIGHT_FRAME)):
            cam = PinholeCamera.from_camera_info(info)
            msgs.append(
                camera_info_for(
                    cam,
                    stamp_ns=stamp_ns,
                    frame_id=frame,
                    P=np.asarray(info["p"], dtype=np.float64).reshape(3, 4),
                    R=np.asarray(info["r"], dtype=np.float64).reshape(3, 3),
                )
            )
        return msgs[0], msgs[1]


_EYE_TOPICS = {  # side -> (raw, rectified gray, rectified colour) image topics; compressed: + "/compressed"
    "left": (T.LEFT_IMAGE, T.LEFT_IMAGE_RECT, T.LEFT_IMAGE_RECT_COLOR),
    "right": (T.RIGHT_IMAGE, T.RIGHT_IMAGE_RECT, T.RIGHT_IMAGE_RECT_COLOR),
}


def _image_topics(side: str, frame: StereoFrame) -> tuple[str, str]:
    """Where one eye's image goes: ``image_raw``, or for a head that rectified on board ``image_rect`` (gray) /
    ``image_rect_color``, as ``stereo_image_proc`` names them (the camera_info stays the raw calibration)."""
    raw, rect, rect_color = _EYE_TOPICS[side]
    image = frame.left if side == "left" else frame.right
    topic = raw if not frame.rectified else rect_color if image.ndim == 3 else rect
    return topic, f"{topic}/compressed"


def frame_envelopes(
    frame: StereoFrame,
    sequence: int,
    calibration: Calibration,
    *,
    first: bool,
    compress: str | None = "jpeg",
    mount: Mount | None = None,
    odom: bool = True,
    source_time: float | None = None,
) -> list[Envelope]:
    """The envelopes of one frame, calibration first (the order ``replay`` uses).

    Parameters
    ----------
    frame : StereoFrame
    sequence : int
        Frame sequence number for every envelope.
    calibration : Calibration
    first : bool
        Add ``tf_static`` (the first frame of a run).
    compress : {"jpeg", "png"} or None
        Images as ``CompressedImage`` on ``image_raw/compressed``, or None for raw ``Image`` on ``image_raw``
        (``image_rect[_color]`` for a frame the head rectified: :attr:`StereoFrame.rectified`).
    mount : Mount, optional
        For ``tf_static`` (default :class:`Mount`).
    odom : bool
        Add a stationary ``odom`` (identity pose, covariance :data:`STATIC_ODOM_COVARIANCE`) stamped with the frame.

    Raises
    ------
    ValueError
        When the frame's size is not the calibration's (wrong ``--mode`` or calibration file).
    """
    h, w = frame.left.shape[:2]
    if (w, h) != calibration.size:
        raise ValueError(f"frame is {w}x{h} but the calibration is for {calibration.size[0]}x{calibration.size[1]}")
    t = time.time() if source_time is None else source_time
    s = frame.stamp_ns
    left_info, right_info = calibration.messages(s)
    envs = [out(T.LEFT_CAMERA_INFO, left_info, sequence, t), out(T.RIGHT_CAMERA_INFO, right_info, sequence, t)]
    if first:
        m = mount or Mount()
        b = calibration.baseline
        tfs = [
            transform_stamped(
                m.base_to_optical("left", b), stamp_ns=s, frame_id="base_link", child_frame_id=LEFT_FRAME
            ),
            transform_stamped(
                m.base_to_optical("right", b), stamp_ns=s, frame_id="base_link", child_frame_id=RIGHT_FRAME
            ),
        ]
        envs.append(out(T.TF_STATIC, tf_message(tfs), sequence, t))
    if odom:
        envs.append(out(T.ODOM, odometry_msg(np.eye(4), stamp_ns=s, covariance=STATIC_ODOM_COVARIANCE), sequence, t))
    images = [(*_image_topics("left", frame), frame.left, LEFT_FRAME)]
    if frame.right is not None:
        images.append((*_image_topics("right", frame), frame.right, RIGHT_FRAME))
    for raw_topic, compressed_topic, img, frame_id in images:
        if compress:
            msg = compressed_image_msg(img, fmt=compress, quality=JPEG_QUALITY, stamp_ns=s, frame_id=frame_id)
            envs.append(out(compressed_topic, msg, sequence, t))
        else:
            envs.append(out(raw_topic, image_msg(img, stamp_ns=s, frame_id=frame_id), sequence, t))
    if frame.disparity is not None:
        from services.nodes.features import disparity_msg  # only STOC disparity mode needs it

        cam = PinholeCamera.from_camera_info(calibration.left)
        envs.append(
            out(T.DISPARITY, disparity_msg(frame.disparity, cam, calibration.baseline, s, LEFT_FRAME), sequence, t)
        )
    return envs


# ------------------------------------------------------------------------------------------------ live loop


class LatestQueue:
    """A bounded queue where the newest item wins: ``put`` on a full queue drops the oldest and counts it."""

    def __init__(self, maxsize: int = 1) -> None:
        if maxsize < 1:
            raise ValueError(f"maxsize must be >= 1, got {maxsize}")
        self._q: queue.Queue = queue.Queue(maxsize=maxsize)
        self.dropped = 0

    def put(self, item: Any) -> int:
        """Enqueue ``item``; returns how many stale items were dropped for it."""
        dropped = 0
        while True:
            try:
                self._q.put_nowait(item)
                self.dropped += dropped
                return dropped
            except queue.Full:
                try:
                    self._q.get_nowait()
                    dropped += 1
                except queue.Empty:
                    pass

    def get(self, timeout: float) -> Any | None:
        """The oldest queued item, or None after ``timeout`` s."""
        try:
            return self._q.get(timeout=timeout)
        except queue.Empty:
            return None

    def empty(self) -> bool:
        return self._q.empty()


@dataclass
class CaptureStats(NodeStats):
    """What a capture run did (also its diagnostics): ``received`` counts the frames grabbed from the device."""

    lost: int = 0
    reopened: int = 0
    seconds: float = 0.0

    @property
    def grabbed(self) -> int:
        """Frames grabbed from the device."""
        return self.received

    @property
    def warn(self) -> bool:
        """WARN once frames were dropped, lost or bad."""
        return bool(self.dropped or self.lost or self.bad)

    def summary(self) -> dict[str, float]:
        """The diagnostics values: grabbed, published, dropped, lost, re-opened, bad."""
        return {
            "grabbed": self.received,
            "published": self.published,
            "dropped": self.dropped,
            "lost": self.lost,
            "reopened": self.reopened,
            "bad": self.bad,
        }


class Capture:
    """Grab thread → :class:`LatestQueue` → publisher, with health each second and re-open on loss.

    Parameters
    ----------
    device
        An opened device of :mod:`services.nodes.devices` (``grab``, ``open``, ``close``).
    publish : callable
        Takes each :class:`~services.runtime.node.Envelope` (``Bus.publish``).
    calibration : Calibration
    queue_size : int
        Frames that may wait for the publisher (1: only the newest).
    compress, mount, odom
        As for :func:`frame_envelopes`.
    max_frames : int, optional
        Stop after publishing this many frames.
    reopen_s : float
        Pause between re-open attempts after the camera disappeared.
    stop : threading.Event, optional
    """

    name = "capture"

    def __init__(
        self,
        device: Any,
        publish: Callable[[Envelope], None],
        calibration: Calibration,
        *,
        queue_size: int = 1,
        compress: str | None = "jpeg",
        mount: Mount | None = None,
        odom: bool = True,
        max_frames: int | None = None,
        reopen_s: float = 0.5,
        grab_timeout_s: float = 2.0,
        stop: threading.Event | None = None,
    ) -> None:
        self.device, self.publish, self.calibration = device, publish, calibration
        self.source = new_source_id()  # this run's frames: a restarted capture counts from 0 in a new session
        self.queue = LatestQueue(queue_size)
        self.compress, self.mount, self.odom = compress, mount or Mount(), odom
        self.max_frames, self.reopen_s, self.grab_timeout_s = max_frames, reopen_s, grab_timeout_s
        self.stop = stop or threading.Event()
        self.stats = CaptureStats()
        self._ended = threading.Event()
        self._error: BaseException | None = None
        self.delivered: list[tuple[int, int]] = []  # (frame index, newest grabbed index when it was taken)
        self._newest = -1
        self.clock_ns = 0  # the camera's clock: the latest frame's stamp (its health is stamped on it)

    def _grab_loop(self) -> None:
        try:
            while not self.stop.is_set():
                try:
                    frame = self.device.grab(self.grab_timeout_s)
                except EndOfStream as exc:
                    log.info("capture: %s", exc)
                    return
                except DeviceLost as exc:
                    self.stats.lost += 1
                    self.stats.last_error = f"camera lost: {exc}"
                    log.warning("capture: %s; re-opening", self.stats.last_error)
                    self._reopen()
                    continue
                self._newest = frame.index
                self.stats.received += 1
                self.stats.dropped += self.queue.put(frame)
        except BaseException as exc:  # a bug or an unusable device: surface it in the main thread
            self._error = exc
        finally:
            self._ended.set()

    def _reopen(self) -> None:
        self.device.close()
        while not self.stop.is_set():
            try:
                self.device.open()
            except DeviceError as exc:
                self.stats.last_error = f"camera lost, re-open failed: {exc}"
                log.info("capture: %s", self.stats.last_error)
                self.stop.wait(self.reopen_s)
                continue
            self.stats.reopened += 1
            self.stats.last_error = f"camera re-opened after {self.stats.lost} loss(es)"
            log.warning("capture: %s", self.stats.last_error)
            return

    def diagnostics(self, wall_ns: int | None = None) -> Envelope:
        """Health as a ``diagnostic_msgs/DiagnosticArray`` on ``diagnostics`` (WARN once frames dropped or lost),
        stamped on the camera's clock (its latest frame's stamp), made at wall time ``wall_ns`` (default now)."""
        return diagnostics_envelope(
            self.name, self.stats, self.clock_ns, wall_ns=wall_ns, extra={"device": type(self.device).__name__}
        )

    def run(self) -> CaptureStats:
        """Capture until ``stop``, ``max_frames`` or the end of a file source; returns the stats.

        Raises
        ------
        DeviceError
            When the device fails for good (not a disappearance, which is re-opened).
        """
        t0 = time.monotonic()
        grabber = threading.Thread(target=self._grab_loop, name="capture-grab", daemon=True)
        done = threading.Event()

        def health() -> None:
            while not done.wait(DIAGNOSTICS_PERIOD_S):
                self.publish(self.diagnostics(time.time_ns()))

        beat = threading.Thread(target=health, name="capture-health", daemon=True)
        grabber.start()
        beat.start()
        first = True
        try:
            while not self.stop.is_set():
                frame = self.queue.get(0.1)
                if frame is None:
                    if self._ended.is_set() and self.queue.empty():
                        break
                    continue
                self.delivered.append((frame.index, self._newest))
                try:
                    envs = frame_envelopes(
                        frame,
                        frame.index,
                        self.calibration,
                        first=first,
                        compress=self.compress,
                        mount=self.mount,
                        odom=self.odom,
                    )
                except ValueError as exc:
                    self.stats.bad += 1
                    self.stats.last_error = f"frame {frame.index}: {exc}"
                    log.warning("capture: %s", self.stats.last_error)
                    continue
                for env in envs:
                    env.source = self.source
                    self.publish(env)
                first = False
                self.clock_ns = max(self.clock_ns, frame.stamp_ns)
                self.stats.published += 1
                if self.max_frames is not None and self.stats.published >= self.max_frames:
                    break
        finally:
            self.stop.set()
            grabber.join(timeout=5.0)
            done.set()
            beat.join()
            self.stats.seconds = time.monotonic() - t0
            self.publish(self.diagnostics(time.time_ns()))
            self.device.close()
        if self._error is not None:
            raise self._error
        return self.stats


# ------------------------------------------------------------------------------------------------ ROS 2 bridge relay


@dataclass
class RelayStats:
    """What the ROS relay forwarded: messages per destination topic, and frames (distinct stamps)."""

    messages: dict
    frames: int = 0
    bad: int = 0


def relay_ros(
    bus: Any,
    *,
    remap: Mapping[str, str] | None = None,
    stop: threading.Event | None = None,
    max_frames: int | None = None,
    idle_timeout: float | None = None,
    linger_s: float = 0.3,
) -> RelayStats:
    """Re-publish a bridged ROS 2 driver's stereo topics on ours (see the module docstring for the assumptions).

    Parameters
    ----------
    bus : services.runtime.bus.Bus
        Our bus; the bridge keys are subscribed in its zenoh session, absolute (no namespace added).
    remap : mapping, optional
        Bridge key → our relative topic (default :data:`DEFAULT_BRIDGE_REMAP`), as
        :func:`services.runtime.bus_flags.input_remap` parses and checks ``--remap``: the destination is a topic of
        ``schemas.topics`` (its type is taken from there).
    max_frames : int, optional
        Stop after this many distinct left-image stamps were forwarded.
    idle_timeout : float, optional
        Stop after this many seconds without a message.
    linger_s : float
        After ``max_frames``, keep relaying this long for the rest of the last frame.
    """
    mapping = dict(remap or DEFAULT_BRIDGE_REMAP)
    stop = stop or threading.Event()
    stats = RelayStats(messages={dst: 0 for dst in mapping.values()})
    source = new_source_id()
    sequences: OrderedDict[int, int] = OrderedDict()
    lock = threading.Lock()
    last = [time.monotonic()]
    left_topics = {T.LEFT_IMAGE, T.LEFT_IMAGE_COMPRESSED}
    left_frames = [0]
    enough = threading.Event()

    def handler(dst: str) -> Callable:
        typename = T.TOPIC_TYPES[dst]

        def forward(sample: Any) -> None:
            data = sample.payload.to_bytes()
            try:
                stamp = codec.stamp_ns(codec.decode(data, typename, topic=str(sample.key_expr)).header)
            except Exception as exc:  # any undecodable payload is counted, never fatal
                stats.bad += 1
                log.warning("capture --device ros: %s: %s", sample.key_expr, exc)
                return
            with lock:
                if stamp not in sequences:
                    sequences[stamp] = stats.frames
                    stats.frames += 1
                    if len(sequences) > 256:
                        sequences.popitem(last=False)
                seq = sequences[stamp]
                stats.messages[dst] += 1
                if dst in left_topics:
                    left_frames[0] += 1
                last[0] = time.monotonic()
            bus.publish(Envelope(dst, typename, seq, time.time(), data, source=source))
            if max_frames is not None and left_frames[0] >= max_frames:
                enough.set()

        return forward

    subs = [bus.session.declare_subscriber(src, handler(dst)) for src, dst in mapping.items()]
    log.info("capture --device ros: relaying %s", ", ".join(f"{s} -> {d}" for s, d in mapping.items()))
    try:
        while not stop.wait(0.1):
            if enough.is_set():
                stop.wait(linger_s)  # the rest of the last frame (its right image, its camera_info)
                break
            if idle_timeout is not None and time.monotonic() - last[0] > idle_timeout:
                break
    finally:
        for s in subs:
            s.undeclare()
    return stats


# ------------------------------------------------------------------------------------------------ command line


def _size(mode: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in mode.lower().split("x"))
    except ValueError:
        raise ValueError(f"--video-mode must be WIDTHxHEIGHT such as 640x480, got {mode!r}") from None
    return w, h


def _calibration(args: argparse.Namespace, device: Any) -> Calibration:
    from pipeline.sensors.svs import parse_svs
    from services.io.calibration import read_calibration

    if args.svs is not None:
        if not args.svs.is_file():
            raise FileNotFoundError(f"--svs {args.svs}: no such file")
        return Calibration(*parse_svs(args.svs.read_text()).camera_infos())
    if args.calibration is not None:
        return Calibration(*read_calibration(args.calibration))
    text = device.calibration_text()
    if text:
        log.info("capture: calibration read from the camera's flash (%d bytes)", len(text))
        return Calibration(*parse_svs(text).camera_infos())
    raise ValueError("no calibration: pass --svs FILE.ini or --calibration FILE.yaml (the camera's flash holds none)")


def make_device(args: argparse.Namespace) -> Any:
    """The device of ``--device`` (not yet opened)."""
    from services.nodes.devices import Dc1394Camera, FakeInterleavedDevice, UvcSideBySide

    w, h = _size(args.video_mode)
    if args.device == "videre":
        guid = int(args.guid, 16) if args.guid else None
        return Dc1394Camera(
            guid,
            mode=args.video_mode,
            fps=args.fps,
            exposure=args.exposure,
            gain=args.gain,
            stoc=args.stoc,
            left_byte=args.left_byte,
            bayer=args.bayer,
        )
    if args.device == "fake":
        if args.file is None:
            raise ValueError("--device fake needs --file FRAMES.raw (interleaved 16-bit frames of --video-mode size)")
        return FakeInterleavedDevice(
            args.file, width=w, height=h, fps=args.fps, vanish_after=args.fake_vanish_after, left_byte=args.left_byte
        )
    source = args.file if args.file is not None else args.index
    return UvcSideBySide(source, calibration_yaml=args.calibration, width=2 * w, height=h, fps=args.fps)


def main(args: argparse.Namespace) -> int:
    with stop_on_signals(threading.Event()) as stop:
        return _relay(args, stop) if args.device == "ros" else _capture(args, stop)


def _relay(args: argparse.Namespace, stop: threading.Event) -> int:
    """``--device ros``: relay the bridged driver until ``stop``."""
    from services.runtime.bus import Bus
    from services.runtime.bus_flags import bus_options, input_remap

    options = bus_options(args)
    remap = input_remap(args.remap, options.namespace) if args.remap else None  # TO one of our topics, or refused
    bus = Bus(options)
    try:
        stats = relay_ros(bus, remap=remap, stop=stop, max_frames=args.max_frames, idle_timeout=args.idle_timeout)
    finally:
        bus.close()
    print(
        f"terrain capture: relayed {stats.frames} stamps ({sum(stats.messages.values())} messages, "
        f"{stats.bad} undecodable) from the ROS 2 bridge"
    )
    return 0


def _capture(args: argparse.Namespace, stop: threading.Event) -> int:
    """A camera device: open it, read its calibration and publish its frames until ``stop``."""
    from services.runtime.bus import Bus
    from services.runtime.bus_flags import bus_options

    try:
        device = make_device(args)
        device.open()
    except DeviceError as exc:
        print(f"terrain capture: error: {exc}", file=sys.stderr)
        return 1
    try:
        calibration = _calibration(args, device)
    except BaseException as exc:
        device.close()
        if isinstance(exc, DeviceError):
            print(f"terrain capture: error: {exc}", file=sys.stderr)
            return 1
        raise
    bus = Bus(bus_options(args))
    bus.warm_transport()  # the first frames leave on grown buffers
    capture = Capture(
        device,
        bus.publish,
        calibration,
        queue_size=args.queue,
        compress=None if args.raw else "jpeg",
        mount=Mount(args.mast_x, args.mast_height, args.pitch_deg),
        odom=args.odom == "static",
        max_frames=args.max_frames,
        stop=stop,
    )
    try:
        stats = capture.run()
        time.sleep(args.linger)
    except DeviceError as exc:
        print(f"terrain capture: error: {exc}", file=sys.stderr)
        return 1
    finally:
        bus.close()
    fps = stats.published / stats.seconds if stats.seconds > 0 else float("nan")
    print(
        f"terrain capture: {stats.published} frames published, {stats.grabbed} grabbed, {stats.dropped} dropped, "
        f"{stats.lost} lost / {stats.reopened} re-opened, {stats.seconds:.1f} s ({fps:.1f} frames/s)"
    )
    return 0
