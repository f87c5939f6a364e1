"""The learn service's CPU a frame on the bundled traverse replayed at ``--fps`` (default 15), for one or more code
trees in one run (before / after a change).

The traverse's first ``--frames`` frames are prepared here once: each frame's odometry, tf and wheel messages (1 Hz
frames, 100 Hz IMUs and 10 Hz states on four wheels: ~433 wheel messages a frame) and its ``terrain/features``
(made by the features stage in this process, so no other stage runs beside the learner) and, where the texture stage
runs (the default), the texture classes that bring the learner the texture means. For each tree
(``--tree``, default this one) a zenoh router is opened here and ``terrain service learn`` is started from that
tree as its own process; once it subscribes, every frame's messages go out as one burst a frame every 1/fps s and
the script waits for every frame's ``ModelVersion``. The service's CPU (user + system, every thread, from
``/proc/<pid>/stat``) from the first burst to the last model, less its idle CPU over as long (measured for 2 s
before), divided by the frames, is its CPU a frame; each model's ``update_ms`` (the refit's CPU) is summed too.
Trees alternate over ``--repeat`` runs; the medians are printed.

    .venv/bin/python scripts/learn_cpu.py [--tree /work/main --tree .] [--frames 64] [--fps 15] [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import queue
import statistics
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from schemas import topics as T  # noqa: E402
from services.io.bundles import load_models, read_bundle_info  # noqa: E402
from services.io.messages import model_version_from_msg  # noqa: E402
from services.nodes.replay import recording_envelopes  # noqa: E402
from services.nodes.stages import build_node  # noqa: E402
from services.runtime.bus import Bus, BusOptions  # noqa: E402
from services.runtime.config import PipelineConfig  # noqa: E402
from services.runtime.node import Envelope, collect  # noqa: E402
from services.runtime.router import free_endpoint, open_router  # noqa: E402

BEACH = REPO / "recordings" / "beach.mcap"
SOURCE = 0x1234
TICK = os.sysconf("SC_CLK_TCK")


def learn_frames(frames: int) -> list[list[Envelope]]:
    """Each frame's inputs of the learner in replay order, its features last."""
    config = PipelineConfig()
    info = read_bundle_info(config.models)
    features = build_node("features", config, info)
    learn_inputs = set(build_node("learn", config, info).inputs)
    # the learner takes the texture means with the texture stage's classes where that stage runs (the default)
    texture = build_node("classify", config, load_models(config.models), modality="texture")
    texture.listened = lambda topic: False  # its pixel outputs: nobody here listens
    out = []
    for frame in recording_envelopes(BEACH):
        made = collect(features, [e for e in frame if e.topic in features.inputs])
        if T.CLASS["texture"] in learn_inputs:
            made += collect(texture, [e for e in made if e.topic in texture.inputs])
        out.append([replace(e, source=SOURCE) for e in (*frame, *made) if e.topic in learn_inputs])
        if len(out) == frames:
            break
    return out


def cpu_s(pid: int) -> float:
    """User + system CPU of a process and all its threads so far (s)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def run_tree(tree: Path, frames: list[list[Envelope]], fps: float) -> dict:
    """One learn service from ``tree`` over the frames; its CPU a frame."""
    endpoint = free_endpoint()
    router = open_router(endpoint)
    env = {**os.environ, "PYTHONPATH": str(tree)}
    cmd = [sys.executable, "-m", "services.cli", "service", "learn", "--connect", endpoint]
    cmd += ["--session", f"{SOURCE:08x}"]
    proc = subprocess.Popen(cmd, cwd=tree, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        with Bus(BusOptions(mode="client", connect=(endpoint,))) as bus:
            models: queue.Queue = queue.Queue()
            bus.subscribe([T.LEARN_MODEL], models)
            deadline = time.monotonic() + 180.0
            wheels = (*T.WHEEL_IMU.values(), *T.WHEEL_STATE.values())
            while not all(bus.has_subscribers(t) for t in (T.PATCH_FEATURES, *wheels)):
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise RuntimeError(f"{tree}: the learn service did not subscribe")
                time.sleep(0.1)
            time.sleep(1.0)
            c0, t0 = cpu_s(proc.pid), time.monotonic()
            time.sleep(2.0)
            idle_rate = (cpu_s(proc.pid) - c0) / (time.monotonic() - t0)
            c0, t0 = cpu_s(proc.pid), time.monotonic()
            for i, frame in enumerate(frames):
                time.sleep(max(0.0, t0 + i / fps - time.monotonic()))
                for e in frame:
                    bus.publish(e)
            got = [models.get(timeout=60.0).parsed(model_version_from_msg) for _ in frames]
            wall, cpu = time.monotonic() - t0, cpu_s(proc.pid) - c0
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        router.close()
    n = len(frames)
    return {
        "ms_frame": 1000 * (cpu - idle_rate * wall) / n,
        "raw_ms_frame": 1000 * cpu / n,
        "update_ms": sum(m.update_ms for m in got) / n,
        "wall_s": wall,
        "versions": got[-1].version,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tree", action="append", type=Path, help="a code tree to run the service from (repeat)")
    parser.add_argument("--frames", type=int, default=64)
    parser.add_argument("--fps", type=float, default=15.0)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    trees = [t.resolve() for t in (args.tree or [REPO])]
    frames = learn_frames(args.frames)
    wheels = sum(e.topic.startswith("wheels/") for f in frames for e in f)
    print(f"{len(frames)} frames, {wheels / len(frames):.0f} wheel messages a frame, at {args.fps:g} frames/s")
    results: dict[Path, list[dict]] = {t: [] for t in trees}
    for r in range(args.repeat):
        for tree in trees:
            res = run_tree(tree, frames, args.fps)
            results[tree].append(res)
            print(
                f"  run {r + 1} {tree}: {res['ms_frame']:.2f} ms CPU a frame ({res['raw_ms_frame']:.2f} before the idle"
                f" is taken off), refit {res['update_ms']:.2f} ms a frame, {res['wall_s']:.1f} s, version"
                f" {res['versions']}",
                flush=True,
            )
    for tree, runs in results.items():
        ms = statistics.median(r["ms_frame"] for r in runs)
        up = statistics.median(r["update_ms"] for r in runs)
        rest = statistics.median(r["ms_frame"] - r["update_ms"] for r in runs)  # the refit's CPU swings with load
        print(f"{tree}: learn {ms:.2f} ms CPU a frame (median of {len(runs)}), the refit {up:.2f}, the rest {rest:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
