"""``classify --modality learned``: the near-to-far head (``services.nodes.learn``) on each frame's patches, in the
version that frame made.

It waits for the frame's ``ModelVersion`` (``terrain/learn/model``), swaps the head in when the version changed (no
restart) and records the version in the frame's ``PatchClasses`` (``terrain/class/learned``, ``model_version``);
before the first version every patch is unknown. Its features are the patches' mean colour and texture; the texture
means come with the texture stage's classes (``terrain/class/texture``) when the stream runs one. It loads no
scikit-learn (the head is a softmax in NumPy).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from pipeline.features.frame import FrameFeatures
from pipeline.proprio.online import NearToFarLearner
from schemas import topics as T
from services.io.messages import (
    classes_from_msg,
    classes_msg,
    features_from_msg,
    model_version_from_msg,
    with_texture_means,
)
from services.runtime.node import Envelope, FrameGather, Node, out


def frame_patch_features(f: FrameFeatures) -> np.ndarray:
    """The learner's features of a frame's patches: mean colour and texture, (n, d) float64 (as offline)."""
    return np.column_stack([f.patch_color, f.patch_texture]).astype(np.float64)


@dataclass
class LearnedClassifyNode(Node):
    """The learned head on each frame's patches, with the version that frame made (module docstring)."""

    class_names: tuple[str, ...]
    #: Whether the texture means come with the texture stage's classes
    #: (:func:`~services.nodes.stages.texture_stage_runs`)
    texture_classes: bool = False
    name = "classify_learned"
    ends_bad_frames = True

    def __post_init__(self) -> None:
        super().__init__()
        self.inputs = (T.PATCH_FEATURES, T.LEARN_MODEL, *((T.CLASS["texture"],) if self.texture_classes else ()))
        self.outputs = (T.CLASS_LEARNED,)
        self.frames = FrameGather(self.stats)
        self.head: NearToFarLearner | None = None

    def new_source(self) -> None:
        """A new source session: the frames gathered and the head are forgotten."""
        self.frames.clear()
        self.head = None

    def handle(self, env: Envelope) -> Iterable[Envelope]:
        """Gather a frame's features, model version (and texture classes); classify once all are there."""
        if env.topic == T.PATCH_FEATURES:
            env.parsed(features_from_msg)
            slot = "features"
        elif env.topic != T.LEARN_MODEL:
            env.parsed(classes_from_msg)
            slot = "texture"
        else:
            model = env.parsed(model_version_from_msg)
            if model.class_names != self.class_names:
                raise ValueError(
                    f"{T.LEARN_MODEL}: classes {list(model.class_names)}, the stream's are {list(self.class_names)}"
                )
            slot = "model"
        frame = self.frames.add(env, slot, len(self.inputs))
        return [] if frame is None else [self._classify(frame["features"], frame["model"], frame.get("texture"))]

    def _classify(self, feats_env: Envelope, model_env: Envelope, texture_env: Envelope | None) -> Envelope:
        f = feats_env.parsed(features_from_msg)
        if texture_env is not None:
            f = with_texture_means(f, texture_env.parsed(classes_from_msg))
        model = model_env.parsed(model_version_from_msg)
        if model.state is None:
            self.head = None
        elif self.head is None or self.head.version != model.version:
            self.head = NearToFarLearner.head_from_state(model.state, len(self.class_names))  # swapped in
        X = frame_patch_features(f)
        if self.head is None:
            posteriors = np.full((len(X), len(self.class_names)), np.nan)
        else:
            posteriors = self.head.predict_proba(X)
        # confidence: the head's top posterior (a discriminative head has no density P(y_t)); NaN where none
        msg = classes_msg(
            method=T.LEARNED,
            class_names=self.class_names,
            features=f,
            posteriors=posteriors,
            confidence=posteriors.max(axis=1),
            source_time=feats_env.source_time,
            model_version=model.version,
        )
        return out(T.CLASS_LEARNED, msg, feats_env.sequence, feats_env.source_time)
