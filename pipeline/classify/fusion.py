"""Patch-wise classifier fusion: Bayesian (§3.2, Eq. 18-19, 26-28), meta-classifier (§3.3, Eq. 20-21), data (§3.4).

All inputs are patch-wise, as in the thesis [1]_ (Eq. 17 has already averaged the pixel posteriors, Eq. 22-23 the pixel
features): per modality an ``(n_patches, k_m)`` array, with NaN rows where the modality has no data for a patch (no
stereo points, say), or ``None`` when the modality is absent altogether.

Missing modalities
------------------
*Bayesian fusion* drops a missing modality out of every product term (its factor is 1) and marks the patch in
:attr:`FusionResult.missing`. Why that is the right marginal: under the conditional independence behind Eq. 18
the joint posterior of a Cartesian cell (x_1, ..., x_n) of Eq. 19 is proportional to prod_j P(x_j | y_j).
When y_m is not observed, P(x_m | nothing) is m's prior, which with the thesis's equal priors (Eq. 5) is the
same constant 1/k_m in every term; constants cancel when the fused row is normalised, so factor 1 gives the
same posteriors. Equivalently, summing the cells over x_m when a fused class holds the term for every class of
m (the m-classes of its terms partition m's space) gives sum_x P(x | y_m) = 1 times the other factors. A
consequence worth knowing: a fused class that groups more Cartesian cells gains mass when the modality that
separated them drops out (with MARS_TABLE and no texture, "mixed" = rock + sand), which is the honest answer --
that modality was the only evidence against it.

*Meta-classifier and data fusion* train one MoG per subset of modalities (every non-empty subset by default,
``subsets="all"``; or only the full set and the subsets that occur in training, ``"observed"``). A patch is
classified by the model of exactly the modalities it has; if that model could not be trained, by the largest
trained model whose modalities it has (logged); if none, its row is NaN and its label UNKNOWN (255).
:meth:`MetaClassifier.model_subsets` tells which model classified each patch.

Bit order of the ``missing`` masks: bit j is the j-th name of ``FusionResult.modalities``, which lists
``color``, ``texture``, ``range`` first in that order (bits 0, 1, 2) and any other modality after them in
alphabetical order.

References
----------
.. [1] Halatci, L. (2006). Vision-based terrain classification and classifier fusion for planetary exploration rovers.
   S.M. thesis, Department of Mechanical Engineering, Massachusetts Institute of Technology. §3.1-3.4, Eq. 5-6, 17-28.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import ClassVar

import numpy as np
from scipy.special import logsumexp
from sklearn.base import BaseEstimator, ClassifierMixin
from sklearn.exceptions import NotFittedError

from pipeline.classes import MODALITIES, UNKNOWN, ClassSet
from pipeline.classify.confidence import DensityReference
from pipeline.classify.mog import MoGClassifier
from pipeline.classify.mog_fast import MixtureEvaluator

log = logging.getLogger(__name__)

_SUM_TOL = 1e-6


def order_modalities(names: Sequence[str] | set[str], *, canonical: Sequence[str] = MODALITIES) -> tuple[str, ...]:
    """``names`` in canonical order (``canonical`` first, in that order, then the rest alphabetically)."""
    names = set(names)
    return tuple(m for m in canonical if m in names) + tuple(sorted(names - set(canonical)))


# --------------------------------------------------------------------------------------------------------------
# Grouping table (Eq. 19 grouped by physical knowledge, Eq. 26-28)


@dataclass(frozen=True)
class GroupingTable:
    """Fused classes as sums of products of modality posteriors (Eq. 19 grouped into physical classes).

    Parameters
    ----------
    classes : tuple of str
        Fused class names; their order is the column order of the fused posteriors.
    terms : tuple
        Per fused class, a tuple of product terms; each term a tuple of ``(modality, modality class name)``
        pairs. The fused (un-normalised) posterior of class k is ``sum_terms prod_pairs P(class | y_modality)``.
    """

    classes: tuple[str, ...]
    terms: tuple[tuple[tuple[tuple[str, str], ...], ...], ...]

    def __post_init__(self) -> None:
        if len(self.classes) != len(self.terms):
            raise ValueError(f"terms: {len(self.terms)} groups for {len(self.classes)} classes")
        if len(set(self.classes)) != len(self.classes):
            raise ValueError(f"classes: duplicate fused class names in {self.classes}")
        for name, group in zip(self.classes, self.terms, strict=True):
            if not group:
                raise ValueError(f"{name}: fused class has no product term")
            for term in group:
                if not term:
                    raise ValueError(f"{name}: empty product term")
                mods = [m for m, _ in term]
                if len(set(mods)) != len(mods):
                    raise ValueError(f"{name}: a term names a modality twice: {mods}")

    @classmethod
    def from_dict(cls, groups: Mapping[str, Sequence[Mapping[str, str]]]) -> GroupingTable:
        """Build from ``{fused class: [{modality: modality class, ...}, ...]}`` (e.g. a TOML table).

        Raises ``ValueError`` naming the bad key.
        """
        if not isinstance(groups, Mapping) or not groups:
            raise ValueError("groups must be a non-empty mapping of fused class -> list of terms")
        classes, terms = [], []
        for name, group in groups.items():
            if not isinstance(name, str):
                raise ValueError(f"groups: fused class name {name!r} is not a string")
            if isinstance(group, Mapping | str) or not isinstance(group, Sequence):
                raise ValueError(f"groups[{name!r}] must be a list of {{modality: class}} tables")
            parsed = []
            for i, term in enumerate(group):
                if not isinstance(term, Mapping) or not term:
                    raise ValueError(f"groups[{name!r}][{i}] must be a non-empty {{modality: class}} table")
                for m, c in term.items():
                    if not isinstance(m, str) or not isinstance(c, str):
                        raise ValueError(f"groups[{name!r}][{i}][{m!r}]: modality and class must be strings")
                parsed.append(tuple(term.items()))
            classes.append(name)
            terms.append(tuple(parsed))
        return cls(tuple(classes), tuple(terms))

    @classmethod
    def same_class_space(cls, class_names: Sequence[str], modalities: Sequence[str]) -> GroupingTable:
        """Eq. 18: every modality classifies into the same classes; fused class = product of the same class."""
        if not class_names or not modalities:
            raise ValueError("class_names and modalities must be non-empty")
        return cls(tuple(class_names), tuple(((tuple((m, c) for m in modalities)),) for c in class_names))

    @cached_property
    def modalities(self) -> tuple[str, ...]:
        """The modalities the table uses, in canonical (bit) order."""
        return order_modalities({m for group in self.terms for term in group for m, _ in term})

    def to_dict(self) -> dict[str, list[dict[str, str]]]:
        """The inverse of :meth:`from_dict`."""
        return {n: [dict(t) for t in g] for n, g in zip(self.classes, self.terms, strict=True)}

    def check(self, modality_classes: Mapping[str, ClassSet | Sequence[str]]) -> dict[str, tuple[str, ...]]:
        """Verify every term names a known modality and class; returns ``{modality: class names}``."""
        names = {m: tuple(c.names if isinstance(c, ClassSet) else c) for m, c in modality_classes.items()}
        for fused, group in zip(self.classes, self.terms, strict=True):
            for i, term in enumerate(group):
                for m, c in term:
                    if m not in names:
                        raise ValueError(
                            f"table[{fused!r}][{i}]: modality {m!r} not in modality_classes ({', '.join(names)})"
                        )
                    if c not in names[m]:
                        raise ValueError(f"table[{fused!r}][{i}][{m!r}]: class {c!r} not among {names[m]}")
        return names


MARS_TABLE = GroupingTable.from_dict(
    {
        # Eq. 26: rock is dark (colour), has pronounced vertical features (range) and is relatively smooth
        "rock": [{"color": "rock", "texture": "smooth", "range": "rock"}],
        # Eq. 27: sand is smooth and low-lying
        "sand": [{"color": "sand", "texture": "smooth", "range": "sand"}],
        # Eq. 28: mixed terrain is very rough at the scale of interest, whatever colour and geometry agree on
        "mixed": [
            {"color": "rock", "texture": "rough", "range": "rock"},
            {"color": "sand", "texture": "rough", "range": "sand"},
        ],
    }
)
"""The MER grouping of Eq. 26-28 (colour and range rock/sand, texture smooth/rough; fused rock/sand/mixed)."""

BEACH_TABLE = GroupingTable.from_dict(
    {
        # Rock: colour and geometry are the evidence. Beach rock is both smooth (weathered outcrop faces) and
        # rough (cracked, partially buried scattered rocks), so texture is marginalised (both texture classes).
        "rock": [
            {"color": "rock", "texture": "smooth", "range": "rock"},
            {"color": "rock", "texture": "rough", "range": "rock"},
        ],
        # Sand: as on Mars (Eq. 27), sand-coloured, smooth and low-lying.
        "sand": [{"color": "sand", "texture": "smooth", "range": "sand"}],
        # Grass: green (the colour classifier is the only one with a grass class) and rough at patch scale
        # (blades); tufts stand tens of cm above the sand and stereo in grass is poor (§4.3), so the range
        # classifier may say either, and both range classes are included.
        "grass": [
            {"color": "grass", "texture": "rough", "range": "sand"},
            {"color": "grass", "texture": "rough", "range": "rock"},
        ],
    }
)
"""A beach grouping (§4.3): colour rock/sand/grass, texture smooth/rough, range rock/sand -> rock/sand/grass."""


# --------------------------------------------------------------------------------------------------------------
# Bayesian fusion


@dataclass(frozen=True)
class FusionResult:
    """Fused patch posteriors.

    Attributes
    ----------
    posteriors : (n, n_fused) float64
        Normalised fused posteriors (rows sum to 1); NaN rows where no modality had data or the evidence is 0.
    labels : (n,) uint8
        argmax of ``posteriors`` (MAP, Eq. 6); UNKNOWN (255) where the row is NaN.
    missing : (n,) uint8
        Bitmask of the modalities that dropped out for the patch; bit j is ``modalities[j]``.
    evidence : (n,) float64
        The un-normalised total sum_k prod(...) over the table's terms (0..1). Small when the modalities
        disagree (their product mass falls on cells the table does not assign). Comparable only between
        patches with the same ``missing`` mask (a dropped factor is 1); NaN where no modality had data.
    modalities : tuple of str
        Bit order of ``missing``.
    classes : tuple of str
        Column order of ``posteriors``.
    """

    posteriors: np.ndarray
    labels: np.ndarray
    missing: np.ndarray
    evidence: np.ndarray
    modalities: tuple[str, ...]
    classes: tuple[str, ...]


def finite_rows(A: np.ndarray) -> np.ndarray:
    """(n,) bool: whether each row of a float (n, k) array is all finite.

    The row sums' ``isfinite``, as k - 1 adds of whole columns (NumPy's reduction over a short last axis runs a loop
    per row, ~3x slower on a frame's patches); rows whose sum is infinite are looked at element by element, so
    that a row of finite values whose sum overflows still counts as finite.
    """
    return _sums_and_finite(A)[1]


def _sums_and_finite(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The (n,) row sums of a float (n, k) array and :func:`finite_rows`."""
    n, k = A.shape
    if k == 0:
        return np.zeros(n), np.ones(n, dtype=bool)
    total = A[:, 0].copy()
    with np.errstate(over="ignore", invalid="ignore"):
        for j in range(1, k):
            total += A[:, j]
    ok = np.isfinite(total)
    if not ok.all():
        # a NaN sum has a NaN or both infinities among its terms (a sum of finite values that overflows stays one
        # infinity); an infinite one may be finite values that overflow
        overflow = np.flatnonzero(np.isinf(total))
        if overflow.size:
            ok[overflow] = np.isfinite(A[overflow]).all(axis=1)
    return total, ok


