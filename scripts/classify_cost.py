"""The color and texture classify services' CPU a frame on the bundled beach traverse, in-process, for one or more
code trees in one run (before / after a change), with and without a listener of their pixel outputs.

For each tree (``--tree``, default this one) a worker process runs with that tree on its path: it loads the beach
models, makes the first ``--frames`` frames' ``terrain/features`` with the features stage (once) and then, for
color and texture and each listener case (``none``; ``labels``: someone subscribes to ``terrain/class/<m>/image``;
``posteriors``: to ``.../posteriors``), hands each frame's left image (the camera's, or the features stage's
rectified one where the tree's classifiers read that) and features to a ``ClassifyNode`` as the service gets them
(fresh envelopes from CDR bytes: decoding included) and encodes what it sends; the CPU
(``time.process_time``, one thread a pool as in a service) of each frame is one sample. Workers of the trees
alternate over ``--repeat`` rounds; the medians over every frame and round are printed per tree, modality and case,
and each later tree's ratio to the first (the median over the rounds of the ratio of their medians: the load of a
shared machine drifts between rounds).

    .venv/bin/python scripts/classify_cost.py [--tree /tmp/base --tree .] [--frames 16] [--repeat 5]

A tree of an older commit: ``git archive <commit> | tar -x -C /tmp/base`` (its numba kernels compile on its first
run).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
CASES = ("none", "labels", "posteriors")
MODALITIES = ("color", "texture")


def worker(frames: int, passes: int) -> dict:
    """Per modality and case, the CPU of every frame's classify work (ms), ``passes`` times over the frames."""
    from schemas import topics as T
    from services.io.bundles import load_models
    from services.nodes.replay import recording_envelopes
    from services.nodes.stages import build_node
    from services.runtime.config import PipelineConfig
    from services.runtime.node import Envelope, collect
    from services.runtime.process import configure_process

    root = Path.cwd()
    config = PipelineConfig(models=root / "recordings" / "beach.models")
    models = load_models(config.models)
    features = build_node("features", config, models)
    nodes = {m: build_node("classify", config, models, modality=m) for m in MODALITIES}
    inputs = set(nodes["color"].inputs)
    raw = []  # (topic, typename, sequence, bytes) of each frame's classify inputs
    for envs in recording_envelopes(root / "recordings" / "beach.mcap"):
        made = collect(features, [e for e in envs if e.topic in features.inputs])  # its left image too, if taken
        raw.append([(e.topic, e.typename, e.sequence, e.encode()) for e in (*envs, *made) if e.topic in inputs])
        if len(raw) == frames:
            break
    configure_process()
    listen = {
        "none": lambda m: set(),
        "labels": lambda m: {T.CLASS_IMAGE[m]},
        "posteriors": lambda m: {T.CLASS_POSTERIORS[m]},
    }
    out: dict[str, list[float]] = {}
    for m, node in nodes.items():
        node.warm_up()
        for case in CASES:
            node.listened = listen[case](m).__contains__
            ms = out.setdefault(f"{m}/{case}", [])
            for _ in range(passes):
                for frame in raw:
                    envs = [Envelope(t, ty, seq, data=b) for t, ty, seq, b in frame]
                    node.new_source()
                    t0 = time.process_time()
                    for e in envs:
                        for o in node.handle(e):
                            o.encode()
                    ms.append(1000 * (time.process_time() - t0))
    return out


def run_tree(tree: Path, frames: int, passes: int) -> dict:
    """One worker process on ``tree``'s code; its samples."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", "--frames", str(frames), "--passes", str(passes)]
    done = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"{tree}: the worker failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tree", action="append", type=Path, help="a code tree to measure (repeat)")
    parser.add_argument("--frames", type=int, default=16)
    parser.add_argument("--repeat", type=int, default=5, help="rounds, the trees alternating")
    parser.add_argument("--passes", type=int, default=2, help="passes over the frames in one worker")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        print(json.dumps(worker(args.frames, args.passes)))
        return 0
    trees = [t.resolve() for t in (args.tree or [REPO])]
    samples: dict[Path, dict[str, list[float]]] = {t: {} for t in trees}
    rounds: dict[Path, list[dict[str, float]]] = {t: [] for t in trees}  # each round's medians
    for r in range(args.repeat):
        for tree in trees:
            got = run_tree(tree, args.frames, args.passes)
            for key, ms in got.items():
                samples[tree].setdefault(key, []).extend(ms)
            rounds[tree].append({k: statistics.median(v) for k, v in got.items()})
            line = ", ".join(f"{k} {statistics.median(v):.2f}" for k, v in got.items())
            print(f"  round {r + 1} {tree}: {line}", flush=True)
    n = len(next(iter(samples[trees[0]].values())))
    print(f"CPU ms a frame, median of {n} frames ({args.frames} frames x {args.passes} passes x {args.repeat} rounds):")
    print(f"{'tree':40s} " + " ".join(f"{m + '/' + c:>19s}" for m in MODALITIES for c in CASES))
    for tree in trees:
        row = " ".join(f"{statistics.median(samples[tree][f'{m}/{c}']):19.2f}" for m in MODALITIES for c in CASES)
        print(f"{str(tree):40s} {row}")
    base = rounds[trees[0]]
    for tree in trees[1:]:  # the load drifts: each round's ratio to the first tree's, then their median
        ratio = {k: statistics.median(b[k] / a[k] for a, b in zip(base, rounds[tree], strict=True)) for k in base[0]}
        row = " ".join(f"{ratio[f'{m}/{c}']:19.2f}" for m in MODALITIES for c in CASES)
        print(f"{'x ' + str(trees[0].name) + ' (median of rounds)':40s} {row}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
