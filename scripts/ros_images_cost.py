"""CPU a frame of ``ros-images`` as the demo and the bench run it (overlays and patch cloud, no class-id images), one
source tree against another in one run.

The first ``--frames`` frames of a recording (default: the bundled beach traverse) go through the in-process chain
(:func:`scripts.sink_costs.published`) and the node's inputs are kept as CDR bytes. Then, for each ``--tree`` (a
checkout of the repository; default this one; give an older one, e.g. ``git archive <commit> | tar -x -C /tmp/old``,
to compare), alternately ``--runs`` times, a fresh process of that tree runs the node over them: the first
``--warm`` frames untimed, then its CPU a frame (``time.process_time``, each output CDR-encoded as the bus does),
with every topic listened to but the ``<source>/ids`` images. The medians and minima are printed, and the outputs of
the trees compared (identical messages; the decoded overlays' mean and largest absolute difference). With ``--bus
PASSES`` each tree's ``terrain service ros-images`` also runs behind a loopback zenoh router, fed the frames PASSES
times at ``--fps`` by this process, which subscribes to its overlays and cloud (as the demo's recorder): its CPU a
frame less its idle CPU, and that of its main thread.

    PYTHONPATH=. .venv/bin/python scripts/ros_images_cost.py [--frames 30] [--warm 5] [--runs 5]
        [--tree /tmp/old --tree .] [--bus 3 [--fps 10]]
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import queue
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
WORKER = "--worker" in sys.argv  # run by a tree's own interpreter path: import that tree, not this one
if not WORKER and str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

LEFT = "stereo/left/image_raw/compressed"


def worker(rows_file: Path, out_file: Path, warm: int) -> None:
    """In the tree on ``sys.path``: the node over the kept inputs; prints its CPU ms a frame, keeps its outputs."""
    from schemas import topics as T
    from services.nodes.ros_images import RosImagesNode
    from services.runtime.node import Envelope, run

    rows, sources = pickle.loads(rows_file.read_bytes())
    ids = set(T.CLASS_IDS.values())
    node = RosImagesNode(sources)
    node.listened = lambda topic: topic not in ids  # as the demo's recorder listens (record_class_ids=False)
    node.warm_up()
    inputs = [Envelope(t, ty, s, st, data, source=so) for t, ty, s, st, data, so in rows if t in node.inputs]
    outs: list[tuple[str, int, bytes]] = []
    run(node, [e for e in inputs if e.sequence < warm], lambda e: outs.append((e.topic, e.sequence, e.encode())))
    timed = [e for e in inputs if e.sequence >= warm]
    started = time.process_time()
    run(node, timed, lambda e: outs.append((e.topic, e.sequence, e.encode())))
    cpu = time.process_time() - started
    out_file.write_bytes(pickle.dumps(outs))
    print(json.dumps({"ms": 1000 * cpu / max(1, len({e.sequence for e in timed}))}))


def in_process(tree: Path, rows_file: Path, out_file: Path, warm: int) -> float:
    """CPU ms a frame of the node of ``tree`` in a fresh process."""
    cmd = [sys.executable, __file__, "--worker", str(rows_file), str(out_file), str(warm)]
    env = {**os.environ, "PYTHONPATH": str(tree)}
    run = subprocess.run(cmd, env=env, cwd=tree, capture_output=True, text=True, check=True)
    return float(json.loads(run.stdout.strip().splitlines()[-1])["ms"])


def compare(a_file: Path, b_file: Path) -> str:
    """How the outputs of two trees differ: identical messages, and the decoded overlays' differences."""
    import numpy as np

    from schemas import codec
    from schemas.images import compressed_image_array

    a = {(t, s): d for t, s, d in pickle.loads(a_file.read_bytes())}
    b = {(t, s): d for t, s, d in pickle.loads(b_file.read_bytes())}
    if a.keys() != b.keys():
        only_a, only_b = len(a.keys() - b.keys()), len(b.keys() - a.keys())
        return f"different messages: {only_a} only in the first, {only_b} only in the second"
    overlays = [k for k in a if k[0].endswith("/overlay/compressed")]
    diffs = []
    for k in overlays:
        x, y = (compressed_image_array(codec.decode(m[k], "sensor_msgs/msg/CompressedImage")) for m in (a, b))
        diffs.append(np.abs(x.astype(int) - y.astype(int)))
    same = sum(a[k] == b[k] for k in a)
    mean = float(np.mean([d.mean() for d in diffs])) if diffs else 0.0
    peak = int(max(d.max() for d in diffs)) if diffs else 0
    return (
        f"{same} of {len(a)} messages identical; {len(overlays)} overlays decoded: mean absolute difference "
        f"{mean:.4f}, largest {peak}"
    )


