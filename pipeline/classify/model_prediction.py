"""Per-modality prediction of a trained classifier set: one frame's patch posteriors (Eq. 17) and confidence.

Color and texture are classified pixel-wise [1]_ (every pixel, every ``stride``-th pixel, or each distinct colour once),
range patch-wise, the block classifier on the left image; each gives patch posteriors and a calibrated density rank
(:func:`~pipeline.classify.confidence.density_confidence`). A modality that learned from colour abstains from a gray
image (:func:`abstention`). :class:`~pipeline.classify.terrain_models.TerrainModels` dispatches to these.

References
----------
.. [1] Halatci, L. (2006). Vision-based terrain classification and classifier fusion for planetary exploration rovers.
   S.M. thesis, Department of Mechanical Engineering, Massachusetts Institute of Technology.
   §2.3-2.5, §3.1.1, Eq. 1-6, 17.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import cv2
import numpy as np

from pipeline.classes import BLOCK
from pipeline.classify.block_model import BlockModel
from pipeline.classify.classifiers import PosteriorEvaluator
from pipeline.classify.confidence import density_confidence
from pipeline.classify.mog import MoGClassifier
from pipeline.classify.mog_fast import MixtureEvaluator
from pipeline.classify.mog_kernel import ColourTable, PatchPosteriors, colour_patch_posteriors, patch_posteriors
from pipeline.features.color import is_gray
from pipeline.features.frame import FrameFeatures
from pipeline.features.kernels import ColourIndex, distinct_rows
from pipeline.features.patches import patch_mean, patch_mean_of_rows

Evaluator = MixtureEvaluator | PosteriorEvaluator
"""The fast evaluator of a low-level classifier (:func:`evaluator`)."""

#: Abstention reason (``PatchClasses.abstained``): a gray image into a model that learned from colour.
GRAY_INPUT = "gray_input"


def evaluator(classifier: object, dtype: type) -> Evaluator:
    """The fast evaluator of a low-level classifier: the one-GEMM MoG evaluator, or the posterior adapter."""
    if isinstance(classifier, MoGClassifier):
        return MixtureEvaluator(classifier, dtype=dtype)
    return PosteriorEvaluator(classifier)


def build_evaluators(classifiers: Mapping[str, object]) -> dict[str, Evaluator]:
    """The evaluator of each modality's classifier: pixel-wise modalities in float32 (307,200 rows a frame), the
    patch-wise range classifier in float64 (the classifier's own values, without scikit-learn's per-call overhead)."""
    return {k: evaluator(c, np.float64 if k == "range" else np.float32) for k, c in classifiers.items()}


def classify_range(
    range_evaluator: Evaluator | None, reference: np.ndarray | None, f: FrameFeatures, n_classes: int
) -> tuple[np.ndarray, np.ndarray, None]:
    """The range classifier on one frame's patches: posteriors (n, n_classes), confidence (n,), no pixels.

    NaN rows where a patch has no range, and everywhere when the frame has none or ``range_evaluator`` is None
    (no range classifier trained)."""
    n = f.grid.n_patches
    p = np.full((n, n_classes), np.nan)
    c = np.full(n, np.nan)
    rows = np.isfinite(f.patch_range).all(axis=1) if f.has_range else np.zeros(n, bool)
    if rows.any() and range_evaluator is not None:
        p[rows], dens = range_evaluator.posteriors_and_log_density(f.patch_range[rows])
        c[rows] = density_confidence(dens, reference)
    return p, c, None


@dataclass
class PixelClasses:
    """One frame's pixel-wise classification (color or texture): what :func:`classify_pixelwise` gives.

    Attributes
    ----------
    posteriors : (n, k) float64
        Patch posteriors (Eq. 17).
    confidence : (n,) float64
        Calibrated density rank of each patch's mean ln f(y).
    pixel : (H, W, k) float32 or None
        Every pixel's posteriors, when asked for.
    labels : (H, W) uint8 or None
        Every pixel's ML class (the argmax of its posteriors), when asked for.
    feature_means : (n, d) float64 or None
        The patch means of the pixel features (Eq. 22-23), when asked for.
    """

    posteriors: np.ndarray
    confidence: np.ndarray
    pixel: np.ndarray | None = None
    labels: np.ndarray | None = None
    feature_means: np.ndarray | None = None


def classify_pixels(
    pixel_evaluator: Evaluator,
    reference: np.ndarray,
    name: str,
    f: FrameFeatures,
    colour_index: ColourIndex | None,
    *,
    pixels: bool = True,
    colour_table: ColourTable | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Color or texture on every pixel of one frame: patch posteriors (n, k) (Eq. 17), confidence (n,), and the
    pixel posteriors (H, W, k) when ``pixels`` (:func:`classify_pixelwise`)."""
    got = classify_pixelwise(
        pixel_evaluator, reference, name, f, colour_index, colour_table=colour_table, posteriors=pixels
    )
    return got.posteriors, got.confidence, got.pixel


