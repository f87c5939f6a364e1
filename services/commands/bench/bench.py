"""``terrain bench``: per-stage cost per 640x480 frame beside the kernel it cannot avoid, the rate those kernels allow
on this machine, and the fast MoG evaluation against scikit-learn, measured in one run (docs/performance.md).
Prints a table; ``--json FILE`` writes flat keys."""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Callable
from dataclasses import replace
from itertools import islice
from pathlib import Path

import cv2
import numpy as np
import pywt

from pipeline.classes import FUSION_METHODS, UNKNOWN
from pipeline.classify.fusion import MetaClassifier
from pipeline.classify.mog_fast import MixtureEvaluator
from pipeline.classify.mog_kernel import mixture_posteriors
from pipeline.features.color import color_features, intensity
from pipeline.features.frame import disparity_to_points, extract_features
from pipeline.features.kernels import ColourIndex, sums_by_id
from pipeline.features.patches import ground_patches, patch_points
from pipeline.features.range_features import range_features
from pipeline.features.texture import texture_features
from pipeline.mapping.terrain_map import TerrainMap
from pipeline.sensors.stereo import StereoConfig, compute_disparity
from services.commands.bench.in_process import in_process_cpu, in_process_fps
from services.io.bundles import load_models
from services.io.frames import read_stereo_frames
from services.runtime.paths import BUNDLED_TRAVERSE, REPO_ROOT, work_dir
from services.runtime.process import configure_process
from services.runtime.timing import timed

BEACH = BUNDLED_TRAVERSE
MER_SIZED = REPO_ROOT / "recordings" / "mer1024.toml"


def _times(fn: Callable[[], object], repeats: int) -> list[float]:
    """Run times [ms] of ``repeats`` calls (no warm-up: a frame's first call is part of its cost)."""
    return [1000 * s for s in timed(fn, repeats, warm_up=False)[1]]


def _stat(samples: list[float]) -> tuple[float, float]:
    return float(np.median(samples)), float(np.percentile(samples, 99))


def stage_timings(frames: list, models, repeats: int) -> dict[str, dict[str, float]]:
    """{stage: {median_ms, p99_ms, limit_ms}} over ``frames``, each stage beside its bare kernel."""
    samples: dict[str, tuple[list[float], list[float]]] = {}

    def add(name: str, stage: Callable[[], object], limit: Callable[[], object]) -> None:
        s, k = samples.setdefault(name, ([], []))
        s += _times(stage, repeats)
        k += _times(limit, repeats)

    terrain = TerrainMap(models.setup.classes.names, resolution=models.feature_config.cell_size)
    for f in frames:
        _time_frame(f, models, terrain, add)
    out = {}
    for name, (s, k) in samples.items():
        med, p99 = _stat(s)
        out[name] = {"median_ms": med, "p99_ms": p99, "limit_ms": _stat(k)[0]}
    return out