def _cpu_s(pid: int, tid: int | None = None) -> float:
    """User + system CPU seconds of process ``pid`` (or its thread ``tid``) so far."""
    path = f"/proc/{pid}/stat" if tid is None else f"/proc/{pid}/task/{tid}/stat"
    fields = Path(path).read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def over_the_bus(tree: Path, rows: list[tuple], sources: tuple[str, ...], passes: int, fps: float) -> tuple[float, ...]:
    """(CPU ms a frame of the service less its idle CPU, of its main thread, messages it sent a frame) of
    ``tree``'s ``ros-images`` behind a loopback router, fed the frames ``passes`` times at ``fps``."""
    from schemas import topics as T
    from services.runtime.bus import Bus, BusOptions
    from services.runtime.node import Envelope
    from services.runtime.router import free_endpoint, open_router

    modalities = [s for s in sources if s in T.MODALITIES]
    wanted = {T.FEATURES, LEFT, *(T.ROS_IMAGE_SOURCES[s] for s in sources)}
    frames: dict[int, list[tuple]] = {}
    for row in rows:
        if row[0] in wanted:
            frames.setdefault(row[2], []).append(row)
    endpoint = free_endpoint()
    router = open_router(endpoint)
    cmd = [sys.executable, "-m", "services.cli", "service", "ros-images", "--modalities", *modalities]
    cmd += ["--learned"] if T.LEARNED in sources else []
    cmd += ["--connect", endpoint]
    from services.runtime.supervisor import SERVICE_MALLOC

    env = {**os.environ, **SERVICE_MALLOC, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(tree)}  # as a supervisor starts it
    proc = subprocess.Popen(cmd, env=env, cwd=tree, stdout=subprocess.DEVNULL)
    bus = Bus(BusOptions(connect=(endpoint,), mode="client"))
    try:
        got: queue.Queue = queue.Queue()
        bus.subscribe([*T.CLASS_OVERLAY.values(), T.PATCH_CLOUD], got)
        health: queue.Queue = queue.Queue()
        bus.subscribe([T.DIAGNOSTICS], health)
        health.get(timeout=60)  # its first health: subscribed
        time.sleep(2.0)
        idle0, t0 = _cpu_s(proc.pid), time.monotonic()
        time.sleep(3.0)
        idle_per_s = (_cpu_s(proc.pid) - idle0) / (time.monotonic() - t0)
        cpu0, main0, t0, sent = _cpu_s(proc.pid), _cpu_s(proc.pid, proc.pid), time.monotonic(), 0
        for p in range(passes):
            for seq in sorted(frames):
                for topic, typename, _, _, data, source in frames[seq]:  # a new sequence each pass: a new frame
                    env = Envelope(topic, typename, seq + (p + 1) * 1000, time.time(), data=data, source=source)
                    bus.publish(env)
                sent += 1
                time.sleep(max(0.0, t0 + sent / fps - time.monotonic()))
        time.sleep(2.0)
        busy = _cpu_s(proc.pid) - cpu0 - idle_per_s * (time.monotonic() - t0)
        main = _cpu_s(proc.pid, proc.pid) - main0
    finally:
        bus.close()
        proc.terminate()
        proc.wait(timeout=30)
        router.close()
    return 1000 * busy / sent, 1000 * main / sent, got.qsize() / sent


def main() -> int:
    if WORKER:
        i = sys.argv.index("--worker")
        worker(Path(sys.argv[i + 1]), Path(sys.argv[i + 2]), int(sys.argv[i + 3]))
        return 0
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--recording", type=Path, default=REPO / "recordings" / "beach.mcap")
    p.add_argument("--frames", type=int, default=30)
    p.add_argument("--warm", type=int, default=5, help="first frames fed untimed")
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--tree", type=Path, action="append", help="a checkout to measure (repeatable; default: this one)")
    p.add_argument("--bus", type=int, default=0, metavar="PASSES", help="also the service over zenoh, PASSES times")
    p.add_argument("--fps", type=float, default=10.0, help="the frames' rate over the bus (default 10)")
    args = p.parse_args()
    from scripts.sink_costs import published

    trees = [t.resolve() for t in (args.tree or [REPO])]
    rows, sources = published(args.recording, args.frames)
    tmp = Path(tempfile.mkdtemp(prefix="ros_images_cost_"))
    rows_file = tmp / "rows.pkl"
    rows_file.write_bytes(pickle.dumps((rows, sources)))
    print(f"{args.frames - args.warm} timed frames of {args.recording.name} (after {args.warm}), sources {sources}")
    ms: dict[Path, list[float]] = {t: [] for t in trees}
    for _ in range(args.runs):  # alternated: the machine's load falls on every tree alike
        for i, tree in enumerate(trees):
            ms[tree].append(in_process(tree, rows_file, tmp / f"out{i}.pkl", args.warm))
    for tree in trees:
        print(f"in process  {tree}: median {statistics.median(ms[tree]):5.2f}  min {min(ms[tree]):5.2f} ms a frame")
    for i in range(1, len(trees)):
        print(f"outputs of {trees[i]} against {trees[0]}: {compare(tmp / 'out0.pkl', tmp / f'out{i}.pkl')}")
    if args.bus:
        bus: dict[Path, list[tuple[float, ...]]] = {t: [] for t in trees}
        for _ in range(max(1, args.runs // 2)):
            for tree in trees:
                bus[tree].append(over_the_bus(tree, rows, sources, args.bus, args.fps))
        for tree in trees:
            total, main_thread, sent = (statistics.median(v) for v in zip(*bus[tree], strict=True))
            print(
                f"over the bus {tree}: {total:5.2f} ms a frame (main thread {main_thread:5.2f}), {sent:.1f} messages "
                f"a frame received, medians of {len(bus[tree])} runs of {args.bus * args.frames} frames at "
                f"{args.fps:g}/s"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
