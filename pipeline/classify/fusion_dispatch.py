"""Fusion dispatch of a trained classifier set: one frame's modality posteriors through one fusion method.

``bayes`` is the Bayesian product [1]_ over the grouping table (Eq. 18-19), ``meta`` the meta-classifier on the
posteriors (Eq. 20-21), ``data`` data fusion on the patch features (Eq. 22-24); each returns fused patch posteriors,
their confidence P(y_t) (Eq. 34) and the missing-modality bitmask.
:class:`~pipeline.classify.terrain_models.TerrainModels` dispatches to :func:`fuse`, the stream's fuse stage to
:func:`fuse_methods` (every method of a frame, its posteriors validated once).

References
----------
.. [1] Halatci, L. (2006). Vision-based terrain classification and classifier fusion for planetary exploration rovers.
   S.M. thesis, Department of Mechanical Engineering, Massachusetts Institute of Technology. §3.2-3.4, Eq. 18-24, 34.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from pipeline.classes import FUSION_METHODS, MODALITIES
from pipeline.classify.confidence import product_confidence
from pipeline.classify.fusion import (
    DataFusionClassifier,
    GroupingTable,
    MetaClassifier,
    bayes_fuse,
    check_posteriors,
    missing_modalities,
)
from pipeline.features.frame import FrameFeatures


def data_modalities(modalities: Sequence[str]) -> tuple[str, ...]:
    """The modalities of ``modalities`` whose patch features data fusion concatenates (Eq. 24: the thesis's, not
    the block's)."""
    return tuple(m for m in modalities if m in MODALITIES)


def patch_features(f: FrameFeatures, modality: str) -> np.ndarray:
    """Patch feature block of a thesis modality for data fusion (Eq. 22-24); range NaN rows where missing."""
    return {"color": f.patch_color, "texture": f.patch_texture, "range": f.patch_range}[modality]


def fuse(
    method: str,
    posteriors: Mapping[str, np.ndarray],
    confidences: Mapping[str, np.ndarray],
    features: Mapping[str, np.ndarray | None],
    n_patches: int,
    *,
    table: GroupingTable,
    class_names: Mapping[str, Sequence[str]],
    modalities: Sequence[str],
    meta: MetaClassifier,
    data: DataFusionClassifier,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One fusion method on one frame's patches: (posteriors (n, n_classes), P(y_t) (n,), missing bitmask (n,)).

    Parameters
    ----------
    method : {"bayes", "meta", "data"}
    posteriors, confidences : mapping of str to (n, k_m) and (n,) float64
        Per modality, NaN rows where it has no data; modalities not in ``modalities`` are ignored.
    features : mapping of str to (n, d_m) float64 or None
        The patch features of color, texture and range, for data fusion.
    n_patches : int
    table : GroupingTable
        The Bayesian grouping table; its modalities give the bit order of the missing mask.
    class_names : mapping of str to sequence of str
        Each modality's class names (the table's terms name them).
    modalities : sequence of str
        The modalities that have a trained classifier, in canonical order.
    meta, data : MetaClassifier, DataFusionClassifier
        The fitted fusion models.

    See Also
    --------
    fuse_methods : several methods of one frame, its posteriors validated once.
    """
    return fuse_methods(
        (method,), posteriors, confidences, features, n_patches, table=table, class_names=class_names,
        modalities=modalities, meta=meta, data=data,
    )[method]  # fmt: skip


def fuse_methods(
    methods: Sequence[str],
    posteriors: Mapping[str, np.ndarray],
    confidences: Mapping[str, np.ndarray],
    features: Mapping[str, np.ndarray | None],
    n_patches: int,
    *,
    table: GroupingTable,
    class_names: Mapping[str, Sequence[str]],
    modalities: Sequence[str],
    meta: MetaClassifier,
    data: DataFusionClassifier,
) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Several fusion methods on one frame's patches, ``{method: (posteriors, P(y_t), missing bitmask)}`` as
    :func:`fuse` gives each: the modality posteriors are validated
    (:func:`~pipeline.classify.fusion.check_posteriors`) and the missing bitmask made once for all of them (what a
    stream's fuse stage runs on every frame). Parameters as :func:`fuse`; ``methods`` in any order, each at most once.
    """
    unknown = [m for m in methods if m not in FUSION_METHODS]
    if unknown:
        raise ValueError(f"unknown fusion method {unknown[0]!r}; use one of {', '.join(FUSION_METHODS)}")
    posts = {k: None if v is None else check_posteriors(k, v) for k, v in posteriors.items() if k in modalities}
    out = {}
    missing = None
    if "meta" in methods or "data" in methods:
        missing = missing_modalities(posts, table.modalities, n_patches)
    for method in methods:
        if method == "bayes":
            bayes = bayes_fuse(posts, table, class_names, n_patches=n_patches)
            conf = product_confidence(np.column_stack([confidences[k] for k in modalities if k in posts]))
            out[method] = bayes.posteriors, conf, bayes.missing
        elif method == "meta":
            out[method] = (*meta.predict_proba_and_confidence(posts), missing)
        else:
            feats = {k: features[k] for k in data_modalities(modalities)}
            out[method] = (*data.predict_proba_and_confidence(feats), missing)
    return out
