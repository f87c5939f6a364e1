"""Model bundles on disk: ``bundle.json`` + ``arrays.npz`` (never pickle), written and read with clear refusals."""

from __future__ import annotations

import json
import logging
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pipeline.errors import ModelMismatchError
from services.errors import BundleError

if TYPE_CHECKING:  # the trained models need scikit-learn: imported by the functions that build them
    from pipeline.classes import ClassSet
    from pipeline.classify.terrain_models import TerrainModels
    from pipeline.features.frame import FeatureConfig

log = logging.getLogger(__name__)

BUNDLE_JSON = "bundle.json"
ARRAYS_NPZ = "arrays.npz"


def save_models(models: TerrainModels, folder: str | Path, *, extra: dict | None = None) -> Path:
    """Write a trained set as ``folder/bundle.json`` and ``folder/arrays.npz``; returns the folder."""
    import numpy as np

    from pipeline.classify.model_state import models_state

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    state, arrays = models_state(models)
    if extra:
        state["provenance"] = extra
    np.savez_compressed(folder / ARRAYS_NPZ, **arrays)
    (folder / BUNDLE_JSON).write_text(json.dumps(state, indent=1))
    log.info("wrote model bundle %s (%d arrays)", folder, len(arrays))
    return folder


def load_models(
    folder: str | Path, *, feature_config: FeatureConfig | None = None, classes: ClassSet | None = None
) -> TerrainModels:
    """Read a bundle written by :func:`save_models`.

    Raises
    ------
    BundleError
        Missing or corrupt files, another format or version, another classifier type, or (when given) another
        feature configuration or class set — the message names the bundle and what is wrong.
    """
    import numpy as np

    from pipeline.classify.model_state import models_from_state

    folder = Path(folder)
    json_path, npz_path = folder / BUNDLE_JSON, folder / ARRAYS_NPZ
    for path in (json_path, npz_path):
        if not path.is_file():
            raise BundleError(f"model bundle {folder}: missing {path.name}")
    try:
        state = json.loads(json_path.read_text())
        with np.load(npz_path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except (json.JSONDecodeError, UnicodeDecodeError, zipfile.BadZipFile, ValueError, OSError, EOFError) as exc:
        if "pickle" in str(exc):  # numpy's message would suggest loading it unsafely: never
            raise BundleError(f"model bundle {folder} is corrupt: {npz_path.name} holds pickled (object) data, "
                              "which is never loaded (allow_pickle=False)") from None
        raise BundleError(f"model bundle {folder} is corrupt: {exc}") from None
    try:
        return models_from_state(state, arrays, feature_config=feature_config, classes=classes)
    except ModelMismatchError as exc:
        raise BundleError(f"model bundle {folder}: {exc}") from None
    except (KeyError, TypeError, ValueError) as exc:
        raise BundleError(f"model bundle {folder} is corrupt or incomplete: {type(exc).__name__}: {exc}") from None


@dataclass(frozen=True)
class BundleInfo:
    """What the stages that run no classifier need of a bundle: its feature configuration and fused classes.

    Read from ``bundle.json`` alone, so the ``features`` and ``map`` services start without scikit-learn.
    """

    feature_state: dict[str, Any]
    class_names: tuple[str, ...]
    modalities: tuple[str, ...]

    @property
    def cell_size(self) -> float:
        """Ground patch edge (m), the map's resolution."""
        return float(self.feature_state.get("cell_size", 0.2))

    def feature_config(self) -> FeatureConfig:
        """The :class:`~pipeline.features.frame.FeatureConfig` the models were trained with."""
        from pipeline.features.frame import FeatureConfig

        return FeatureConfig.from_dict(self.feature_state)

    @classmethod
    def of(cls, models: TerrainModels) -> BundleInfo:
        """The info of trained models in memory."""
        return cls(models.feature_config.to_dict(), tuple(models.setup.classes.names), tuple(models.modalities_))


def read_bundle_info(folder: str | Path) -> BundleInfo:
    """The :class:`BundleInfo` of the bundle in ``folder`` (its ``bundle.json``; the arrays are not read).

    Raises
    ------
    BundleError
        A missing or unreadable ``bundle.json``, or one without the feature configuration and classes.
    """
    path = Path(folder) / BUNDLE_JSON
    if not path.is_file():
        raise BundleError(f"model bundle {folder}: missing {BUNDLE_JSON}")
    try:
        state = json.loads(path.read_text())
        return BundleInfo(dict(state["feature_config"]), tuple(state["setup"]["classes"]), tuple(state["modalities"]))
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError) as exc:
        raise BundleError(f"model bundle {folder} is corrupt or incomplete: {type(exc).__name__}: {exc}") from None
