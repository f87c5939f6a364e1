"""``pipeline.toml``: one configuration file for every service, as frozen dataclasses; unknown keys are refused."""

from __future__ import annotations

import math
import tomllib
from dataclasses import MISSING, dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any

from pipeline.classes import FUSION_METHODS, MAP_METHODS, MAP_STREAMS
from schemas.topics import WHEELS
from services.errors import ConfigError
from services.runtime.paths import REPO_ROOT


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return (_is_int(value) or isinstance(value, float)) and math.isfinite(value)


def _at_least(key: str, value: Any, low: float) -> None:
    if not _is_number(value) or value < low:
        raise ConfigError(f"{key}: must be a number >= {low}, got {value!r}")


def _check_type(key: str, value: Any, default: Any) -> Any:
    """``value`` for a field whose default is ``default``, refused (naming ``key``) when of another type."""
    if isinstance(default, bool):
        ok = isinstance(value, bool)
        want = "true or false"
    elif isinstance(default, int):
        ok = _is_int(value)
        want = "an integer"
    elif isinstance(default, float):
        ok = _is_number(value)
        want = "a finite number"
        value = float(value) if ok else value
    elif isinstance(default, str | Path):
        ok = isinstance(value, str) and value != ""
        want = "a non-empty string"
    elif isinstance(default, tuple):
        ok = isinstance(value, list | tuple)
        want = "an array"
    elif isinstance(default, dict):
        ok = isinstance(value, dict)
        want = "a table"
    else:
        return value
    if not ok:
        raise ConfigError(f"{key}: expected {want}, got {value!r}")
    return value


@dataclass(frozen=True)
class FeaturesSection:
    """``[features]``: stereo pairing tolerance (left/right stamps), how many frames an incomplete one waits, mono
    mode (no right camera: image blocks, no range), whether a frame waits for its pose (odometry or ``/tf``) and
    ``tf_static``, the pose's interpolation and extrapolation limits, and how long (wall clock, input idle) a frame
    may wait before it is given up with the reason."""

    sync_tolerance_ms: float = 5.0
    max_pending: int = 128
    mono: bool = False
    require_pose: bool = True
    max_pose_gap_ms: float = 1000.0
    max_extrapolation_ms: float = 100.0
    max_wait_s: float = 2.0

    def __post_init__(self) -> None:
        _at_least("features.sync_tolerance_ms", self.sync_tolerance_ms, 0)
        _at_least("features.max_pending", self.max_pending, 1)
        _at_least("features.max_pose_gap_ms", self.max_pose_gap_ms, 1e-3)
        _at_least("features.max_extrapolation_ms", self.max_extrapolation_ms, 0)
        _at_least("features.max_wait_s", self.max_wait_s, 1e-3)


@dataclass(frozen=True)
class ClassifySection:
    """``[classify]``: evaluate color and texture on every ``pixel_stride``-th pixel in each direction, and which
    classifiers run.

    ``pixel_stride``, measured on 11 test frames of the bundled traverse: stride 2 cuts color + texture time 3.3x
    for −0.9 points of Bayesian-fusion accuracy (84.9 → 84.0 %), stride 3 5x for −1.2 points. Default 1: the
    thesis's full evaluation.

    ``method``: ``auto`` runs every classifier the bundle holds, its learned block classifier (``terrain train
    --block``) too, as the ``block`` modality fused beside color, texture and range; ``thesis`` runs only the
    thesis's three; a block method's name (``lr_ctx``) runs that one and refuses a bundle holding another or none.
    To map the block classifier's classes in place of a fusion, set ``[map] stream = "block"``.
    """

    pixel_stride: int = 1
    method: str = "auto"

    def __post_init__(self) -> None:
        _at_least("classify.pixel_stride", self.pixel_stride, 1)
        if not isinstance(self.method, str) or not self.method:
            raise ConfigError(f"classify.method: expected auto, thesis or a block method's name, got {self.method!r}")


@dataclass(frozen=True)
class FuseSection:
    """``[fuse]``: the fusion methods the fuse service runs."""

    methods: tuple[str, ...] = FUSION_METHODS

    def __post_init__(self) -> None:
        if not self.methods:
            raise ConfigError(f"fuse.methods: give at least one of {', '.join(FUSION_METHODS)}")
        for m in self.methods:
            if m not in FUSION_METHODS:
                raise ConfigError(f"fuse.methods: unknown method {m!r} ({', '.join(FUSION_METHODS)})")
        if len(set(self.methods)) != len(self.methods):
            raise ConfigError(f"fuse.methods: a method is listed twice in {list(self.methods)}")