def classify_pixelwise(
    pixel_evaluator: Evaluator,
    reference: np.ndarray,
    name: str,
    f: FrameFeatures,
    colour_index: ColourIndex | None,
    *,
    colour_table: ColourTable | None = None,
    posteriors: bool = False,
    labels: bool = False,
    feature_means: bool = False,
) -> PixelClasses:
    """Color or texture on every pixel of one frame: the patch posteriors (Eq. 17) and confidence, and as asked
    the pixel posteriors, the pixel labels and the features' patch means.

    A float32 MoG evaluator on finite features takes one compiled pass
    (:func:`~pipeline.classify.mog_kernel.patch_posteriors`) that adds every pixel's posteriors into its patch's
    sums without writing them out, and evaluates pixels in no patch only for the pixel outputs; color with the 8-bit
    left image and ``colour_table`` evaluates each distinct colour once
    (:func:`~pipeline.classify.mog_kernel.colour_patch_posteriors`). Other evaluators: the pixel posteriors, then
    their patch means (color by distinct colour: :func:`distinct_colours`, by ``colour_index``'s direct table or,
    None, by hashing). Both give the same results within float32 rounding.
    """
    image = getattr(f, name)
    rows = image.reshape(-1, image.shape[-1])
    shape = image.shape[:2]
    fused = _fused(pixel_evaluator, rows)
    if fused is not None:
        got = _fused_pass(fused, name, f, rows, colour_table, posteriors, labels, feature_means)
        means, k = got.means, fused[4]
        pixel = None if got.posteriors is None else got.posteriors.reshape(*shape, k)
        lab = None if got.labels is None else got.labels.reshape(shape)
        x_means = means[:, k + 1 :] if means.shape[1] > k + 1 else None  # the colour pass sums no features
        if feature_means and x_means is None:
            x_means = patch_mean(image, f.grid)
        return PixelClasses(means[:, :k], density_confidence(means[:, k], reference), pixel, lab, x_means)
    inverse = None
    values_rows = rows
    if name == "color":  # a camera's colours repeat (~30,000 distinct in 640x480): each is evaluated once
        first, inverse = distinct_colours(f, rows, colour_index)
        values_rows = rows[first]
    values = pixel_evaluator.posterior_density_rows(values_rows)  # (rows, k + 1): posteriors, ln f(y)
    means = patch_mean_of_rows(values, f.grid, inverse)  # Eq. 17, posteriors and ln f(y) in one pass
    pixel = lab = None
    if posteriors or labels:
        pixel = (values[:, :-1] if inverse is None else values[inverse, :-1]).reshape(*shape, -1)
        lab = np.argmax(pixel, axis=2).astype(np.uint8) if labels else None
    x_means = patch_mean(image, f.grid) if feature_means else None
    return PixelClasses(
        means[:, :-1], density_confidence(means[:, -1], reference), pixel if posteriors else None, lab, x_means
    )


def _fused(pixel_evaluator: Evaluator, rows: np.ndarray) -> tuple | None:
    """The compiled kernels' mixture arguments when they evaluate ``rows``: a float32 MoG evaluator and finite
    rows (the kernels use fastmath); else None."""
    if not isinstance(pixel_evaluator, MixtureEvaluator) or pixel_evaluator.dtype != np.float32:
        return None
    if rows.shape[1] != pixel_evaluator.n_features_in_ or not np.isfinite(rows.sum()):
        return None
    return pixel_evaluator.kernel_args


