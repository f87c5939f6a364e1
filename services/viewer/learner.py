"""The near-to-far learner logged after each frame: its model version, labelled cells and update time as series, and
every cell the wheels have labelled as a box on the ground."""

from __future__ import annotations

from typing import Any

import numpy as np
import rerun as rr

from pipeline.classes import UNKNOWN
from services.io.messages import model_version_from_msg
from services.runtime.node import Envelope
from services.viewer.classes import PATCH_Z
from services.viewer.scene import Scene

__all__ = ["LearnerLogger"]


class LearnerLogger:
    """``ModelVersion`` messages as series and the wheels' labels so far (each cell's latest class).

    Parameters
    ----------
    scene : Scene
        Where to log.
    """

    def __init__(self, scene: Scene) -> None:
        self.scene = scene
        self._wheel_labels: dict[tuple[int, int], int] = {}  # cell -> the wheels' latest class

    def model(self, env: Envelope, msg: Any) -> None:
        """The learner after a frame: its version, labelled cells and update time as series, and every cell the
        wheels have labelled as a box on the ground in the wheels' class."""
        data = model_version_from_msg(msg)
        for name, value in (
            ("model_version", data.version),
            ("labelled_cells", data.n_labelled),
            ("update_ms", data.update_ms),
        ):
            self.scene.scalar(f"{self.scene.paths.learning}/{name}", float(value))
        for cell, label in zip(map(tuple, data.labelled_cells.tolist()), data.labelled_classes.tolist(), strict=True):
            if label != UNKNOWN:
                self._wheel_labels[cell] = label
        if not self._wheel_labels or not len(data.labelled_cells):
            return
        path = self.scene.paths.wheel_labels
        self.scene.context(path, data.class_names)
        cells = np.array(list(self._wheel_labels), dtype=np.float32)
        size = data.cell_size
        boxes = rr.Boxes3D(
            centers=np.column_stack(((cells + 0.5) * size, np.full(len(cells), 2 * PATCH_Z))),
            half_sizes=[0.5 * size, 0.5 * size, PATCH_Z],
            class_ids=np.array(list(self._wheel_labels.values()), dtype=np.uint16),
            fill_mode="solid",
            show_labels=False,
        )  # hundreds of cells: the colour says the class, the legend its name
        self.scene.log(path, boxes, self.scene.frame_of(msg))
