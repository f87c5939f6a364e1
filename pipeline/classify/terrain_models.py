"""The trained classifier set of a traverse: color, texture and range classifiers and the patch-wise fusion models.

Training (``terrain train``) and the streaming stages use this one class: :meth:`TerrainModels.fit` trains
every model from labelled :class:`~pipeline.features.frame.FrameFeatures`, :meth:`TerrainModels.classify` turns one
frame's features into per-modality patch posteriors (Eq. 17) and the fused ones (Eq. 18-24) [1]_ with their
confidence P(y_t) (Eq. 34, ``pipeline.classify.confidence``). The class holds the fitted state and composes
the parts: :mod:`~pipeline.classify.model_training` fits them, :mod:`~pipeline.classify.model_prediction` runs each
modality and :mod:`~pipeline.classify.fusion_dispatch` each fusion method.

References
----------
.. [1] Halatci, L. (2006). Vision-based terrain classification and classifier fusion for planetary exploration rovers.
   S.M. thesis, Department of Mechanical Engineering, Massachusetts Institute of Technology.
   §2-3, §4.2-4.3, Eq. 17-24, 34.
"""

from __future__ import annotations

import copy
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from pipeline.classes import BLOCK, FUSION_METHODS, MODALITIES, UNKNOWN
from pipeline.classify.block_model import BlockModelConfig
from pipeline.classify.class_setup import BEACH_SETUP, ClassSetup
from pipeline.classify.classifiers import CLASSIFIER_TYPES
from pipeline.classify.fusion import DataFusionClassifier, MetaClassifier
from pipeline.classify.fusion_dispatch import data_modalities, fuse, patch_features
from pipeline.classify.model_prediction import (
    PixelClasses,
    abstention,
    build_evaluators,
    classify_block,
    classify_pixels,
    classify_pixelwise,
    classify_range,
    classify_strided,
    trained_on_gray,
)
from pipeline.classify.model_training import fit_block, fit_low_level_models, held_out_block_posteriors
from pipeline.classify.mog_kernel import ColourTable
from pipeline.features.frame import FeatureConfig, FrameFeatures, patch_truth
from pipeline.features.kernels import ColourIndex
from pipeline.features.patches import patch_mean

log = logging.getLogger(__name__)


@dataclass
class FrameClasses:
    """One frame's classification: per modality and per fusion method, patch posteriors and confidence.

    Attributes
    ----------
    modality : dict of str -> (n, k_m) float64
        Patch posteriors of each low-level classifier in its own class space (NaN rows where it has no data).
    modality_confidence : dict of str -> (n,) float64
        Calibrated density rank of each modality's feature (NaN where missing).
    fused : dict of str -> (n, n_classes) float64
        Posteriors of ``bayes``, ``meta``, ``data`` in the fused classes.
    confidence : dict of str -> (n,) float64
        P(y_t) of each fused method (Eq. 34).
    missing : (n,) uint8
        Bitmask (color = 1, texture = 2, range = 4) of modalities without data per patch.
    pixel : dict of str -> (H, W, k_m) float32
        Pixel-wise posteriors of the color and texture classifiers (for viewing).
    abstained : dict of str -> str
        The modalities that abstained from the frame and why (``"gray_input: ..."``; :meth:`TerrainModels.abstention`).
    """

    modality: dict[str, np.ndarray]
    modality_confidence: dict[str, np.ndarray]
    fused: dict[str, np.ndarray]
    confidence: dict[str, np.ndarray]
    missing: np.ndarray
    pixel: dict[str, np.ndarray]
    abstained: dict[str, str] = field(default_factory=dict)

    def labels(self, method: str) -> np.ndarray:
        """argmax labels (uint8, 255 where the row is NaN) of a modality or fused method."""
        post = self.fused[method] if method in self.fused else self.modality[method]
        out = np.full(len(post), UNKNOWN, dtype=np.uint8)
        ok = np.isfinite(post).all(axis=1)
        out[ok] = np.argmax(post[ok], axis=1)
        return out