def _fused_pass(
    mixtures: tuple,
    name: str,
    f: FrameFeatures,
    rows: np.ndarray,
    colour_table: ColourTable | None,
    posteriors: bool,
    labels: bool,
    feature_means: bool,
) -> PatchPosteriors:
    """The compiled pass of :func:`classify_pixelwise`: by distinct 8-bit colour for color when the frame carries
    its left image, else over the pixels (with the features' patch sums when ``feature_means``)."""
    ids = f.grid.ids.ravel()
    left = f.left
    if (
        name == "color"
        and colour_table is not None
        and left is not None
        and left.dtype == np.uint8
        and left.shape == (*f.grid.shape, 3)
    ):
        return colour_patch_posteriors(
            left.reshape(-1, 3), rows, ids, f.grid.n_patches, colour_table, *mixtures, labels=labels,
            posteriors=posteriors,
        )  # fmt: skip
    return patch_posteriors(
        rows, ids, f.grid.n_patches, *mixtures, labels=labels, posteriors=posteriors, feature_sums=feature_means
    )


def distinct_colours(
    f: FrameFeatures, rows: np.ndarray, colour_index: ColourIndex | None
) -> tuple[np.ndarray, np.ndarray]:
    """``(first, inverse)`` of the color feature rows (:func:`~pipeline.features.kernels.distinct_rows`): from
    the 8-bit left image when the frame carries it (its colours index ``colour_index``'s direct table), else (or
    without ``colour_index``) by hashing."""
    left = f.left
    direct = colour_index is not None and left is not None and left.dtype == np.uint8
    if not direct or left.shape != (*f.grid.shape, 3) or rows.shape[1] != 3:
        return distinct_rows(rows)
    return colour_index(left.reshape(-1, 3))


def classify_strided(
    pixel_evaluator: Evaluator, reference: np.ndarray, name: str, f: FrameFeatures, stride: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Color or texture on every ``stride``-th pixel in each direction, painted back to full size (nearest) for the
    patch means of Eq. 17: ``stride**2`` times less mixture evaluation. Returns patch posteriors (n, k),
    confidence (n,) and pixel posteriors (H, W, k)."""
    full = getattr(f, name)
    img = full[::stride, ::stride]
    post, dens = pixel_evaluator.posteriors_and_log_density(img.reshape(-1, img.shape[-1]))
    size = (full.shape[1], full.shape[0])
    pixel = cv2.resize(post.reshape(*img.shape[:2], -1), size, interpolation=cv2.INTER_NEAREST)
    pixel = pixel.reshape(*full.shape[:2], -1)
    dens = cv2.resize(dens.reshape(img.shape[:2]).astype(np.float32), size, interpolation=cv2.INTER_NEAREST)
    return patch_mean(pixel, f.grid), density_confidence(patch_mean(dens, f.grid), reference), pixel


def classify_block(
    block: BlockModel | None, reference: np.ndarray | None, f: FrameFeatures
) -> tuple[np.ndarray, np.ndarray]:
    """The block classifier on one frame's left image: patch posteriors (n, n_classes) and confidence (n,).

    Raises
    ------
    ValueError
        When there is no block classifier (``block`` None) or the frame carries no left image.
    """
    if block is None:
        raise ValueError("these models have no block classifier (train with a block method)")
    if f.left is None:
        raise ValueError(f"frame {f.sequence}: the block classifier needs the left image")
    post, score = block.patch_posteriors(block.block_posteriors(f.left), f.grid)
    return post, density_confidence(score, reference)


def trained_on_gray(color_classifier: object | None) -> bool | None:
    """Whether a color classifier learned from gray images (its training features' mean has R = G = B), None when
    there is none or it does not say (it keeps no feature mean)."""
    mean = getattr(color_classifier, "feature_mean_", None)
    if mean is None or len(mean) != 3:
        return None
    return bool(np.ptp(np.asarray(mean, dtype=np.float64)) < 1e-3)


def abstention(
    name: str, left: np.ndarray | None, color_classifier: object | None, block: BlockModel | None
) -> tuple[str, str] | None:
    """Why modality ``name`` cannot judge a frame whose left image is ``left`` (reason key, detail), or None.

    A gray image (R = G = B: :func:`~pipeline.features.color.is_gray`) into a model that learned from colour (the
    color classifier, or a block method with colour families): its classes would look valid and be wrong (on
    the traverse, color accuracy 92 -> 8 %). The modality abstains and fusion goes on without it (Eq. 18 drops
    its factor; meta and data fusion take the model of the modalities present).
    """
    if left is None or name not in ("color", BLOCK) or not is_gray(left):
        return None
    if name == "color" and trained_on_gray(color_classifier) is False:
        return GRAY_INPUT, "a gray image into a color model trained on colour images"
    if name == BLOCK and block is not None and block.config.uses_colour:
        return GRAY_INPUT, "a gray image into a block method with colour features"
    return None
