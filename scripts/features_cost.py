"""CPU a frame of the features stage on the bundled traverse: a base commit's ``pipeline/`` against this tree's, in one
run, part by part and in total, and the ``features`` node's whole per-frame work.

The base tree's ``pipeline/`` is taken out of git (``git archive``) into ``.terrain-work/features_cost/<commit>/`` as
the package ``pipeline_base`` (its imports renamed), so both implementations are imported side by side in this process.
The traverse's frames ``--skip`` .. ``--skip + --frames`` (``services.io.frames.read_stereo_frames``, the models'
``FeatureConfig`` of ``recordings/beach.models``) are timed by the process's CPU clock (one thread per pool, as every
service runs), the two trees alternating frame by frame and ``--repeats`` times over; medians are printed.

- ``extract_features``: each part on its own inputs (made once beforehand), and the whole call with ``texture=False``
  (as the stream's features stage runs when a texture stage runs); "outside the matcher" is the whole less the bare
  SGBM ``compute`` on the prepared half-size gray pair (the same matcher for both).
- The node: a fresh :class:`services.nodes.features.FeaturesNode` per run and tree (``build_node``), fed every message
  of each frame of the recording in replay order (``recording_envelopes``: images, camera_info, odometry, tf) and
  each of its outputs encoded (the CDR bytes the bus publishes); its ``extract_features`` is the base tree's for the
  base runs. The first ``--warm`` frames of each run are not timed. Optional outputs (disparity, point cloud) are made
  only with ``--clouds`` (run A has no listener for them).

    .venv/bin/python scripts/features_cost.py [--base REV] [--frames 24] [--repeats 5] [--clouds]
"""

from __future__ import annotations

import argparse
import importlib
import io
import re
import statistics
import subprocess
import sys
import tarfile
import time
from collections import defaultdict
from collections.abc import Callable
from itertools import islice
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

import services.nodes.features as features_node  # noqa: E402
from pipeline.features import frame as new_frame  # noqa: E402
from pipeline.features.color import color_features  # noqa: E402
from pipeline.features.patches import ground_patch_moments  # noqa: E402
from pipeline.features.range_features import range_features_of_moments  # noqa: E402
from pipeline.sensors import stereo as new_stereo  # noqa: E402
from services.io.bundles import load_models, read_bundle_info  # noqa: E402
from services.io.frames import read_stereo_frames  # noqa: E402
from services.nodes.replay import recording_envelopes, stamp_envelopes  # noqa: E402
from services.nodes.stages import build_node  # noqa: E402
from services.runtime.config import PipelineConfig  # noqa: E402
from services.runtime.process import configure_process  # noqa: E402

BEACH = REPO / "recordings" / "beach.mcap"
MODELS = REPO / "recordings" / "beach.models"
WORK = REPO / ".terrain-work" / "features_cost"


def base_pipeline(rev: str) -> tuple[str, object]:
    """The ``pipeline`` package of commit ``rev`` importable as ``pipeline_base``: (commit, its features.frame)."""
    sha = subprocess.run(["git", "rev-parse", rev], cwd=REPO, capture_output=True, text=True, check=True).stdout.strip()
    root = WORK / sha[:12]
    package = root / "pipeline_base"
    if not package.exists():
        data = subprocess.run(["git", "archive", sha, "pipeline"], cwd=REPO, capture_output=True, check=True).stdout
        tmp = root / "extract"
        tarfile.open(fileobj=io.BytesIO(data)).extractall(tmp, filter="data")
        for path in (tmp / "pipeline").rglob("*.py"):
            text = re.sub(r"^(\s*)(from|import) pipeline\b", r"\1\2 pipeline_base", path.read_text(), flags=re.M)
            path.write_text(re.sub(r"\bpipeline\.", "pipeline_base.", text))
        (tmp / "pipeline").rename(package)
        tmp.rmdir()
    sys.path.insert(0, str(root))
    return sha, importlib.import_module("pipeline_base.features.frame")


def cpu_ms(fn: Callable[[], object]) -> float:
    t0 = time.process_time()
    fn()
    return (time.process_time() - t0) * 1e3


def matcher_call(config, left: np.ndarray, right: np.ndarray) -> Callable[[], object]:
    """The bare SGBM ``compute`` of ``compute_disparity`` on its prepared (gray, half-size, padded) pair."""
    lim, rim = (cv2.cvtColor(x, cv2.COLOR_RGB2GRAY) for x in (left, right))
    h, w = lim.shape
    s = config.downscale
    if s > 1:
        lim, rim = (cv2.resize(x, (round(w / s), round(h / s)), interpolation=cv2.INTER_AREA) for x in (lim, rim))
    lo, n = config.matched_disparities
    margin = lo + n if config.pad_margin else 0
    lim, rim = (cv2.copyMakeBorder(x, 0, 0, margin, config.pad_right, cv2.BORDER_REPLICATE) for x in (lim, rim))
    matcher = new_stereo._matcher(config, 1)
    return lambda: matcher.compute(lim, rim)


