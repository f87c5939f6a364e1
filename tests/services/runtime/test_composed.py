"""Stages composed in one process (``terrain service compose``, ``terrain demo --compose``): the same messages as the
stages on their own, in one process and behind zenoh; each hosted stage judges its own session and keeps its own
health."""

from __future__ import annotations

from itertools import islice

import pytest

from schemas import topics as T
from services.cli import main
from services.commands.demo import composed_specs, heads, service_specs
from services.commands.results.regress import compare
from services.commands.service import parse_composed_stage
from services.nodes.replay import recording_envelopes, stamp_envelopes
from services.nodes.stages import build_node, build_nodes, stream_models
from services.runtime.composed import ComposedNode
from services.runtime.config import PipelineConfig
from services.runtime.node import Envelope, chain
from services.runtime.paths import REPO_ROOT
from services.runtime.sessions import SessionGate

BEACH = REPO_ROOT / "recordings" / "beach.mcap"
FRAMES = 4
COMPARED = (*T.CLASS.values(), *T.FUSED.values(), T.CLASS_LEARNED, T.MAP, T.MAP_OCCUPANCY, T.DONE)
"""What the stages send that the comparison holds byte for byte (not the learner's refit time, not health)."""


@pytest.fixture(scope="module")
def stream():
    config = PipelineConfig()
    models = stream_models(config)
    inputs = [e for envs in islice(recording_envelopes(BEACH), FRAMES) for e in stamp_envelopes(envs)]
    return config, models, inputs


def _sent(envelopes) -> list[tuple[str, int, bytes]]:
    return sorted((e.topic, e.sequence, e.encode()) for e in envelopes if e.topic in COMPARED)


def test_the_composed_stages_send_what_they_send_on_their_own(stream):
    config, models, inputs = stream
    alone = build_nodes(config, models)  # features, the classifiers, fuse, map, the learner, its head
    expected = _sent(chain(alone, inputs))
    nodes = build_nodes(config, models)
    hosted = [n for n in nodes if n.name != "features" and n.name != "learn"]
    composed = ComposedNode(hosted)
    got = list(chain([nodes[0], composed, next(n for n in nodes if n.name == "learn")], inputs))
    assert len(expected) >= FRAMES * len(COMPARED) - FRAMES  # every frame's classes, fused, map and done
    assert _sent(got) == expected
    # what the hosted stages send one another only goes out when someone listens outside
    composed.listened = lambda topic: False
    assert all(not n.listened(T.CLASS_IMAGE["color"]) for n in hosted)
    assert all(n.listened(T.CLASS["color"]) for n in hosted)  # fuse takes it: made for it


def test_each_hosted_stage_has_its_own_gate_health_and_inputs_from_outside(stream):
    config, models, _ = stream
    fuse, mapping = build_node("fuse", config, models), build_node("map", config, models)
    composed = ComposedNode([fuse, mapping])
    assert composed.name == "fuse+map"
    assert T.FUSED["bayes"] not in composed.inputs and T.FUSED["bayes"] in composed.internal  # fuse sends it to map
    assert set(composed.inputs) >= {T.PATCH_FEATURES, *(T.CLASS[m] for m in models.modalities_)}
    composed.gate = SessionGate(0x1234)
    assert fuse.gate is not mapping.gate and fuse.gate.pinned == mapping.gate.pinned == 0x1234
    # another session than the run's: refused before any hosted stage sees it, and counted
    foreign = Envelope(T.PATCH_FEATURES, "terrain_msgs/msg/PatchFeatures", 0, 0.0, data=b"", source=0x9999)
    assert not composed.admit(foreign) and composed.gate.refused == 1
    assert composed.admit(Envelope(T.PATCH_FEATURES, "terrain_msgs/msg/PatchFeatures", 0, 0.0, data=b"", source=0x1234))
    names = [h.decode().status[0].name for h in composed.health(0)]
    assert names == ["fuse+map", "fuse", "map"]


def test_a_stage_fed_through_zenohs_channels_is_not_hosted(stream):
    config, models, _ = stream
    with pytest.raises(ValueError, match="learn: fed through zenoh's channels"):
        ComposedNode([build_node("learn", config, models)])
    with pytest.raises(ValueError, match="cannot compose learn"):
        composed_specs(
            service_specs("tcp/127.0.0.1:7447", None, ("color",), record=None, rrd=None, learning=True),
            ("learn", "fuse"),
            [],
        )
    with pytest.raises(ValueError, match="a composed stage is one of"):
        parse_composed_stage("classify")
    assert parse_composed_stage("classify:range") == ("classify", "range")


def test_the_composed_process_is_restarted_where_its_stages_were():
    specs = service_specs(
        "tcp/127.0.0.1:7447",
        None,
        ("color", "range"),
        record=None,
        rrd=None,
        learning=True,
        compose=[heads(("color", "range"), True)],
    )
    by_name = {s.name: s for s in specs}
    group = "classify_color+classify_range+fuse+map+classify_learned"
    assert list(by_name) == ["router", "features", group, "learn"]
    assert by_name[group].argv[:8] == [
        "service",
        "compose",
        "classify:color",
        "classify:range",
        "fuse",
        "map",
        "classify:learned",
        "--connect",
    ]
    assert by_name[group].restart_with == ("features",)
    assert by_name["router"].restart_with == ("features", group)


def test_the_demo_composed_maps_what_the_stages_map_in_one_process(tmp_path, capsys):
    """Behind zenoh, the composed stages' results equal the whole chain's in one process (``terrain regress``'s
    baseline), frame by frame and cell by cell."""
    assert main(["demo", "--compose", "--max-frames", "3", "--name", "c", "--results", str(tmp_path), "--no-rrd"]) == 0
    printed = capsys.readouterr().out
    assert "classify_color+classify_texture+classify_range+fuse+map+classify_learned" in printed
    baseline = tmp_path / "baseline.mcap"
    assert main(["regress", str(BEACH), "--max-frames", "3", "--update", "--baseline", str(baseline)]) == 0
    report = compare(tmp_path / "c", baseline)
    assert report.passed, report.first_difference
    assert {f.sequence for f in report.frames} == {0, 1, 2}
    assert report.map_layers and all(x.agreement == 1.0 for x in report.map_layers)