class TerrainModels:
    """Every trained model of one class setup and feature configuration.

    Parameters
    ----------
    setup : ClassSetup
    feature_config : FeatureConfig
    n_components : int
        K of every mixture.
    max_pixels_per_class : int
        Pixel-wise training budget per class.
    max_reference : int
        Training log densities kept per low-level model for the calibrated confidence.
    seed : int
    classifier : {"mog", "logistic", "mlp", "gbt"}
        The low-level classifier of every modality: the thesis's MoG (Eq. 1-6), or one of
        :data:`pipeline.classify.classifiers.CLASSIFIER_TYPES` (confidence then ranks ln max posterior instead of ln
        f(y)).
        The fusion models stay MoG (Eq. 20-24).
    block : BlockModelConfig, optional
        A learned block classifier trained beside them as the ``block`` modality (fused by the Bayesian and the
        meta-classifier fusion; data fusion keeps the thesis's features, Eq. 24).
    modalities : sequence of str
        The thesis modalities to train, of ``color``, ``texture`` and ``range`` (range only when the frames have
        it): a gray camera's models leave out color, whose features would be R = G = B. The fusion models then fuse
        the modalities trained (the Bayesian product gives an absent one the factor 1, Eq. 18).
    """

    def __init__(
        self,
        setup: ClassSetup = BEACH_SETUP,
        feature_config: FeatureConfig | None = None,
        *,
        n_components: int = 3,
        max_pixels_per_class: int = 20000,
        max_reference: int = 5000,
        seed: int = 0,
        classifier: str = "mog",
        block: BlockModelConfig | None = None,
        modalities: Sequence[str] = MODALITIES,
    ) -> None:
        if classifier != "mog" and classifier not in CLASSIFIER_TYPES:
            raise ValueError(f"classifier must be mog or one of {', '.join(CLASSIFIER_TYPES)}, got {classifier!r}")
        unknown = [m for m in modalities if m not in MODALITIES]
        if unknown or not modalities:
            raise ValueError(
                f"modalities must be a non-empty subset of {', '.join(MODALITIES)}, got {list(modalities)}"
            )
        self.train_modalities = tuple(m for m in MODALITIES if m in modalities)
        self.classifier = classifier
        self.block = block
        self.setup = setup.with_block() if block is not None else setup
        self.feature_config = feature_config or FeatureConfig()
        self.n_components = n_components
        self.max_pixels_per_class = max_pixels_per_class
        self.max_reference = max_reference
        self.seed = seed

    # ---- training ---------------------------------------------------------------------------------------
    def fit(self, frames: Sequence[FrameFeatures]) -> TerrainModels:
        """Train color and texture pixel-wise, range and the fusion models patch-wise, on labelled frames (of those,
        the modalities of ``modalities``)."""
        frames = [f for f in frames if f.labels is not None]
        if not frames:
            raise ValueError("frames: no labelled frames to train on")
        n_classes = len(self.setup.classes)
        truths = [patch_truth(f, n_classes=n_classes) for f in frames]
        self.classifiers_, self.reference_ = fit_low_level_models(
            frames, truths, {m.name: m for m in self.setup.modalities}, self.train_modalities,
            classifier=self.classifier, n_components=self.n_components, max_pixels_per_class=self.max_pixels_per_class,
            max_reference=self.max_reference, seed=self.seed, rng=np.random.default_rng(self.seed))  # fmt: skip
        block_maps = None
        if self.block is not None:
            self.block_, block_maps = fit_block(frames, self.block, n_classes, seed=self.seed)
            self.reference_[BLOCK] = self.block_.reference_
        self.evaluators_ = build_evaluators(self.classifiers_)
        posts = self._training_posteriors(frames, block_maps)
        feats = {k: np.concatenate([patch_features(f, k) for f in frames]) for k in self.data_modalities_}
        truth = np.concatenate(truths)
        self.meta_ = MetaClassifier(self.n_components, random_state=self.seed).fit(posts, truth)
        self.data_ = DataFusionClassifier(self.n_components, random_state=self.seed).fit(feats, truth)
        log.info("trained on %d frames, %d labelled patches", len(frames), int((truth != UNKNOWN).sum()))
        return self

    def _training_posteriors(
        self, frames: Sequence[FrameFeatures], block_maps: Sequence[np.ndarray] | None
    ) -> dict[str, np.ndarray]:
        """Each modality's patch posteriors of the training frames, concatenated, for the meta-classifier: the
        block's from block models that never saw the frame (on the frames' feature maps ``block_maps``:
        :func:`~pipeline.classify.model_training.held_out_block_posteriors`)."""
        thesis = [m for m in self.modalities_ if m != BLOCK]
        per_frame = [{m: self.classify_modality(m, f, pixels=False)[0] for m in thesis} for f in frames]
        if self.block is not None:
            held = held_out_block_posteriors(frames, self.block, self.block_, len(self.setup.classes), seed=self.seed,
                                             maps=block_maps)  # fmt: skip
            for p, post in zip(per_frame, held, strict=True):
                p[BLOCK] = post
        return {k: np.concatenate([p[k] for p in per_frame]) for k in self.modalities_}

    @property
    def modalities_(self) -> tuple[str, ...]:
        """The modalities that have a trained classifier, in canonical order."""
        block = (BLOCK,) if hasattr(self, "block_") else ()
        return (*(m for m in MODALITIES if m in self.classifiers_), *block)

    def with_block_method(self, method: str) -> TerrainModels:
        """These models as a stream runs them under ``[classify] method``: ``auto`` as they are (with their block
        classifier if they hold one), ``thesis`` without it (color, texture, range; the Bayesian product drops the
        block factor and the meta-classifier uses its model without the block, as for any missing modality), or a
        block method's name, which must be the one these models hold."""
        held = self.block_.config.name if hasattr(self, "block_") else None
        if method == "auto" or method == held:
            return self
        if method != "thesis":
            raise ValueError(
                f"classify.method {method!r}: the models hold "
                f"{f'the block method {held!r}' if held else 'no block method'} (train with --block)"
            )
        if held is None:
            return self
        thesis = copy.copy(self)
        del thesis.block_
        thesis.reference_ = {k: v for k, v in self.reference_.items() if k != BLOCK}
        return thesis

    @property
    def data_modalities_(self) -> tuple[str, ...]:
        """The modalities whose patch features data fusion concatenates (Eq. 24: the thesis's, not the block's)."""
        return data_modalities(self.modalities_)

    @property
    def fusion_modalities(self) -> tuple[str, ...]:
        """Bit order of the fused outputs' missing-modality masks: the Bayesian table's modalities."""
        return self.setup.table.modalities

    # ---- classification -----------------------------------------------------------------------------------
    def _check_trained(self) -> None:
        if not hasattr(self, "classifiers_"):
            raise ValueError("TerrainModels is not trained; call fit() or load a bundle")

    def color_trained_on_gray(self) -> bool | None:
        """Whether the color classifier learned from gray images (its training features' mean has R = G = B), None
        when the classifier does not say (:func:`~pipeline.classify.model_prediction.trained_on_gray`)."""
        return trained_on_gray(self.classifiers_.get("color") if hasattr(self, "classifiers_") else None)

    def abstention(self, name: str, left: np.ndarray | None) -> tuple[str, str] | None:
        """Why modality ``name`` cannot judge a frame whose left image is ``left`` (reason key, detail), or None: a
        gray image into a model that learned from colour (:func:`~pipeline.classify.model_prediction.abstention`)."""
        color = self.classifiers_.get("color") if hasattr(self, "classifiers_") else None
        return abstention(name, left, color, getattr(self, "block_", None))

    def classify_modality(
        self, name: str, f: FrameFeatures, *, stride: int = 1, pixels: bool = True
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """One low-level classifier on one frame: patch posteriors (n, k) (Eq. 17), calibrated confidence (n,), and
        the pixel posteriors (H, W, k) for color and texture (None for range and block, or when ``pixels`` is
        false). NaN rows where it has no data. ``block`` runs the block classifier on ``f.left`` (the frame's left
        image).

        ``stride`` > 1 evaluates color and texture on every ``stride``-th pixel in each direction (the patch means of
        Eq. 17 over the nearest samples): ``stride**2`` times less mixture evaluation.
        """
        self._check_trained()
        if name == BLOCK:
            return (*classify_block(getattr(self, "block_", None), self.reference_.get(BLOCK), f), None)
        if name == "range":
            k = len(self.setup.modality("range").classes)
            return classify_range(self.evaluators_.get("range"), self.reference_.get("range"), f, k)
        if name not in self.classifiers_:
            raise ValueError(f"these models have no {name} classifier (they have {', '.join(self.modalities_)})")
        if stride > 1:
            return classify_strided(self.evaluators_[name], self.reference_[name], name, f, stride)
        colours, table = (self._colour_index(), self._colour_table()) if name == "color" else (None, None)
        return classify_pixels(
            self.evaluators_[name], self.reference_[name], name, f, colours, pixels=pixels, colour_table=table
        )

    def classify_pixelwise(
        self,
        name: str,
        f: FrameFeatures,
        *,
        stride: int = 1,
        posteriors: bool = False,
        labels: bool = False,
        feature_means: bool = False,
    ) -> PixelClasses:
        """The color or texture classifier on one frame, with what the stream's classify stage sends: the patch
        posteriors (Eq. 17) and confidence and, as asked, the pixel posteriors (H, W, k), the pixel ML labels
        (H, W) and the features' patch means (Eq. 22-23). At ``stride`` 1 one compiled pass makes them (no pixel
        output is made unless asked for: :func:`~pipeline.classify.model_prediction.classify_pixelwise`); ``stride``
        > 1 as :meth:`classify_modality`.
        """
        self._check_trained()
        if name not in ("color", "texture") or name not in self.classifiers_:
            raise ValueError(f"{name} is not a pixel-wise classifier of these models ({', '.join(self.modalities_)})")
        if stride > 1:
            post, conf, pixel = classify_strided(self.evaluators_[name], self.reference_[name], name, f, stride)
            lab = np.argmax(pixel, axis=2).astype(np.uint8) if labels else None
            means = patch_mean(getattr(f, name), f.grid) if feature_means else None
            return PixelClasses(post, conf, pixel if posteriors else None, lab, means)
        colours, table = (self._colour_index(), self._colour_table()) if name == "color" else (None, None)
        return classify_pixelwise(self.evaluators_[name], self.reference_[name], name, f, colours,
                                  colour_table=table, posteriors=posteriors, labels=labels,
                                  feature_means=feature_means)  # fmt: skip

    def _colour_index(self) -> ColourIndex:
        """The direct colour table of distinct-colour classification, made on first use (copies of these models
        share it)."""
        index = self.__dict__.get("_colours")
        if index is None:
            index = self.__dict__["_colours"] = ColourIndex()
        return index

    def _colour_table(self) -> ColourTable:
        """The direct colour table of the compiled distinct-colour pass, made on first use (copies share it)."""
        table = self.__dict__.get("_colour_table_")
        if table is None:
            table = self.__dict__["_colour_table_"] = ColourTable()
        return table

    def modality_posteriors(self, f: FrameFeatures, *, skip: Sequence[str] = ()) -> tuple[dict, dict, dict]:
        """Every modality's patch posteriors, confidence and pixel posteriors of one frame, by modality name (those
        of ``skip``: NaN, not computed)."""
        posts, conf, pixel = {}, {}, {}
        n = f.grid.n_patches
        for name in self.modalities_:
            if name in skip:
                k = len(self.setup.modality(name).classes)
                posts[name], conf[name] = np.full((n, k), np.nan), np.full(n, np.nan)
                continue
            posts[name], conf[name], px = self.classify_modality(name, f)
            if px is not None:
                pixel[name] = px
        return posts, conf, pixel

    def fuse(
        self,
        method: str,
        posteriors: dict[str, np.ndarray],
        confidences: dict[str, np.ndarray],
        features: dict[str, np.ndarray],
        n_patches: int,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One fusion method on one frame's patches: (posteriors (n, n_classes), P(y_t) (n,), missing bitmask (n,)).

        ``posteriors``/``confidences`` are per modality (NaN rows where missing); ``features`` the patch features
        (color, texture, range) for data fusion (Eq. 22-24). See :func:`~pipeline.classify.fusion_dispatch.fuse`.
        """
        self._check_trained()
        return fuse(method, posteriors, confidences, features, n_patches, table=self.setup.table,
                    class_names={m.name: m.classes for m in self.setup.modalities}, modalities=self.modalities_,
                    meta=self.meta_, data=self.data_)  # fmt: skip

    def classify(self, f: FrameFeatures) -> FrameClasses:
        """Per-modality and fused patch posteriors and confidences of one frame; a modality that cannot judge it
        (:meth:`abstention`, on ``f.left``) abstains: NaN rows, named in :attr:`FrameClasses.abstained`, and fused
        as a modality without data (data fusion without its patch features), as the stream does."""
        abstained = {m: f"{r}: {d}" for m in self.modalities_ if (a := self.abstention(m, f.left)) for r, d in [a]}
        posts, conf, pixel = self.modality_posteriors(f, skip=tuple(abstained))
        feats = {k: None if k in abstained else patch_features(f, k) for k in MODALITIES}
        judged = {k: v for k, v in posts.items() if k not in abstained}
        fused, confidence = {}, {}
        for method in FUSION_METHODS:
            fused[method], confidence[method], missing = self.fuse(method, judged, conf, feats, f.grid.n_patches)
        return FrameClasses(posts, conf, fused, confidence, missing, pixel, abstained)
