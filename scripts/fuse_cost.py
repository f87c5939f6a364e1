"""The fuse stage's CPU a frame on real frames of the bundled traverse, for one or more code trees in one run (before /
after a change), and whether the trees' fused outputs agree.

The traverse's first ``--frames`` frames are prepared here once, by this tree's features and classifier stages in
this process: each frame's ``terrain/features`` and ``terrain/class/<m>`` payloads (CDR bytes), what the fuse stage
takes. For each tree (``--tree``, default this one) a worker process imports that tree (one BLAS/OpenMP thread, as
the supervisor starts the services), builds and warms its ``FuseNode`` on the bundle and, on each round, times
(``time.process_time``, CPU):

* ``node``: the stage's work a frame: ``FuseNode.handle`` of the frame's four envelopes, fresh from their bytes (the
  decode, the three fusion methods, the ``PatchClasses`` messages), and the outputs' ``encode`` (what
  ``Bus.publish`` spends before zenoh);
* ``bayes`` / ``meta`` / ``data``: ``TerrainModels.fuse`` of one method on the decoded inputs.

Trees alternate over ``--rounds`` rounds of ``--repeat`` passes over the frames; the medians over every frame and
pass are printed. Then each tree's fused posteriors, labels, confidences and missing masks of every frame are
compared with the first tree's.

    .venv/bin/python scripts/fuse_cost.py [--tree /tmp/base --tree .] [--frames 30] [--repeat 10] [--rounds 4]
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
BEACH = REPO / "recordings" / "beach.mcap"
METHODS = ("bayes", "meta", "data")
PARTS = ("node", *METHODS)
_SOURCE = 0x1234


def prepare_frames(frames: int) -> list[list[tuple[str, str, int, float, bytes]]]:
    """The fuse stage's inputs of the first ``frames`` frames: (topic, type, sequence, time, payload) each."""
    from schemas import topics as T
    from services.nodes.replay import recording_envelopes
    from services.nodes.stages import build_node, stream_models
    from services.runtime.config import PipelineConfig
    from services.runtime.node import chain

    config = PipelineConfig()
    models = stream_models(config)
    stages = [build_node("features", config, models)]
    stages += [build_node("classify", config, models, modality=m) for m in models.modalities_]
    wanted = set(build_node("fuse", config, models).inputs) | {T.FEATURES}  # a tree before terrain/features/patches
    out = []
    for frame in recording_envelopes(BEACH):
        got = [e for e in chain(stages, frame) if e.topic in wanted]
        out.append([(e.topic, e.typename, e.sequence, e.source_time, e.encode()) for e in got])
        if len(out) == frames:
            break
    return out


class Worker:
    """One tree's fuse stage over the prepared frames (runs in the worker process)."""

    def __init__(self, frames_file: Path) -> None:
        import numpy as np

        from schemas import topics as T
        from services.io.messages import checked_classes_from_msg, features_from_msg, with_texture_means
        from services.nodes.stages import build_node, stream_models
        from services.runtime.config import PipelineConfig
        from services.runtime.node import Envelope

        self.np, self.Envelope = np, Envelope
        self.frames = pickle.loads(frames_file.read_bytes())
        config = PipelineConfig()
        self.models = stream_models(config)
        self.node = build_node("fuse", config, self.models, methods=METHODS)
        self.node.warm_up()
        self.source = _SOURCE
        self.inputs = []  # per frame (posteriors, confidences, features, n) as the node hands them to the models
        for frame in self.frames:
            envs = {topic: Envelope(topic, typename, seq, t, data) for topic, typename, seq, t, data in frame}
            f = envs[self.node.inputs[0]].parsed(features_from_msg)  # its features topic
            classes = {m: envs[T.CLASS[m]].parsed(checked_classes_from_msg) for m in self.node.modalities}
            if "texture" in classes:
                f = with_texture_means(f, classes["texture"])
            posts = {m: c.posteriors for m, c in classes.items()}
            confs = {m: c.confidence for m, c in classes.items()}
            self.inputs.append((posts, confs, f.patch_blocks(), f.grid.n_patches))

    def _node_frame(self, frame) -> list:
        outs = []
        for topic, typename, seq, t, data in frame:
            if topic not in self.node.inputs:
                continue
            outs += self.node.handle(self.Envelope(topic, typename, seq, t, data, None, self.source))
        for e in outs:
            e.encode()
        return outs

    def run(self, repeat: int) -> dict[str, list[float]]:
        """CPU seconds of every frame and pass, per part."""
        times: dict[str, list[float]] = {p: [] for p in PARTS}
        clock = time.process_time
        for _ in range(repeat):
            self.source += 1  # a new session: the node takes every frame again
            self.node.new_source()
            for frame in self.frames:
                t0 = clock()
                self._node_frame(frame)
                times["node"].append(clock() - t0)
            for method in METHODS:
                for posts, confs, feats, n in self.inputs:
                    t0 = clock()
                    self.models.fuse(method, posts, confs, feats, n)
                    times[method].append(clock() - t0)
        return times

    def outputs(self, path: Path) -> None:
        """Every frame's fused outputs, as the node publishes them and as ``TerrainModels.fuse`` returns them."""
        from services.io.messages import classes_from_msg

        np = self.np
        arrays = {}
        self.source += 1
        self.node.new_source()
        for i, frame in enumerate(self.frames):
            for e in self._node_frame(frame):
                msg = classes_from_msg(e.decode())
                arrays[f"{i}/{msg.method}/wire_posteriors"] = msg.posteriors
                arrays[f"{i}/{msg.method}/wire_labels"] = msg.labels
                arrays[f"{i}/{msg.method}/wire_missing"] = msg.missing
        for i, (posts, confs, feats, n) in enumerate(self.inputs):
            for method in METHODS:
                post, conf, missing = self.models.fuse(method, posts, confs, feats, n)
                arrays[f"{i}/{method}/posteriors"] = post
                arrays[f"{i}/{method}/confidence"] = conf
                arrays[f"{i}/{method}/missing"] = missing
        np.savez(path, **arrays)