@dataclass(frozen=True)
class MapSection:
    """``[map]``: the stream the map integrates (a fusion method, or ``block``: the block classifier's own classes),
    window, occupancy method and the class → cost table."""

    stream: str = "bayes"
    occupancy_method: str = "confidence"
    window_cells: tuple[int, int] = (512, 512)
    cost: dict = field(default_factory=lambda: {"rock": 100, "sand": 10, "grass": 40, "mixed": 60})
    publish_every: int = 1

    def __post_init__(self) -> None:
        if self.stream not in MAP_STREAMS:
            raise ConfigError(f"map.stream: unknown stream {self.stream!r} ({', '.join(MAP_STREAMS)})")
        if self.occupancy_method not in MAP_METHODS:
            raise ConfigError(
                f"map.occupancy_method: unknown method {self.occupancy_method!r} ({', '.join(MAP_METHODS)})"
            )
        cells = self.window_cells
        if len(cells) != 2 or not all(_is_int(c) and c >= 1 for c in cells):
            raise ConfigError(f"map.window_cells: expected two positive integers [nx, ny], got {list(cells)}")
        for name, cost in self.cost.items():
            if not _is_number(cost) or not 0 <= cost <= 100:
                raise ConfigError(f"map.cost.{name}: a cost must be a number in 0..100, got {cost!r}")
        _at_least("map.publish_every", self.publish_every, 1)


@dataclass(frozen=True)
class ReplaySection:
    """``[replay]``: lockstep re-send timeout, frames in flight (1 = strict lockstep), and re-sends of one frame before
    it is given up (listed with why; 0 = never re-sent)."""

    lockstep_timeout_s: float = 10.0
    window: int = 1
    max_resends: int = 3

    def __post_init__(self) -> None:
        if not self.lockstep_timeout_s > 0:
            raise ConfigError(f"replay.lockstep_timeout_s: must be > 0, got {self.lockstep_timeout_s!r}")
        _at_least("replay.window", self.window, 1)
        _at_least("replay.max_resends", self.max_resends, 0)


@dataclass(frozen=True)
class LearnSection:
    """``[learn]``: the near-to-far learner (thesis §5.2; ``terrain service learn`` and ``classify --modality
    learned``).

    Attributes
    ----------
    enabled : bool
        Whether ``terrain demo``/``up``/``regress`` run the learner beside the classifiers (it needs wheel signals
        in the stream and a class set the wheels' classifier knows: the beach's).
    period_s : float
        Seconds of stream time between model updates (> 0; 1 = 1 Hz).
    steps : int
        Gradient steps of an update (warm-started from the previous version).
    max_cells : int
        Ground cells whose camera features are remembered (the oldest seen are forgotten first).
    min_speed : float
        A wheel's window slower than this (m/s) labels nothing (a standing wheel feels no terrain).
    max_wait_s : float
        How long (wall time) a frame waits for every wheel's signals to pass its stamp before it is taken in with
        what came (counted ``late.wheels`` on diagnostics).
    proprio_seconds, proprio_seed : float, int
        The synthetic drive the wheels' vibration classifier is trained on at start (seconds, seed).
    wheels : table of name -> [x, y]
        Wheel contact points in base_link (m), by the names of their ``wheels/<name>/imu`` topics.
    """

    enabled: bool = True
    period_s: float = 1.0
    steps: int = 200
    max_cells: int = 50_000
    min_speed: float = 0.02
    max_wait_s: float = 2.0
    proprio_seconds: float = 1200.0
    proprio_seed: int = 100
    wheels: dict = field(default_factory=lambda: {"front_left": [0.3, 0.25], "front_right": [0.3, -0.25],
                                                  "rear_left": [-0.3, 0.25], "rear_right": [-0.3, -0.25]})

    def __post_init__(self) -> None:
        if not _is_number(self.period_s) or not self.period_s > 0:
            raise ConfigError(f"learn.period_s: must be a number > 0, got {self.period_s!r}")
        _at_least("learn.steps", self.steps, 1)
        _at_least("learn.max_cells", self.max_cells, 1)
        _at_least("learn.min_speed", self.min_speed, 0)
        _at_least("learn.max_wait_s", self.max_wait_s, 0)
        _at_least("learn.proprio_seconds", self.proprio_seconds, 60)
        if not self.wheels:
            raise ConfigError("learn.wheels: give at least one wheel")
        for name, point in self.wheels.items():
            if name not in WHEELS:
                raise ConfigError(f"learn.wheels.{name}: no topic for that wheel (wheels are {', '.join(WHEELS)})")
            if not (isinstance(point, list | tuple) and len(point) == 2 and all(_is_number(v) for v in point)):
                raise ConfigError(f"learn.wheels.{name}: expected [x, y] in metres, got {point!r}")


RANGE_SETS = ("thesis", "extended")


def _classifier_types() -> tuple[str, ...]:
    """``mog`` and :data:`pipeline.classify.classifiers.CLASSIFIER_TYPES`, imported only when needed (it loads
    scikit-learn, which services that never check a non-MoG type, such as ``replay``, should not pay for at start)."""
    from pipeline.classify.classifiers import CLASSIFIER_TYPES

    return ("mog", *CLASSIFIER_TYPES)