@dataclass(frozen=True, eq=False)
class CheckedPosteriors:
    """One modality's patch posteriors, validated once (:func:`check_posteriors`).

    Every fusion function and model that takes patch posteriors also takes this in their place and then only checks
    its shape: a frame's posteriors are validated once for all the fusion methods, not once per method.

    Attributes
    ----------
    values : (n, k) float64
        The posteriors; rows that are not all finite are patches without data.
    available : (n,) bool
        The rows that are all finite.
    """

    values: np.ndarray
    available: np.ndarray


def check_posteriors(name: str, P: np.ndarray | CheckedPosteriors, k: int | None = None) -> CheckedPosteriors:
    """Validate one modality's (n, k) patch posteriors: rows non-negative and summing to 1 (within 1e-6), or not all
    finite (no data). ``k`` None: any number of columns. Raises ``ValueError`` naming ``posteriors[name]``."""
    if isinstance(P, CheckedPosteriors):
        _check_shape(name, P.values, k)
        return P
    P = np.asarray(P, dtype=np.float64)
    _check_shape(name, P, k)
    total, ok = _sums_and_finite(P)
    off = np.abs(total - 1.0) > _SUM_TOL  # NaN rows compare false; rows of an inf value are not ``ok``
    negative = (P < 0).any() and (P[ok] < 0).any()  # NaN compares false; -inf only in rows that are not ``ok``
    if negative or (off & ok).any():
        raise ValueError(f"posteriors[{name!r}]: rows must be non-negative and sum to 1 (or be NaN)")
    return CheckedPosteriors(P, ok)


