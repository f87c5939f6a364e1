"""Bad input: one clear message naming topic/field, counted on diagnostics, the frames around it go on."""

from __future__ import annotations

import json
import logging
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import rerun as rr

from pipeline.classes import BEACH, ClassSet
from pipeline.features.frame import FeatureConfig
from schemas import codec
from schemas import topics as T
from schemas.images import compressed_image_array, image_msg
from services.cli import main
from services.io.bundles import BundleError, load_models
from services.nodes.replay import recording_envelopes, stamp_envelopes
from services.nodes.stages import build_nodes
from services.nodes.view import ViewNode
from services.runtime.config import ConfigError, load_config
from services.runtime.node import Envelope, run
from services.runtime.paths import REPO_ROOT

MODELS = REPO_ROOT / "recordings" / "beach.models"
ALL = [0, 1, 2, 3, 4, 5]


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    folder = tmp_path_factory.mktemp("bad_input")
    (folder / "beach.toml").write_text("training_fraction = 0.5\n")
    rec = folder / "small.mcap"
    args = ["synth", "--config", str(folder / "beach.toml"), "--frames", "6", "--scale", "0.25", "--seed", "5"]
    assert main([*args, "--out", str(rec)]) == 0
    frames = [stamp_envelopes(f, 1.0) for f in recording_envelopes(rec)]
    return rec, load_models(MODELS), frames


def _copy(frames):
    return [[Envelope(e.topic, e.typename, e.sequence, e.source_time, e.data) for e in f] for f in frames]


def _chain(frames, models):
    """Every stage plus the viewer (an in-memory Rerun stream), each envelope driven through ``run``."""
    nodes = [*build_nodes(load_config(None), models), ViewNode(rr.RecordingStream("bad-input-test"))]
    outs: list[Envelope] = []

    def feed(env: Envelope) -> None:
        outs.append(env)
        for n in nodes:
            if env.topic in n.inputs:
                published: list[Envelope] = []
                run(n, [env], published.append)
                for o in published:
                    feed(o)

    for f in frames:
        for e in f:
            feed(e)
    done = sorted(o.sequence for o in outs if o.topic == T.DONE and o.decode().ok)
    refused = sorted(o.sequence for o in outs if o.topic == T.DONE and not o.decode().ok)
    lefts = sorted({e.sequence for f in frames for e in f if e.topic in (T.LEFT_IMAGE, LEFT_C)})
    return {n.name: n for n in nodes}, done, refused, lefts


def _at(frames, seq, topic, fn):
    for f in frames:
        for i, e in enumerate(f):
            if e.sequence == seq and e.topic == topic:
                f[i] = fn(e)
    return frames


def _remsg(e: Envelope, fn) -> Envelope:
    msg = codec.decode(e.encode(), e.typename)
    fn(msg)
    return Envelope(e.topic, e.typename, e.sequence, e.source_time, codec.encode(msg))


def _raw(e: Envelope, *, encoding: str | None = None, shape=None, dtype=np.uint8) -> Envelope:
    """The compressed image of ``e`` as a raw Image (on the raw topic), optionally re-shaped or re-labelled."""
    msg = codec.decode(e.data, e.typename)
    img = compressed_image_array(msg) if shape is None else np.zeros(shape, dtype)
    out = image_msg(img, stamp_ns=codec.stamp_ns(msg.header), frame_id=msg.header.frame_id)
    if encoding:
        out.encoding = encoding
    return Envelope(
        e.topic.replace("/compressed", ""), "sensor_msgs/msg/Image", e.sequence, e.source_time, codec.encode(out)
    )


LEFT_C, RIGHT_C = T.LEFT_IMAGE_COMPRESSED, T.RIGHT_IMAGE_COMPRESSED
INFO_TOPICS = (T.LEFT_CAMERA_INFO, T.RIGHT_CAMERA_INFO)


