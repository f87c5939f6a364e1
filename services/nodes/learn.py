"""``learn`` service: near-to-far learning (thesis §5.2), the wheels teaching the cameras the terrain ahead.

For every features frame, in sequence order, the learner (:class:`~pipeline.proprio.online.NearToFarLearner`)
takes in the frame's patches (mean colour and texture per ground cell; the texture means come with the texture
stage's classes when the stream runs one), then every wheel window that ended at or before the frame's stamp: each
wheel leg's IMU (``wheels/<wheel>/imu``, gravity removed) and its sinkage and speed (``wheels/<wheel>/state``) are
cut into 1 s windows (:class:`~pipeline.proprio.windows.WheelWindows`), classified
by the Brooks-Iagnemma vibration classifier (trained at start on a synthetic drive,
:func:`~pipeline.evaluation.proprio.drive_classifier`), and the label goes to the odometry cell under the wheel at
the window's centre (the rover pose from ``odom``/``tf`` at that stamp, the wheel's contact point from ``[learn]
wheels``). Once per ``[learn] period_s`` of stream time the head is refitted; the frame's ``ModelVersion`` goes out
on ``terrain/learn/model`` either way.

Deterministic: a frame waits until every wheel of ``[learn] wheels`` has sent a sample at or after its stamp, and
(once the stream has shown a pose source) until the rover's pose at its stamp is in, so the windows it takes, and
where they are placed, are those of the stamps, not of the arrival order (in lockstep replay, in one process, on a
loaded machine alike); a frame that waits longer than ``[learn] max_wait_s`` is taken with what came
(``late.wheels`` or ``late.pose`` on diagnostics: a stream without those wheels learns nothing, and says so).
A jump back in time (a looped replay's next pass: the wheels' samples and the frames' stamps go back) starts the
wheels' windows and the update clock over, so the learner goes on learning pass after pass; the cells it saw and the
head it fitted are kept (the rover crosses the same ground again).

:class:`~services.nodes.learned.LearnedClassifyNode` (``classify --modality learned``) classifies each frame with
the version that frame made.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from threadpoolctl import ThreadpoolController

from pipeline.proprio.classifier import VibrationClassifier, cut_window_features
from pipeline.proprio.online import NearToFarLearner
from pipeline.proprio.windows import VibrationWindow, WheelWindows
from schemas import topics as T
from schemas.errors import DecodeError
from schemas.imu import imu_linear_acceleration, imu_linear_accelerations, wheel_state_values, wheel_states_values
from services.io.messages import (
    ModelVersionData,
    classes_from_msg,
    features_from_msg,
    model_version_msg,
    with_texture_means,
)
from services.io.poses import OK, WAIT, RoverPoses
from services.nodes.learned import frame_patch_features
from services.runtime.config import LearnSection
from services.runtime.node import Envelope, FrameGather, Node, SeenSequences, out, wrong_type

log = logging.getLogger(__name__)

GRAVITY = 9.80665
"""m/s²: what a leg IMU at rest reads along z (taken off to leave the vibration)."""
UNSEEN = 255
"""``ModelVersion.labelled_classes`` of a wheel label on a cell the cameras never saw."""
MAX_HELD_SAMPLES = 100_000
"""Wheel samples kept for a source session whose frames have not come yet (a few minutes of four wheels)."""

_CONTROLLER: list[ThreadpoolController] = []


def _one_thread():
    """A context in which BLAS and OpenMP run on one thread: the same sums in the same order whatever the caller's
    pools (a replay in one process reproduces a zenoh run's models bit for bit)."""
    if not _CONTROLLER:  # made on first use: it sees the libraries loaded by then (scipy's, scikit-learn's)
        _CONTROLLER.append(ThreadpoolController())
    return _CONTROLLER[0].limit(limits=1)


def train_wheel_classifier(class_names: tuple[str, ...], config: LearnSection) -> VibrationClassifier:
    """The wheels' vibration classifier, trained on the ``[learn]`` synthetic drive (ValueError naming the classes
    when the wheel signal model knows none of theirs)."""
    from pipeline.evaluation.proprio import drive_classifier

    with _one_thread():  # the same fit whatever the caller's thread pools
        return drive_classifier(class_names, seconds=config.proprio_seconds, seed=config.proprio_seed)


class _Sample(NamedTuple):
    """One wheel message as :meth:`LearnNode.take_sample` read it (queued as a plain tuple of these fields)."""

    source: int
    wheel: str
    stamp_ns: int
    value: float  # vertical acceleration (gravity removed) of an IMU, or a state's sinkage
    speed: float | None  # a state's speed; None for an IMU sample
    counted: bool  # counted as an input by the loop already (it came as an envelope)


def _samples_of(
    source: int, wheel: str, stamps_ns: np.ndarray, values: np.ndarray, speeds: np.ndarray | None
) -> list[_Sample]:
    """A batch of :meth:`LearnNode.take_samples` as its samples, one by one (to be held for their session)."""
    each_speed = [None] * len(values) if speeds is None else speeds.tolist()
    rows = zip(stamps_ns.tolist(), values.tolist(), each_speed, strict=True)
    return [_Sample(source, wheel, t, v, u, True) for t, v, u in rows]


@dataclass
class _Waiting:
    env: Envelope
    stamp_ns: int
    since: float  # monotonic arrival
    texture: Envelope | None = None  # the texture stage's classes, with the texture means (``texture_classes``)


@dataclass
class LearnNode(Node):
    """The near-to-far learner as a stage (module docstring)."""

    class_names: tuple[str, ...]
    config: LearnSection
    wheel_classifier: VibrationClassifier
    #: Whether the texture means come with the texture stage's classes
    #: (:func:`~services.nodes.stages.texture_stage_runs`)
    texture_classes: bool = False
    name = "learn"

    def __post_init__(self) -> None:
        super().__init__()
        self.imu_topics = {T.WHEEL_IMU[w]: w for w in self.config.wheels}
        self.state_topics = {T.WHEEL_STATE[w]: w for w in self.config.wheels}
        frame_inputs = (T.PATCH_FEATURES, T.CLASS["texture"]) if self.texture_classes else (T.PATCH_FEATURES,)
        self.inputs = (*frame_inputs, T.ODOM, T.TF, T.TF_STATIC, *self.imu_topics, *self.state_topics)
        self.unclocked_topics = self.sampled_topics = frozenset((*self.imu_topics, *self.state_topics))
        # appended by take_sample (behind zenoh: the loop's thread, pulling the bus's channels), as plain tuples of
        # _Sample's fields (a NamedTuple made per 100 Hz message cost as much as reading it)
        self._samples: deque[tuple] = deque()
        self._held: list[_Sample] = []  # samples of one source session after the frames' (its frames to come)
        self._wanted_ns: int | None = None  # the stamp the oldest waiting frame waits for the wheels to pass
        self.outputs = (T.LEARN_MODEL,)
        self._reset()

    def _reset(self) -> None:
        self.learner = NearToFarLearner(len(self.class_names), max_cells=self.config.max_cells, steps=self.config.steps)
        self.poses = RoverPoses()
        self.wheels = {w: WheelWindows() for w in self.config.wheels}
        self.waiting: dict[int, _Waiting] = {}
        self.done = SeenSequences()
        self.last_update_ns: int | None = None
        self.frames = FrameGather(self.stats)  # a frame's features (and texture classes) until both are in

    def new_source(self) -> None:
        """A new source session: a new learner (what was learned belongs to the old run)."""
        self._reset()

    def warm_up(self) -> None:
        """Load the refit's compiled gradient steps before serving (:func:`pipeline.proprio.softmax_kernel.warm_up`,
        the learner untouched). A service forked from the supervisor's zygote has them already; one started on its
        own (a container of ``docker-compose.yml``, ``terrain service learn``) loaded them at its first refit
        instead, 0.2-0.5 s on the frame's handler."""
        from pipeline.proprio import softmax_kernel  # numba only in the process that refits

        softmax_kernel.warm_up()

    def handle(self, env: Envelope) -> Iterable[Envelope]:
        """File one input; the ``ModelVersion`` of every frame it lets through."""
        topic = env.topic
        if topic == T.PATCH_FEATURES or topic == T.CLASS["texture"]:
            self._gather(env)
        elif topic in self.sampled_topics:  # behind zenoh these come to take_sample directly
            if wrong := wrong_type(env):
                raise DecodeError(wrong, schema=env.typename, topic=topic)
            self._queue_sample(topic, env.encode(), env.source, counted=True)
        elif topic == T.ODOM:
            self.poses.add_odometry(env.decode(), topic)
        elif topic == T.TF:
            self.poses.add_tf(env.decode(), topic)
        elif topic == T.TF_STATIC:
            self.poses.add_tf_static(env.decode(), topic)
        return self._release()

    def _gather(self, env: Envelope) -> None:
        """File a frame's features (and texture classes); a complete frame waits for the wheels."""
        if env.topic == T.PATCH_FEATURES:
            env.parsed(features_from_msg)
        else:
            env.parsed(classes_from_msg)
        if env.sequence in self.done or env.sequence in self.waiting:
            self.stats.duplicates += 1
            return
        frame = self.frames.add(env, env.topic, 2 if self.texture_classes else 1)
        if frame is not None:
            feats = frame[T.PATCH_FEATURES]
            stamp_ns = feats.parsed(features_from_msg).stamp_ns
            self.waiting[env.sequence] = _Waiting(feats, stamp_ns, time.monotonic(), frame.get(T.CLASS["texture"]))

    def take_sample(self, topic: str, data: bytes, source: int) -> bool:
        """A wheel's IMU or state from its bytes (:mod:`schemas.imu`, no decode; behind the bus, pulled from its
        channels between two inputs), queued for the next frame; True when it passes the stamp the oldest waiting
        frame waits for."""
        return self._queue_sample(topic, data, source, counted=False)

    def waits_on_samples(self) -> bool:
        """Whether a frame waits for the wheels (the bus pulls their channels often only then)."""
        return bool(self.waiting)

    def take_samples(self, topic: str, datas: list[bytes], sources: list[int]) -> tuple[bool, list[int]]:
        """A pull's messages of one wheel topic, read in one pass when they are alike (one session, one layout: a
        wheel driver's) and queued as one batch, else each by :meth:`take_sample`."""
        batch = None
        if sources.count(sources[0]) == len(sources):
            if (wheel := self.imu_topics.get(topic)) is not None:
                if (read := imu_linear_accelerations(datas)) is not None:
                    batch = (sources[0], wheel, read[0], read[1][:, 2] - GRAVITY, None, False)
            elif (read := wheel_states_values(datas)) is not None:
                batch = (sources[0], self.state_topics[topic], *read, False)
        if batch is None:
            return super().take_samples(topic, datas, sources)
        self._samples.append(batch)
        wanted = self._wanted_ns
        return wanted is not None and int(batch[2].max()) >= wanted, []

    def _queue_sample(self, topic: str, data: bytes, source: int, *, counted: bool) -> bool:
        if (wheel := self.imu_topics.get(topic)) is not None:
            stamp_ns, _, _, vertical = imu_linear_acceleration(data, topic=topic)
            self._samples.append((source, wheel, stamp_ns, vertical - GRAVITY, None, counted))
        else:
            stamp_ns, sinkage, speed = wheel_state_values(data, topic=topic)
            self._samples.append((source, self.state_topics[topic], stamp_ns, sinkage, speed, counted))
        wanted = self._wanted_ns
        return wanted is not None and stamp_ns >= wanted

    def _absorb(self) -> None:
        """Move the samples taken so far into the wheels' windows (the loop's thread); those of another source
        session than the frames' are held for it (a new run's wheels may come before its first frame), those of
        the session before are let go."""
        current = self.source
        if self._held and self._held[0].source == current:
            self._samples.extendleft(reversed(self._held))
        self._held = [h for h in self._held if h.source != current]
        samples, wheels, received = self._samples, self.wheels, 0
        while samples:
            source, wheel, stamp_ns, value, speed, counted = samples.popleft()  # a _Sample's fields, or a batch's
            batch = type(stamp_ns) is np.ndarray  # take_samples's: (n,) stamps, values (and speeds)
            if not counted:  # came from take_sample(s): inputs the loop never saw
                received += len(stamp_ns) if batch else 1
            if source and current and source != current:
                if self._held and self._held[0].source != source:
                    self._held = []  # one session ahead is held at most
                come = (
                    _samples_of(source, wheel, stamp_ns, value, speed)
                    if batch
                    else [_Sample(source, wheel, stamp_ns, value, speed, True)]
                )
                self._held += come[: max(MAX_HELD_SAMPLES - len(self._held), 0)]
            elif batch:
                if speed is None:
                    wheels[wheel].add_samples(stamp_ns, value)
                else:
                    wheels[wheel].add_states(stamp_ns, value, speed)
            elif speed is None:
                wheels[wheel].add_sample(stamp_ns, value)
            else:
                wheels[wheel].add_state(stamp_ns, value, speed)
        self.stats.received += received

    def idle(self) -> Iterable[Envelope]:
        """Frames that waited longer than ``max_wait_s`` for the wheels or their pose go in with what came."""
        return self._release(timed_out=True)

    def _ready(self, stamp_ns: int) -> bool:
        """Whether every wheel has sent a sample at or after ``stamp_ns`` (all its windows ended by then are in), or
        went back in time after it (the frame is of a looped replay's previous pass)."""
        wheels = self.wheels.values()
        return all(w.latest_ns is not None and (w.latest_ns >= stamp_ns or w.before_jump(stamp_ns)) for w in wheels)

    def _posed(self, stamp_ns: int) -> bool:
        """Whether the rover's pose at ``stamp_ns`` is in (the odometry has passed it, so every window ended by then
        is placed where the wheel was), or the stream has no pose source. The wheels come through their own channels
        and the odometry through the queue: on a loaded machine either may be ahead, and a window placed on a pose
        held past the last odometry would label another cell than the same stream did unloaded."""
        p = self.poses
        return p.world is None or p.base is None or p.buffer.lookup(p.world, p.base, stamp_ns).status != WAIT

    def _note(self, reason: str) -> None:
        """Count ``reason`` on diagnostics (not a dropped frame or a bad input: the frame goes on)."""
        self.stats.reasons[reason] = self.stats.reasons.get(reason, 0) + 1

    def _release(self, *, timed_out: bool = False) -> list[Envelope]:
        """Take the waiting frames in sequence order while the wheels have passed their stamps (on an idle turn,
        also those that waited ``max_wait_s``); their ``ModelVersion`` envelopes."""
        outputs = []
        now = time.monotonic()
        while self.waiting:
            seq = min(self.waiting)
            w = self.waiting[seq]
            self._wanted_ns = w.stamp_ns  # set before absorbing: a sample taken after it wakes the loop
            self._absorb()
            if self._ready(w.stamp_ns) and not self._posed(w.stamp_ns):
                if not (timed_out and now - w.since >= self.config.max_wait_s):
                    break
                self._note("late.pose")
            elif not self._ready(w.stamp_ns):
                if not (timed_out and now - w.since >= self.config.max_wait_s):
                    break
                self._note("late.wheels")
                if self.stats.reasons["late.wheels"] == 1:
                    log.warning(
                        "learn: frame %d taken in after %.1f s without every wheel's signals past its stamp "
                        "(does the stream carry %s?); counted as late.wheels",
                        seq,
                        now - w.since,
                        ", ".join(self.imu_topics),
                    )
            del self.waiting[seq]
            self.done.add(seq)
            outputs.append(self._take(w.env, w.texture))
        if not self.waiting:
            self._wanted_ns = None
        return outputs

    def _take(self, env: Envelope, texture: Envelope | None = None) -> Envelope:
        """Take one frame in: its patches, the wheel windows up to its stamp, an update when one is due."""
        f = env.parsed(features_from_msg)
        if texture is not None:
            f = with_texture_means(f, texture.parsed(classes_from_msg))
        if f.grid.kind == "ground":  # image blocks (a mono camera) have no cells a wheel could cross
            self.learner.observe(f.grid.cells, frame_patch_features(f))
        cells, classes, confidence = self._wheel_labels(f.stamp_ns, f.grid.cell_size)
        update_ms = 0.0
        period_ns = round(self.config.period_s * 1e9)
        # frames come in sequence order: one stamped before the last update is from after a jump back in time (a
        # looped replay's next pass), whose updates start over
        if self.last_update_ns is None or not 0 <= f.stamp_ns - self.last_update_ns < period_ns:
            started = time.thread_time()  # the refit's own CPU: not zenoh's threads receiving wheels meanwhile
            with _one_thread():
                self.learner.update()
            update_ms = 1000 * (time.thread_time() - started)
            self.last_update_ns = f.stamp_ns
        data = ModelVersionData(
            sequence=env.sequence,
            stamp_ns=f.stamp_ns,
            version=self.learner.version,
            class_names=self.class_names,
            state=self.learner.state() if self.learner.version else None,
            cell_size=f.grid.cell_size,
            n_seen=self.learner.n_seen,
            n_labelled=self.learner.n_labelled,
            labelled_cells=cells,
            labelled_classes=classes,
            labelled_confidence=confidence,
            update_ms=update_ms,
        )
        return out(T.LEARN_MODEL, model_version_msg(data, source_time=env.source_time), env.sequence, env.source_time)

    def _wheel_labels(self, until_ns: int, cell_size: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every wheel window ended by ``until_ns``, classified and given to the learner: (m, 2) cells, (m,) classes
        (:data:`UNSEEN` where the cameras never saw the cell) and confidences."""
        placed = []
        for wheel, windows in self.wheels.items():
            if windows.before_jump(until_ns):
                continue  # a frame of the time before the wheels went back: its windows went with it
            for w in windows.windows(until_ns):
                cell = self._cell_under(wheel, w, cell_size)
                if cell is not None:
                    placed.append((w, cell))
        if not placed:
            return np.zeros((0, 2), np.int32), np.zeros(0, np.uint8), np.zeros(0)
        windows = [w for w, _ in placed]
        X = cut_window_features(
            np.stack([w.vibration for w in windows]),
            np.array([w.sinkage for w in windows]),
            speed=np.array([w.speed for w in windows]),
        )  # spectra at the reference speed, sinkage
        with _one_thread():
            posteriors = self.wheel_classifier.predict_proba(X)
        cells, classes, confidence = [], [], []
        for (_, cell), p in zip(placed, posteriors, strict=True):
            p = p / p.sum()
            seen = self.learner.wheel_label(cell, p, float(p.max()))
            cells.append(cell)
            classes.append(int(p.argmax()) if seen else UNSEEN)
            confidence.append(float(p.max()))
        return np.array(cells, np.int32), np.array(classes, np.uint8), np.array(confidence)

    def _cell_under(self, wheel: str, w: VibrationWindow, cell_size: float) -> tuple[int, int] | None:
        """The cell under ``wheel`` at the window's centre, or None (counted) when the window cannot label."""
        if not np.isfinite(w.sinkage):
            self._note("skipped.no_state")
            return None
        if w.speed < self.config.min_speed:
            return None  # a standing wheel feels no terrain: nothing to count
        if self.poses.world is None or self.poses.base is None:
            self._note("skipped.no_pose")
            return None
        pose = self.poses.buffer.lookup(self.poses.world, self.poses.base, w.centre_ns, final=True)
        if pose.status != OK:
            self._note("skipped.no_pose")
            return None
        x, y = self.config.wheels[wheel]
        point = pose.matrix @ np.array([x, y, 0.0, 1.0])
        return int(np.floor(point[0] / cell_size)), int(np.floor(point[1] / cell_size))