def _check_shape(name: str, P: np.ndarray, k: int | None) -> None:
    if P.ndim != 2 or (k is not None and P.shape[1] != k):
        want = f"(n, {k})" if k is not None else "(n, k)"
        raise ValueError(f"posteriors[{name!r}] must be {want}, got shape {P.shape}")


def _check_posteriors(name: str, P: np.ndarray | CheckedPosteriors, k: int | None) -> tuple[np.ndarray, np.ndarray]:
    """Validate one modality's patch posteriors; returns (float64 array, (n,) available mask)."""
    checked = check_posteriors(name, P, k)
    return checked.values, checked.available


def _available(P: np.ndarray | CheckedPosteriors) -> np.ndarray:
    if isinstance(P, CheckedPosteriors):
        return P.available
    P = np.asarray(P)
    return finite_rows(P) if P.ndim == 2 and P.dtype.kind == "f" else np.isfinite(P).all(axis=1)


def missing_modalities(
    posteriors: Mapping[str, np.ndarray | CheckedPosteriors | None], modalities: Sequence[str], n: int
) -> np.ndarray:
    """The (n,) uint8 bitmask of the fused outputs: bit i set where ``modalities[i]`` has no posterior for the patch
    (absent, or a row that is not all finite), as :func:`bayes_fuse` reports it, without fusing."""
    available = {m: _available(posteriors[m]) for m in modalities if posteriors.get(m) is not None}
    return _missing_bits(modalities, available, n)


def _missing_bits(modalities: Sequence[str], available: Mapping[str, np.ndarray], n: int) -> np.ndarray:
    missing = np.zeros(n, dtype=np.uint8)
    for bit, m in enumerate(modalities):
        if m in available:
            missing |= ~available[m] * np.uint8(1 << bit)
        else:
            missing |= np.uint8(1 << bit)
    return missing