def _resized_info(e: Envelope, width: int, height: int) -> Envelope:
    """The camera_info of ``e`` for a ``width`` x ``height`` image (principal point at its centre)."""
    msg = codec.decode(e.data, e.typename)
    msg.width, msg.height = width, height
    k, p = np.array(msg.k, dtype=np.float64), np.array(msg.p, dtype=np.float64)
    k[2], k[5], p[2], p[6] = width / 2, height / 2, width / 2, height / 2
    msg.k, msg.p = k, p
    return Envelope(e.topic, e.typename, e.sequence, e.source_time, codec.encode(msg))


def _garbage(e):
    return Envelope(e.topic, e.typename, e.sequence, e.source_time, b"\x00\x01\x00\x00garbage")


# a refused odometry leaves a 2 s gap around frame 2 of the 1 Hz traverse: wider than the interpolation limit
NO_POSE_2 = "frame 2: no pose at 2000000000 ns: odom -> base_link: a 2.000 s gap around 2.000 s"

CASES = {
    # name: (mutation of the frames, node that counts it, counter, text in its last_error, frames mapped)
    "undecodable payload": (
        lambda f: _at(f, 2, LEFT_C, _garbage),
        "features",
        "bad",
        "cannot decode stereo/left/image_raw/compressed as sensor_msgs/msg/CompressedImage",
        [0, 1, 3, 4, 5],
    ),
    "unknown schema": (
        lambda f: _at(f, 2, LEFT_C, lambda e: Envelope(e.topic, "foo_msgs/msg/Bar", 2, 1.0, e.data)),
        "features",
        "bad",
        "a foo_msgs/msg/Bar where sensor_msgs/msg/CompressedImage goes",
        [0, 1, 3, 4, 5],
    ),
    "unsupported encoding": (
        lambda f: _at(f, 2, LEFT_C, lambda e: _raw(e, encoding="nv21")),
        "features",
        "bad",
        "stereo/left/image_raw as sensor_msgs/msg/Image (field 'encoding'): unsupported encoding",
        [0, 1, 3, 4, 5],
    ),
    "float image": (
        lambda f: _at(f, 2, LEFT_C, lambda e: _raw(e, shape=(120, 160), dtype=np.float32)),
        "features",
        "bad",
        "stereo/left/image_raw: the pipeline takes 8-bit RGB or mono images",
        [0, 1, 3, 4, 5],
    ),
    "size disagrees with camera_info": (
        lambda f: _at(f, 2, LEFT_C, lambda e: _raw(e, shape=(60, 80, 3))),
        "features",
        "bad",
        "stereo/left/image_raw: image is 80x60 but stereo/left/camera_info says 160x120 (fields width, height)",
        [0, 1, 3, 4, 5],
    ),
    "right never pairs": (
        lambda f: [[e for e in fr if not (e.sequence == 2 and e.topic == RIGHT_C)] for fr in f],
        "features",
        "dropped",
        "frame 2: left image at 2000000000 ns never paired",
        [0, 1, 3, 4, 5],
    ),
    "bad camera_info": (
        lambda f: _at(f, 0, T.LEFT_CAMERA_INFO, lambda e: _remsg(e, lambda m: setattr(m, "k", np.zeros(9)))),
        "features",
        "bad",
        "cannot decode stereo/left/camera_info as sensor_msgs/msg/CameraInfo: fx must be",
        ALL,
    ),
    "NaN odometry": (
        lambda f: _at(f, 2, T.ODOM, lambda e: _remsg(e, lambda m: setattr(m.pose.pose.position, "x", float("nan")))),
        "features",
        "dropped",
        NO_POSE_2,
        [0, 1, 3, 4, 5],
    ),
    "zero quaternion": (
        lambda f: _at(
            f, 2, T.ODOM, lambda e: _remsg(e, lambda m: [setattr(m.pose.pose.orientation, a, 0.0) for a in "xyzw"])
        ),
        "features",
        "dropped",
        NO_POSE_2,
        [0, 1, 3, 4, 5],
    ),
    # no valid disparity: no ground patch to classify; the frame ends with the reason, not "mapped" with nothing
    "blank right (all-invalid disparity)": (
        lambda f: _at(f, 2, RIGHT_C, lambda e: _raw(e, shape=(120, 160, 3))),
        "features",
        "dropped",
        "frame 2: no patches in the 160x120 frame",
        [0, 1, 3, 4, 5],
    ),
    "tiny 8x8 frame": (
        lambda f: [
            [
                _raw(e, shape=(8, 8, 3))
                if e.sequence == 2 and e.topic in (LEFT_C, RIGHT_C)
                else _resized_info(e, 8, 8)
                if e.sequence == 2 and e.topic in INFO_TOPICS
                else e
                for e in fr
            ]
            for fr in f
        ],
        "features",
        "dropped",
        "frame 2: no patches in the 8x8 frame",
        [0, 1, 3, 4, 5],
    ),
}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_input_is_counted_and_the_frames_around_it_go_on(setup, case, caplog):
    _, models, frames = setup
    mutate, node, counter, text, expected = CASES[case]
    with caplog.at_level(logging.WARNING):
        nodes, done, refused, lefts = _chain(mutate(_copy(frames)), models)
    assert done == expected
    # every frame ends: mapped, or answered by the stages that refused it
    assert sorted(set(done) | set(refused)) == lefts and not set(done) & set(refused)
    if node is None:  # valid input that the pipeline handles: nothing counted anywhere
        assert all(n.stats.bad == 0 and n.stats.dropped == 0 for n in nodes.values())
        return
    stats = nodes[node].stats
    assert getattr(stats, counter) == 1, (stats.bad, stats.dropped, stats.last_error)
    assert text in stats.last_error
    # on rover/diagnostics: the counter and the message, level WARN
    status = codec.decode(nodes[node].diagnostics(0).encode(), "diagnostic_msgs/msg/DiagnosticArray").status[0]
    values = {kv.key: kv.value for kv in status.values}
    assert values[counter] == "1" and status.level == 1 and text in status.message
    assert text in caplog.text
    # consumers of the same topic count it too; the stages after them see nothing bad
    assert nodes["fuse"].stats.bad == 0 and nodes["map"].stats.bad == 0


