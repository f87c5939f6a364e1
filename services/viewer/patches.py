"""The frames' patch grids: each grid over the left picture with its coverage, kept a few frames with the patch
truth of a labelled frame, the class messages that came before their frame's grid, and those shown before their
frame's labels (scored once the labels come)."""

from __future__ import annotations

from collections import OrderedDict
from typing import Any

import numpy as np

from pipeline.classes import UNKNOWN
from pipeline.features.patches import PatchGrid, majority_patch_truth, patch_label_counts
from services.io.messages import features_from_msg
from services.runtime.node import Envelope
from services.viewer.convert import patch_codes, segmentation_image
from services.viewer.scene import Scene

__all__ = ["KEEP_FRAMES", "PatchFrames", "patch_ids"]

KEEP_FRAMES = 8
"""Frames of labels, grids and waiting class messages kept (for class messages that arrive after their grid)."""
_PATCH_IDS = np.array([UNKNOWN, 1, UNKNOWN, 2], dtype=np.uint8)  # no patch, inside, -, edge -> segmentation ids


class PatchFrames:
    """The last :data:`KEEP_FRAMES` frames' label ids, patch grids with their patch truth, and waiting messages.

    Parameters
    ----------
    scene : Scene
        Where to log.
    n_label_classes : int
        Classes of the label ids (their patch truth counts them).
    """

    def __init__(self, scene: Scene, *, n_label_classes: int) -> None:
        self.scene, self.n_label_classes = scene, n_label_classes
        self._labels: OrderedDict[int, np.ndarray] = OrderedDict()  # sequence -> label ids
        self._grids: OrderedDict[int, tuple[PatchGrid, np.ndarray | None]] = OrderedDict()  # -> grid, patch truth
        self._waiting: OrderedDict[int, list[Any]] = OrderedDict()  # class messages before their features
        self._unscored: OrderedDict[int, list[Any]] = OrderedDict()  # class messages shown before their labels

    def labels(self, sequence: int, ids: np.ndarray) -> list[Any]:
        """Keep a frame's label ids (H, W) uint8 as shown, for its grid's patch truth. Labels that come after the
        frame's grid (each message has its own path to the viewer) give that grid its truth now; returns what
        :meth:`unscored` put aside for this frame, oldest first, to be scored."""
        _remember(self._labels, sequence, ids)
        shown = self._grids.get(sequence)
        if shown is None or shown[1] is not None:
            return []
        grid, _ = shown
        truth = self._truth(ids, grid)
        if truth is None:
            return []
        self._grids[sequence] = (grid, truth)  # in place: its age among the kept grids stays
        return self._unscored.pop(sequence, [])

    def features(self, env: Envelope, msg: Any) -> list[Any]:
        """Log a ``PatchFeatures``' patch grid over the picture and its coverage; keep the grid and (a labelled
        frame) its patch truth (Eq. 25). Returns what :meth:`wait` put aside for this frame, oldest first (nothing
        for a frame of no patch pixels)."""
        grid = features_from_msg(msg).grid
        if grid.ids.size == 0:
            return []
        paths = self.scene.paths
        self.scene.context(paths.patches, ("no patch", "patch", "patch edge"), unknown_alpha=0)
        self.scene.log(paths.patches, segmentation_image(patch_ids(grid.ids), opacity=0.35))
        self.scene.scalar(paths.coverage, 100.0 * float((grid.ids >= 0).mean()))
        seq = int(env.sequence)
        labels = self._labels.get(seq)
        _remember(self._grids, seq, (grid, None if labels is None else self._truth(labels, grid)))
        return self._waiting.pop(seq, [])

    def _truth(self, labels: np.ndarray, grid: PatchGrid) -> np.ndarray | None:
        """The grid's patch truth (Eq. 25) from label ids of its size, else None."""
        if labels.shape != grid.ids.shape:
            return None
        return majority_patch_truth(patch_label_counts(labels, grid, n_classes=self.n_label_classes))

    def grid(self, sequence: int) -> tuple[PatchGrid, np.ndarray | None] | None:
        """The frame's grid and its patch truth ((n_patches,) uint8, None unlabelled), None before its features."""
        return self._grids.get(sequence)

    def wait(self, sequence: int, item: Any) -> None:
        """Put ``item`` aside until the frame's features come (:meth:`features` returns it)."""
        _remember(self._waiting, sequence, [*self._waiting.get(sequence, []), item])

    def unscored(self, sequence: int, item: Any) -> None:
        """Put ``item`` aside until the frame's labels come (:meth:`labels` returns it; an unlabelled frame's go
        with the oldest of the :data:`KEEP_FRAMES` kept)."""
        _remember(self._unscored, sequence, [*self._unscored.get(sequence, []), item])


def patch_ids(ids: np.ndarray) -> np.ndarray:
    """The patch grid as segmentation ids: 255 (transparent) in no patch, else 1 = patch, 2 = patch edge."""
    return patch_codes(ids, _PATCH_IDS)


def _remember(cache: OrderedDict, key: int, value: Any) -> None:
    """Keep ``value`` under ``key`` among the last :data:`KEEP_FRAMES` frames."""
    cache[key] = value
    cache.move_to_end(key)
    while len(cache) > KEEP_FRAMES:
        cache.popitem(last=False)
