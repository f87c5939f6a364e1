"""The Rerun layout: entity paths of every stage, the default blueprint, class colours and the legend."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from pipeline.classes import GREY, UNKNOWN, class_colors
from pipeline.mapping.terrain_map import METHODS as MAP_METHODS
from schemas import topics as T

__all__ = ["DIAGNOSTIC_GROUPS", "OVERLAYS", "ViewPaths", "annotation_context", "blueprint", "diagnostic_group",
           "legend"]

OVERLAYS: tuple[str, ...] = (*T.CLASS_IMAGE, "range", "block", *T.FUSED)
"""Class maps drawn over the left camera image: the pixel-wise color and texture classes, the range and block
classes and each fusion method's classes painted on their patches."""

DIAGNOSTIC_GROUPS: dict[str, str] = {
    "throughput": "frames/s end to end, messages/s per stage",
    "latency": "source → stage, ms",
    "processing": "ms a message",
    "problems": "dropped, refused, abstained, waiting",
    "counts": "messages in/out",
}
"""Time-series groups of the diagnostics (one plot each), with their units."""

_GROUP_OF_KEY = {
    "rate_hz": "throughput",
    "latency_ms_p50": "latency", "latency_ms_p99": "latency",
    "processing_ms_p50": "processing", "processing_ms_p99": "processing",
    "in": "counts", "out": "counts",
}


def diagnostic_group(key: str) -> str:
    """The plot a diagnostics key belongs on: rates, latencies, processing times, counts, else problems (drops,
    bad inputs and their per-reason counters, duplicates, frames waiting)."""
    return _GROUP_OF_KEY.get(key, "problems")


class ViewPaths:
    """Entity paths: topics under their namespace (``rover/stereo/points2``); class maps that overlay the left image
    under the left camera (``rover/stereo/left/classes/bayes``), so a 2-D view shows them over the picture."""

    def __init__(self, namespace: str = T.DEFAULT_NAMESPACE) -> None:
        self.namespace = namespace

    def entity(self, topic: str) -> str:
        return T.topic(topic, self.namespace)

    def camera(self, image_topic: str = T.LEFT_IMAGE) -> str:
        """The camera entity (pinhole) of an image topic: ``rover/stereo/left``."""
        return self.entity(image_topic).rsplit("/", 1)[0]

    def overlay(self, name: str) -> str:
        """A class map over the left image: one of :data:`OVERLAYS`."""
        return f"{self.camera()}/classes/{name}"

    @property
    def patches(self) -> str:
        """The patch grid over the left image."""
        return f"{self.camera()}/patches"

    def map_layer(self, layer: str) -> str:
        return f"{self.entity(T.MAP)}/layers/{rr.escape_entity_path_part(layer)}"

    def diagnostics(self, group: str) -> str:
        return f"{self.entity(T.DIAGNOSTICS)}/{group}"

    @property
    def accuracy(self) -> str:
        """Per-frame patch accuracy of each method against the recording's labels."""
        return f"{self.entity('terrain')}/accuracy"

    @property
    def learning(self) -> str:
        """The near-to-far learner: model version, labelled cells, update time."""
        return f"{self.entity('terrain')}/learning"

    @property
    def wheel_labels(self) -> str:
        """Every cell a wheel has labelled, in its class's colour, on the ground (3-D)."""
        return f"{self.entity(T.LEARN_MODEL)}/wheel_labels"

    @property
    def coverage(self) -> str:
        """Share of the left image's pixels in a patch."""
        return f"{self.entity('terrain')}/features/coverage"

    @property
    def rover(self) -> str:
        """A box where the rover is (in ``base_link``)."""
        return self.entity("base_link")

    @property
    def legend(self) -> str:
        return self.entity("legend")


# ---------------------------------------------------------------------------------------------------------------
# class colours


def annotation_context(class_names: Sequence[str], *, unknown_alpha: int = 255) -> rr.AnnotationContext:
    """Ids 0..k-1 -> ``class_names`` with :func:`class_colors`; 255 -> ``unknown`` in grey (``unknown_alpha`` 0
    lets the picture below show through an overlay)."""
    names = list(class_names)
    if len(names) > UNKNOWN:
        raise ValueError(f"class_names: {len(names)} classes do not fit below the unknown id {UNKNOWN}")
    infos = [rr.AnnotationInfo(id=i, label=n, color=c) for i, (n, c) in enumerate(zip(names, class_colors(names),
                                                                                         strict=True))]
    infos.append(rr.AnnotationInfo(id=UNKNOWN, label="unknown", color=(*GREY, unknown_alpha)))
    return rr.AnnotationContext(infos)