def test_missing_camera_info_is_reported_while_frames_wait(setup):
    _, models, frames = setup
    f = [[e for e in fr if e.topic != T.LEFT_CAMERA_INFO] for fr in _copy(frames)]
    nodes, done, _, _ = _chain(f, models)
    assert done == []
    assert nodes["features"].stats.last_error == "6 frames wait for stereo/left/camera_info"
    # with a short queue the waiting frames are given up and counted as dropped
    features = nodes["features"]
    features.frames.policy = replace(features.frames.policy, max_pending=2)
    run(features, [e for e in _copy(frames)[0] if e.topic == LEFT_C], lambda e: None)
    assert features.stats.dropped >= 1 and "no stereo/left/camera_info" in features.stats.last_error


def test_downstream_payloads_are_validated_on_arrival(setup):
    _, models, frames = setup
    nodes = {n.name: n for n in build_nodes(load_config(None), models)}
    # a PatchFeatures whose arrays disagree with n_patches, and a PatchClasses with the wrong class names
    good = []
    for n in nodes.values():
        if n.name == "features":
            for e in _copy(frames)[0]:
                run(n, [e], good.append)
    feats = next(e for e in good if e.topic == T.FEATURES)
    for name, topic in (
        ("classify_color", T.FEATURES),
        ("classify_range", T.PATCH_FEATURES),
        ("fuse", T.PATCH_FEATURES),
    ):
        sent = next(e for e in good if e.topic == topic)
        short = _remsg(sent, lambda m: setattr(m, "pixel_counts", np.asarray(m.pixel_counts)[:-1]))
        stats = run(nodes[name], [short], lambda e: None)
        assert stats.bad == 1 and stats.last_error.startswith(f"{topic}: "), stats.last_error
        assert "(field 'pixel_counts'): holds" in stats.last_error
    nodes["classify_color"].new_source()  # the refused frame forgotten
    color = []
    run(nodes["classify_color"], [feats, *(e for e in _copy(frames)[0] if e.topic == LEFT_C)], color.append)
    cls = next(e for e in color if e.topic == T.CLASS["color"])
    renamed = _remsg(cls, lambda m: setattr(m, "class_names", ["a", "b", "c"]))
    stats = run(nodes["fuse"], [renamed], lambda e: None)
    assert stats.bad == 2 and "terrain/class/color: class_names ['a', 'b', 'c'] are not the models'" in stats.last_error