def bayes_fuse(
    posteriors: Mapping[str, np.ndarray | CheckedPosteriors | None],
    table: GroupingTable,
    modality_classes: Mapping[str, ClassSet | Sequence[str]],
    *,
    n_patches: int | None = None,
) -> FusionResult:
    """Bayesian classifier fusion of patch posteriors (Eq. 18-19, grouped as Eq. 26-28).

    Parameters
    ----------
    posteriors : dict of str -> (n, k_m) array, CheckedPosteriors or None
        Per modality, patch posteriors P(x | y_m) in the order of ``modality_classes[m]``; NaN rows where the
        modality has no data for the patch; None (or no key) where it is absent. Arrays are validated here
        (:func:`check_posteriors`), :class:`CheckedPosteriors` only for their shape.
    table : GroupingTable
        The fused classes as sums of products.
    modality_classes : dict of str -> ClassSet or tuple of str
        Class names (column order) of every modality the table uses.
    n_patches : int, optional
        n, needed only when every modality is absent.

    Returns
    -------
    FusionResult
        A missing modality's factor is 1 in every term (module docstring); the patch's bit is set in ``missing``.

    Examples
    --------
    Two modalities in one class space (Eq. 18): P(rock) = 0.8 * 0.6 / (0.8 * 0.6 + 0.2 * 0.4) = 0.48 / 0.56 = 6/7.
    The second patch has no range data, so range drops out (bit 1 of ``missing``) and colour alone decides (its
    evidence is colour's row sum, 1):

    >>> import numpy as np
    >>> table = GroupingTable.same_class_space(("rock", "sand"), ("color", "range"))
    >>> classes = {"color": ("rock", "sand"), "range": ("rock", "sand")}
    >>> fused = bayes_fuse({"color": np.array([[0.8, 0.2], [0.8, 0.2]]),
    ...                     "range": np.array([[0.6, 0.4], [np.nan, np.nan]])}, table, classes)
    >>> print(np.round(fused.posteriors, 4))
    [[0.8571 0.1429]
     [0.8    0.2   ]]
    >>> print(fused.labels, fused.missing, np.round(fused.evidence, 2))
    [0 0] [0 2] [0.56 1.  ]
    """
    names = table.check(modality_classes)
    mods = table.modalities
    unknown = set(posteriors) - set(mods)
    if unknown:
        raise ValueError(f"posteriors: modalities {sorted(unknown)} are not used by the table ({', '.join(mods)})")
    arrays: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for m in mods:
        if posteriors.get(m) is not None:
            arrays[m] = _check_posteriors(m, posteriors[m], len(names[m]))
    sizes = {a.shape[0] for a, _ in arrays.values()}
    if n_patches is not None:
        sizes.add(int(n_patches))
    if len(sizes) != 1:
        raise ValueError(
            f"posteriors: modalities disagree on the number of patches ({sorted(sizes)}) "
            "or all are absent and n_patches is not given"
        )
    n = sizes.pop()
    missing = _missing_bits(mods, {m: ok for m, (_, ok) in arrays.items()}, n)
    # per modality its posteriors' columns, contiguous (k_m, n); a missing modality drops out of the product (1)
    factors = {}
    for m, (P, ok) in arrays.items():
        columns = P.T.copy()  # a copy even where P.T is contiguous (n = 1): the caller's rows stay
        if not ok.all():
            columns[:, ~ok] = 1.0
        factors[m] = columns
    fused = np.zeros((len(table.classes), n))  # (n_fused, n): whole rows per product term
    for k, group in enumerate(table.terms):
        for t, term in enumerate(group):
            columns = [factors[m][names[m].index(c)] for m, c in term if m in factors]
            # 1 * a * b ... as a * b ...: the same values, two passes fewer; the first term is the class's row
            prod = fused[k] if t == 0 else np.empty(n)
            if not columns:
                prod[:] = 1.0
            elif len(columns) == 1:
                prod[:] = columns[0]
            else:
                np.multiply(columns[0], columns[1], out=prod)
                for col in columns[2:]:
                    prod *= col
            if t:
                fused[k] += prod
    evidence = fused[0].copy()
    for row in fused[1:]:
        evidence += row
    all_missing = missing == (1 << len(mods)) - 1
    valid = ~all_missing & (evidence > 0)
    n_conflict = int((~all_missing & ~valid).sum())
    if n_conflict:
        log.warning("bayes_fuse: %d patches have zero evidence (modalities contradict); labelled unknown", n_conflict)
    with np.errstate(divide="ignore", invalid="ignore"):
        fused /= evidence
    out = np.ascontiguousarray(fused.T)
    labels = np.full(n, UNKNOWN, dtype=np.uint8)
    if valid.all():
        labels[:] = np.argmax(out, axis=1)
    else:
        out[~valid] = np.nan
        labels[valid] = np.argmax(out[valid], axis=1).astype(np.uint8)
    evidence = np.where(all_missing, np.nan, evidence)
    return FusionResult(out, labels, missing, evidence, mods, table.classes)


