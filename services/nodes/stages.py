"""The processing stages of one configuration, built once: for the in-process chain, the CLI and the demo.

Each stage's module is imported when that stage is built, so a service process loads only its own (the map and
features services run without scikit-learn: they take a :class:`~services.io.bundles.BundleInfo`).
"""

from __future__ import annotations

from collections.abc import Collection, Iterable, Iterator, Sequence
from typing import TYPE_CHECKING

from schemas.topics import LEARNED
from services.io.bundles import BundleInfo, load_models
from services.runtime.config import PipelineConfig
from services.runtime.node import Envelope, Node, chain

if TYPE_CHECKING:
    from pipeline.classify.terrain_models import TerrainModels

STAGES = ("features", "classify", "fuse", "map", "learn")
NEEDS_CLASSIFIERS = ("classify", "fuse")
"""Stages that run trained classifiers (the others need only the bundle's :class:`BundleInfo`)."""


def build_node(
    name: str,
    config: PipelineConfig,
    models: TerrainModels | BundleInfo,
    *,
    modality: str | None = None,
    methods: tuple[str, ...] | None = None,
) -> Node:
    """One stage: ``features``, ``classify`` (with ``modality``; ``learned``: the near-to-far head), ``fuse`` (with
    ``methods``), ``map`` or ``learn``.

    ``models``: the trained set; for ``features``, ``map``, ``learn`` and ``classify --modality learned`` its
    :class:`BundleInfo` is enough."""
    if name == "learn" or (name == "classify" and modality == LEARNED):
        return _learning_node(name, config, models)
    if name in NEEDS_CLASSIFIERS and isinstance(models, BundleInfo):
        raise ValueError(f"the {name} stage needs the trained models, not only the bundle's info")
    info = models if isinstance(models, BundleInfo) else None
    if name == "features":
        from services.nodes.features import FeaturesNode, serving_policy

        feature_config = info.feature_config() if info else models.feature_config
        return FeaturesNode(
            feature_config,
            policy=serving_policy(config.features),
            bundle=info,
            texture_means=not texture_stage_runs(models),
        )
    if name == "classify":
        from services.nodes.classify import ClassifyNode

        if modality is None:
            raise ValueError("classify needs a modality (color, texture, range or block)")
        return ClassifyNode(
            models, modality, stride=config.classify.pixel_stride, max_image_pixels=config.features.max_image_pixels
        )
    if name == "fuse":
        from services.nodes.fuse import FuseNode

        return FuseNode(models, map_stream_last(methods or config.fuse.methods, config.map.stream))
    if name == "map":
        from services.nodes.mapping import MapNode

        info = info or BundleInfo.of(models)
        return MapNode(info.class_names, config.map, resolution=info.cell_size)
    raise ValueError(f"unknown stage {name!r}; stages are {', '.join(STAGES)}")


def texture_stage_runs(models: TerrainModels | BundleInfo) -> bool:
    """Whether the stream runs a texture classifier: its stage then computes the HDV features and sends their patch
    means (``PatchClasses.feature_means`` on ``terrain/class/texture``), and the features stage leaves them out;
    data fusion, the learner and its head take them from there. Every stage of a stream loads the same bundle, so
    they agree."""
    modalities = models.modalities if isinstance(models, BundleInfo) else models.modalities_
    return "texture" in modalities


def _learning_node(name: str, config: PipelineConfig, models: TerrainModels | BundleInfo) -> Node:
    """The ``learn`` stage (:mod:`services.nodes.learn`) or the learned head's classifier
    (:mod:`services.nodes.learned`, no scikit-learn)."""
    class_names = (models if isinstance(models, BundleInfo) else BundleInfo.of(models)).class_names
    texture_classes = texture_stage_runs(models)
    if name == "classify":
        from services.nodes.learned import LearnedClassifyNode

        return LearnedClassifyNode(tuple(class_names), texture_classes=texture_classes)
    from services.nodes.learn import LearnNode, train_wheel_classifier

    return LearnNode(
        tuple(class_names),
        config.learn,
        train_wheel_classifier(tuple(class_names), config.learn),
        texture_classes=texture_classes,
    )


def learning_runs(config: PipelineConfig, class_names: Sequence[str]) -> bool:
    """Whether the stream runs the near-to-far learner: ``[learn] enabled`` and a class set the wheel signal model
    knows (:data:`pipeline.proprio.wheel_signals.WHEEL_RESPONSES`: the beach's and the Mars bundles')."""
    from pipeline.proprio.wheel_signals import WHEEL_RESPONSES

    return config.learn.enabled and all(n in WHEEL_RESPONSES for n in class_names)


def map_stream_last(methods: Sequence[str], stream: str) -> tuple[str, ...]:
    """The fusion methods in publishing order, the map's stream last: the map ends a frame on that stream, so once
    it has, every other fused output of the frame has left fuse too (a fuse killed right after the map's FrameDone
    loses nothing, and the frame is not re-sent)."""
    return (*(m for m in methods if m != stream), *(m for m in methods if m == stream))


def stream_models(config: PipelineConfig) -> TerrainModels:
    """The bundle of ``config.models`` as the stream runs it: with or without its block classifier
    (``[classify] method``, :meth:`~pipeline.classify.terrain_models.TerrainModels.with_block_method`)."""
    return load_models(config.models).with_block_method(config.classify.method)


def build_nodes(config: PipelineConfig, models: TerrainModels | None = None) -> list[Node]:
    """Every processing stage: features, one classifier per modality the stream runs, fuse, map, and the
    near-to-far learner with its head's classifier (:func:`learning_runs`)."""
    models = (models or load_models(config.models)).with_block_method(config.classify.method)
    learning = learning_runs(config, BundleInfo.of(models).class_names)
    return [
        build_node("features", config, models),
        *(build_node("classify", config, models, modality=m) for m in models.modalities_),
        build_node("fuse", config, models),
        build_node("map", config, models),
        *(
            (build_node("learn", config, models), build_node("classify", config, models, modality=LEARNED))
            if learning
            else ()
        ),
    ]


def run_in_process(
    config: PipelineConfig,
    inputs: Iterable[Envelope],
    models: TerrainModels | None = None,
    *,
    listeners: Collection[str] | None = None,
) -> Iterator[Envelope]:
    """The whole chain in this process (no zenoh): every input and every published envelope, in order.

    ``listeners``: topics someone outside the chain subscribes to (e.g. a recorder's); optional outputs on other
    topics that no stage consumes are not made, as behind zenoh. None: every output is made."""
    nodes = build_nodes(config, models)
    if listeners is not None:
        wanted = {*listeners, *(t for n in nodes for t in n.inputs)}
        for n in nodes:
            n.listened = wanted.__contains__
    return chain(nodes, inputs)
