"""``pipeline.toml``: one configuration file for every service, as frozen dataclasses; unknown keys are refused."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any

from services.paths import REPO_ROOT


class ConfigError(ValueError):
    """A configuration file with an unknown key or a bad value; the message names the key."""


@dataclass(frozen=True)
class FeaturesSection:
    """``[features]``: stereo pairing tolerance (left/right stamps), how many frames an incomplete one waits, mono
    mode (no right camera: image blocks, no range), and whether a frame waits for odometry and ``tf_static``."""

    sync_tolerance_ms: float = 5.0
    max_pending: int = 128
    mono: bool = False
    require_pose: bool = True


@dataclass(frozen=True)
class ClassifySection:
    """``[classify]``: evaluate color and texture on every ``pixel_stride``-th pixel in each direction.

    Measured on 11 test frames of the bundled traverse: stride 2 cuts color + texture time 3.3x for −0.9 points of
    Bayesian-fusion accuracy (84.9 → 84.0 %), stride 3 5x for −1.2 points. Default 1: the thesis's full evaluation.
    """

    pixel_stride: int = 1


@dataclass(frozen=True)
class FuseSection:
    """``[fuse]``: the fusion methods the fuse service runs."""

    methods: tuple[str, ...] = ("bayes", "meta", "data")


@dataclass(frozen=True)
class MapSection:
    """``[map]``: the fused stream the map integrates, window, occupancy method and the class → cost table."""

    stream: str = "bayes"
    occupancy_method: str = "confidence"
    window_cells: tuple[int, int] = (512, 512)
    cost: dict = field(default_factory=lambda: {"rock": 100, "sand": 10, "grass": 40, "mixed": 60})
    publish_every: int = 1


@dataclass(frozen=True)
class ReplaySection:
    """``[replay]``: lockstep re-send timeout and frames in flight (1 = strict lockstep)."""

    lockstep_timeout_s: float = 10.0
    window: int = 1


@dataclass(frozen=True)
class PipelineConfig:
    """The whole file."""

    models: Path = REPO_ROOT / "recordings" / "beach.models"
    features: FeaturesSection = FeaturesSection()
    classify: ClassifySection = ClassifySection()
    fuse: FuseSection = FuseSection()
    map: MapSection = MapSection()
    replay: ReplaySection = ReplaySection()

    def __post_init__(self) -> None:
        if self.classify.pixel_stride < 1:
            raise ConfigError(f"classify.pixel_stride must be >= 1, got {self.classify.pixel_stride}")
        for m in self.fuse.methods:
            if m not in ("bayes", "meta", "data"):
                raise ConfigError(f"fuse.methods: unknown method {m!r} (bayes, meta, data)")
        if self.map.stream not in ("bayes", "meta", "data"):
            raise ConfigError(f"map.stream: unknown fused stream {self.map.stream!r}")
        if self.map.occupancy_method not in ("majority", "weighted_distance", "weighted_posterior", "confidence"):
            raise ConfigError(f"map.occupancy_method: unknown method {self.map.occupancy_method!r}")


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
        default = f.default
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
    an absolute path is used as given. The bundle is read as JSON + ``npz`` without pickle (:mod:`services.models`).
    """
    if path is None:
        return PipelineConfig()
    try:
        with Path(path).open("rb") as f:
            values = tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    config = _build(PipelineConfig, values, "")
    if not config.models.is_absolute():
        base = Path(path).parent.resolve()
        models = (base / config.models).resolve()
        if not models.is_relative_to(base):  # a relative path stays in the config's folder; absolute ones are explicit
            raise ConfigError(f"models: {str(config.models)!r} in {path} leads out of its folder {base} "
                              "(give an absolute path for a bundle elsewhere)")
        config = _build(PipelineConfig, {**values, "models": str(models)}, "")
    return config
