"""``fuse`` service: Bayesian, meta-classifier and data fusion (``--method``, one or several) of each frame's patches.

Waits for every modality the models have (``terrain/class/<m>``) and the frame's ``PatchFeatures`` (data fusion's
features, Eq. 22-24; the texture means come with the texture stage's classes), then publishes ``PatchClasses`` on
``terrain/fused/<method>`` with the posteriors, ML labels, P(y_t) (Eq. 34) and the bitmask of modalities that dropped
out per patch. A modality that abstained from the frame
(``PatchClasses.abstained``) drops out as one without data; when every modality abstained, so does every method.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from pipeline.classes import FUSION_METHODS
from pipeline.classify.fusion_dispatch import fuse_methods
from pipeline.classify.terrain_models import TerrainModels
from schemas import topics as T
from services.io.messages import (
    abstained_msg,
    checked_classes_from_msg,
    classes_msg,
    features_from_msg,
    with_texture_means,
)
from services.nodes.warm import warm_features
from services.runtime.node import Envelope, FrameGather, Node, out

#: The abstention reason of a fusion method whose every modality abstained.
ALL_ABSTAINED = "all_abstained"


@dataclass
class FuseNode(Node):
    """The fusion methods of one configuration."""

    models: TerrainModels
    methods: Sequence[str] = FUSION_METHODS

    name = "fuse"
    ends_bad_frames = True

    def __post_init__(self) -> None:
        super().__init__()
        self.modalities = self.models.modalities_
        self.inputs = (T.PATCH_FEATURES, *(T.CLASS[m] for m in self.modalities))
        self.outputs = tuple(T.FUSED[m] for m in self.methods)
        self.frames = FrameGather(self.stats)

    def new_source(self) -> None:
        """A new source session: the frames gathered or done are forgotten."""
        self.frames.clear()

    def warm_up(self) -> None:
        """Fuse random posteriors (fixed seed) of :func:`~services.nodes.warm.warm_stereo_frame`'s patches once by
        every method (without running the classifiers, whose buffers this process never needs)."""
        f = warm_features(self.models.feature_config)
        rng, n = np.random.default_rng(0), f.grid.n_patches
        sizes = {m: len(tuple(self.models.setup.modality(m).classes)) for m in self.modalities}
        posts = {m: rng.dirichlet(np.ones(k), n) for m, k in sizes.items()}
        confs = {m: rng.random(n) for m in self.modalities}
        self._fuse_all(posts, confs, f.patch_blocks(), n)

    def _fuse_all(
        self,
        posts: dict[str, np.ndarray],
        confs: dict[str, np.ndarray],
        features: dict[str, np.ndarray | None],
        n: int,
    ) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Every method of one frame, ``{method: (posteriors, P(y_t), missing)}`` as ``TerrainModels.fuse`` gives
        each, the frame's posteriors validated once for all
        (:func:`~pipeline.classify.fusion_dispatch.fuse_methods`)."""
        m = self.models
        return fuse_methods(self.methods, posts, confs, features, n, table=m.setup.table,
                            class_names={s.name: s.classes for s in m.setup.modalities}, modalities=m.modalities_,
                            meta=m.meta_, data=m.data_)  # fmt: skip

    def handle(self, env: Envelope) -> Iterable[Envelope]:
        """Gather a frame's features and class messages; bad payloads raise ``SchemaError``/``ValueError`` naming
        topic and field before they take the frame's slot."""
        if env.topic == T.PATCH_FEATURES:
            env.parsed(features_from_msg)
        else:
            got = env.parsed(checked_classes_from_msg)
            modality = next(m for m in self.modalities if T.CLASS[m] == env.topic)
            want = tuple(self.models.setup.modality(modality).classes)
            if got.class_names != want:
                raise ValueError(f"{env.topic}: class_names {list(got.class_names)} are not the models' {list(want)}")
        frame = self.frames.add(env, env.topic, len(self.inputs))
        return [] if frame is None else list(self._fuse(frame))

    def _fuse(self, slot: dict[str, Envelope]) -> Iterable[Envelope]:
        data = slot[T.PATCH_FEATURES].parsed(features_from_msg)
        classes = {m: slot[T.CLASS[m]].parsed(checked_classes_from_msg) for m in self.modalities}
        for m, c in classes.items():
            if c.posteriors.shape[0] != data.grid.n_patches:
                raise ValueError(
                    f"{T.CLASS[m]}: {c.posteriors.shape[0]} patches but {T.PATCH_FEATURES} has {data.grid.n_patches} "
                    f"(frame {slot[T.PATCH_FEATURES].sequence}, field n_patches)"
                )
        abstained = {m: c.abstained for m, c in classes.items() if c.abstained}
        judged = {m: c for m, c in classes.items() if m not in abstained}
        seq, t = slot[T.PATCH_FEATURES].sequence, slot[T.PATCH_FEATURES].source_time
        names = self.models.setup.classes.names
        if not judged:  # no modality could judge the frame: every method abstains (the map refuses the frame)
            detail = "every modality abstained (" + "; ".join(f"{m}: {a}" for m, a in abstained.items()) + ")"
            for method in self.methods:
                msg = abstained_msg(
                    method=method,
                    class_names=names,
                    features=data,
                    reason=ALL_ABSTAINED,
                    detail=detail,
                    source_time=t,
                    modalities=self.models.fusion_modalities,
                )
                yield out(T.FUSED[method], msg, seq, t)
            return
        # an abstaining modality drops out as one without data: Bayes drops its factor (Eq. 18), meta and data
        # fusion use the model of the modalities present (data fusion without its patch features too)
        posts = {m: c.posteriors for m, c in judged.items()}
        confs = {m: c.confidence for m, c in judged.items()}
        if "texture" in judged:  # the texture means come with the texture stage's classes
            data = with_texture_means(data, judged["texture"])
        features = {m: (None if m in abstained else block) for m, block in data.patch_blocks().items()}
        fused = self._fuse_all(posts, confs, features, data.grid.n_patches)
        for method in self.methods:
            post, conf, missing = fused[method]
            msg = classes_msg(
                method=method,
                class_names=names,
                features=data,
                posteriors=post,
                confidence=conf,
                missing=missing,
                modalities=self.models.fusion_modalities,
                source_time=t,
            )
            yield out(T.FUSED[method], msg, seq, t)
