"""Read a results recording back: what the pipeline published (``terrain record``, ``terrain regress``, the demo).

One pass over the file (MCAP, bag or rosbag2; any namespace unless one is given) collects the patch classes of
every modality and fusion method (and the learned head) by frame, the near-to-far learner's models by frame, the
frames confirmed on ``terrain/done``, the last ``terrain/map`` (and, when asked, every one), the cells the map
wrote out, the ground-truth labels and patch features by frame, the last health of every service and the file's
metadata. Only the topics asked for are decoded.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Collection
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.features.frame import FrameFeatures
from schemas import codec
from schemas import topics as T
from schemas.errors import UnknownTopicError
from schemas.gridmap import GridMapLayers, grid_map_layers
from schemas.images import compressed_image_array, image_array
from services.io.messages import (
    ModelVersionData,
    PatchClassesData,
    classes_from_msg,
    features_from_msg,
    model_version_from_msg,
)
from services.io.recording import RecordedMessage, open_recording
from services.io.rectification import rectifier_of

log = logging.getLogger(__name__)

__all__ = ["CLASS_TOPICS", "FUSED_TOPICS", "READ_TOPICS", "Results", "read_results"]

FUSED_TOPICS: tuple[str, ...] = tuple(T.FUSED.values())
"""Fused patch classes, one topic per fusion method."""
CLASS_TOPICS: tuple[str, ...] = (*T.CLASS.values(), *FUSED_TOPICS, T.CLASS_LEARNED)
"""Every topic of patch classes: per modality, fused, the near-to-far learner's head."""
READ_TOPICS: tuple[str, ...] = (T.LEFT_LABELS, T.FEATURES, *CLASS_TOPICS, T.LEARN_MODEL, T.MAP, T.MAP_CELLS, T.DONE,
                                  T.DIAGNOSTICS)
"""Every topic :func:`read_results` reads (relative names)."""


@dataclass
class Results:
    """What a results recording holds, by relative topic.

    Attributes
    ----------
    path : Path
    classes : dict of str -> dict of int -> PatchClassesData
        Relative topic (``terrain/class/*``, ``terrain/fused/*``) -> frame sequence -> patch classes; a frame
        recorded twice keeps its last copy.
    topics : dict of str -> str
        Relative topic -> the full topic as recorded (the last one, should a file hold several namespaces).
    done : set of int
        Sequences confirmed on ``terrain/done``.
    refused : dict of int -> str
        Sequences a stage answered on ``terrain/done`` with ``ok = false`` (and none confirmed) -> ``"stage: why"``.
    map : GridMapLayers or None
        The last ``terrain/map`` (by log time).
    map_log_time_ns : int
        Its log time; -1 without a map.
    maps : dict of int -> GridMapLayers
        Header stamp -> the map after the frame of that stamp; only with ``every_map``.
    map_cells : list of terrain_msgs/MapCells
        The cells written out of the map window, in file order.
    labels : dict of int -> (H, W) uint8
        Header stamp -> ground-truth label image.
    features : dict of int -> FrameFeatures
        Frame sequence -> patch features.
    models : dict of int -> ModelVersionData
        Frame sequence -> the near-to-far learner's model after it (``terrain/learn/model``).
    diagnostics : dict of str -> dict of str -> str
        Service -> its last health values.
    metadata : dict of str -> dict of str -> str
        The file's metadata records by name.
    """

    path: Path
    classes: dict[str, dict[int, PatchClassesData]] = field(default_factory=dict)
    topics: dict[str, str] = field(default_factory=dict)
    done: set[int] = field(default_factory=set)
    refused: dict[int, str] = field(default_factory=dict)
    map: GridMapLayers | None = None
    map_log_time_ns: int = -1
    maps: dict[int, GridMapLayers] = field(default_factory=dict)
    map_cells: list[Any] = field(default_factory=list)
    labels: dict[int, np.ndarray] = field(default_factory=dict)
    features: dict[int, FrameFeatures] = field(default_factory=dict)
    models: dict[int, ModelVersionData] = field(default_factory=dict)
    diagnostics: dict[str, dict[str, str]] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)

    @property
    def class_names(self) -> tuple[str, ...] | None:
        """The class names of the first fused patch classes, else of the first map cells; None without either."""
        for topic in FUSED_TOPICS:
            for data in self.classes.get(topic, {}).values():
                return data.class_names
        if self.map_cells:
            return tuple(self.map_cells[0].class_names)
        return None


