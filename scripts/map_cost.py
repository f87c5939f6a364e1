"""The map service's CPU a frame, in one process: :meth:`MapNode.handle` on the fused messages of real frames (as
zenoh hands them over: CDR bytes), plus the CDR encode of everything it publishes (what ``Bus.publish`` encodes),
old vs new in one run.

The first ``--frames`` frames of a recording (default: the whole bundled beach traverse) go through the in-process
chain (:func:`services.nodes.stages.build_nodes`) once; the map's input (``terrain/fused/<stream>``) is kept as
bytes (``--cache`` keeps them in a file for the next run). Then, ``--repeat`` times, a fresh ``MapNode`` of each
implementation maps the whole sequence (the implementations alternate, pass by pass), each frame timed with
``time.process_time``: the handle (decode, integrate, the map's layers and messages) and the encode of its outputs.
The "old" implementation is ``pipeline/mapping/terrain_map.py`` and ``services/nodes/mapping.py`` as they are at
``--base`` (a git revision, default the merge base with ``main``), loaded from git next to the working tree's; the
outputs of both are compared byte for byte first. Printed: the median over the passes of the mean ms a frame, and
its parts.

    PYTHONPATH=. .venv/bin/python scripts/map_cost.py [--frames 64] [--repeat 200] [--base REV] [--cache FILE]
        [--profile]
"""

from __future__ import annotations

import argparse
import cProfile
import pickle
import pstats
import statistics
import subprocess
import sys
import time
import types
from itertools import islice
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from schemas import topics as T  # noqa: E402
from services.io.bundles import load_models  # noqa: E402
from services.nodes import mapping  # noqa: E402
from services.nodes.replay import recording_envelopes, stamp_envelopes  # noqa: E402
from services.runtime.config import PipelineConfig, load_config  # noqa: E402
from services.runtime.node import Envelope, chain  # noqa: E402

BEACH = REPO / "recordings" / "beach.mcap"
MAPPED = ("pipeline/mapping/terrain_map.py", "services/nodes/mapping.py")


def fused_frames(recording: Path, n: int | None, config: PipelineConfig) -> list[Envelope]:
    """The map's input envelope of each of the first ``n`` frames (all if None), as bytes."""
    from services.nodes.stages import build_nodes

    models = load_models(config.models)
    nodes = [node for node in build_nodes(config, models) if not isinstance(node, mapping.MapNode)]
    topic = T.map_stream_topic(config.map.stream)
    got = []
    for frame in islice(recording_envelopes(recording), n):
        for e in chain(nodes, iter(stamp_envelopes(frame))):
            if e.topic == topic:
                got.append(Envelope(e.topic, e.typename, e.sequence, e.source_time, data=e.encode(), source=e.source))
    return got


def base_mapping(rev: str) -> types.ModuleType:
    """``services/nodes/mapping.py`` at git revision ``rev``, importing ``terrain_map`` at ``rev`` too."""

    def load(path: str, name: str) -> types.ModuleType:
        src = subprocess.run(["git", "show", f"{rev}:{path}"], cwd=REPO, check=True, capture_output=True, text=True)
        mod = types.ModuleType(name)
        mod.__file__ = f"{rev}:{path}"
        sys.modules[name] = mod  # dataclasses look their module up
        exec(compile(src.stdout, mod.__file__, "exec"), mod.__dict__)
        return mod

    current = sys.modules["pipeline.mapping.terrain_map"]
    sys.modules["pipeline.mapping.terrain_map"] = load(MAPPED[0], "_base_terrain_map")
    try:
        return load(MAPPED[1], "_base_mapping")
    finally:
        sys.modules["pipeline.mapping.terrain_map"] = current


def fresh(env: Envelope) -> Envelope:
    """The envelope anew (bytes only, nothing decoded)."""
    return Envelope(env.topic, env.typename, env.sequence, env.source_time, data=env.data, source=env.source)


