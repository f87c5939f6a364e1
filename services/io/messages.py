"""Pipeline results ⇄ terrain_msgs: ``PatchFeatures``, ``PatchClasses`` and ``ModelVersion``, flat numpy arrays both
ways."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from pipeline.features.frame import FrameFeatures
from pipeline.features.patches import PatchGrid
from pipeline.features.range_features import RANGE_FEATURE_NAMES
from pipeline.features.texture import FEATURE_NAMES as TEXTURE_NAMES
from schemas import codec
from schemas import topics as T
from schemas.errors import DecodeError
from schemas.images import image_array, image_msg
from services.io.pose_messages import pose_matrix, pose_of

FEATURES_TYPE = "terrain_msgs/msg/PatchFeatures"
CLASSES_TYPE = "terrain_msgs/msg/PatchClasses"


def features_msg(
    f: FrameFeatures,
    *,
    source_time: float,
    frame_id: str = "odom",
    camera_info: Any = None,
    with_patch_ids: bool = True,
) -> Any:
    """A ``PatchFeatures`` message of one frame (patch ids as a 16SC1 image, 32SC1 past 32,767 patches; features
    flat float32, the pose ``f.camera_to_world``, the left ``camera_info`` as received: default ``f.camera_info``,
    else an empty one); its pixel feature images stay behind. Without ``f.patch_texture`` (the stream's texture stage
    sends the texture means) ``texture_names`` and ``texture_means`` are empty. ``with_patch_ids=False``: the
    ``patch_ids`` image is 0x0 (``terrain/features/patches``, for the stages that read patches only: 5 % of the
    bytes)."""
    camera_info = f.camera_info if camera_info is None else camera_info
    if f.camera_to_world is None:
        raise ValueError(f"frame {f.sequence}: features without camera_to_world cannot be sent")
    return codec.make(
        FEATURES_TYPE,
        header=codec.header(f.stamp_ns, frame_id),
        sequence=f.sequence,
        source_publish_time=source_time,
        kind=f.grid.kind,
        cell_size=float(f.grid.cell_size),
        rover_pose=pose_of(f.camera_to_world),
        n_patches=f.grid.n_patches,
        cells=np.ascontiguousarray(f.grid.cells, dtype=np.int32).ravel(),
        pixel_counts=f.grid.counts.astype(np.uint32),
        has_range=f.has_range,
        range_names=list(f.range_names),
        range_features=f.patch_range.astype(np.float32).ravel(),
        color_names=[f"band{i}" for i in range(f.patch_color.shape[1])],
        color_means=f.patch_color.astype(np.float32).ravel(),
        texture_names=[] if f.patch_texture is None else list(TEXTURE_NAMES),
        texture_means=_flat_float32(f.patch_texture),
        patch_ids=_patch_ids_msg(
            f.grid.ids if with_patch_ids else _NO_IDS, f.grid.n_patches, stamp_ns=f.stamp_ns, frame_id=frame_id
        ),
        camera_info=codec.make("sensor_msgs/msg/CameraInfo") if camera_info is None else camera_info,
    )


_NO_IDS = np.zeros((0, 0), np.int16)
"""The 0x0 ``patch_ids`` of a patches-only ``PatchFeatures``."""


def _flat_float32(values: np.ndarray | None) -> np.ndarray:
    """(n, c) values as the flat float32 of a message field; empty for None."""
    return np.zeros(0, np.float32) if values is None else values.astype(np.float32).ravel()


def _patch_ids_msg(ids: np.ndarray, n_patches: int, *, stamp_ns: int, frame_id: str) -> Any:
    """The pixel -> patch image (-1: no patch): ``16SC1`` while the ids fit (half the bytes of the frame's largest
    field, which every stage that takes ``terrain/features`` receives), else ``32SC1``."""
    if n_patches <= np.iinfo(np.int16).max:
        return image_msg(ids.astype(np.int16), encoding="16SC1", stamp_ns=stamp_ns, frame_id=frame_id)
    return image_msg(ids.astype(np.int32), encoding="32SC1", stamp_ns=stamp_ns, frame_id=frame_id)


def _check_length(msg: Any, name: str, expected: int, per: str) -> None:
    got = len(getattr(msg, name))
    if got != expected:
        raise DecodeError(f"holds {got} values, expected {expected} ({per})", schema=msg.__msgtype__, field=name)


def features_from_msg(msg: Any) -> FrameFeatures:
    """Decode a ``PatchFeatures`` message (views on the payload where possible): the frame's
    :class:`~pipeline.features.frame.FrameFeatures` without pixel feature images (``color``, ``texture`` None),
    coverage 0, with the grid, patch features (``patch_texture`` None when the message has no ``texture_names``: the
    texture stage sends them), ``camera_to_world``, (ground patches) the cell centres and the left ``camera_info``
    (None when the message carries none: size 0, or written before the field).

    Raises
    ------
    schemas.errors.DecodeError
        Naming the field whose length disagrees with ``n_patches``, or a bad ``patch_ids`` image.
    """
    n = int(msg.n_patches)
    _check_length(msg, "cells", 2 * n, "2 per patch")
    _check_length(msg, "pixel_counts", n, "1 per patch")
    texture = len(msg.texture_names) > 0
    _check_length(msg, "texture_means", 3 * n if texture else 0, "3 per patch" if texture else "no texture_names")
    width_r = len(msg.range_names) or 3
    _check_length(msg, "range_features", width_r * n, f"{width_r} per patch (range_names)")
    if n and (len(msg.color_means) == 0 or len(msg.color_means) % n):
        raise DecodeError(
            f"holds {len(msg.color_means)} values, not a positive multiple of {n} patches",
            schema=FEATURES_TYPE,
            field="color_means",
        )
    ids = image_array(msg.patch_ids)
    if ids.ndim != 2 or ids.dtype not in (np.int16, np.int32):
        raise DecodeError(
            f"must be a 16SC1 or 32SC1 image, got {ids.dtype} {ids.shape}", schema=FEATURES_TYPE, field="patch_ids"
        )
    if ids.size and (int(ids.max()) >= n or int(ids.min()) < -1):
        raise DecodeError(
            f"ids {int(ids.min())}..{int(ids.max())} outside -1..{n - 1}", schema=FEATURES_TYPE, field="patch_ids"
        )
    ids = ids.astype(np.int32, copy=False)  # the kernels index with int32
    cells = np.asarray(msg.cells, dtype=np.int32).reshape(n, 2)
    grid = PatchGrid(
        ids=ids,
        n_patches=n,
        cells=cells,
        counts=np.asarray(msg.pixel_counts, dtype=np.int64),
        cell_size=float(msg.cell_size),
        kind=msg.kind,
    )
    width_c = len(msg.color_means) // max(n, 1) if n else 3
    camera_to_world = pose_matrix(msg.rover_pose.position, msg.rover_pose.orientation)
    info = getattr(msg, "camera_info", None)
    return FrameFeatures(
        sequence=int(msg.sequence),
        stamp_ns=codec.stamp_ns(msg.header),
        grid=grid,
        color=None,
        texture=None,
        patch_color=np.asarray(msg.color_means, dtype=np.float64).reshape(n, width_c),
        patch_texture=np.asarray(msg.texture_means, dtype=np.float64).reshape(n, 3) if texture else None,
        patch_range=np.asarray(msg.range_features, dtype=np.float64).reshape(n, width_r),
        has_range=bool(msg.has_range),
        coverage=0.0,
        cell_centers=grid.cell_centers() if grid.kind == "ground" else None,
        rover_xy=camera_to_world[:2, 3],
        range_names=tuple(msg.range_names) or RANGE_FEATURE_NAMES,
        camera_to_world=camera_to_world,
        camera_info=info if info is not None and info.width and info.height else None,
    )


def with_texture_means(f: FrameFeatures, texture: PatchClassesData) -> FrameFeatures:
    """``f`` with the texture stage's patch means (``texture.feature_means``, Eq. 23) as ``patch_texture``, where the
    features stage left them out (``f.patch_texture`` None); unchanged when ``f`` has its own.

    Raises
    ------
    ValueError
        When neither has texture means (the texture stage's message carries none) or their patch counts differ.
    """
    if f.patch_texture is not None:
        return f
    means = texture.feature_means
    if means is None or texture.feature_names != TEXTURE_NAMES:
        raise ValueError(
            f"frame {f.sequence}: no texture means in {T.FEATURES} nor in the texture stage's PatchClasses "
            f"(feature_names {list(texture.feature_names)})"
        )
    if means.shape[0] != f.grid.n_patches:
        raise ValueError(
            f"frame {f.sequence}: the texture stage's PatchClasses have {means.shape[0]} patches, {T.FEATURES} "
            f"{f.grid.n_patches} (field feature_means)"
        )
    return replace(f, patch_texture=means)


def classes_msg(
    *,
    method: str,
    class_names: tuple[str, ...],
    features: FrameFeatures,
    posteriors: np.ndarray,
    confidence: np.ndarray,
    missing: np.ndarray | None = None,
    modalities: tuple[str, ...] = (),
    source_time: float,
    frame_id: str = "odom",
    model_version: int = 0,
    abstained: str = "",
    feature_names: tuple[str, ...] = (),
    feature_means: np.ndarray | None = None,
) -> Any:
    """A ``PatchClasses`` message: one method's patch posteriors, ML labels (255 where none) and P(y_t);
    ``model_version``: the learned model's version that classified them (0: fixed trained models); ``abstained``:
    ``"<reason>: <detail>"`` when the method did not judge the frame (see :func:`abstained_msg`);
    ``feature_means`` (n, len(``feature_names``)): the modality's pixel features averaged over each patch (the
    texture stage's HDV means), empty when None."""
    n = features.grid.n_patches
    post = np.asarray(posteriors, dtype=np.float32)
    labels = np.full(n, 255, dtype=np.uint8)
    ok = np.isfinite(post).all(axis=1)
    labels[ok] = np.argmax(post[ok], axis=1)
    centers = (
        ((features.grid.cells + 0.5) * features.grid.cell_size).astype(np.float32)
        if features.grid.kind == "ground"
        else np.full((n, 2), np.nan, np.float32)
    )
    return codec.make(
        CLASSES_TYPE,
        header=codec.header(features.stamp_ns, frame_id),
        sequence=features.sequence,
        source_publish_time=source_time,
        method=method,
        class_names=list(class_names),
        modalities=list(modalities),
        kind=features.grid.kind,
        cell_size=float(features.grid.cell_size),
        rover_pose=pose_of(features.camera_to_world),
        n_patches=n,
        cells=np.ascontiguousarray(features.grid.cells, dtype=np.int32).ravel(),
        cell_centers=centers.ravel(),
        posteriors=post.ravel(),
        labels=labels,
        confidence=np.asarray(confidence, dtype=np.float32),
        log_density=np.full(n, np.nan, np.float32),
        missing=np.zeros(n, np.uint8) if missing is None else np.asarray(missing, dtype=np.uint8),
        model_version=int(model_version),
        abstained=abstained,
        feature_names=list(feature_names),
        feature_means=_feature_means(feature_means, n, len(feature_names)),
    )


def _feature_means(means: np.ndarray | None, n: int, width: int) -> np.ndarray:
    """``PatchClasses.feature_means``: (n, width) float32 flattened, or empty (None, no names)."""
    if means is None or width == 0:
        return np.zeros(0, np.float32)
    means = np.asarray(means, dtype=np.float32)
    if means.shape != (n, width):
        raise ValueError(f"feature_means must be ({n}, {width}) for {n} patches and {width} names, got {means.shape}")
    return means.ravel()


def abstained_msg(
    *,
    method: str,
    class_names: tuple[str, ...],
    features: FrameFeatures,
    reason: str,
    detail: str,
    source_time: float,
    modalities: tuple[str, ...] = (),
) -> Any:
    """The ``PatchClasses`` of a method that cannot judge the frame: NaN posteriors and confidence, labels 255, every
    modality bit of ``missing`` set, and ``abstained = "<reason>: <detail>"`` (``reason`` a short key, counted
    ``abstained.<reason>`` on diagnostics). Fusion drops such a modality as one without data (Eq. 18)."""
    n, k = features.grid.n_patches, len(class_names)
    return classes_msg(
        method=method,
        class_names=class_names,
        features=features,
        posteriors=np.full((n, k), np.nan, np.float32),
        confidence=np.full(n, np.nan, np.float32),
        missing=np.full(n, (1 << len(modalities)) - 1, np.uint8),
        modalities=modalities,
        source_time=source_time,
        abstained=f"{reason}: {detail}",
    )


def abstention_reason(abstained: str) -> str:
    """The reason key of a ``PatchClasses.abstained`` text (``"gray_input: ..."`` -> ``"gray_input"``)."""
    return abstained.split(":", 1)[0].strip()


@dataclass
class PatchClassesData:
    """A decoded ``PatchClasses``: ``cell_centers`` (n, 2) float32 [m] (NaN for image patches), ``cell_size`` [m]
    (ground patches) or [px] (image blocks)."""

    sequence: int
    stamp_ns: int
    method: str
    class_names: tuple[str, ...]
    cells: np.ndarray
    cell_centers: np.ndarray
    posteriors: np.ndarray
    labels: np.ndarray
    confidence: np.ndarray
    missing: np.ndarray
    camera_to_world: np.ndarray
    kind: str
    cell_size: float
    model_version: int = 0
    abstained: str = ""
    feature_names: tuple[str, ...] = ()
    feature_means: np.ndarray | None = None  # (n, len(feature_names)) float64; None when the message has none


POSTERIOR_SUM_TOLERANCE = 1e-3
"""How far from 1 a posterior row a stage takes may sum (float32 messages: ~1e-7)."""


def _check_distributions(posteriors: np.ndarray) -> None:
    """Refuse (DecodeError naming the patch) rows that are neither all NaN nor a probability distribution."""
    empty = np.isnan(posteriors).all(axis=1)
    rows = posteriors[~empty]
    sums_to_1 = np.abs(rows.sum(axis=1) - 1) <= POSTERIOR_SUM_TOLERANCE
    ok = np.isfinite(rows).all(axis=1) & (rows >= 0).all(axis=1) & sums_to_1
    if not ok.all():
        patch = int(np.flatnonzero(~empty)[np.argmin(ok)])
        raise DecodeError(
            f"patch {patch} posteriors {posteriors[patch].tolist()} are not a distribution",
            schema=CLASSES_TYPE,
            field="posteriors",
        )


def checked_classes_from_msg(msg: Any) -> PatchClassesData:
    """:func:`classes_from_msg` for a stage that computes with them: the posteriors must be distributions (a row
    all NaN, for a patch without data, or finite, >= 0 and summing to 1); results files are read unchecked
    (``terrain regress`` reports a perturbed posterior as a difference).

    Raises
    ------
    schemas.errors.DecodeError
        As :func:`classes_from_msg`, or naming the first patch whose posteriors are no distribution.
    """
    data = classes_from_msg(msg)
    _check_distributions(data.posteriors)
    return data


def classes_from_msg(msg: Any) -> PatchClassesData:
    """Decode a ``PatchClasses`` message.

    Raises
    ------
    schemas.errors.DecodeError
        Naming the field whose length disagrees with ``n_patches`` and the class count.
    """
    n, k = int(msg.n_patches), len(msg.class_names)
    if k == 0:
        raise DecodeError("no class names", schema=CLASSES_TYPE, field="class_names")
    _check_length(msg, "cells", 2 * n, "2 per patch")
    _check_length(msg, "cell_centers", 2 * n, "2 per patch")
    _check_length(msg, "posteriors", n * k, f"{k} classes per patch")
    _check_length(msg, "labels", n, "1 per patch")
    _check_length(msg, "confidence", n, "1 per patch")
    _check_length(msg, "missing", n, "1 per patch")
    feature_names = tuple(getattr(msg, "feature_names", ()))  # results recorded before the field have none
    if feature_names:
        _check_length(msg, "feature_means", n * len(feature_names), f"{len(feature_names)} per patch (feature_names)")
    posteriors = np.asarray(msg.posteriors, dtype=np.float64).reshape(n, k)
    return PatchClassesData(
        sequence=int(msg.sequence),
        stamp_ns=codec.stamp_ns(msg.header),
        method=msg.method,
        class_names=tuple(msg.class_names),
        cells=np.asarray(msg.cells, dtype=np.int32).reshape(n, 2),
        cell_centers=np.asarray(msg.cell_centers, dtype=np.float32).reshape(n, 2),
        posteriors=posteriors,
        labels=np.asarray(msg.labels),
        confidence=np.asarray(msg.confidence, dtype=np.float64),
        missing=np.asarray(msg.missing),
        camera_to_world=pose_matrix(msg.rover_pose.position, msg.rover_pose.orientation),
        kind=msg.kind,
        cell_size=float(msg.cell_size),
        model_version=int(msg.model_version),
        abstained=str(getattr(msg, "abstained", "")),  # results recorded before the field read as judged
        feature_names=feature_names,
        feature_means=(
            np.asarray(msg.feature_means, dtype=np.float64).reshape(n, len(feature_names)) if feature_names else None
        ),
    )


MODEL_TYPE = "terrain_msgs/msg/ModelVersion"
MODEL_ARRAYS = ("coef", "intercept", "mean", "scale")
"""The arrays of a learned model version (``NearToFarLearner.state``), as ``ModelVersion`` carries them."""


@dataclass
class ModelVersionData:
    """A decoded ``ModelVersion``: the learner after one frame. ``state`` holds :data:`MODEL_ARRAYS` (float64,
    ``coef`` (d, k)) and ``version``, or is None while version = 0; ``labelled_*`` are the frame's wheel labels."""

    sequence: int
    stamp_ns: int
    version: int
    class_names: tuple[str, ...]
    state: dict[str, np.ndarray] | None
    cell_size: float
    n_seen: int
    n_labelled: int
    labelled_cells: np.ndarray
    labelled_classes: np.ndarray
    labelled_confidence: np.ndarray
    update_ms: float


def model_version_msg(data: ModelVersionData, *, source_time: float, frame_id: str = "odom") -> Any:
    """A ``ModelVersion`` message of :class:`ModelVersionData`."""
    state = data.state or {}
    k = len(data.class_names)
    coef = np.asarray(state.get("coef", np.zeros((0, k))), dtype=np.float64)
    return codec.make(
        MODEL_TYPE,
        header=codec.header(data.stamp_ns, frame_id),
        sequence=data.sequence,
        source_publish_time=source_time,
        version=int(data.version),
        class_names=list(data.class_names),
        n_features=int(coef.shape[0]),
        **{name: np.ascontiguousarray(state.get(name, np.zeros(0)), dtype=np.float64).ravel() for name in MODEL_ARRAYS},
        cell_size=float(data.cell_size),
        n_seen=int(data.n_seen),
        n_labelled=int(data.n_labelled),
        labelled_cells=np.ascontiguousarray(data.labelled_cells, dtype=np.int32).ravel(),
        labelled_classes=np.asarray(data.labelled_classes, dtype=np.uint8),
        labelled_confidence=np.asarray(data.labelled_confidence, dtype=np.float32),
        update_ms=float(data.update_ms),
    )


def model_version_from_msg(msg: Any) -> ModelVersionData:
    """Decode a ``ModelVersion``.

    Raises
    ------
    schemas.errors.DecodeError
        Naming the field whose length disagrees with ``n_features`` and the classes, or the labelled cells.
    """
    d, k, m = int(msg.n_features), len(msg.class_names), len(msg.labelled_classes)
    if k < 2:
        raise DecodeError(f"{k} class names (at least 2)", schema=MODEL_TYPE, field="class_names")
    version = int(msg.version)
    sizes = {"coef": d * k, "intercept": k, "mean": d, "scale": d} if version else dict.fromkeys(MODEL_ARRAYS, 0)
    for name, size in sizes.items():
        if len(getattr(msg, name)) != size:
            raise DecodeError(
                f"holds {len(getattr(msg, name))} values, expected {size} (version {version}, "
                f"{d} features, {k} classes)",
                schema=MODEL_TYPE,
                field=name,
            )
    if version and (d == 0 or not (np.asarray(msg.scale) > 0).all()):
        raise DecodeError("a model needs features with positive scales", schema=MODEL_TYPE, field="scale")
    for name, size in (("labelled_cells", 2 * m), ("labelled_confidence", m)):
        if len(getattr(msg, name)) != size:
            raise DecodeError(
                f"holds {len(getattr(msg, name))} values, expected {size} ({m} labels)", schema=MODEL_TYPE, field=name
            )
    state = None
    if version:
        state = {
            "version": np.array(version),
            "coef": np.asarray(msg.coef, dtype=np.float64).reshape(d, k),
            **{name: np.asarray(getattr(msg, name), dtype=np.float64) for name in MODEL_ARRAYS[1:]},
        }
    return ModelVersionData(
        sequence=int(msg.sequence),
        stamp_ns=codec.stamp_ns(msg.header),
        version=version,
        class_names=tuple(msg.class_names),
        state=state,
        cell_size=float(msg.cell_size),
        n_seen=int(msg.n_seen),
        n_labelled=int(msg.n_labelled),
        labelled_cells=np.asarray(msg.labelled_cells, dtype=np.int32).reshape(m, 2),
        labelled_classes=np.asarray(msg.labelled_classes),
        labelled_confidence=np.asarray(msg.labelled_confidence, dtype=np.float64),
        update_ms=float(msg.update_ms),
    )