def _time_frame(f, models, terrain: TerrainMap, add: Callable) -> None:
    """Every stage of one frame (each timed right here, so the closures see this frame's data)."""
    fc = models.feature_config
    sgbm, gl, gr = _bare_matcher(fc.stereo, f.left, f.right)
    add("stereo", lambda: compute_disparity(f.left, f.right, config=fc.stereo), lambda: sgbm.compute(gl, gr))
    disp = compute_disparity(f.left, f.right, config=fc.stereo)
    q = np.float32(
        [[1, 0, 0, -f.camera.cx], [0, 1, 0, -f.camera.cy], [0, 0, 0, f.camera.fx], [0, 0, 1 / f.baseline, 0]]
    )
    add(
        "reproject",
        lambda: disparity_to_points(disp, f.camera, f.baseline, max_range=fc.max_range),
        lambda: cv2.reprojectImageTo3D(disp, q),
    )
    feats = extract_features(f, fc)
    add(
        "color",
        lambda: models.classify_modality("color", _with(feats, color=color_features(f.left)), pixels=False),
        _color_kernel(models.evaluators_["color"], f.left, feats.grid),
    )
    gray = intensity(f.left)
    add(
        "texture",
        lambda: models.classify_modality("texture", _with(feats, texture=texture_features(gray)), pixels=False),
        _texture_kernel(models.evaluators_["texture"], gray, feats.grid),
    )
    world = feats.extras["points"]
    add("range", lambda: _range_stage(world, feats, models), lambda: _moments_kernel(world, fc.cell_size))
    if "block" in models.modalities_:
        add("block", lambda: models.classify_modality("block", feats), _block_kernel(models.block_, f.left))
    posts, confs, _ = models.modality_posteriors(feats)
    blocks = {"color": feats.patch_color, "texture": feats.patch_texture, "range": feats.patch_range}
    kernels = {
        "bayes": _bayes_kernel(models, posts),
        "meta": _subset_kernel(models.meta_, posts),
        "data": _subset_kernel(models.data_, {k: blocks[k] for k in models.data_modalities_}),
    }
    for method in FUSION_METHODS:
        add(method, lambda m=method: models.fuse(m, posts, confs, blocks, feats.grid.n_patches), kernels[method])
    fused, conf, _ = models.fuse("bayes", posts, confs, blocks, feats.grid.n_patches)
    cells = feats.grid.cells.astype(np.int64)
    add(
        "map",
        lambda: terrain.integrate(cells, fused, confidence=conf, rover_xy=feats.rover_xy, sequence=0),
        lambda: terrain._accumulate(cells, fused, np.nan_to_num(conf), feats.rover_xy, 0),  # without the checks
    )


def _color_kernel(evaluator: MixtureEvaluator, left: np.ndarray, grid) -> Callable[[], object]:
    """The color stage's limit: the work no implementation avoids, without the stage's checks and conversions: one
    pass finding every pixel's colour among the image's distinct colours, the compiled MoG pass on those colours
    (features made outside the timing), one pass adding every pixel's posteriors to its patch (Eq. 17)."""
    index = ColourIndex()
    first, _ = index(left.reshape(-1, 3))
    colours = color_features(left).reshape(-1, 3)[first]
    ids = grid.ids.ravel()

    def kernel() -> None:
        _, inverse = index(left.reshape(-1, 3))
        sums_by_id(ids, mixture_posteriors(colours, *evaluator.kernel_args), grid.n_patches, rows=inverse)

    return kernel


def _texture_kernel(evaluator: MixtureEvaluator, gray: np.ndarray, grid) -> Callable[[], object]:
    """The texture stage's limit: pywt.wavedec2 to 3 levels and the three box filters, the compiled MoG pass on the
    HDV pixels (made outside the timing) and one pass adding them to their patches."""
    hdv = texture_features(gray).reshape(-1, 3)
    ids = grid.ids.ravel()

    def kernel() -> None:
        coeffs = pywt.wavedec2(gray, "haar", mode="periodization", level=3)
        for level, w in zip((1, 2, 3), (11, 9, 7), strict=True):
            for band in coeffs[-level]:
                cv2.boxFilter(np.abs(band), -1, (w, w))
        sums_by_id(ids, mixture_posteriors(hdv, *evaluator.kernel_args), grid.n_patches)

    return kernel


def _bayes_kernel(models, posts: dict[str, np.ndarray]) -> Callable[[], object]:
    """Bayesian fusion's limit: the table's sums of products (Eq. 18-19, 26-28) on checked posteriors, normalised."""
    table = models.setup.table
    names = table.check({m.name: m.classes for m in models.setup.modalities})
    factors = {m: np.nan_to_num(posts[m], nan=1.0) for m in table.modalities if m in posts}
    columns = [
        [[factors[m][:, names[m].index(c)] for m, c in term if m in factors] for term in group] for group in table.terms
    ]

    def kernel() -> None:
        fused = np.column_stack([sum(np.prod(term, axis=0) for term in group) for group in columns])
        fused /= fused.sum(axis=1, keepdims=True)

    return kernel


def _subset_kernel(fusion, inputs: dict[str, np.ndarray]) -> Callable[[], object]:
    """Meta or data fusion's limit: the float64 MoG evaluation of the full model on every patch's fused feature
    (built outside the timing: posteriors without their last column, Eq. 21, or the patch features, Eq. 24)."""
    full = tuple(fusion.modalities_)
    drop_last = isinstance(fusion, MetaClassifier)
    X = np.column_stack([np.nan_to_num(inputs[m])[:, :-1] if drop_last else np.nan_to_num(inputs[m]) for m in full])
    evaluator = MixtureEvaluator(fusion.models_[full], dtype=np.float64)
    return lambda: evaluator.posteriors_and_log_density(X)


