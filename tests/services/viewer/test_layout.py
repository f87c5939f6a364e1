"""The default layout: frames/s end to end on a plot of its own, and a legend of flat swatches with every name."""

from __future__ import annotations

import numpy as np
import pytest
import rerun.blueprint as rrb

from pipeline.classes import UNKNOWN, class_colors
from services.viewer import layout
from services.viewer.layout import FRAMES_PER_S, LEGEND_GAP, ViewPaths, legend, legend_context, legend_swatches

CLASSES = ("rock", "sand", "grass", "smooth", "rough")


def _views(container: object) -> list[object]:
    """Every view under ``container``, depth first."""
    if isinstance(container, rrb.View):
        return [container]
    return [v for part in getattr(container, "contents", []) for v in _views(part)]


def test_frames_per_second_has_a_plot_of_its_own() -> None:
    views = {v.name: v for v in _views(layout.blueprint().root_container)}
    frames = views["frames/s end to end"]
    assert isinstance(frames, rrb.TimeSeriesView)
    assert frames.origin == f"rover/diagnostics/throughput/{FRAMES_PER_S}"
    messages = views["throughput (messages/s per stage)"]
    assert messages.origin == "rover/diagnostics/throughput"
    assert messages.contents == ["$origin/**", f"- $origin/{FRAMES_PER_S}"]  # the stages' message rates only
    for group in ("latency", "processing", "problems", "counts"):
        assert any(name.startswith(f"{group} (") for name in views)


def test_the_legend_has_a_full_title_and_is_not_hidden_in_tabs() -> None:
    top = layout.blueprint().root_container.contents[0]
    assert isinstance(top.contents[-1], rrb.Spatial2DView)
    assert top.contents[-1].name == "class legend" and top.contents[-1].origin == ViewPaths().legend


def test_legend_swatches_are_flat_bars_with_room_for_their_names() -> None:
    image = legend_swatches(CLASSES)
    ids = [*range(len(CLASSES)), UNKNOWN]
    pitch = image.shape[0] // len(ids)
    assert image.dtype == np.uint8 and image.shape[0] == pitch * len(ids)
    for row, class_id in enumerate(ids):
        bar = image[row * pitch : (row + 1) * pitch]
        filled = (bar == class_id).all(axis=1)
        assert filled.any() and (bar[~filled] == LEGEND_GAP).all()  # one flat colour, then the gap for the name
        assert not filled[-1]
    assert set(np.unique(image)) == {*ids, LEGEND_GAP}


def test_legend_names_every_class_in_white_under_its_swatch() -> None:
    parts = legend(CLASSES)
    assert set(parts) == {"swatches", "names"}
    names = parts["names"][0]
    assert names.labels.pa_array.to_pylist() == [*CLASSES, "unknown"]
    assert names.colors.pa_array.to_pylist() == [0xFFFFFFFF]
    positions = np.array(names.positions.pa_array.to_pylist())
    image = legend_swatches(CLASSES)
    assert (positions[:, 0] == image.shape[1] / 2).all()  # centred: Rerun writes a label centred under its point
    assert (np.diff(positions[:, 1]) > 0).all() and positions[-1, 1] < image.shape[0]


def test_legend_context_colours_every_class_and_hides_the_gap() -> None:
    context = legend_context(CLASSES).context.pa_array.to_pylist()[0]
    infos = {c["class_id"]: c["class_description"]["info"] for c in context}
    colors = class_colors(CLASSES)
    for i, name in enumerate(CLASSES):
        r, g, b = colors[i]
        assert infos[i]["label"] == name and infos[i]["color"] == (r << 24 | g << 16 | b << 8 | 255)
    assert infos[UNKNOWN]["label"] == "unknown" and infos[UNKNOWN]["color"] & 0xFF == 255  # opaque in the legend
    assert infos[LEGEND_GAP]["color"] & 0xFF == 0  # transparent
    assert len({infos[i]["color"] for i in range(len(CLASSES))}) == len(CLASSES)  # rock and rough differ
    with pytest.raises(ValueError, match="gap id"):
        legend_context([f"c{i}" for i in range(LEGEND_GAP)])