def _relative(topic: str, namespace: str | None) -> str | None:
    try:
        return T.relative(topic, namespace)
    except (UnknownTopicError, ValueError):
        return None


def _read_classes(results: Results, rel: str, m: RecordedMessage) -> None:
    data = classes_from_msg(m.decode())
    results.classes.setdefault(rel, {})[data.sequence] = data


def _read_done(results: Results, rel: str, m: RecordedMessage) -> None:
    msg = m.decode()
    seq = int(msg.sequence)
    if msg.ok:
        results.done.add(seq)
        results.refused.pop(seq, None)
    elif seq not in results.done:
        results.refused[seq] = f"{msg.stage}: {msg.message}"


def _read_map_cells(results: Results, rel: str, m: RecordedMessage) -> None:
    results.map_cells.append(m.decode())


def _read_labels(results: Results, rel: str, m: RecordedMessage) -> None:
    msg = m.decode()
    decode = compressed_image_array if m.typename.endswith("CompressedImage") else image_array
    results.labels[codec.stamp_ns(msg.header)] = np.array(decode(msg, topic=m.topic))


def _read_features(results: Results, rel: str, m: RecordedMessage) -> None:
    data = features_from_msg(m.decode())
    results.features[data.sequence] = data


def _read_model(results: Results, rel: str, m: RecordedMessage) -> None:
    data = model_version_from_msg(m.decode())
    results.models[data.sequence] = data


def _read_diagnostics(results: Results, rel: str, m: RecordedMessage) -> None:
    for status in m.decode().status:
        results.diagnostics[status.name] = {kv.key: kv.value for kv in status.values}


_READERS: dict[str, Callable[[Results, str, RecordedMessage], None]] = {
    **{topic: _read_classes for topic in CLASS_TOPICS},
    T.DONE: _read_done,
    T.MAP_CELLS: _read_map_cells,
    T.LEFT_LABELS: _read_labels,
    T.FEATURES: _read_features,
    T.LEARN_MODEL: _read_model,
    T.DIAGNOSTICS: _read_diagnostics,
}


def read_results(
    path: str | Path,
    *,
    topics: Collection[str] = READ_TOPICS,
    namespace: str | None = None,
    every_map: bool = False,
) -> Results:
    """Read a results recording.

    Parameters
    ----------
    path : path
        The recording.
    topics : collection of str
        Relative topics to read (of :data:`READ_TOPICS`); the others are not decoded.
    namespace : str, optional
        Read topics under this namespace only; default any.
    every_map : bool
        Keep every ``terrain/map`` by header stamp (:attr:`Results.maps`), not only the last.

    Raises
    ------
    RecordingError
        If the file is missing or unreadable, naming it.
    """
    results = Results(Path(path))
    wanted = set(topics)
    last_map: RecordedMessage | None = None
    rec = open_recording(path)
    for m in rec.messages():
        rel = _relative(m.topic, namespace)
        if rel not in wanted:
            continue
        results.topics[rel] = m.topic
        if rel != T.MAP:
            _READERS[rel](results, rel, m)
            continue
        if m.log_time_ns >= results.map_log_time_ns:
            last_map, results.map_log_time_ns = m, m.log_time_ns
        if every_map:
            msg = m.decode()
            results.maps[codec.stamp_ns(msg.header)] = grid_map_layers(msg, topic=m.topic)
    results.metadata = {name: dict(meta) for name, meta in rec.metadata}
    if last_map is not None:
        results.map = grid_map_layers(last_map.decode(), topic=last_map.topic)
    return results


def labels_in_patch_pixels(labels: np.ndarray, features: Any) -> np.ndarray:
    """A frame's (H, W) label image as recorded (the raw camera's pixels) in the pixels of its patches: rectified
    (nearest class id, 255 outside the raw image) when ``features.camera_info`` says its camera was, else as is."""
    info = getattr(features, "camera_info", None)
    rectifier = None if info is None else rectifier_of(info)
    return labels if rectifier is None else rectifier.rectify_labels(labels)