def old_parts(old, frame, fc) -> dict[str, Callable[[], object]]:
    """The base tree's extract_features, part by part (each on inputs made here once)."""
    stereo = sys.modules["pipeline_base.sensors.stereo"]
    patches = sys.modules["pipeline_base.features.patches"]
    ranges = sys.modules["pipeline_base.features.range_features"]
    colour = sys.modules["pipeline_base.features.color"]
    config = fc.stereo
    disparity = stereo.compute_disparity(frame.left, frame.right, config=config)
    small = disparity[::2, ::2].copy()  # an input of the upsample's size
    points = old.disparity_to_points(disparity, frame.camera, frame.baseline, max_range=fc.max_range)
    world = old.transform_points(points, frame.camera_to_world)
    grid = patches.ground_patches(world, cell_size=fc.cell_size)
    pts, ids = patches.patch_points(world, grid)
    colours = colour.color_features(frame.left)
    origin = tuple(frame.camera_to_world[:3, 3])
    return {
        "compute_disparity": lambda: stereo.compute_disparity(frame.left, frame.right, config=config),
        "  upsample_disparity": lambda: stereo.upsample_disparity(small, disparity.shape, method=config.upsample),
        "color_features": lambda: colour.color_features(frame.left),
        "disparity_to_points": lambda: old.disparity_to_points(
            disparity, frame.camera, frame.baseline, max_range=fc.max_range
        ),
        "transform_points": lambda: old.transform_points(points, frame.camera_to_world),
        "ground_patches": lambda: patches.ground_patches(world, cell_size=fc.cell_size),
        "range_features (moments, fit)": lambda: ranges.range_features(
            pts, ids, grid.n_patches, method=fc.range_method, min_points=fc.min_points, origin=origin
        ),
        "patch_mean (colour)": lambda: patches.patch_mean(colours, grid),
        "stereo_coverage": lambda: stereo.stereo_coverage(disparity),
    }


def new_parts(frame, fc) -> dict[str, Callable[[], object]]:
    """This tree's extract_features, part by part."""
    config = fc.stereo
    disparity = new_stereo.compute_disparity(frame.left, frame.right, config=config)
    small = disparity[::2, ::2].copy()
    points, _ = new_frame._points(disparity, frame.camera, frame.baseline, fc.max_range)
    world = new_frame.transform_points(points, frame.camera_to_world)
    colours = color_features(frame.left)
    up = np.array([0.0, 0.0, 1.0])
    patches = ground_patch_moments(world, colours, cell_size=fc.cell_size, up=up)
    moments = (patches.count, patches.mean, patches.cov, patches.h_min, patches.h_max)
    origin = tuple(frame.camera_to_world[:3, 3])
    return {
        "compute_disparity": lambda: new_stereo.compute_disparity(frame.left, frame.right, config=config),
        "  upsample_disparity": lambda: new_stereo.upsample_disparity(small, disparity.shape, method=config.upsample),
        "color_features": lambda: color_features(frame.left),
        "disparity_to_points (+ coverage)": lambda: new_frame._points(
            disparity, frame.camera, frame.baseline, fc.max_range
        ),
        "transform_points": lambda: new_frame.transform_points(points, frame.camera_to_world),
        "ground_patch_moments (grid, moments, colour means)": lambda: ground_patch_moments(
            world, colours, cell_size=fc.cell_size, up=up
        ),
        "range_features_of_moments (fit)": lambda: range_features_of_moments(
            *(m.copy() for m in moments), method=fc.range_method, min_points=fc.min_points, origin=origin
        ),
    }


