"""The processing stages of one configuration, built once: for the in-process chain, the CLI and the demo."""

from __future__ import annotations

from collections.abc import Collection, Iterable, Iterator

from pipeline.classify.terrain_models import TerrainModels
from services.io.bundles import load_models
from services.nodes.classify import ClassifyNode
from services.nodes.features import FeaturesNode, serving_policy
from services.nodes.fuse import FuseNode
from services.nodes.mapping import MapNode
from services.runtime.config import PipelineConfig
from services.runtime.node import Envelope, Node, chain

STAGES = ("features", "classify", "fuse", "map")


def build_node(
    name: str,
    config: PipelineConfig,
    models: TerrainModels,
    *,
    modality: str | None = None,
    methods: tuple[str, ...] | None = None,
) -> Node:
    """One stage: ``features``, ``classify`` (with ``modality``), ``fuse`` (with ``methods``) or ``map``."""
    if name == "features":
        return FeaturesNode(models.feature_config, policy=serving_policy(config.features))
    if name == "classify":
        if modality is None:
            raise ValueError("classify needs a modality (color, texture or range)")
        return ClassifyNode(models, modality, stride=config.classify.pixel_stride)
    if name == "fuse":
        return FuseNode(models, methods or config.fuse.methods)
    if name == "map":
        return MapNode(models.setup.classes.names, config.map, resolution=models.feature_config.cell_size)
    raise ValueError(f"unknown stage {name!r}; stages are {', '.join(STAGES)}")


def build_nodes(config: PipelineConfig, models: TerrainModels | None = None) -> list[Node]:
    """Every processing stage: features, one classifier per modality of the models, fuse, map."""
    models = models or load_models(config.models)
    return [
        build_node("features", config, models),
        *(build_node("classify", config, models, modality=m) for m in models.modalities_),
        build_node("fuse", config, models),
        build_node("map", config, models),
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