def _block_kernel(block, left: np.ndarray) -> Callable[[], object]:
    """The block stage's limit: one area-pooling pass over the image (the least any block feature reads) and the
    classifier on the frame's block features (its standardisation and matrix products; features computed outside
    the timing)."""
    from pipeline.classify.block_model import feature_map

    f = feature_map(left, block.config)
    x = f.reshape(-1, f.shape[-1])
    size = (f.shape[1], f.shape[0])
    return lambda: (cv2.resize(left, size, interpolation=cv2.INTER_AREA), block.classifier_.predict_proba(x))


def _bare_matcher(config: StereoConfig, left: np.ndarray, right: np.ndarray) -> tuple:
    """The stereo kernel limit: ``cv2.StereoSGBM.compute`` with the mode's parameters on the gray (and, for a
    downscaled mode, resized) pair it matches, with the mode's margins (the left margin of ``pad_margin`` makes the
    first columns searchable: 22 % more pixels to match in the streaming mode), prepared outside the timing."""
    gl, gr = cv2.cvtColor(left, cv2.COLOR_RGB2GRAY), cv2.cvtColor(right, cv2.COLOR_RGB2GRAY)
    if config.downscale > 1:
        size = (left.shape[1] // config.downscale, left.shape[0] // config.downscale)
        gl, gr = (cv2.resize(x, size, interpolation=cv2.INTER_AREA) for x in (gl, gr))
    low, n = config.matched_disparities
    margin = max(low + n, 0) if config.pad_margin else 0
    if margin or config.pad_right:
        gl, gr = (cv2.copyMakeBorder(x, 0, 0, margin, config.pad_right, cv2.BORDER_REPLICATE) for x in (gl, gr))
    p1, p2 = config.p1 or 8 * config.block_size**2, config.p2 or 32 * config.block_size**2
    sgbm = cv2.StereoSGBM.create(0, n, config.block_size, P1=p1, P2=p2, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    return sgbm, gl, gr


def _range_stage(world: np.ndarray, feats, models) -> None:
    """Ground patches, plane fits and range features, and the range classifier, from the frame's world points."""
    fc = models.feature_config
    grid = ground_patches(world, cell_size=fc.cell_size)
    pts, ids = patch_points(world, grid)
    rf = range_features(pts, ids, grid.n_patches, method=fc.range_method, min_points=fc.min_points)
    models.classify_modality("range", replace(feats, grid=grid, patch_range=rf.features.astype(np.float64)))


def _moments_kernel(world: np.ndarray, cell: float) -> None:
    """The bare range kernel: one bincount pass of the ten plane-fit moments over the points' ground cells."""
    p = world.reshape(-1, 3)
    p = p[np.isfinite(p).all(axis=1)]
    key = (np.floor(p[:, 0] / cell).astype(np.int64) << 20) + np.floor(p[:, 1] / cell).astype(np.int64)
    _, ids = np.unique(key, return_inverse=True)
    x, y, z = p.T
    for w in (None, x, y, z, x * x, x * y, x * z, y * y, y * z, z * z):
        np.bincount(ids, weights=w)


def _with(feats, **images):
    """The frame's features with pixel feature images replaced (for timing one modality end to end)."""
    return replace(feats, **images)


def mog_comparison(frames: list, models) -> dict[str, dict[str, float]]:
    """Fast float32 evaluation vs ``GaussianMixture.score_samples`` on every pixel of the first frame, per pixel-wise
    modality: speed ratio, largest posterior difference, share of labels that differ, accuracy difference."""
    f = frames[0]
    feats = extract_features(f, models.feature_config)
    out = {}
    for name in ("color", "texture"):
        clf = models.classifiers_[name]
        X = getattr(feats, name).reshape(-1, getattr(feats, name).shape[-1])
        fast = MixtureEvaluator(clf)
        t_fast = min(_times(lambda fast=fast, X=X: fast.predict_proba(X), 3))
        t_ref = min(_times(lambda clf=clf, X=X: clf.predict_proba(X), 3))
        p_fast, p_ref = fast.predict_proba(X), clf.predict_proba(X)
        lab_fast, lab_ref = p_fast.argmax(1), p_ref.argmax(1)
        m = models.setup.modality(name)
        lut = np.full(256, UNKNOWN, np.uint8)
        for t, k in m.truth_to_class.items():
            lut[t] = k
        truth = lut[f.labels.ravel()]
        known = truth != UNKNOWN
        out[name] = {
            "pixels": int(len(X)),
            "fast_ms": t_fast,
            "sklearn_ms": t_ref,
            "speedup": t_ref / t_fast,
            "max_posterior_diff": float(np.abs(p_fast - p_ref).max()),
            "label_mismatch": float((lab_fast != lab_ref).mean()),
            "accuracy_diff": float((lab_fast[known] == truth[known]).mean() - (lab_ref[known] == truth[known]).mean()),
        }
    return out


def map_scaling(
    frame, models, *, frames: int = 10_000, probes: tuple[int, ...] = (1_000, 10_000), speed_m: float = 0.1
) -> dict[int, dict[str, float]]:
    """Map update cost and memory after ``probes`` frames of a straight traverse at ``speed_m`` per frame: one real
    frame's fused cells, moved with the rover each frame. {probe: {ms (median of the 200 frames before), mb}}."""
    feats = extract_features(frame, models.feature_config)
    posts, confs, _ = models.modality_posteriors(feats)
    blocks = {"color": feats.patch_color, "texture": feats.patch_texture, "range": feats.patch_range}
    fused, conf, _ = models.fuse("bayes", posts, confs, blocks, feats.grid.n_patches)
    cells0 = feats.grid.cells.astype(np.int64)
    terrain = TerrainMap(models.setup.classes.names, resolution=models.feature_config.cell_size)
    per_cell = speed_m / models.feature_config.cell_size
    out, window = {}, []
    for i in range(1, frames + 1):
        shift = np.array([int(i * per_cell), 0])
        t = time.perf_counter()
        terrain.integrate(cells0 + shift, fused, confidence=conf, rover_xy=feats.rover_xy + shift * 0.2, sequence=i)
        window = [*window[-199:], 1000 * (time.perf_counter() - t)]
        if i in probes:
            out[i] = {"ms": float(np.median(window)), "mb": terrain.nbytes / 2**20}
    return out


def mer_sized_fps(models, *, frames: int = 40, window: int = 4) -> dict[str, float]:
    """Frames/s on 1024x1024 frames (rendered once into .terrain-work/): the whole chain over zenoh, each service
    its own process (run A's set-up, ``frames`` frames looping the 8 rendered ones), and in one process."""
    from services.commands.bench.bench_e2e import run_e2e  # starts processes
    from services.commands.tools.synth import load_config, synthesize

    path = work_dir() / "bench" / "mer1024.mcap"
    if not path.exists():
        print(f"rendering the 1024x1024 frames of {MER_SIZED.name} into {path} (once) ...")
        path.parent.mkdir(parents=True, exist_ok=True)
        synthesize(load_config(MER_SIZED), path)
    zenoh = run_e2e(path, frames=frames, rate=None, live=False, modalities=models.modalities_, window=window)
    return {"zenoh": zenoh["fps"], "in_process": in_process_fps(path, models, n_frames=8)}


def scale(frame, models) -> dict:
    """Map scaling and the 1024x1024 chain; prints and returns the flat keys."""
    grow = map_scaling(frame, models)
    mer = mer_sized_fps(models)
    print("\nscale:")
    for n, g in grow.items():
        print(f"  map after {n:,} frames: {g['ms']:.2f} ms per update, {g['mb']:.1f} MB")
    print(
        f"  1024x1024 frames through the whole chain: {mer['zenoh']:.2f} frames/s over zenoh (target 4), "
        f"{mer['in_process']:.2f} in one process"
    )
    return {
        "map_cost_ratio_10k_1k": grow[10_000]["ms"] / grow[1_000]["ms"],
        "map_memory_mb_1k": grow[1_000]["mb"],
        "map_memory_mb_10k": grow[10_000]["mb"],
        "mer_1024_fps": mer["zenoh"],
        "mer_1024_fps_in_process": mer["in_process"],
    }


def end_to_end(recording: Path, models, frames: int, window: int, floor_now: Callable[[], float] | None = None) -> dict:
    """Runs A and B over zenoh (and, when the stream runs the near-to-far learner, A again without it: the cost of
    learning measured in the same run) and the in-process reference; prints and returns the flat keys. With
    ``floor_now`` (the kernel floor timed afresh, ms), the kernels are timed right before and right after run A
    too (``kernel_floor_around_a_ms``), and after run A's services as calls in one process (:func:`in_process_cpu`,
    right after run A: ``kernel_floor_around_in_process_ms``) and run A with the stages after the features one
    composed (``terrain demo --compose``, next: ``kernel_floor_around_composed_ms``): this host's speed moves within
    seconds, and run A comes minutes after the stage table."""
    from services.commands.bench.bench_e2e import run_e2e  # starts processes: only when asked
    from services.commands.demo import heads
    from services.io.bundles import BundleInfo
    from services.nodes.stages import learning_runs
    from services.runtime.config import PipelineConfig

    learning = learning_runs(PipelineConfig(), BundleInfo.of(models).class_names)
    common = {"frames": frames, "modalities": models.modalities_}
    fast = {**common, "rate": None, "live": False, "window": window}
    around = [floor_now()] if floor_now else []
    a = run_e2e(recording, **fast, learning=learning)
    around += [floor_now()] if floor_now else []
    local_cpu = in_process_cpu(recording, models)  # right after run A, the kernels timed again after it
    around += [floor_now()] if floor_now else []
    composed = run_e2e(recording, **fast, learning=learning, compose=(heads(models.modalities_, learning),))
    around += [floor_now()] if floor_now else []
    b = run_e2e(recording, **common, rate=15.0, live=True, learning=learning)
    a0 = run_e2e(recording, **fast, learning=False) if learning else None
    viewed = run_e2e(recording, **fast, learning=learning, view=True)
    local = in_process_fps(recording, models)
    overhead = local / a["fps"] if a["fps"] > 0 else float("inf")
    _print_end_to_end(frames, window, learning, a, b, a0, viewed, local, overhead, local_cpu)
    cpu_c, cpu_a = (sum(r["cpu_ms_per_frame"].values()) for r in (composed, a))
    print(
        f"  A with the classifiers, fuse, the map{' and the learned head' if learning else ''} in one process "
        f"(terrain demo --compose): {composed['fps']:.2f} frames/s beside A's {a['fps']:.2f}, {cpu_c:.1f} ms CPU a "
        f"frame against {cpu_a:.1f}, latency p99 {composed['latency_p99_ms']:.0f} ms, {composed['dropped']} frames "
        "not mapped"
    )
    return {
        "e2e_fps": a["fps"],
        "e2e_latency_p50_ms": a["latency_p50_ms"],
        "e2e_latency_p99_ms": a["latency_p99_ms"],
        "e2e_dropped_at_15fps": b["dropped"],
        "transport_overhead": overhead,
        "peak_rss_mb": a["peak_rss_mb"],
        "in_process_fps": local,
        "in_process_cpu_ms_per_frame": local_cpu,
        "e2e_run_a": a,
        "e2e_run_b": b,
        **({"e2e_fps_without_learning": a0["fps"], "e2e_run_a_without_learning": a0} if a0 is not None else {}),
        "e2e_fps_composed": composed["fps"],
        "e2e_run_a_composed": composed,
        "e2e_fps_with_view": viewed["fps"],
        "e2e_run_a_with_view": viewed,
        **(
            {
                "kernel_floor_around_a_ms": around[:2],
                "kernel_floor_around_in_process_ms": around[1:3],
                "kernel_floor_around_composed_ms": around[2:],
            }
            if around
            else {}
        ),
    }


def _print_end_to_end(
    frames: int,
    window: int,
    learning: bool,
    a: dict,
    b: dict,
    a0: dict | None,
    viewed: dict,
    local: float,
    overhead: float,
    local_cpu: float,
) -> None:
    """The end-to-end figures of :func:`end_to_end`'s runs, one line each."""
    print(
        f"\nend to end over zenoh ({frames} frames, every service its own process"
        f"{', the near-to-far learner too' if learning else ''}):"
    )
    print(
        f"  A, as fast as possible ({window} frames in flight): {a['fps']:.2f} frames/s at the map, "
        f"latency p50 {a['latency_p50_ms']:.0f} ms, "
        f"p99 {a['latency_p99_ms']:.0f} ms, {a['dropped']} frames not mapped ({a['refused']} of them refused)"
    )
    print(
        f"  B, source at 15 frames/s, live stages: {b['frames_mapped']} of {b['frames_sent']} frames mapped "
        f"({b['dropped']} not: {b['refused']} refused, the rest dropped), {b['fps']:.2f} frames/s, latency p99 "
        f"{b['latency_p99_ms']:.0f} ms"
    )
    print(f"  in one process: {local:.2f} frames/s; transport overhead (in-process / zenoh A) {overhead:.2f}")
    print(
        f"  run A's services as calls in one process (the chain, the learner and its head, ros-images, the recorder; "
        f"nothing sent, nothing decoded): {local_cpu:.1f} ms CPU a frame against run A's "
        f"{sum(a['cpu_ms_per_frame'].values()):.1f}"
    )
    if a0 is not None:
        print(
            f"  learned head: classified {a['learned_frames']} of {a['frames_mapped']} mapped frames in A, "
            f"{b['learned_frames']} of {b['frames_mapped']} in B; A without the learner: {a0['fps']:.2f} frames/s, "
            f"{sum(a0['cpu_ms_per_frame'].values()):.0f} ms CPU a frame"
        )
    print(
        f"  A with the Rerun viewer too (saving an .rrd; a frame ends once the view has shown it, as in the demo): "
        f"{viewed['fps']:.2f} frames/s beside A's {a['fps']:.2f}, {viewed['dropped']} frames not mapped; the view "
        f"{viewed['cpu_ms_per_frame'].get('view', float('nan')):.1f} ms CPU a frame"
    )
    print("  peak RSS (MB): " + ", ".join(f"{n} {v:.0f}" for n, v in a["peak_rss_mb"].items()))
    cpu = a["cpu_ms_per_frame"]
    total = sum(cpu.values())
    per_service = ", ".join(
        f"{n} {v:.1f} ({100 * v / total:.0f} %)" for n, v in sorted(cpu.items(), key=lambda kv: -kv[1])
    )
    print(f"  CPU ms per frame (run A, {total:.0f} in all; share of the total): {per_service}")
    print(
        f"  and the source beside them on the same cores (the replay, in the bench's process): "
        f"{a['source_cpu_ms_per_frame']:.1f} ms CPU a frame"
    )


def kernel_floor_ms(stages: dict[str, dict[str, float]], modalities: tuple[str, ...]) -> float:
    """The kernels of every stage a frame passes (each classifier, all three fusion methods, the map), ms: the sum of
    each stage's kernel, or of the stage itself where it beats the bare library call."""
    chain = ("stereo", "reproject", *modalities, *FUSION_METHODS, "map")
    return sum(min(stages[s]["median_ms"], stages[s]["limit_ms"]) for s in chain)


def kernel_limited_rate(stages: dict[str, dict[str, float]], modalities: tuple[str, ...]) -> float:
    """Frames/s the stream could reach on this machine's cores if every stage cost only its kernel: cores x 1000 /
    :func:`kernel_floor_ms`. Prints it; the end-to-end rate over it is the figure to push up."""
    cores = len(os.sched_getaffinity(0))
    floor = kernel_floor_ms(stages, modalities)
    rate = cores * 1000 / floor
    print(
        f"kernel-limited rate on {cores} cores: {rate:.1f} frames/s (the kernels of every stage: {floor:.1f} ms a "
        "frame)"
    )
    return rate


def ratio_ceiling(
    floor_ms: float, cpu_ms_per_frame: dict[str, float], source_ms: float, modalities: tuple[str, ...]
) -> dict[str, float]:
    """How far achieved / kernel-limited can go at run A's CPU a frame, and where that CPU goes.

    The stream cannot outrun its cores: achieved <= cores x 1000 / CPU a frame (every process, the source's too),
    and kernel-limited = cores x 1000 / ``floor_ms``, so achieved / kernel-limited <= ``floor_ms`` / CPU a frame
    whatever the transport does. The CPU splits into the chain's kernels (``floor_ms``), the chain's services
    around them (features, each modality's classifier, fuse and map beyond their kernels: decoding, messages,
    frame assembly), the services outside the chain (the learner and its head, ros-images, the recorder, the
    router) and the source.

    Parameters
    ----------
    floor_ms : float
        The kernels of every stage a frame passes (:func:`kernel_limited_rate`), ms.
    cpu_ms_per_frame : dict
        Run A's CPU a frame per service, ms.
    source_ms : float
        The source's (the replay's) CPU a frame, ms.
    modalities : tuple of str
        The classifiers of the chain (their services ``classify_<m>``).

    Returns
    -------
    dict
        ``ceiling`` (the bound on the ratio), ``cpu_ms`` (all of it), ``chain_ms`` (the chain's services),
        ``around_kernels_ms`` (``chain_ms`` - ``floor_ms``), ``outside_ms`` (the other services), ``source_ms``.
    """
    chain = {"features", *(f"classify_{m}" for m in modalities), "fuse", "map"}
    chain_ms = sum(v for n, v in cpu_ms_per_frame.items() if n in chain)
    outside_ms = sum(v for n, v in cpu_ms_per_frame.items() if n not in chain)
    cpu_ms = chain_ms + outside_ms + source_ms
    return {
        "ceiling": floor_ms / cpu_ms,
        "cpu_ms": cpu_ms,
        "chain_ms": chain_ms,
        "around_kernels_ms": chain_ms - floor_ms,
        "outside_ms": outside_ms,
        "source_ms": source_ms,
    }


def _print_ceiling(c: dict[str, float], floor_ms: float, target: float = 0.45) -> None:
    print(
        f"  its ceiling at run A's CPU a frame (achieved <= cores x 1000 / CPU a frame): kernels / CPU a frame = "
        f"{floor_ms:.1f} / {c['cpu_ms']:.1f} = {c['ceiling']:.2f} ({target} needs <= {floor_ms / target:.0f} ms a "
        f"frame); the {c['cpu_ms']:.1f} ms: the chain's kernels {floor_ms:.1f}, its services around them "
        f"{c['around_kernels_ms']:.1f}, the services outside the chain {c['outside_ms']:.1f}, the source "
        f"{c['source_ms']:.1f}"
    )


def e2e_ratios(result: dict, limit_fps: float, modalities: tuple[str, ...]) -> dict:
    """Achieved / kernel-limited of :func:`end_to_end`'s ``result``: against the rate of the stage table (timed
    minutes before run A) and against the kernels timed right before and after run A (their mean: the host as fast
    as while run A ran), with the latter's ceiling (:func:`ratio_ceiling`); prints them, returns the flat keys."""
    cores = len(os.sched_getaffinity(0))
    fps = result["e2e_fps"]
    before, after = result["kernel_floor_around_a_ms"]
    floor = (before + after) / 2
    out = {"e2e_over_kernel_limit": fps / limit_fps, "e2e_over_kernel_limit_around_a": fps * floor / (cores * 1000)}
    print(f"  achieved / kernel-limited rate: {fps:.2f} / {limit_fps:.1f} = {out['e2e_over_kernel_limit']:.2f}")
    print(
        f"  the kernels timed again right before and after run A: {before:.1f} and {after:.1f} ms a frame (at the "
        f"start {cores * 1000 / limit_fps:.1f}); achieved / kernel-limited at their mean: {fps:.2f} / "
        f"{cores * 1000 / floor:.1f} = {out['e2e_over_kernel_limit_around_a']:.2f}"
    )
    a = result["e2e_run_a"]
    out["e2e_ratio_ceiling"] = ratio_ceiling(floor, a["cpu_ms_per_frame"], a["source_cpu_ms_per_frame"], modalities)
    _print_ceiling(out["e2e_ratio_ceiling"], floor)
    if "e2e_run_a_composed" in result:
        beside = sum(result["kernel_floor_around_composed_ms"]) / 2
        fps_c = result["e2e_fps_composed"]
        out["e2e_over_kernel_limit_composed"] = fps_c * beside / (cores * 1000)
        print(
            f"  composed (terrain demo --compose), the kernels timed before and after it: {fps_c:.2f} / "
            f"{cores * 1000 / beside:.1f} = {out['e2e_over_kernel_limit_composed']:.2f}"
        )
    local = result.get("in_process_cpu_ms_per_frame")
    if local:
        beside = sum(result["kernel_floor_around_in_process_ms"]) / 2  # the kernels timed before and after it
        out["e2e_ratio_ceiling_without_transport"] = beside / local
        print(
            f"  and with no transport at all (run A's services as calls in one process, the source not counted; the "
            f"kernels timed before and after it): {beside:.1f} / {local:.1f} = {beside / local:.2f}"
        )
    return out


def run(args: argparse.Namespace) -> int:
    """Time, print, write."""
    models = load_models(args.models or args.recording.with_suffix(".models"))
    settings = configure_process()  # as every service does: one thread per pool, a warm heap
    frames = [f for f in islice(read_stereo_frames(args.recording), 20, 20 + args.frames)]
    if not frames or frames[0].right is None:
        raise ValueError(f"{args.recording}: bench needs stereo frames (after the 20 training frames)")
    h, w = frames[0].left.shape[:2]
    print(
        f"terrain bench: {len(frames)} frames {w}x{h} x {args.repeats} repeats, one thread per kernel\n"
        f"{settings.describe()}"
    )
    stages = stage_timings(frames, models, args.repeats)
    print("\n| Stage | median (ms) | p99 (ms) | kernel limit (ms) | stage / limit |\n|:---|---:|---:|---:|---:|")
    for name, s in stages.items():
        print(
            f"| {name} | {s['median_ms']:.1f} | {s['p99_ms']:.1f} | {s['limit_ms']:.1f} | "
            f"{s['median_ms'] / max(s['limit_ms'], 1e-6):.1f} |"
        )
    mog = mog_comparison(frames, models)
    print(
        "\n| Fast MoG vs sklearn | pixels | fast (ms) | sklearn (ms) | speed-up | max posterior diff | labels differ | "
        "accuracy diff |\n|:---|---:|---:|---:|---:|---:|---:|---:|"
    )
    for name, m in mog.items():
        print(
            f"| {name} | {m['pixels']} | {m['fast_ms']:.1f} | {m['sklearn_ms']:.1f} | {m['speedup']:.2f} | "
            f"{m['max_posterior_diff']:.2e} | {100 * m['label_mismatch']:.3f} % | {100 * m['accuracy_diff']:+.3f} % |"
        )
    chain = ("stereo", "reproject", *models.modalities_, "bayes", "map")
    per_frame = sum(stages[s]["median_ms"] for s in chain)
    print(
        f"\none frame through {' + '.join(chain)} in one process (sum of medians): ~{per_frame:.0f} ms "
        f"= {1000 / per_frame:.1f} frames/s (target 15)"
    )
    limit_fps = kernel_limited_rate(stages, models.modalities_)
    result = {
        "stages": stages,
        "kernel_limited_fps": limit_fps,
        "mog_speedup": min(m["speedup"] for m in mog.values()),
        "mog_label_mismatch": max(m["label_mismatch"] for m in mog.values()),
        "mog_max_posterior_diff": max(m["max_posterior_diff"] for m in mog.values()),
        "mog": mog,
    }
    if args.scale:
        result.update(scale(frames[0], models))
    if args.e2e:

        def floor_now() -> float:
            return kernel_floor_ms(stage_timings(frames, models, args.repeats), models.modalities_)

        result.update(end_to_end(args.recording, models, args.e2e_frames, args.e2e_window, floor_now))
        result.update(e2e_ratios(result, limit_fps, models.modalities_))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1))
        print(f"wrote {args.json}")
    return 0