# --------------------------------------------------------------------------------------------------------------
# Meta-classifier and data fusion: one MoG per subset of modalities


class _SubsetFusion(ClassifierMixin, BaseEstimator):
    """One MoG classifier per subset of modalities; each patch is classified by the model of its subset."""

    _ORDER: ClassVar[tuple[str, ...]] = MODALITIES

    def __init__(
        self,
        n_components: int = 3,
        *,
        subsets: str = "all",
        min_samples: int = 10,
        max_iter: int = 20,
        rel_tol: float = 0.01,
        reg_covar: float = 1e-6,
        max_reference: int = 5000,
        random_state: int | None = 0,
    ) -> None:
        self.n_components = n_components
        self.subsets = subsets
        self.min_samples = min_samples
        self.max_iter = max_iter
        self.rel_tol = rel_tol
        self.reg_covar = reg_covar
        self.max_reference = max_reference
        self.random_state = random_state

    # ---- per-subclass feature construction
    def _check_block(self, name: str, A: np.ndarray, width: int | None) -> tuple[np.ndarray, np.ndarray]:
        """Validate one modality's (n, width) array; returns (float64 array, (n,) available mask)."""
        raise NotImplementedError

    def _block_features(self, name: str, A: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    # ---- shared machinery
    def _blocks(
        self, inputs: Mapping[str, np.ndarray | None], *, fitting: bool
    ) -> tuple[int, dict[str, np.ndarray], np.ndarray]:
        """(n, {modality: checked (n, d_m) block}, (n, n_modalities) bool available mask)."""
        n, blocks, avail = self._checked(inputs, fitting=fitting)
        mask = np.zeros((n, len(self.modalities_)), dtype=bool)
        for j, m in enumerate(self.modalities_):
            if m in avail:
                mask[:, j] = avail[m]
        return n, blocks, mask

    def _checked(
        self, inputs: Mapping[str, np.ndarray | None], *, fitting: bool
    ) -> tuple[int, dict[str, np.ndarray], dict[str, np.ndarray]]:
        """(n, {modality: checked (n, d_m) block}, {modality: (n,) bool available}) of the modalities given."""
        if not isinstance(inputs, Mapping):
            raise ValueError("inputs must be a dict of modality -> (n, d) array or None")
        present = {m: a for m, a in inputs.items() if a is not None}
        if fitting:
            if not present:
                raise ValueError("inputs: no modality given")
            self.modalities_ = order_modalities(present, canonical=self._ORDER)
        else:
            if not hasattr(self, "models_"):
                raise NotFittedError(f"{type(self).__name__} is not fitted; call fit(inputs, y) first")
            extra = set(present) - set(self.modalities_)
            if extra:
                raise ValueError(
                    f"inputs: modalities {sorted(extra)} were not in training ({', '.join(self.modalities_)})"
                )
        blocks, avail, sizes = {}, {}, set()
        for m in self.modalities_:
            if m in present:
                width = None if fitting else self.block_widths_[m]
                A, ok = self._check_block(m, present[m], width)
                blocks[m], avail[m] = A, ok
                sizes.add(A.shape[0])
        if len(sizes) != 1:
            raise ValueError(f"inputs: modalities disagree on the number of patches ({sorted(sizes)})")
        return sizes.pop(), blocks, avail

    def _features(self, blocks: dict[str, np.ndarray], subset: tuple[str, ...], rows: np.ndarray) -> np.ndarray:
        return np.concatenate([self._block_features(m, blocks[m][rows]) for m in subset], axis=1)

    def fit(self, inputs: Mapping[str, np.ndarray | None], y: np.ndarray) -> _SubsetFusion:
        """Fit one MoG per subset of modalities.

        Parameters
        ----------
        inputs : dict of str -> (n, d_m) array or None
            Per modality the patch arrays (NaN rows where the modality has no data).
        y : (n,) integer array
            Patch class ids 0..254; UNKNOWN (255) patches are ignored.
        """
        if self.subsets not in ("all", "observed"):
            raise ValueError(f"subsets must be 'all' or 'observed', got {self.subsets!r}")
        n, blocks, mask = self._blocks(inputs, fitting=True)
        self.block_widths_ = {m: A.shape[1] for m, A in blocks.items()}
        y = np.asarray(y)
        if y.shape != (n,) or not np.issubdtype(y.dtype, np.integer):
            raise ValueError(f"y must be an integer array of shape ({n},), got {y.dtype} {y.shape}")
        keep = y != UNKNOWN
        self.classes_ = np.unique(y[keep])
        if len(self.classes_) < 2 or self.classes_.min() < 0 or self.classes_.max() >= UNKNOWN:
            raise ValueError(f"y must hold at least 2 class ids in 0..254, got {self.classes_.tolist()}")
        M = len(self.modalities_)
        full = (1 << M) - 1
        codes = mask @ (1 << np.arange(M))
        if self.subsets == "all":
            wanted = set(range(1, full + 1))
        else:
            wanted = {int(c) for c in np.unique(codes[keep]) if c} | {full}
        rng = np.random.default_rng(self.random_state)
        for cache in ("_prepared_cache", "_routing_cache"):  # of a previous fit
            self.__dict__.pop(cache, None)
        self.models_: dict[tuple[str, ...], MoGClassifier] = {}
        self.reference_log_density_: dict[tuple[str, ...], np.ndarray] = {}
        for code in sorted(wanted, key=lambda c: (-bin(c).count("1"), c)):
            subset = self._subset(code)
            rows = keep & ((codes & code) == code)
            labels = y[rows]
            if rows.sum() < self.min_samples or len(np.unique(labels)) < 2:
                log.info(
                    "%s: subset %s not trained (%d patches, classes %s)",
                    type(self).__name__,
                    subset,
                    rows.sum(),
                    np.unique(labels).tolist(),
                )
                continue
            X = self._features(blocks, subset, rows)
            clf = MoGClassifier(
                self.n_components,
                max_iter=self.max_iter,
                rel_tol=self.rel_tol,
                reg_covar=self.reg_covar,
                random_state=self.random_state,
            ).fit(X, labels)
            self.models_[subset] = clf
            ref = clf.log_density(X)
            if len(ref) > self.max_reference:
                ref = rng.choice(ref, self.max_reference, replace=False)
            self.reference_log_density_[subset] = np.sort(ref)
        if not self.models_:
            raise ValueError("inputs: no subset of modalities had enough labelled patches of 2 classes")
        if self._subset(full) not in self.models_:
            log.warning("%s: no model for the full set %s", type(self).__name__, self.modalities_)
        return self

    def _subset(self, code: int) -> tuple[str, ...]:
        return tuple(m for j, m in enumerate(self.modalities_) if code >> j & 1)

    def _routing(self) -> tuple[dict[int, tuple[str, ...]], np.ndarray]:
        """{bitmask: subset} of the trained models, and per bitmask of available modalities (2^M,) the bitmask of
        the model that classifies such a patch (0 = none): the subset itself if trained, else the largest trained one
        inside it. Made once per fit (the models' keys are checked on every call)."""
        if not hasattr(self, "models_"):
            raise NotFittedError(f"{type(self).__name__} is not fitted; call fit(inputs, y) first")
        key = (self.modalities_, tuple(self.models_))
        cached = self.__dict__.get("_routing_cache")
        if cached is None or cached[0] != key:
            M = len(self.modalities_)
            trained = {sum(1 << self.modalities_.index(m) for m in s): s for s in self.models_}
            choice = np.zeros(1 << M, dtype=np.intp)
            for code in range(1, 1 << M):  # a loop over subsets (<= 2^M), not patches
                usable = [c for c in trained if (c & code) == c]
                if usable:
                    choice[code] = max(usable, key=lambda c: (bin(c).count("1"), -c))
            cached = self.__dict__["_routing_cache"] = (key, trained, choice)
        return cached[1], cached[2]

    def _codes(self, avail: Mapping[str, np.ndarray], n: int) -> np.ndarray:
        """(n,) bitmask of the available modalities of each patch (bit j = ``modalities_[j]``)."""
        codes = np.zeros(n, dtype=np.intp)
        for j, m in enumerate(self.modalities_):
            if m in avail:
                codes += avail[m] * (1 << j)
        return codes

    def _route(self, mask: np.ndarray) -> tuple[np.ndarray, dict[int, tuple[str, ...]]]:
        """Per patch, the bitmask of the model that classifies it (0 = none) and {bitmask: subset}."""
        trained, choice = self._routing()
        codes = mask @ (1 << np.arange(len(self.modalities_)))
        route = choice[codes]
        fallback = (route != codes) & (route != 0)
        if fallback.any():
            log.info(
                "%s: %d patches use a smaller model than their modalities", type(self).__name__, int(fallback.sum())
            )
        return route, trained

    def _groups(self, codes: np.ndarray) -> Iterator[tuple[np.ndarray, tuple[str, ...]]]:
        """(row indices, subset) of every trained model that classifies some patch, from :meth:`_codes`: as
        :meth:`_route`, from the counts of the few bitmasks that occur rather than a pass per model."""
        trained, choice = self._routing()
        counts = np.bincount(codes, minlength=len(choice))
        used = np.flatnonzero(counts)
        n_fallback = sum(int(counts[c]) for c in used if choice[c] not in (0, c))
        if n_fallback:
            log.info("%s: %d patches use a smaller model than their modalities", type(self).__name__, n_fallback)
        route = choice[codes] if n_fallback else codes  # without fallbacks a patch's model is its own bitmask
        models = {int(choice[c]) for c in used} - {0}
        for code, subset in trained.items():
            if code in models:
                yield np.flatnonzero(route == code), subset

    def _prepared(self, subset: tuple[str, ...]) -> _SubsetModel:
        """The subset model's float64 one-GEMM evaluator (same values as the classifier, without scikit-learn's
        per-call validation and per-component loop: ~5x less time per frame of ~2,000 patches), its classes' columns
        and its sorted training densities; made once per fit (and again if the model or reference is replaced)."""
        cache = self.__dict__.setdefault("_prepared_cache", {})
        clf, reference = self.models_[subset], self.reference_log_density_[subset]
        got = cache.get(subset)
        if got is None or got.classifier is not clf or got.reference is not reference:
            columns = np.searchsorted(self.classes_, clf.classes_)
            got = cache[subset] = _SubsetModel(
                classifier=clf,
                evaluator=MixtureEvaluator(clf, dtype=np.float64),
                columns=None if len(columns) == len(self.classes_) else columns,
                reference=reference,
                ranks=DensityReference(reference),
            )
        return got

    def _evaluator(self, subset: tuple[str, ...]) -> MixtureEvaluator:
        """The subset model's float64 evaluator (:meth:`_prepared`)."""
        return self._prepared(subset).evaluator

    def _per_model(self, inputs: Mapping[str, np.ndarray | None]):
        n, blocks, avail = self._checked(inputs, fitting=False)
        return self._per_model_of(blocks, self._codes(avail, n))

    def _per_model_of(
        self, blocks: dict[str, np.ndarray], codes: np.ndarray
    ) -> Iterator[tuple[np.ndarray, tuple[str, ...], _SubsetModel, np.ndarray]]:
        """(row indices, subset, prepared model, fused features) of every trained subset model that classifies some
        patch. The fused features of every modality given are made once, each model's rows and columns taken."""
        parts, columns, width = [], {}, 0
        for m in self.modalities_:
            if m in blocks:
                part = self._block_features(m, blocks[m])
                parts.append(part)
                columns[m] = range(width, width + part.shape[1])
                width += part.shape[1]
        features = None
        for rows, subset in self._groups(codes):
            if features is None:
                features = np.concatenate(parts, axis=1) if len(parts) > 1 else np.asarray(parts[0])
            X = features.take(rows, axis=0)
            if len(subset) < len(columns):
                X = X.take([j for m in subset for j in columns[m]], axis=1)
            yield rows, subset, self._prepared(subset), X

    def model_subsets(self, inputs: Mapping[str, np.ndarray | None]) -> np.ndarray:
        """(n,) uint8 bitmask (bit j = ``modalities_[j]``) of the modalities of the model used; 0 = none."""
        _, _, mask = self._blocks(inputs, fitting=False)
        return self._route(mask)[0].astype(np.uint8)

    def class_log_likelihood(self, inputs: Mapping[str, np.ndarray | None]) -> np.ndarray:
        """ln f(y | x_i) of each patch under its subset's model (Eq. 1). (n, n_classes) float64; NaN rows where
        no model applies; -inf for a class the subset's model never saw."""
        n, blocks, avail = self._checked(inputs, fitting=False)
        out = np.full((n, len(self.classes_)), np.nan)
        for rows, _, model, X in self._per_model_of(blocks, self._codes(avail, n)):
            ll = np.full((len(rows), len(self.classes_)), -np.inf)
            ll[:, np.searchsorted(self.classes_, model.classifier.classes_)] = model.evaluator.class_log_likelihood(X)
            out[rows] = ll
        return out

    def predict_proba(self, inputs: Mapping[str, np.ndarray | None]) -> np.ndarray:
        """Posteriors with equal priors (Eq. 5), (n, n_classes) float64, rows sum to 1; NaN rows where no model."""
        ll = self.class_log_likelihood(inputs)
        ok = np.isfinite(ll).any(axis=1)
        out = np.full_like(ll, np.nan)
        out[ok] = np.exp(ll[ok] - logsumexp(ll[ok], axis=1, keepdims=True))
        return out

    def predict(self, inputs: Mapping[str, np.ndarray | None]) -> np.ndarray:
        """ML labels (Eq. 4), (n,) uint8 class ids; UNKNOWN (255) where no model applies."""
        P = self.predict_proba(inputs)
        ok = ~np.isnan(P).any(axis=1)
        labels = np.full(len(P), UNKNOWN, dtype=np.uint8)
        labels[ok] = self.classes_[np.argmax(P[ok], axis=1)].astype(np.uint8)
        return labels

    def log_density(self, inputs: Mapping[str, np.ndarray | None]) -> np.ndarray:
        """ln f(y) of the fused feature under its subset's model, equal priors (P(y_t) of Eq. 34). (n,) float64.

        Densities of different subsets have different dimensions and are not comparable: use
        :meth:`confidence` for a calibrated value.
        """
        ll = self.class_log_likelihood(inputs)
        out = np.full(len(ll), np.nan)
        ok = np.isfinite(ll).any(axis=1)
        out[ok] = logsumexp(ll[ok], axis=1) - np.log(len(self.classes_))
        return out

    def predict_proba_and_confidence(self, inputs: Mapping[str, np.ndarray | None]) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`predict_proba` and :meth:`confidence` from one evaluation of each subset's model (what a stream's
        fuse stage publishes): (n, n_classes) and (n,) float64, NaN rows where no model applies."""
        n, blocks, avail = self._checked(inputs, fitting=False)
        post, conf = np.full((n, len(self.classes_)), np.nan), np.full(n, np.nan)
        for rows, _, model, X in self._per_model_of(blocks, self._codes(avail, n)):
            p, log_density = model.evaluator.posteriors_and_log_density(X)
            if model.columns is not None:  # a class the subset's model never saw: posterior 0
                p, full = np.zeros((len(p), len(self.classes_))), p
                p[:, model.columns] = full
            post[rows] = p
            conf[rows] = model.ranks.confidence(log_density)
        return post, conf

    def confidence(self, inputs: Mapping[str, np.ndarray | None]) -> np.ndarray:
        """Calibrated P(y_t) in [0, 1]: the rank of ln f(y) among the training densities of the same model
        (:func:`pipeline.classify.confidence.density_confidence`). (n,) float64, NaN where no model applies."""
        n, blocks, avail = self._checked(inputs, fitting=False)
        out = np.full(n, np.nan)
        for rows, _, model, X in self._per_model_of(blocks, self._codes(avail, n)):
            out[rows] = model.ranks.confidence(model.evaluator.log_density(X))
        return out


@dataclass(frozen=True, eq=False)
class _SubsetModel:
    """What predicting with one trained subset model takes (:meth:`_SubsetFusion._prepared`)."""

    classifier: MoGClassifier
    evaluator: MixtureEvaluator
    columns: np.ndarray | None
    """The model's classes' columns among the fusion's ``classes_``; None when it has them all."""
    reference: np.ndarray
    """The ``reference_log_density_`` entry ``ranks`` was made from."""
    ranks: DensityReference