def worker_main(tree: Path, frames_file: Path) -> int:
    """Serve ``run <repeat>`` and ``outputs <path>`` lines on stdin; one JSON line (or ``ok``) each on stdout."""
    sys.path.insert(0, str(tree))
    w = Worker(frames_file)
    print("ready", flush=True)
    for line in sys.stdin:
        cmd, arg = line.split()
        if cmd == "run":
            print(json.dumps(w.run(int(arg))), flush=True)
        elif cmd == "outputs":
            w.outputs(Path(arg))
            print("ok", flush=True)
    return 0


def start_worker(tree: Path, frames_file: Path) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    env["MKL_NUM_THREADS"] = "1"
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", str(tree), "--frames-file", str(frames_file)]
    proc = subprocess.Popen(cmd, cwd=tree, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    if proc.stdout.readline().strip() != "ready":
        raise RuntimeError(f"{tree}: the worker did not start")
    return proc


def ask(proc: subprocess.Popen, line: str) -> str:
    proc.stdin.write(line + "\n")
    proc.stdin.flush()
    return proc.stdout.readline()


def compare(first: Path, other: Path) -> dict[str, float]:
    """Largest differences of ``other``'s outputs from ``first``'s, per kind and method."""
    import numpy as np

    a, b = np.load(first), np.load(other)
    if set(a.files) != set(b.files):
        raise RuntimeError(f"the outputs differ in their keys: {sorted(set(a.files) ^ set(b.files))[:5]}")
    worst: dict[str, float] = {}
    for key in a.files:
        _, method, kind = key.split("/")
        x, y = np.asarray(a[key], np.float64), np.asarray(b[key], np.float64)
        if x.shape != y.shape or not np.array_equal(np.isnan(x), np.isnan(y)):
            diff = np.inf
        else:
            ok = ~np.isnan(x)
            diff = float(np.abs(x[ok] - y[ok]).max()) if ok.any() else 0.0
        name = f"{method} {kind}"
        worst[name] = max(worst.get(name, 0.0), diff)
    return worst


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tree", action="append", type=Path, help="a code tree to run the stage from (repeat)")
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--repeat", type=int, default=10, help="passes over the frames a round")
    parser.add_argument("--rounds", type=int, default=4, help="rounds, the trees alternating")
    parser.add_argument("--worker", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--frames-file", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker is not None:
        return worker_main(args.worker, args.frames_file)
    sys.path.insert(0, str(REPO))
    trees = [t.resolve() for t in (args.tree or [REPO])]
    with tempfile.TemporaryDirectory() as tmp:
        frames_file = Path(tmp) / "frames.pkl"
        frames = prepare_frames(args.frames)
        frames_file.write_bytes(pickle.dumps(frames))
        print(f"{len(frames)} frames of {BEACH.name}, their fuse inputs made by {REPO}", flush=True)
        workers = {t: start_worker(t, frames_file) for t in trees}
        times: dict[Path, dict[str, list[float]]] = {t: {p: [] for p in PARTS} for t in trees}
        try:
            for r in range(args.rounds):
                for tree, proc in workers.items():
                    got = json.loads(ask(proc, f"run {args.repeat}"))
                    for p in PARTS:
                        times[tree][p] += got[p]
                    summary = ", ".join(f"{p} {1000 * statistics.median(got[p]):.3f}" for p in PARTS)
                    print(f"  round {r + 1} {tree}: {summary} ms", flush=True)
            outputs = {t: Path(tmp) / f"out{i}.npz" for i, t in enumerate(trees)}
            for tree, proc in workers.items():
                if ask(proc, f"outputs {outputs[tree]}").strip() != "ok":
                    raise RuntimeError(f"{tree}: no outputs")
        finally:
            for proc in workers.values():
                proc.stdin.close()
                proc.wait(timeout=60)
        n = len(times[trees[0]]["node"])
        print(f"CPU ms a frame, medians of {n} frames x passes (one BLAS thread):")
        print(f"  {'tree':<40} " + " ".join(f"{p:>8}" for p in PARTS) + f" {'3 fuses':>8}")
        for tree in trees:
            med = {p: 1000 * statistics.median(times[tree][p]) for p in PARTS}
            cells = " ".join(f"{med[p]:8.3f}" for p in PARTS)
            print(f"  {str(tree):<40} {cells} {sum(med[m] for m in METHODS):8.3f}")
        for tree in trees[1:]:
            worst = compare(outputs[trees[0]], outputs[tree])
            print(f"largest differences of {tree} from {trees[0]}:")
            for name, diff in sorted(worst.items()):
                print(f"  {name:<24} {diff:.3g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
