"""The demo's services in one process, without any transport: what their work costs a frame when nothing is sent.

``terrain bench --e2e`` runs every service as its own process over zenoh; these are the same stages fed the same
frames as calls, the bound on what any composition of them (fewer processes, another transport) could save.
"""

from __future__ import annotations

import tempfile
import time
from itertools import islice
from pathlib import Path

from schemas import topics as T
from services.commands.demo import recorded_topics
from services.io.bundles import BundleInfo
from services.io.split_recorder import SplitRecorder
from services.nodes.record import DEFAULT_TOPICS
from services.nodes.replay import recording_envelopes, stamp_envelopes
from services.nodes.ros_images import RosImagesNode, default_sources
from services.nodes.stages import learning_runs, run_in_process
from services.runtime.config import PipelineConfig

__all__ = ["DEMO_RECORDED", "in_process_cpu", "in_process_cpu_once", "in_process_fps"]

DEMO_RECORDED = frozenset(recorded_topics(record_wheels=False, record_class_ids=False))
"""What the e2e bench's recorder records (as the demo's: without the wheels and the per-pixel class ids)."""


def _frames(recording: Path, n_frames: int) -> list:
    return [stamp_envelopes(envs) for envs in islice(recording_envelopes(recording), n_frames)]


def in_process_fps(recording: Path, models, n_frames: int = 12) -> float:
    """Frames/s of the whole chain in one process (no zenoh) over the first frames of the recording (the same
    outputs as the zenoh runs, whose recorder listens to its default topics)."""
    inputs = (e for f in _frames(recording, n_frames) for e in f)
    # the recorder of the zenoh runs listens to its default topics: the same outputs are made here (the stages are
    # built before the clock starts, as the services are before they serve)
    outputs = run_in_process(PipelineConfig(), inputs, models, listeners=DEFAULT_TOPICS)
    t = time.perf_counter()
    done = sum(1 for e in outputs if e.topic == T.DONE)
    return done / (time.perf_counter() - t)


def in_process_cpu(recording: Path, models, n_frames: int = 16, warm: int = 4, runs: int = 2) -> float:
    """The least of ``runs`` :func:`in_process_cpu_once` (a shared machine's noise is mostly upwards)."""
    return min(in_process_cpu_once(recording, models, n_frames, warm) for _ in range(runs))


def in_process_cpu_once(recording: Path, models, n_frames: int = 16, warm: int = 4) -> float:
    """CPU ms a frame of run A's services as calls in this process: the chain with the learner and its head
    (:func:`~services.nodes.stages.run_in_process`), ``ros-images`` (every ROS image the recorder records) and the
    recorder (:class:`~services.io.split_recorder.SplitRecorder` writing what the e2e recorder records, lz4, into a
    temporary ``.mcap``, flushed every frame), over the frames after the first ``warm`` (first calls, the first
    frames' waits); every output encoded as a publisher would, none sent.

    The chain hands its envelopes on as objects (a stage reads the message, not CDR bytes), so decoding is not in
    it: a lower bound of the services' own work.
    """
    config = PipelineConfig()
    learned = learning_runs(config, BundleInfo.of(models).class_names)
    ros = RosImagesNode(default_sources(models.modalities_, config.fuse.methods, learned=learned))
    ros.listened = DEMO_RECORDED.__contains__  # as in run A: the recorder's topics, not the per-pixel class ids
    ros.warm_up()
    frames = _frames(recording, n_frames)
    first_timed = frames[warm][0].sequence
    with tempfile.TemporaryDirectory(prefix="bench_in_process_") as tmp:
        recorder = SplitRecorder(Path(tmp) / "run.mcap", topics=tuple(DEMO_RECORDED), compression="lz4")
        outputs = run_in_process(config, (e for f in frames for e in f), models, listeners=DEMO_RECORDED)
        started = None
        for env in outputs:
            if started is None and env.sequence >= first_timed:
                started = time.process_time()
            made = list(ros.handle(env)) if env.topic in ros.inputs else []
            for e in (env, *made):
                if e.topic in DEMO_RECORDED:
                    recorder.write(e, received_ns=0)
                e.encode()
            if env.topic == T.DONE:
                recorder.flush()
        cpu = time.process_time() - (started if started is not None else time.process_time())
        recorder.close()
    return 1000 * cpu / max(1, len(frames) - warm)