def extract_costs(old, frames: list, fc, repeats: int) -> None:
    """Print the parts and the totals of extract_features, old against new, interleaved frame by frame."""
    old_fc = old.FeatureConfig(**{**fc.to_dict(), "texture_windows": tuple(fc.texture_windows)})
    samples: dict[tuple[str, str], list[float]] = defaultdict(list)
    prepared = [(f, old_parts(old, f, fc), new_parts(f, fc), matcher_call(fc.stereo, f.left, f.right)) for f in frames]
    for f, o, n, matcher in prepared:  # first calls: numba's cache, the matcher's buffers
        old.extract_features(f, old_fc, texture=False)
        new_frame.extract_features(f, fc, texture=False)
        for fn in (*o.values(), *n.values(), matcher):
            fn()
    for _ in range(repeats):
        for f, o, n, matcher in prepared:
            samples["both", "SGBM compute (the matcher)"].append(cpu_ms(matcher))
            for tree, parts in (("old", o), ("new", n)):
                for name, fn in parts.items():
                    samples[tree, name].append(cpu_ms(fn))
            whole = samples["old", "extract_features"], samples["new", "extract_features"]
            whole[0].append(cpu_ms(lambda f=f: old.extract_features(f, old_fc, texture=False)))
            whole[1].append(cpu_ms(lambda f=f: new_frame.extract_features(f, fc, texture=False)))
    med = {k: statistics.median(v) for k, v in samples.items()}
    print(f"\nextract_features, CPU ms a frame (medians of {len(frames)} frames x {repeats} repeats)\n")
    print("| tree | part | ms |\n|:---|:---|---:|")
    for (tree, name), ms in med.items():
        if name != "extract_features":
            print(f"| {tree} | {name} | {ms:.2f} |")
    matcher = med["both", "SGBM compute (the matcher)"]
    old_total, new_total = med["old", "extract_features"], med["new", "extract_features"]
    print(
        f"\n| extract_features | old | new | new / old |\n|:---|---:|---:|---:|\n"
        f"| total | {old_total:.2f} | {new_total:.2f} | {new_total / old_total:.2f} |\n"
        f"| outside the matcher (total - {matcher:.2f}) | {old_total - matcher:.2f} | {new_total - matcher:.2f} | "
        f"{(new_total - matcher) / (old_total - matcher):.2f} |"
    )


def node_costs(old, n_frames: int, warm: int, repeats: int, clouds: bool) -> None:
    """Print the features node's CPU a frame (every input handled, every output encoded), old against new."""
    config = PipelineConfig()
    info = read_bundle_info(config.models)
    frames = [stamp_envelopes(envs, 0.0) for envs in islice(recording_envelopes(BEACH), n_frames)]
    new_extract = features_node.extract_features

    def old_extract(frame, fc, *, texture=True):
        old_fc = old.FeatureConfig(**{**fc.to_dict(), "texture_windows": fc.texture_windows})
        return old.extract_features(frame, old_fc, texture=texture)

    def run(extract) -> list[float]:
        features_node.extract_features = extract
        try:
            node = build_node("features", config, info)
            if not clouds:
                node.listened = lambda topic: False
            per_frame = []
            for envs in frames:
                t0 = time.process_time()
                for env in envs:
                    if env.topic in node.inputs:
                        for made in node.handle(env):
                            made.encode()
                per_frame.append((time.process_time() - t0) * 1e3)
            return per_frame[warm:]
        finally:
            features_node.extract_features = new_extract

    run(old_extract), run(new_extract)  # first calls
    samples: dict[str, list[float]] = {"old": [], "new": []}
    for _ in range(repeats):
        samples["old"] += run(old_extract)
        samples["new"] += run(new_extract)
    old_ms, new_ms = statistics.median(samples["old"]), statistics.median(samples["new"])
    print(
        f"\nthe features node, CPU ms a frame (every message of a frame handled, its outputs encoded; medians of "
        f"{n_frames - warm} frames x {repeats} runs, {'with' if clouds else 'without'} disparity and cloud)\n\n"
        f"| node | old | new | new / old |\n|:---|---:|---:|---:|\n| per frame | {old_ms:.2f} | {new_ms:.2f} | "
        f"{new_ms / old_ms:.2f} |"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--base", default="d8a0d48", help="the commit to compare with (default: before issue 31's s39)")
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--skip", type=int, default=20, help="frames skipped (the training frames)")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--warm", type=int, default=3, help="node frames not timed at the start of each run")
    parser.add_argument("--clouds", action="store_true", help="the node also makes the disparity and the cloud")
    parser.add_argument("--no-node", action="store_true")
    args = parser.parse_args()
    settings = configure_process()
    sha, old = base_pipeline(args.base)
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True).stdout
    print(f"features cost: base {sha[:10]} (old) against this tree at {head.strip()} (new)\n{settings.describe()}")
    fc = load_models(MODELS).feature_config
    frames = list(islice(read_stereo_frames(BEACH), args.skip, args.skip + args.frames))
    extract_costs(old, frames, fc, args.repeats)
    if not args.no_node:
        node_costs(old, args.skip + args.frames, args.warm, args.repeats, args.clouds)
    return 0


if __name__ == "__main__":
    sys.exit(main())