@dataclass(frozen=True)
class TrainSection:
    """``[train]``: what ``terrain train --config`` fits; each of its flags given on the command line overrides.

    Only ``terrain train`` reads this section. The bundle it writes records the classifier type and the feature
    configuration, and the services (and ``terrain eval``) use whatever the bundle holds, not this section.

    Attributes
    ----------
    classifier : str
        Low-level classifier of every modality: ``mog`` (the thesis's mixture of Gaussians), or one of
        :data:`pipeline.classify.classifiers.CLASSIFIER_TYPES` (``logistic``, ``mlp``, ``gbt``). The fusion models
        stay MoG.
    range_features : {"thesis", "extended"}
        Range features per ground patch: Eq. 13's three, or those plus roughness, curvature and height above the
        local ground (the bundle's ``FeatureConfig.range_set``).
    components : int
        Gaussian modes K per class (>= 1), of the MoG classifiers and of the meta and data fusion models.
    max_pixels : int
        Training pixels (or patches) sampled per class (>= 1).
    seed : int
        Seed of the sampling and of the fits (0 <= seed < 2**32, the range numpy and scikit-learn accept).
    block : str
        A block method of ``terrain eval`` (e.g. ``lr_ctx``) trained beside them as the ``block`` modality and
        stored in the bundle; empty: none.
    """

    classifier: str = "mog"
    range_features: str = "thesis"
    components: int = 3
    max_pixels: int = 20000
    seed: int = 0
    block: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.block, str):
            raise ConfigError(f"train.block: expected a block method's name or \"\", got {self.block!r}")
        if self.classifier != "mog" and self.classifier not in (choices := _classifier_types()):
            raise ConfigError(f"train.classifier: unknown classifier {self.classifier!r} ({', '.join(choices)})")
        if self.range_features not in RANGE_SETS:
            raise ConfigError(
                f"train.range_features: unknown range feature set {self.range_features!r} ({', '.join(RANGE_SETS)})"
            )
        _at_least("train.components", self.components, 1)
        _at_least("train.max_pixels", self.max_pixels, 1)
        if not _is_int(self.seed) or not 0 <= self.seed < 2**32:
            raise ConfigError(f"train.seed: must be an integer in 0..2**32-1, got {self.seed!r}")


@dataclass(frozen=True)
class PipelineConfig:
    """The whole file."""

    models: Path = REPO_ROOT / "recordings" / "beach.models"
    features: FeaturesSection = FeaturesSection()
    classify: ClassifySection = ClassifySection()
    fuse: FuseSection = FuseSection()
    map: MapSection = MapSection()
    replay: ReplaySection = ReplaySection()
    train: TrainSection = TrainSection()
    learn: LearnSection = LearnSection()


def _build(cls: type, values: dict[str, Any], where: str) -> Any:
    known = {f.name: f for f in fields(cls)}
    unknown = set(values) - set(known)
    if unknown:
        raise ConfigError(
            f"{where or 'config'}: unknown key(s) {', '.join(sorted(unknown))}; known: {', '.join(known)}"
        )
    kwargs = {}
    for name, value in values.items():
        f, key = known[name], f"{where}.{name}" if where else name
        default = f.default if f.default is not MISSING else f.default_factory()  # type: ignore[misc]
        if not is_dataclass(default):
            value = _check_type(key, value, default)
        if is_dataclass(default):
            if not isinstance(value, dict):
                raise ConfigError(f"{key}: expected a table")
            kwargs[name] = _build(type(default), value, key)
        elif isinstance(default, Path):
            kwargs[name] = Path(value)
        elif isinstance(default, tuple):
            kwargs[name] = tuple(value)
        else:
            kwargs[name] = value
    try:
        return cls(**kwargs)
    except TypeError as exc:
        raise ConfigError(f"{where or 'config'}: {exc}") from None


def load_config(path: Path | None) -> PipelineConfig:
    """The configuration in ``path`` (TOML), or the defaults; raises ConfigError naming a bad key.

    A relative ``models`` path is taken from the file's folder and must stay inside it (``../../etc`` is refused);
    an absolute path is used as given. The bundle is read as JSON + ``npz`` without pickle (:mod:`services.io.bundles`).
    """
    if path is None:
        return PipelineConfig()
    try:
        with Path(path).open("rb") as f:
            values = tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    try:
        config = _build(PipelineConfig, values, "")
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    if not config.models.is_absolute():
        base = Path(path).parent.resolve()
        models = (base / config.models).resolve()
        if not models.is_relative_to(base):  # a relative path stays in the config's folder; absolute ones are explicit
            raise ConfigError(f"models: {str(config.models)!r} in {path} leads out of its folder {base} "
                              "(give an absolute path for a bundle elsewhere)")
        config = _build(PipelineConfig, {**values, "models": str(models)}, "")
    return config
