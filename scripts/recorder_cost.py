"""The recorder's CPU a frame, in one process: real pipeline messages fed to :class:`SplitRecorder` as zenoh hands
them over (CDR bytes, nothing decoded), what ``terrain bench --e2e`` run A's recorder does, without the bus.

The first ``--frames`` frames of a recording (default: the bundled beach traverse) go through the in-process chain
(the processing stages and ``ros_images``, :func:`services.nodes.stages.build_nodes`); the messages on the topics
the demo's recorder records (:func:`services.commands.demo.service_specs`: the defaults without the wheels, the patch
features and the ROS images) are kept as bytes. Then each configuration writes them ``--repeat`` times into a bare
``.mcap`` (write, a flush a frame as the loop does at 1 Hz, close) and the median ms a frame is printed, with the
messages and bytes a frame by topic. ``--profile`` prints cProfile's top functions (CPU time) of the steady state
of one pass with lz4 and 1 MB chunks. ``--bus PASSES`` first runs the ``record`` service itself behind a loopback
zenoh router, fed the frames PASSES times at ``--fps``, and prints its CPU a frame and its main thread's (per
``--bus-compression``; with ``--gc`` the part its garbage collector took); with ``--tree`` (repeatable) the service
of each checkout given (e.g. ``git archive <commit> | tar -x -C /tmp/old``), ``--bus-runs`` times alternately.

    PYTHONPATH=. .venv/bin/python scripts/recorder_cost.py [--frames 12] [--repeat 5] [--profile]
        [--bus 5 [--bus-compression lz4 none] [--gc] [--bus-runs 3 --tree /tmp/old --tree .]]
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import queue
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable
from itertools import islice
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from schemas import topics as T  # noqa: E402
from services.commands.bench.in_process import DEMO_RECORDED  # noqa: E402
from services.io import split_recorder  # noqa: E402
from services.io.bundles import load_models  # noqa: E402
from services.io.split_recorder import SplitRecorder  # noqa: E402
from services.nodes.replay import recording_envelopes, stamp_envelopes  # noqa: E402
from services.nodes.ros_images import RosImagesNode, default_sources  # noqa: E402
from services.nodes.stages import build_nodes  # noqa: E402
from services.runtime.config import load_config  # noqa: E402
from services.runtime.node import Envelope, chain  # noqa: E402

BEACH = REPO / "recordings" / "beach.mcap"
RECORDED = DEMO_RECORDED  # what the demo's (and the e2e bench's) recorder records


def pipeline_frames(recording: Path, n: int) -> list[list[Envelope]]:
    """The recorded messages of the first ``n`` frames, as bytes (each envelope as it arrives from zenoh), grouped
    by the frame whose input made them."""
    config = load_config(None)
    models = load_models(config.models)
    nodes = build_nodes(config, models)
    nodes.append(RosImagesNode(default_sources(models.modalities_, config.fuse.methods)))
    wanted = {*RECORDED, *(t for node in nodes for t in node.inputs)}
    for node in nodes:
        node.listened = wanted.__contains__
    frames: list[list[Envelope]] = []
    inputs = [stamp_envelopes(f) for f in islice(recording_envelopes(recording), n)]
    for i, frame in enumerate(inputs):
        out = [e for e in chain(nodes, iter(frame)) if e.topic in RECORDED]
        if i == len(inputs) - 1:
            out += [e for node in nodes for e in node.idle() if e.topic in RECORDED]
        frames.append(
            [Envelope(e.topic, e.typename, e.sequence, e.source_time, data=e.encode(), source=e.source) for e in out]
        )
    return frames


def fresh(frames: list[list[Envelope]]) -> list[list[Envelope]]:
    """Each envelope anew (bytes only): nothing decoded or parsed by an earlier pass."""
    return [
        [Envelope(e.topic, e.typename, e.sequence, e.source_time, data=e.data, source=e.source) for e in f]
        for f in frames
    ]


WARM = 2
"""Frames written before the clock starts: the first frame (stamped 0) waits for the second, and the first of each
topic registers its channel (a file's one-off cost, as its summary at the close)."""


def one_pass(
    frames: list[list[Envelope]],
    path: Path,
    *,
    chunk_bytes: int,
    compression: str,
    profile: cProfile.Profile | None = None,
) -> float:
    """CPU seconds to record ``frames[WARM:]`` into ``path`` (a flush after each frame, as the service's loop does
    each second), after the first :data:`WARM`: the steady state."""
    frames = fresh(frames)
    split_recorder.CHUNK_BYTES = chunk_bytes
    rec = SplitRecorder(path, topics=tuple(RECORDED), compression=compression)
    for frame in frames[:WARM]:
        for env in frame:
            rec.write(env, received_ns=0)
        rec.flush()
    if profile is not None:
        profile.enable()
    t = time.process_time()
    for frame in frames[WARM:]:
        for env in frame:
            rec.write(env, received_ns=0)
        rec.flush()
    t = time.process_time() - t
    if profile is not None:
        profile.disable()
    rec.close()
    return t


def _cpu_s(pid: int, tid: int | None = None) -> float:
    """User + system CPU seconds of process ``pid`` (or its thread ``tid``) so far (``/proc/PID/stat``)."""
    path = f"/proc/{pid}/stat" if tid is None else f"/proc/{pid}/task/{tid}/stat"
    fields = Path(path).read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


GC_PROBE = """
import atexit, gc, sys, time
spent = [0.0, 0]
def probe(phase, info):
    if phase == "start":
        spent.append(time.process_time())
    else:
        spent[0] += time.process_time() - spent.pop(); spent[1] += 1
gc.callbacks.append(probe)
report = sys.argv[1]
atexit.register(lambda: open(report, "w").write(f"{spent[0]} {spent[1]}"))
sys.argv = ["terrain", *sys.argv[2:]]
from services.cli import main
sys.exit(main())
"""
"""The record service with a probe of the CPU its garbage collector takes (``gc.callbacks``)."""


def over_the_bus(
    frames: list[list[Envelope]],
    passes: int,
    fps: float,
    out: Path,
    compression: str = "lz4",
    gc_probe: bool = False,
    tree: Path = REPO,
) -> tuple[float, float, float]:
    """CPU ms a frame of a ``terrain service record`` process (``compression``, bare file) fed ``passes`` times
    the frames over a loopback zenoh router at ``fps`` frames a second, less its idle CPU over as long: what the
    service costs with the bus (zenoh's threads, the queue, the loop, its health), beside the writer alone; and
    with ``gc_probe``, the ms a frame in its garbage collector (NaN without); and its main thread's ms a frame.
    The service is that of ``tree`` (a checkout; default this one)."""
    from services.runtime.bus import Bus, BusOptions
    from services.runtime.router import free_endpoint, open_router

    endpoint = free_endpoint()
    router = open_router(endpoint)
    report = out.with_suffix(".gc")
    cmd = [sys.executable, "-m", "services.cli"]
    if gc_probe:
        cmd = [sys.executable, "-c", GC_PROBE, str(report)]
    cmd += ["service", "record", "--out", str(out), "--connect", endpoint]
    cmd += ["--compression", compression]
    from services.runtime.supervisor import SERVICE_MALLOC

    env = {**os.environ, **SERVICE_MALLOC, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(tree)}  # as a supervisor starts it
    proc = subprocess.Popen([*cmd, "--topics", *sorted(RECORDED)], stdout=subprocess.DEVNULL, env=env, cwd=tree)
    bus = Bus(BusOptions(connect=(endpoint,), mode="client"))
    try:
        health: queue.Queue = queue.Queue()
        bus.subscribe([T.DIAGNOSTICS], health)
        health.get(timeout=60)  # its first health: subscribed
        time.sleep(2.0)
        idle0, t0 = _cpu_s(proc.pid), time.monotonic()
        time.sleep(5.0)
        idle_per_s = (_cpu_s(proc.pid) - idle0) / (time.monotonic() - t0)
        cpu0, main0, t0, sent = _cpu_s(proc.pid), _cpu_s(proc.pid, proc.pid), time.monotonic(), 0
        for p in range(passes):
            for frame in frames:
                for env in frame:  # a new sequence each pass: a new frame, not a re-send
                    seq = env.sequence + p * 1000 if env.sequence else 0
                    bus.publish(Envelope(env.topic, env.typename, seq, time.time(), data=env.data, source=env.source))
                sent += 1
                time.sleep(max(0.0, t0 + sent / fps - time.monotonic()))
        time.sleep(split_recorder.HOLD_S + 2.0)  # the held messages written at the loop's next flush
        busy = _cpu_s(proc.pid) - cpu0 - idle_per_s * (time.monotonic() - t0)
        main = _cpu_s(proc.pid, proc.pid) - main0
    finally:
        bus.close()
        proc.terminate()
        proc.wait(timeout=30)
        router.close()
    gc_ms = float(report.read_text().split()[0]) * 1000 / sent if report.exists() else float("nan")
    return 1000 * busy / sent, gc_ms, 1000 * main / sent


def per_topic(frames: list[list[Envelope]]) -> None:
    n = len(frames)
    count: dict[str, int] = defaultdict(int)
    size: dict[str, int] = defaultdict(int)
    for frame in frames:
        for e in frame:
            count[e.topic] += 1
            size[e.topic] += len(e.data)
    total_n, total_b = sum(count.values()), sum(size.values())
    print(f"{n} frames, {total_n / n:.1f} messages and {total_b / n / 1e6:.3f} MB a frame:")
    for topic in sorted(size, key=size.get, reverse=True):
        print(f"  {topic:45s} {count[topic] / n:5.1f} msgs {size[topic] / n / 1e3:9.1f} kB")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--recording", type=Path, default=BEACH)
    p.add_argument("--frames", type=int, default=12)
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--profile", action="store_true")
    p.add_argument(
        "--bus", type=int, default=0, metavar="PASSES", help="also the service over zenoh: the frames PASSES times"
    )
    p.add_argument("--bus-compression", nargs="+", default=["lz4"], choices=("lz4", "zstd", "none"))
    p.add_argument("--gc", action="store_true", help="over the bus: also the CPU its garbage collector takes")
    p.add_argument("--fps", type=float, default=5.0, help="the frames' rate over the bus (default 5)")
    p.add_argument("--bus-runs", type=int, default=1, help="runs over the bus of each tree, alternated (default 1)")
    p.add_argument(
        "--tree", type=Path, action="append", help="over the bus: the checkout whose service runs (repeatable)"
    )
    args = p.parse_args()
    if args.frames <= WARM:
        p.error(f"--frames must be more than the {WARM} untimed first frames")
    frames = pipeline_frames(args.recording, args.frames)
    per_topic(frames)
    if args.bus:
        trees = [t.resolve() for t in (args.tree or [REPO])]
        for compression in args.bus_compression:
            got: dict[Path, list[tuple[float, float, float]]] = defaultdict(list)
            for _ in range(args.bus_runs):  # alternated: the machine's load falls on every tree alike
                for tree in trees:
                    with tempfile.TemporaryDirectory() as tmp:
                        path = Path(tmp) / "bus.mcap"
                        got[tree].append(over_the_bus(frames, args.bus, args.fps, path, compression, args.gc, tree))
            n = args.bus * len(frames)
            for tree in trees:
                ms, gc_ms, main_ms = (statistics.median(v) for v in zip(*got[tree], strict=True))
                in_gc = f", {gc_ms:.2f} of them in its garbage collector" if args.gc else ""
                print(
                    f"over the bus, {compression}, {tree}: {ms:.2f} ms a frame of the record service's CPU (main "
                    f"thread {main_ms:.2f}){in_gc}, median of {args.bus_runs} runs of {n} frames"
                )
    split_recorder.HOLD_S = 0.0  # each flush writes the frame out (a second later in a run)
    configs: dict[str, Callable[[Path], float]] = {
        f"{c} {mb} MB chunks": lambda path, c=c, mb=mb: one_pass(frames, path, chunk_bytes=mb << 20, compression=c)
        for c in ("lz4", "zstd", "none")
        for mb in (1, 4)
    }
    with tempfile.TemporaryDirectory() as tmp:
        if args.profile:
            prof = cProfile.Profile(time.process_time)
            one_pass(frames, Path(tmp) / "profile.mcap", chunk_bytes=1 << 20, compression="lz4", profile=prof)
            pstats.Stats(prof).sort_stats("tottime").print_stats(25)
        for name, run in configs.items():  # once untimed: what a process does once (imports, caches) left out
            run(Path(tmp) / f"warm {name}.mcap")
        times: dict[str, list[float]] = defaultdict(list)
        for _ in range(args.repeat):  # interleaved: the machine's load falls on every configuration alike
            for name, run in configs.items():
                path = Path(tmp) / f"{name}.mcap"
                path.unlink(missing_ok=True)
                times[name].append(run(path))
                times[name + " MB"] = [path.stat().st_size / 1e6]
        for name in configs:
            ms = 1000 * statistics.median(times[name]) / (len(frames) - WARM)
            mb = times[name + " MB"][0] / len(frames)
            print(f"{name:18s} {ms:6.2f} ms a frame (median of {args.repeat}), {mb:.3f} MB a frame on disk")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