def legend(class_names: Sequence[str]) -> dict[str, list]:
    """The legend panel, entity suffix -> archetypes: a filled swatch per class (and ``unknown``) in its colour,
    top to bottom, and the class names in white beside them (a label in the class's own colour would be unreadable
    for dark classes such as rock)."""
    names = [*class_names, "unknown"]
    ids = np.array([*range(len(class_names)), UNKNOWN], dtype=np.uint16)
    rows = 1.5 * np.arange(len(names), dtype=np.float32)
    swatches = rr.Points2D(np.column_stack((np.zeros(len(names)), rows)), radii=0.6, class_ids=ids, show_labels=False)
    text = rr.Points2D(np.column_stack((np.full(len(names), 1.0), rows)), radii=0.01, colors=[(255, 255, 255)],
                       labels=names, show_labels=True)
    return {"swatches": [annotation_context(class_names), swatches], "names": [text]}


# ---------------------------------------------------------------------------------------------------------------
# blueprint


def _camera_view(p: ViewPaths, name: str, *layers: str) -> rrb.Spatial2DView:
    """The left picture (raw or compressed) with ``layers`` (entity paths under the camera) drawn over it."""
    return rrb.Spatial2DView(origin=p.camera(), name=name, contents=["$origin/image_raw/**", *layers])


def _cameras(p: ViewPaths) -> rrb.Tabs:
    return rrb.Tabs(
        _camera_view(p, "left + ground truth", f"{p.camera()}/labels"),
        rrb.Spatial2DView(origin=p.camera(T.RIGHT_IMAGE), name="right", contents=["$origin/image_raw/**"]),
        rrb.Spatial2DView(origin=p.entity(T.DISPARITY), name="stereo depth"),
        rrb.Spatial2DView(origin=p.entity(T.LEFT_DEPTH), name="true depth"),
        _camera_view(p, "patches", p.patches),
        name="cameras",
    )


def _world(p: ViewPaths, ground_boxes: str) -> rrb.Spatial3DView:
    """The 3-D world in the rover's frame, seen from behind and above it: cloud, path, map, one method's patches."""
    return rrb.Spatial3DView(
        origin="/",
        name="world (from behind the rover)",
        contents=[
            f"{p.entity(T.POINTS)}/**",
            p.entity(T.ODOM),
            p.camera(),
            p.rover,
            f"{p.entity(T.FUSED[ground_boxes])}/**",
            f"{p.entity(T.MAP)}/grid",
            p.wheel_labels,
        ],
        spatial_information=rrb.archetypes.SpatialInformation(target_frame="base_link"),
        eye_controls=rrb.EyeControls3D(position=[-6.0, -3.0, 5.0], look_target=[4.0, 0.0, 0.0], eye_up=[0, 0, 1]),
    )


def _series(origin: str, name: str) -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(origin=origin, name=name, plot_legend=rrb.PlotLegend(corner="LeftTop"))


def blueprint(namespace: str = T.DEFAULT_NAMESPACE, *, ground_boxes: str = "bayes") -> rrb.Blueprint:
    """The default layout, a row per concern.

    Top: the cameras (left with the ground truth, right, stereo depth on a fixed range, true depth, the patch
    grid), each modality's classes (and the near-to-far head's) and each fusion method's classes over the left
    picture, and the legend. Middle: the 3-D world seen from behind and above the rover (``ground_boxes``'s patches,
    the map on the ground, the cells the wheels labelled, the path, the point cloud) and the map layers. Bottom:
    accuracy against the labels (the learned head's far field too), the learner's version, labelled cells and update
    time, then the diagnostics grouped by meaning (:data:`DIAGNOSTIC_GROUPS`), all on the ``frame`` timeline.
    """
    p = ViewPaths(namespace)
    modalities = rrb.Tabs(*(_camera_view(p, f"{m} classes", p.overlay(m)) for m in
                            (*T.CLASS_IMAGE, "range", "block", T.LEARNED)),
                          name="modalities")
    fused = rrb.Tabs(*(_camera_view(p, f"fused: {m}", p.overlay(m)) for m in T.FUSED), name="fusion")
    legend = rrb.Spatial2DView(origin=p.legend, name="classes")
    maps = rrb.Tabs(*(rrb.Spatial2DView(origin=p.map_layer(m), name=f"map: {m}") for m in (*MAP_METHODS, "cost")),
                    name="map")
    quality = rrb.Tabs(_series(p.accuracy, "accuracy vs labels"), _series(p.learning, "near-to-far learning"),
                       _series(p.coverage, "patch coverage"))
    diagnostics = rrb.Tabs(*(_series(p.diagnostics(g), f"{g} ({unit})") for g, unit in DIAGNOSTIC_GROUPS.items()))
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(_cameras(p), modalities, fused, legend, column_shares=[3, 3, 3, 1]),
            rrb.Horizontal(_world(p, ground_boxes), maps, column_shares=[3, 2]),
            rrb.Horizontal(quality, diagnostics, column_shares=[1, 2]),
            row_shares=[4, 4, 2],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline="frame", state="collapsed"),
    )