def one_pass(
    module: types.ModuleType, frames: list[Envelope], config: PipelineConfig, names: tuple[str, ...], res: float
) -> tuple[list[float], list[float], list[list[bytes]]]:
    """A fresh map node of ``module`` over ``frames``: CPU seconds of each frame's handle and of its outputs'
    encode, and the outputs' bytes."""
    node = module.MapNode(names, config.map, res)
    handle, encode, outs = [], [], []
    for env in frames:
        env = fresh(env)
        t0 = time.process_time()
        result = list(node.handle(env))
        t1 = time.process_time()
        data = [o.encode() for o in result]
        t2 = time.process_time()
        handle.append(t1 - t0)
        encode.append(t2 - t1)
        outs.append(data)
    return handle, encode, outs


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--recording", type=Path, default=BEACH)
    ap.add_argument("--frames", type=int, default=None, help="frames of the recording (default: all)")
    ap.add_argument("--repeat", type=int, default=200, help="passes of each implementation")
    ap.add_argument("--base", default=None, help="git revision of the old implementation (default: merge base)")
    ap.add_argument("--cache", type=Path, default=None, help="keep the fused frames in this file")
    ap.add_argument("--profile", action="store_true", help="cProfile the new implementation's passes")
    ap.add_argument("--sort", default="tottime", help="the profile's order (a pstats key: tottime, cumulative)")
    args = ap.parse_args(argv)

    config = load_config(None)
    models = load_models(config.models)
    if args.cache is not None and args.cache.is_file():
        frames = pickle.loads(args.cache.read_bytes())
    else:
        frames = fused_frames(args.recording, args.frames, config)
        if args.cache is not None:
            args.cache.write_bytes(pickle.dumps(frames))
    frames = frames[: args.frames]
    names = tuple(fresh(frames[0]).decode().class_names)
    res = models.feature_config.cell_size
    base = (
        args.base
        or subprocess.run(
            ["git", "merge-base", "HEAD", "main"], cwd=REPO, check=True, capture_output=True, text=True
        ).stdout.strip()
    )
    impls = {"old": base_mapping(base), "new": mapping}

    first = {k: one_pass(m, frames, config, names, res)[2] for k, m in impls.items()}
    same = first["old"] == first["new"]
    n_out = sum(len(f) for f in first["new"])
    n_bytes = sum(len(b) for f in first["new"] for b in f)
    print(f"{len(frames)} frames of {args.recording.name}, base {base[:10]}; outputs identical: {same}")
    print(f"  {n_out / len(frames):.2f} messages, {n_bytes / len(frames) / 1e3:.1f} kB a frame")
    if not same:
        sys.exit("the outputs differ")

    prof = cProfile.Profile() if args.profile else None
    per: dict[str, dict[str, list[float]]] = {k: {"handle": [], "encode": [], "total": []} for k in impls}
    for _ in range(args.repeat):
        for k, m in impls.items():
            if prof is not None and k == "new":
                prof.enable()
            h, e, _outs = one_pass(m, frames, config, names, res)
            if prof is not None and k == "new":
                prof.disable()
            per[k]["handle"].append(1e3 * sum(h) / len(h))
            per[k]["encode"].append(1e3 * sum(e) / len(e))
            per[k]["total"].append(1e3 * (sum(h) + sum(e)) / len(h))
    print(f"CPU ms a frame, median of {args.repeat} passes (mean over the {len(frames)} frames of a pass):")
    print(f"  {'':6s} {'handle':>8s} {'encode':>8s} {'total':>8s}")
    for k in impls:
        med = {p: statistics.median(v) for p, v in per[k].items()}
        print(f"  {k:6s} {med['handle']:8.3f} {med['encode']:8.3f} {med['total']:8.3f}")
    ratio = statistics.median(per["old"]["total"]) / statistics.median(per["new"]["total"])
    print(f"  old / new: {ratio:.2f}x")
    if prof is not None:
        pstats.Stats(prof).sort_stats(args.sort).print_stats(30)


if __name__ == "__main__":
    main()
