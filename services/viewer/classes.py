"""The classes of every modality and fusion method over the left picture, scored per frame against the labels, and
one fusion method's patches as boxes on the ground."""

from __future__ import annotations

from typing import Any

import numpy as np
import rerun as rr

from pipeline.classes import UNKNOWN
from pipeline.evaluation.metrics import in_far_field, named_frame_accuracy
from pipeline.features.patches import paint_patches
from pipeline.proprio.online import FAR_FIELD_M
from schemas import topics as T
from schemas.images import image_array
from services.io.messages import PatchClassesData, classes_from_msg
from services.runtime.node import Envelope
from services.viewer.convert import segmentation_image
from services.viewer.patches import PatchFrames
from services.viewer.scene import Scene

__all__ = ["PATCH_Z", "ClassesLogger"]

PATCH_Z = 0.01
"""Half height of a patch box on the ground [m]."""
_OVERLAY_OPACITY = 0.85  # class maps over the picture: the class colours are those of the terrain itself (sand is
# sand-coloured), so a faint overlay would vanish into the picture; unknown stays transparent


class ClassesLogger:
    """``PatchClasses`` painted through their frame's grid (and scored), ``ClassImage`` pixel by pixel.

    Parameters
    ----------
    scene : Scene
        Where to log.
    frames : PatchFrames
        The frames' grids and patch truth; class messages that come before their grid wait there.
    ground_boxes : str
        The fusion method whose patches are drawn as boxes on the ground in 3-D.
    posteriors : bool
        Also log each pixel-wise classifier's max posterior (uint8).
    """

    def __init__(self, scene: Scene, frames: PatchFrames, *, ground_boxes: str, posteriors: bool) -> None:
        self.scene, self.frames, self.ground_boxes, self.posteriors = scene, frames, ground_boxes, posteriors
        self._abstaining: set[str] = set()  # methods whose overlay shows why they abstained
        self._fused_names: tuple[str, ...] = scene.label_classes.names

    def fused_class_names(self) -> tuple[str, ...]:
        """The class names of the latest fused message (the label classes before one): the map's class ids."""
        return self._fused_names

    def features(self, env: Envelope, msg: Any) -> None:
        """The frame's patch grid (:meth:`PatchFrames.features`), then the class messages that waited for it, each
        at its own time."""
        for waiting_env, waiting_msg, data in self.frames.features(env, msg):
            self.scene.set_time(waiting_env, waiting_msg)
            self._overlay(waiting_env, waiting_msg, data)

    def labels(self, sequence: int, ids: np.ndarray) -> None:
        """A frame's label ids (:meth:`PatchFrames.labels`); the class messages of the frame shown before them are
        scored now, each at its own time."""
        waiting = self.frames.labels(sequence, ids)
        if not waiting:
            return
        _, truth = self.frames.grid(sequence)  # the truth these labels just gave the frame's grid
        for env, msg, data in waiting:
            self.scene.set_time(env, msg)
            self._score(_method(env, data), truth, np.asarray(data.labels, dtype=np.uint8), data)

    def patch_classes(self, env: Envelope, msg: Any) -> None:
        """A modality's or fusion method's patch classes: painted over the picture (and scored) once the frame's
        grid is known, and, for the ``ground_boxes`` method, flat boxes at the cell centres in 3-D.

        Raises
        ------
        schemas.errors.DecodeError
            A ``PatchClasses`` whose arrays disagree with ``n_patches`` (:func:`services.io.messages.classes_from_msg`).
        """
        data = classes_from_msg(msg)
        if env.topic in T.FUSED.values():
            self._fused_names = data.class_names
        if data.abstained:
            self._abstained(env, data)
            return
        seq = int(env.sequence)
        if self.frames.grid(seq) is not None:
            self._overlay(env, msg, data)
        else:
            self.frames.wait(seq, (env, msg, data))
        if env.topic == T.FUSED[self.ground_boxes]:
            self._ground_patches(env, msg, data)

    def class_image(self, env: Envelope, msg: Any) -> None:
        """Pixel-wise ML labels over the picture (argmax of the posteriors when no labels were sent); the max
        posterior as a uint8 image when asked for (the posteriors' topic)."""
        k = len(msg.class_names)
        if k == 0:
            raise ValueError(f"{env.topic}: no class_names")
        probabilities = None
        if msg.probabilities.height and msg.probabilities.width:
            probabilities = image_array(msg.probabilities, topic=env.topic)
            if probabilities.ndim == 2:
                probabilities = probabilities[..., None]
            if probabilities.dtype != np.float32 or probabilities.shape[2] != k:
                raise ValueError(
                    f"{env.topic}: probabilities must be 32FC{k} for {k} classes, got {msg.probabilities.encoding!r}"
                )
        finite = None
        if msg.labels.height and msg.labels.width:
            labels = image_array(msg.labels, topic=env.topic)
            if labels.dtype != np.uint8 or (probabilities is not None and labels.shape != probabilities.shape[:2]):
                raise ValueError(
                    f"{env.topic}: labels {labels.dtype} {labels.shape} do not match probabilities "
                    f"{None if probabilities is None else probabilities.shape[:2]}"
                )
        elif probabilities is not None:
            finite = np.isfinite(probabilities).all(axis=2)
            labels = np.where(finite, np.argmax(np.nan_to_num(probabilities, nan=-1.0), axis=2), UNKNOWN)
            labels = labels.astype(np.uint8)
        else:
            raise ValueError(f"{env.topic}: neither labels nor probabilities (both images are empty)")
        modality = str(msg.modality) or env.topic.rsplit("/", 2)[-2]
        path = self.scene.paths.overlay(modality)
        self.scene.context(path, msg.class_names, unknown_alpha=0)
        self.scene.log(path, segmentation_image(labels, opacity=_OVERLAY_OPACITY))
        self._judged(modality)
        if self.posteriors and probabilities is not None:
            finite = np.isfinite(probabilities).all(axis=2) if finite is None else finite
            best = np.where(finite, np.nanmax(np.where(finite[..., None], probabilities, 0), axis=2), 0)
            best8 = np.rint(255.0 * best).astype(np.uint8)
            self.scene.log(
                f"{self.scene.paths.entity(T.CLASS_IMAGE.get(modality, env.topic))}/max_posterior",
                rr.DepthImage(best8, meter=255.0, colormap="viridis", depth_range=(0.0, 255.0)),
            )

    def _abstained(self, env: Envelope, data: PatchClassesData) -> None:
        """A method that did not judge the frame: its overlay cleared (no older frame's classes over this picture)
        and the reason written in its place; not scored."""
        method = _method(env, data)
        path = self.scene.paths.overlay(method)
        self.scene.clear(path)
        self._abstaining.add(method)
        self.scene.log(
            f"{path}/abstained",
            rr.Boxes2D(
                mins=[[0.0, 0.0]],
                sizes=[[1.0, 1.0]],
                labels=[f"{method} abstained: {data.abstained}"],
                colors=[[255, 160, 0]],
            ),
        )

    def _judged(self, method: str) -> None:
        """``method`` judged a frame again: the reason it abstained before leaves its overlay."""
        if method in self._abstaining:
            self._abstaining.discard(method)
            self.scene.clear(f"{self.scene.paths.overlay(method)}/abstained")

    def _overlay(self, env: Envelope, msg: Any, data: PatchClassesData) -> None:
        """Patch labels painted through the frame's grid over the picture; accuracy against the patch truth (once
        the frame's labels came)."""
        grid, truth = self.frames.grid(int(env.sequence))
        labels = np.asarray(data.labels, dtype=np.uint8)
        if labels.size != grid.n_patches:
            return  # features and classes of different runs of a frame: nothing to paint
        method = _method(env, data)
        if method not in T.CLASS_IMAGE:  # color and texture are shown pixel by pixel (their ClassImage)
            path = self.scene.paths.overlay(method)
            self.scene.context(path, data.class_names, unknown_alpha=0)
            self.scene.log(path, segmentation_image(paint_patches(labels, grid), opacity=_OVERLAY_OPACITY))
        self._judged(method)
        if method == T.LEARNED and data.model_version == 0:  # no model yet: no score
            return
        if truth is not None:
            self._score(method, truth, labels, data)
        else:
            self.frames.unscored(int(env.sequence), (env, msg, data))

    def _score(self, method: str, truth: np.ndarray, labels: np.ndarray, data: PatchClassesData) -> None:
        """The method's patch accuracy against the patch truth [%]; the learned head's in the far field too (what
        near-to-far learning is judged by)."""
        self._log_accuracy(method, truth, labels, data)
        if method == T.LEARNED:
            far = in_far_field(data.cell_centers, data.camera_to_world[:2, 3])
            self._log_accuracy(f"{method}_{FAR_FIELD_M[0]:g}-{FAR_FIELD_M[1]:g}m", truth[far], labels[far], data)

    def _log_accuracy(self, name: str, truth: np.ndarray, labels: np.ndarray, data: PatchClassesData) -> None:
        accuracy = named_frame_accuracy(
            truth, labels, truth_names=self.scene.label_classes.names, class_names=data.class_names
        )
        if np.isfinite(accuracy):
            self.scene.scalar(f"{self.scene.paths.accuracy}/{name}", 100.0 * accuracy)

    def _ground_patches(self, env: Envelope, msg: Any, data: PatchClassesData) -> None:
        """The patches as flat boxes (solid, in their class colour) at their cell centres, in the message's frame."""
        path = self.scene.paths.entity(env.topic)
        self.scene.context(path, data.class_names)
        half = 0.5 * data.cell_size if data.cell_size > 0 else 0.1
        n = len(data.labels)
        boxes = rr.Boxes3D(
            centers=np.column_stack((data.cell_centers, np.zeros(n, dtype=np.float32))),
            half_sizes=np.tile(np.array([half, half, PATCH_Z], dtype=np.float32), (n, 1)),
            class_ids=np.asarray(data.labels, dtype=np.uint8),
            fill_mode="solid",
        )
        self.scene.log(path, boxes, self.scene.frame_of(msg))


def _method(env: Envelope, data: PatchClassesData) -> str:
    """The method a ``PatchClasses`` names, else its topic's last part (``terrain/fused/bayes`` -> ``bayes``)."""
    return data.method or env.topic.rsplit("/", 1)[-1]