@pytest.mark.parametrize(
    ("toml", "message"),
    [
        ("[features]\nsync_tolerance_ms = -1\n", "features.sync_tolerance_ms: must be a number >= 0, got -1.0"),
        ("[replay]\nwindow = 0\n", "replay.window: must be a number >= 1, got 0"),
        ('[fuse]\nmethods = ["bayes", "vote"]\n', "fuse.methods: unknown method 'vote'"),
        ("[classify]\npixel_stride = 0\n", "classify.pixel_stride: must be a number >= 1, got 0"),
        ('[features]\nmono = "yes"\n', "features.mono: expected true or false, got 'yes'"),
        ("[features]\nmax_pending = 2.5\n", "features.max_pending: expected an integer, got 2.5"),
        ("[map]\nwindow_cells = [512]\n", "map.window_cells: expected two positive integers"),
        ("[map.cost]\nrock = 500\n", "map.cost.rock: a cost must be a number in 0..100, got 500"),
        ('[map]\noccupancy_method = "vote"\n', "map.occupancy_method: unknown method 'vote'"),
        ("[features]\nsync_tol = 5\n", "features: unknown key(s) sync_tol"),
        ("[features\n", "not valid TOML"),
    ],
)
def test_bad_config_is_refused_at_start_naming_the_key(setup, tmp_path, capsys, toml, message):
    path = tmp_path / "pipeline.toml"
    path.write_text(toml)
    with pytest.raises(ConfigError, match="pipeline.toml"):
        load_config(path)
    rec = str(setup[0])
    assert main(["regress", rec, "--baseline", rec, "--config", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err and str(path) in err and "Traceback" not in err


def test_bad_bundles_are_refused_naming_the_file(tmp_path):
    import shutil

    corrupt = tmp_path / "corrupt"
    shutil.copytree(MODELS, corrupt)
    (corrupt / "arrays.npz").write_bytes(b"PK\x03\x04 not a zip")
    with pytest.raises(BundleError, match=f"model bundle {corrupt} is corrupt"):
        load_models(corrupt)
    truncated = tmp_path / "truncated"
    shutil.copytree(MODELS, truncated)
    text = (truncated / "bundle.json").read_text()
    (truncated / "bundle.json").write_text(text[: len(text) // 2])
    with pytest.raises(BundleError, match=f"model bundle {truncated} is corrupt"):
        load_models(truncated)
    other = FeatureConfig(cell_size=0.4)
    with pytest.raises(BundleError, match="another feature configuration .*'cell_size': \\(0.2, 0.4\\)"):
        load_models(MODELS, feature_config=other)
    wrong = ClassSet(("rock", "soil"), ((0, 0, 0), (1, 1, 1)))
    with pytest.raises(BundleError, match="bundle classes .* differ from the expected \\('rock', 'soil'\\)"):
        load_models(MODELS, classes=wrong)
    edited = tmp_path / "edited"
    shutil.copytree(MODELS, edited)
    state = json.loads((edited / "bundle.json").read_text())
    del state["modalities"]["color"]["prefix"]
    (edited / "bundle.json").write_text(json.dumps(state))
    with pytest.raises(BundleError, match="corrupt or incomplete: KeyError"):
        load_models(edited)


def test_commands_given_bad_recordings_exit_2_in_one_line(setup, tmp_path, capsys):
    rec, _, _ = setup
    cases = {
        "empty.mcap": (b"", "empty file (0 bytes)"),
        "text.mcap": (b"just text", "not an MCAP file"),
    }
    data = Path(rec).read_bytes()
    from mcap.reader import make_reader

    with open(rec, "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[0]
    broken = bytearray(data)
    mid = chunk.chunk_start_offset + chunk.chunk_length // 2
    broken[mid : mid + 16] = bytes(16)
    cases["corrupt.mcap"] = (bytes(broken), "corrupted zstd chunk")
    for name, (content, message) in cases.items():
        path = tmp_path / name
        path.write_bytes(content)
        for argv in (["info", str(path)], ["regress", str(path), "--baseline", str(path)]):
            assert main(argv) == 2, argv
            err = capsys.readouterr().err
            assert err.strip().count("\n") == 0 and message in err and str(path) in err, (argv, err)
    # a truncated file is read up to the cut and says where it stopped
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    assert main(["info", str(cut)]) == 0
    assert "TRUNCATED at byte" in capsys.readouterr().out


@pytest.fixture(scope="module")
def fused_and_classes():
    """The first two frames of the bundled traverse through the stages in one process: fused bayes envelopes and
    the color classes."""
    from itertools import islice

    from services.nodes.stages import run_in_process
    from services.runtime.paths import BUNDLED_TRAVERSE

    inputs = (e for envs in islice(recording_envelopes(BUNDLED_TRAVERSE), 2) for e in envs)
    envs = list(run_in_process(load_config(None), inputs, listeners=(T.FUSED["bayes"], T.CLASS["color"])))
    fused, color = ([e for e in envs if e.topic == topic] for topic in (T.FUSED["bayes"], T.CLASS["color"]))
    assert len(fused) == len(color) == 2
    return fused, color


def _mutated(env, change):
    msg = codec.decode(env.encode(), env.typename)
    change(msg)
    return Envelope(env.topic, env.typename, env.sequence, env.source_time, codec.encode(msg))


def _answers(node, envs):
    published = []
    run(node, envs, published.append)
    return [(e.sequence, e.decode().ok, e.decode().message) for e in published if e.topic == T.DONE]


def test_a_rover_pose_beyond_the_map_window_is_refused_and_ends_its_frame(fused_and_classes):
    from services.nodes.mapping import MapNode

    fused, _ = fused_and_classes
    node = MapNode(BEACH.names)
    far = _mutated(fused[1], lambda m: setattr(m.rover_pose.position, "x", 1e7))
    (first, second) = _answers(node, [fused[0], far])
    assert first[:2] == (0, True) and second[:2] == (1, False)
    assert "rover at (1e+07, " in second[2] and "beyond the 102.4 m map window (field rover_pose)" in second[2]
    assert node.stats.bad == 1 and node.frames == 1  # the map kept its cells


def test_posteriors_that_are_no_distribution_are_refused_where_they_enter(fused_and_classes):
    from services.nodes.mapping import MapNode

    fused, _ = fused_and_classes

    def first_row_half_nan(m) -> None:
        m.posteriors = np.array(m.posteriors)
        m.posteriors[:2] = [float("nan"), 0.5]

    nan_row = _mutated(fused[0], first_row_half_nan)
    ((seq, ok, message),) = _answers(MapNode(BEACH.names), [nan_row])
    assert (seq, ok) == (0, False) and "field 'posteriors'" in message and "patch 0 posteriors" in message


def test_a_bundle_of_another_class_set_is_refused_per_frame_in_fuse_and_at_start_by_the_map(fused_and_classes):
    from pipeline.classes import MARS
    from pipeline.classify.class_setup import MARS_SETUP
    from pipeline.classify.terrain_models import TerrainModels
    from services.nodes.fuse import FuseNode
    from services.nodes.mapping import MapNode
    from services.runtime.config import MapSection

    _, color = fused_and_classes
    node = FuseNode(load_models(load_config(None).models))
    node.models = TerrainModels(MARS_SETUP)  # fuse given a Mars bundle, the classifiers the traverse's
    ((seq, ok, message),) = _answers(node, color[:1])
    assert (seq, ok) == (0, False)
    assert "class_names ['rock', 'sand', 'grass'] are not the models' ['rock', 'sand']" in message
    with pytest.raises(ConfigError, match=r"no cost for the models' classes \['mixed'\]"):
        MapNode(MARS.names, MapSection(cost={"rock": 100, "sand": 10}))