class MetaClassifier(_SubsetFusion):
    """Meta-classifier fusion (§3.3): a MoG classifier on the concatenated low-level posteriors (Eq. 20-21).

    The fusion feature of a patch is, for each modality present (order color, texture, range, then others),
    the first k_m - 1 posterior columns (the last is 1 minus their sum). One model per subset of modalities
    (module docstring).

    Parameters
    ----------
    n_components : int
        Gaussian modes per class (Eq. 1).
    subsets : {"all", "observed"}
        Train every non-empty subset of modalities, or the full set and the subsets occurring in training.
    min_samples : int
        Fewest labelled patches a subset model is trained on.
    max_iter, rel_tol, reg_covar, random_state
        Passed to :class:`~pipeline.classify.mog.MoGClassifier`.
    max_reference : int
        Training log densities kept per model for :meth:`confidence`.

    Attributes
    ----------
    modalities_ : tuple of str
    classes_ : (n_classes,) array of class ids
    block_widths_ : dict of str -> int
        k_m, the posterior columns of each modality
    models_ : dict of tuple of str -> MoGClassifier
    reference_log_density_ : dict of tuple of str -> sorted (r,) array
    """

    def _check_block(self, name: str, A: np.ndarray, width: int | None) -> tuple[np.ndarray, np.ndarray]:
        P, ok = _check_posteriors(name, A, width)
        if P.shape[1] < 2:
            raise ValueError(f"posteriors[{name!r}] needs at least 2 classes, got {P.shape[1]}")
        return P, ok

    def _block_features(self, name: str, A: np.ndarray) -> np.ndarray:
        return A[:, :-1]

    def fit(self, inputs: Mapping[str, np.ndarray | None], y: np.ndarray) -> MetaClassifier:
        """Fit on patch posteriors ``{modality: (n, k_m) or None}`` and patch class ids ``y`` (n,)."""
        return super().fit(inputs, y)


class DataFusionClassifier(_SubsetFusion):
    """Data fusion (§3.4, Eq. 22-24): one MoG classifier on the patch-mean feature [α β ẑ R̄ Ḡ B̄ H̄ D̄ V̄].

    The caller passes per modality the patch feature arrays: ``range`` (n, 3) = [α β ẑ] (Eq. 13), ``color``
    (n, C) = mean colour (Eq. 22-23; C = 3 for RGB, any channel count), ``texture`` (n, 3) = mean HDV; NaN rows
    where the modality has no data. Features are concatenated in the order range, color, texture (Eq. 24),
    others after. Parameters and attributes as :class:`MetaClassifier` (``block_widths_`` holds d_m).
    """

    _ORDER: ClassVar[tuple[str, ...]] = ("range", "color", "texture")

    def _check_block(self, name: str, A: np.ndarray, width: int | None) -> tuple[np.ndarray, np.ndarray]:
        A = np.asarray(A, dtype=np.float64)
        if A.ndim == 1:
            A = A[:, None]
        if A.ndim != 2 or (width is not None and A.shape[1] != width):
            raise ValueError(f"inputs[{name!r}] must be (n, {width or 'd'}), got shape {A.shape}")
        return A, finite_rows(A)

    def _block_features(self, name: str, A: np.ndarray) -> np.ndarray:
        return A

    def fit(self, inputs: Mapping[str, np.ndarray | None], y: np.ndarray) -> DataFusionClassifier:
        """Fit on patch features ``{modality: (n, d_m) or None}`` and patch class ids ``y`` (n,)."""
        return super().fit(inputs, y)
