"""The streaming stages chained in one process on a small synthesised traverse: outputs, dedup, bad input, mono."""

from __future__ import annotations

from collections import Counter
from dataclasses import replace

import numpy as np
import pytest

from pipeline.features.color import color_features
from pipeline.features.frame import FeatureConfig
from schemas import topics as T
from schemas.images import image_array
from services.cli import main
from services.io.bundles import BundleInfo, load_models
from services.io.messages import classes_from_msg, features_from_msg
from services.nodes import classify as classify_node
from services.nodes import fuse as fuse_node
from services.nodes.classify import with_pixel_features
from services.nodes.features import decode_image
from services.nodes.replay import recording_envelopes, stamp_envelopes
from services.nodes.stages import build_nodes, run_in_process
from services.runtime.config import ClassifySection, FeaturesSection, PipelineConfig
from services.runtime.node import Envelope, run

FEATURE_TOPICS = (T.FEATURES, T.PATCH_FEATURES)
"""The features with their pixel id image, and without (the stages that read patches only)."""


@pytest.fixture(scope="module")
def small(small_trained_traverse):
    """The shared small traverse (tests/services/conftest.py): (recording, its models, a config naming them)."""
    rec, folder = small_trained_traverse
    models = load_models(folder, feature_config=FeatureConfig())
    return rec, models, PipelineConfig(models=folder)


def frames(rec, n=None):
    for i, envs in enumerate(recording_envelopes(rec)):
        if n is not None and i >= n:
            return
        yield stamp_envelopes(envs)


def test_every_frame_flows_through_every_stage(small):
    rec, models, config = small
    outs = list(run_in_process(config, (e for f in frames(rec) for e in f), models))
    counts = Counter(e.topic for e in outs)
    for topic in (
        T.FEATURES,
        T.CLASS["color"],
        T.CLASS["texture"],
        T.CLASS["range"],
        T.FUSED["bayes"],
        T.FUSED["meta"],
        T.FUSED["data"],
        T.MAP,
        T.MAP_OCCUPANCY,
        T.DONE,
    ):
        assert counts[topic] == 8, topic
    done = [e.decode() for e in outs if e.topic == T.DONE]
    assert [d.sequence for d in done] == list(range(8))
    feats = features_from_msg(next(e for e in outs if e.topic == T.FEATURES).decode())
    fused = classes_from_msg(next(e for e in outs if e.topic == T.FUSED["bayes"]).decode())
    assert feats.has_range and feats.grid.kind == "ground"
    assert fused.posteriors.shape == (feats.grid.n_patches, 3)
    ok = np.isfinite(fused.posteriors).all(1)
    np.testing.assert_allclose(fused.posteriors[ok].sum(1), 1.0, atol=1e-5)
    # latency is measured from the source's publish time
    assert all(e.source_time > 0 for e in outs if e.topic == T.FUSED["bayes"])


def test_outputs_nobody_listens_to_are_not_made_and_the_rest_is_unchanged(small):
    rec, models, config = small
    everything = list(run_in_process(config, (e for f in frames(rec, 3) for e in f), models))
    recorded = list(run_in_process(config, (e for f in frames(rec, 3) for e in f), models, listeners=(T.MAP,)))
    optional = {T.DISPARITY, T.POINTS, *T.CLASS_IMAGE.values(), *T.CLASS_POSTERIORS.values()}
    assert optional <= {e.topic for e in everything}
    assert not optional & {e.topic for e in recorded}
    kept = [e for e in everything if e.topic not in optional]
    assert [(e.topic, e.sequence, e.data) for e in recorded] == [(e.topic, e.sequence, e.data) for e in kept]


def test_resent_frames_are_processed_once(small):
    rec, models, config = small
    first = list(frames(rec, 3))
    inputs = [e for f in first for e in f] + [
        Envelope(e.topic, e.typename, e.sequence, e.source_time, e.data) for e in first[2]
    ]
    nodes = build_nodes(config, models)
    outs = list(run_in_process(config, inputs, models))
    done = [e.decode() for e in outs if e.topic == T.DONE]
    assert [d.sequence for d in done] == [0, 1, 2]  # features drops the re-sent frame 2: no second pass
    assert sum(1 for e in outs if e.topic == T.FUSED["bayes"]) == 3
    del nodes


def test_bad_input_is_counted_and_the_stage_goes_on(small):
    rec, models, config = small
    features = build_nodes(config, models)[0]
    good = next(frames(rec, 1))
    bad = Envelope(T.LEFT_IMAGE_COMPRESSED, "sensor_msgs/msg/CompressedImage", 7, 0.0, b"\x00\x01garbage")
    published = []
    stats = run(features, [bad, *(e for e in good if e.topic in features.inputs)], published.append)
    assert stats.bad == 1 and "stereo/left/image_raw/compressed" in stats.last_error
    assert any(e.topic == T.FEATURES for e in published)


def test_mono_recording_runs_without_range(small, tmp_path):
    rec, models, config = small
    mono = [[e for e in f if "right" not in e.topic] for f in frames(rec, 3)]
    config = replace(config, features=FeaturesSection(mono=True))
    outs = list(run_in_process(config, (e for f in mono for e in f), models))
    feats = [features_from_msg(e.decode()) for e in outs if e.topic == T.FEATURES]
    assert len(feats) == 3 and not any(f.has_range for f in feats)
    assert all(f.grid.kind == "block" for f in feats)
    done = [e.decode() for e in outs if e.topic == T.DONE]
    assert len(done) == 3 and all(d.ok and d.message.startswith("unmapped: image-block patches") for d in done)
    from services.io.recording_writer import RecordingWriter
    from services.io.results import read_results

    with RecordingWriter(tmp_path / "mono.mcap") as w:
        for e in outs:
            if e.topic in (T.DONE, T.FEATURES, T.MAP):
                w.write(T.topic(e.topic), e.decode())
    res = read_results(tmp_path / "mono.mcap", every_map=True)  # a streaming run's: classified, not mapped
    assert (res.done, sorted(res.unmapped), res.refused, res.unconfirmed) == (set(), [0, 1, 2], {}, {})
    rng = classes_from_msg(next(e for e in outs if e.topic == T.CLASS["range"]).decode())
    assert np.isnan(rng.posteriors).all()  # range absent, marked so downstream


def test_pixel_stride_keeps_every_patch_and_is_close_to_full_evaluation(small):
    rec, models, config = small
    full = list(run_in_process(config, (e for f in frames(rec, 3) for e in f), models))
    fast_config = replace(config, classify=ClassifySection(pixel_stride=2))
    fast = list(run_in_process(fast_config, (e for f in frames(rec, 3) for e in f), models))
    a = [classes_from_msg(e.decode()) for e in full if e.topic == T.CLASS["color"]]
    b = [classes_from_msg(e.decode()) for e in fast if e.topic == T.CLASS["color"]]
    for x, y in zip(a, b, strict=True):
        assert np.isfinite(x.posteriors).all(1).sum() == np.isfinite(y.posteriors).all(1).sum()  # no patch lost
        assert (x.labels == y.labels).mean() > 0.85  # 0.90 measured at this 160x120 size


def test_a_backlog_of_right_images_keeps_the_ones_waiting_lefts_need(small):
    rec, models, config = small
    features = build_nodes(config, models)[0]
    features.frames.policy = replace(features.frames.policy, max_pending=5)
    stereo = [e for f in frames(rec, 8) for e in f if e.topic in features.inputs]
    lefts = [e for e in stereo if "left/image" in e.topic][:5]
    rights = [e for e in stereo if "right/image" in e.topic]
    others = [e for e in stereo if "image" not in e.topic]
    # 5 lefts waiting for their calibration, then 8 right images (more than max_pending), then calibration and
    # poses: the rights the waiting lefts need must not be trimmed away
    published = []
    stats = run(features, lefts + rights + others, published.append)
    assert stats.bad == 0
    assert sum(1 for e in published if e.topic == T.FEATURES) == 5 and features.unpaired == 0


def test_each_patch_features_message_is_parsed_once_for_every_stage_that_takes_it(small, monkeypatch):
    rec, models, config = small
    calls = []

    def counted(msg):
        calls.append(int(msg.sequence))
        return features_from_msg(msg)

    monkeypatch.setattr(classify_node, "features_from_msg", counted)
    monkeypatch.setattr(fuse_node, "features_from_msg", counted)
    outs = list(run_in_process(config, (e for f in frames(rec, 3) for e in f), models))
    # three classifiers and fuse take every frame's features, each twice (on arrival, then to work): parsed once a
    # message, the one with the pixel ids (colour, texture) and the patches-only one (range, fuse)
    assert sorted(calls) == [0, 0, 1, 1, 2, 2] and sum(1 for e in outs if e.topic == T.FUSED["data"]) == 3


def test_a_classifier_computes_only_its_own_pixel_features(small):
    rec, models, config = small
    features = build_nodes(config, models)[0]
    envs = next(frames(rec, 1))
    published = []
    run(features, [e for e in envs if e.topic in features.inputs], published.append)
    feats = next(e for e in published if e.topic == T.FEATURES).parsed(features_from_msg)
    left = decode_image(next(e for e in envs if e.topic == T.LEFT_IMAGE_COMPRESSED))
    assert feats.color is None and feats.texture is None and feats.camera_to_world.shape == (4, 4)
    color = with_pixel_features(feats, left, models.feature_config, "color")
    texture = with_pixel_features(feats, left, models.feature_config, "texture")
    np.testing.assert_array_equal(color.color, color_features(left))
    assert color.texture is None and texture.color is None and texture.texture.shape == (*left.shape[:2], 3)
    assert with_pixel_features(feats, left, models.feature_config, "range") is feats
    assert color.patch_color is feats.patch_color and feats.color is None  # the shared record is not changed


def test_features_and_map_stages_build_from_the_bundle_info_alone():
    from services.io.bundles import read_bundle_info
    from services.nodes.stages import build_node
    from services.runtime.config import load_config
    from services.runtime.paths import REPO_ROOT

    config = load_config(None)
    info = read_bundle_info(REPO_ROOT / "recordings" / "beach.models")
    assert build_node("features", config, info).config == info.feature_config()
    assert build_node("map", config, info).name == "map"
    with pytest.raises(ValueError, match="needs the trained models"):
        build_node("classify", config, info, modality="color")


def test_fuse_publishes_the_map_stream_last():
    """The map ends a frame on its stream: the other fused outputs must have left fuse before it."""
    from services.nodes.stages import map_stream_last

    assert map_stream_last(("bayes", "meta", "data"), "bayes") == ("meta", "data", "bayes")
    assert map_stream_last(("bayes", "meta", "data"), "meta") == ("bayes", "data", "meta")
    assert map_stream_last(("data",), "bayes") == ("data",)


@pytest.fixture(scope="module")
def small_block(tmp_path_factory):
    """A 320x240 traverse (16 px blocks of every class) and its models with a block classifier (``terrain train
    --block lr_ctx``)."""
    folder = tmp_path_factory.mktemp("block")
    (folder / "beach.toml").write_text("training_fraction = 0.5\n")
    rec = folder / "half.mcap"
    synth = ["synth", "--config", str(folder / "beach.toml"), "--frames", "6", "--scale", "0.5", "--seed", "5"]
    assert main([*synth, "--out", str(rec)]) == 0
    train = ["train", str(rec), "--out", str(folder / "models"), "--max-pixels", "2000", "--block", "lr_ctx"]
    assert main(train) == 0
    return rec, load_models(folder / "models"), PipelineConfig(models=folder / "models")


def test_a_trained_block_classifier_runs_as_a_fourth_modality_and_is_fused(small_block):
    rec, models, config = small_block
    assert models.modalities_ == ("color", "texture", "range", "block")
    outs = list(run_in_process(config, (e for f in frames(rec, 3) for e in f), models))
    counts = Counter(e.topic for e in outs)
    assert counts[T.CLASS["block"]] == 3 and counts[T.FUSED["bayes"]] == 3 and counts[T.DONE] == 3
    block = classes_from_msg(next(e for e in outs if e.topic == T.CLASS["block"]).decode())
    bayes = classes_from_msg(next(e for e in outs if e.topic == T.FUSED["bayes"]).decode())
    assert block.class_names == models.setup.classes.names  # the block classifies into the fused classes
    assert block.posteriors.shape == bayes.posteriors.shape
    bayes_msg = next(e for e in outs if e.topic == T.FUSED["bayes"]).decode()
    assert list(bayes_msg.modalities) == ["color", "texture", "range", "block"]  # the bits of `missing`
    # the same frame's features, classified in this process, give the published block posteriors
    feats = features_from_msg(next(e for e in outs if e.topic == T.FEATURES).decode())
    lefts = (T.LEFT_IMAGE, T.LEFT_IMAGE_COMPRESSED)
    left = decode_image(next(e for f in frames(rec, 1) for e in f if e.topic in lefts))
    post, _, _ = models.classify_modality("block", with_pixel_features(feats, left, models.feature_config, "block"))
    np.testing.assert_allclose(block.posteriors, post, rtol=1e-5, atol=1e-6)


def test_classify_method_thesis_leaves_the_block_out_and_map_stream_block_maps_it(small_block):
    rec, models, config = small_block
    thesis = replace(config, classify=ClassifySection(method="thesis"))
    outs = list(run_in_process(thesis, (e for f in frames(rec, 2) for e in f), models))
    assert T.CLASS["block"] not in {e.topic for e in outs} and Counter(e.topic for e in outs)[T.DONE] == 2
    with pytest.raises(ValueError, match="the models hold the block method 'lr_ctx'"):
        list(run_in_process(replace(config, classify=ClassifySection(method="mlp_ctx")), iter(()), models))
    from services.runtime.config import MapSection

    alone = replace(config, map=MapSection(stream="block"))
    outs = list(run_in_process(alone, (e for f in frames(rec, 2) for e in f), models))
    done = [e.decode() for e in outs if e.topic == T.DONE]
    assert [d.sequence for d in done] == [0, 1] and all(d.ok for d in done)


def test_warming_up_every_stage_leaves_its_outputs_unchanged(small):
    """Each stage's warm-up runs it on the synthetic frame (1,000+ ground patches: the whole code path) and keeps no
    trace of it: the chain then gives the same envelopes, bit for bit, as a cold one."""
    from services.nodes.warm import warm_features
    from services.runtime.node import chain

    rec, models, config = small
    assert warm_features(models.feature_config).grid.n_patches > 1000
    inputs = [e for f in frames(rec, 3) for e in f]
    cold = list(chain(build_nodes(config, models), iter(inputs)))
    warm_nodes = build_nodes(config, models)
    for node in warm_nodes:
        node.warm_up()
    warm = list(chain(warm_nodes, iter(inputs)))
    assert [(e.topic, e.sequence) for e in warm] == [(e.topic, e.sequence) for e in cold]
    for a, b in zip(warm, cold, strict=True):
        if a.topic.startswith("terrain/fused/"):
            np.testing.assert_array_equal(
                classes_from_msg(a.decode()).posteriors, classes_from_msg(b.decode()).posteriors
            )


def gray_frames(rec, n):
    """The recording's first ``n`` frames with both cameras delivering mono8 (OpenCV's gray of their colour)."""
    import cv2

    from schemas import codec
    from schemas.images import image_msg

    for f in frames(rec, n):
        out_f = []
        for e in f:
            if e.topic in (T.LEFT_IMAGE, T.RIGHT_IMAGE, T.LEFT_IMAGE_COMPRESSED, T.RIGHT_IMAGE_COMPRESSED):
                gray = cv2.cvtColor(decode_image(e), cv2.COLOR_RGB2GRAY)
                head = e.decode().header
                msg = image_msg(gray, stamp_ns=codec.stamp_ns(head), frame_id=head.frame_id)
                topic = T.LEFT_IMAGE if "left" in e.topic else T.RIGHT_IMAGE
                e = Envelope(topic, "sensor_msgs/msg/Image", e.sequence, e.source_time, msg=msg)
            out_f.append(e)
        yield out_f


def test_gray_frames_make_color_abstain_and_the_others_map_every_frame(small):
    rec, models, config = small
    assert models.color_trained_on_gray() is False
    outs = list(run_in_process(config, (e for f in gray_frames(rec, 4) for e in f), models))
    color = [classes_from_msg(e.decode()) for e in outs if e.topic == T.CLASS["color"]]
    assert len(color) == 4
    assert all(
        c.abstained.startswith("gray_input: ") and np.isnan(c.posteriors).all() and (c.labels == 255).all()
        for c in color
    )
    texture = {c.sequence: c for c in (classes_from_msg(e.decode()) for e in outs if e.topic == T.CLASS["texture"])}
    assert all(not t.abstained and np.isfinite(t.posteriors).all() for t in texture.values())
    bit = 1 << models.fusion_modalities.index("color")
    for method in ("bayes", "meta", "data"):
        fused = [classes_from_msg(e.decode()) for e in outs if e.topic == T.FUSED[method]]
        assert len(fused) == 4 and not any(f.abstained for f in fused), method
        assert all((f.missing & bit).all() for f in fused), method  # color dropped out of every patch
        assert all(np.isfinite(f.posteriors).any() for f in fused), method
    done = [e.decode() for e in outs if e.topic == T.DONE]
    assert [d.ok for d in done] == [True] * 4 and not any(e.topic == T.CLASS_IMAGE["color"] for e in outs)


def test_bayes_without_an_abstaining_modality_is_the_product_of_the_others(small):
    """Eq. 18 with color's factor dropped: P(C | texture, range) ∝ Σ over the grouped terms of P(texture) P(range),
    computed here from the published modality posteriors and the grouping table."""
    rec, models, config = small
    outs = list(run_in_process(config, (e for f in gray_frames(rec, 2) for e in f), models))
    posts = {m: [classes_from_msg(e.decode()) for e in outs if e.topic == T.CLASS[m]] for m in ("texture", "range")}
    fused = [classes_from_msg(e.decode()) for e in outs if e.topic == T.FUSED["bayes"]]
    for k, f in enumerate(fused):
        want = np.zeros_like(f.posteriors)
        for c, terms in enumerate(models.setup.table.terms):
            for term in terms:
                factors = [_column(posts[m][k], models, m, name) for m, name in term if m in posts]
                want[:, c] += np.prod(factors, axis=0)
        want /= want.sum(axis=1, keepdims=True)
        ok = np.isfinite(f.posteriors).all(axis=1)
        assert ok.sum() == len(ok) - np.isnan(posts["texture"][k].posteriors).all(axis=1).sum()
        np.testing.assert_allclose(f.posteriors[ok], want[ok], atol=1e-5)


def _column(classes, models, modality, name):
    """P(name | y_modality) per patch; 1 where the modality has no data (its factor drops out)."""
    col = classes.posteriors[:, list(models.setup.modality(modality).classes).index(name)]
    return np.where(np.isfinite(col), col, 1.0)


def test_when_every_modality_abstains_every_method_does_and_the_map_refuses_the_frame(small):
    from services.io.messages import abstained_msg
    from services.nodes.fuse import FuseNode

    rec, models, config = small
    feats_env = next(
        e for e in run_in_process(config, (e for f in frames(rec, 1) for e in f), models) if e.topic == T.PATCH_FEATURES
    )
    data = features_from_msg(feats_env.decode())
    inputs = [feats_env] + [
        Envelope(
            T.CLASS[m],
            "terrain_msgs/msg/PatchClasses",
            feats_env.sequence,
            0.0,
            msg=abstained_msg(
                method=m,
                class_names=tuple(models.setup.modality(m).classes),
                features=data,
                reason="gray_input",
                detail="test",
                source_time=0.0,
            ),
        )
        for m in models.modalities_
    ]
    fused = []
    run(FuseNode(models), inputs, fused.append)
    assert sorted(e.topic for e in fused) == sorted(T.FUSED.values())
    bayes = classes_from_msg(next(e for e in fused if e.topic == T.FUSED["bayes"]).decode())
    assert bayes.abstained.startswith("all_abstained: every modality abstained (color: gray_input: test")
    assert np.isnan(bayes.posteriors).all()
    mapped = []
    map_node = next(n for n in build_nodes(config, models) if n.name == "map")
    run(map_node, [e for e in fused if e.topic == T.FUSED[config.map.stream]], mapped.append)
    done = [e.decode() for e in mapped if e.topic == T.DONE]
    assert len(done) == 1 and not done[0].ok and done[0].message.startswith("all_abstained: ")
    assert not any(e.topic == T.MAP for e in mapped)
    assert map_node.stats.reasons == {"dropped.all_abstained": 1}


def test_the_features_stage_says_once_that_a_gray_camera_is_unlike_the_colour_training_input(small, caplog):
    import logging

    from services.io.bundles import read_bundle_info
    from services.nodes.stages import build_node
    from services.runtime.paths import REPO_ROOT

    rec, _, config = small
    info = read_bundle_info(REPO_ROOT / "recordings" / "beach.models")  # trained on colour 640x480
    node = build_node("features", config, info)
    with caplog.at_level(logging.WARNING):
        run(node, (e for f in gray_frames(rec, 3) for e in f if e.topic in node.inputs), lambda e: None)
    said = [r.getMessage() for r in caplog.records if "training" in r.getMessage() or "trained on" in r.getMessage()]
    assert len(said) == 1 and "a gray frame into models trained on colour images" in said[0], said
    assert node.stats.published >= 3  # said, not refused: color abstains downstream, the rest map the frame


def test_offline_classification_abstains_as_the_stream_does(small):
    """TerrainModels.classify (terrain eval recording, train's scoring) and the chained stages decide alike on gray
    frames: color abstains, and every fusion method's posteriors are the stream's."""
    from pipeline.features.frame import extract_features
    from services.io.frames import FrameAssembler, FramePolicy

    rec, models, config = small
    outs = list(run_in_process(config, (e for f in gray_frames(rec, 2) for e in f), models))
    assembler = FrameAssembler(FramePolicy(wait_for_pose=True, wait_for_mount=True))
    offline = {}
    for env in (e for f in gray_frames(rec, 2) for e in f if e.topic in build_nodes(config, models)[0].inputs):
        for got in assembler.add(env.topic, env.typename, env.decode(), sequence=env.sequence):
            offline[got.frame.sequence] = models.classify(extract_features(got.frame, models.feature_config))
    assert sorted(offline) == [0, 1]
    for seq, result in offline.items():
        assert list(result.abstained) == ["color"] and result.abstained["color"].startswith("gray_input: ")
        assert np.isnan(result.modality["color"]).all()
        for method in ("bayes", "meta", "data"):
            streamed = next(
                classes_from_msg(e.decode()) for e in outs if e.topic == T.FUSED[method] and e.sequence == seq
            )
            np.testing.assert_allclose(streamed.posteriors, result.fused[method], atol=1e-5, err_msg=method)  # f32


def test_a_message_of_another_type_on_a_topic_is_bad_input_for_every_stage_that_takes_it(small):
    """A well-formed CameraInfo on terrain/features (and on terrain/features/patches), named CameraInfo in its
    attachment (it would decode as what it is and break a stage reading patch features): every stage that takes
    either counts it bad, ends its frame, and the next frames flow as before."""
    from schemas import codec
    from schemas.images import camera_info_msg

    rec, models, config = small
    nodes = build_nodes(config, models)
    info = camera_info_msg(width=4, height=3, k=np.eye(3), stamp_ns=1, frame_id="cam")
    spoofs = {t: Envelope(t, "sensor_msgs/msg/CameraInfo", 99, 0.0, codec.encode(info)) for t in FEATURE_TOPICS}
    takers = [(n, t) for n in nodes for t in FEATURE_TOPICS if t in n.inputs]
    assert {n.name for n, _ in takers} >= {"classify_color", "classify_texture", "classify_range", "fuse", "learn"}
    for node, topic in takers:
        published = []
        stats = run(node, [spoofs[topic]], published.append)
        assert (
            stats.bad == 1
            and "a sensor_msgs/msg/CameraInfo where terrain_msgs/msg/PatchFeatures goes" in stats.last_error
        ), node.name
        if node.ends_bad_frames:
            (done,) = [e.decode() for e in published if e.topic == T.DONE]
            assert (done.sequence, done.ok) == (99, False) and done.message.startswith("bad_input: "), node.name
    outs = list(run_in_process(config, [*spoofs.values(), *(e for f in frames(rec, 2) for e in f)], models))
    done = [e.decode() for e in outs if e.topic == T.DONE and e.decode().stage == "map"]
    assert [d.sequence for d in done] == [0, 1] and all(d.ok for d in done)


@pytest.mark.parametrize("bundle", ["beach", "mars", "navcam"])
def test_the_near_to_far_learner_runs_with_every_bundle_the_repository_ships(bundle):
    """Its classes come from the bundle; the wheels know each shipped bundle's (a class they do not know turns the
    learner off rather than teaching it with another class's signal)."""
    from services.nodes.stages import learning_runs
    from services.runtime.config import load_config
    from services.runtime.paths import REPO_ROOT

    config = load_config(None)
    names = BundleInfo.of(load_models(REPO_ROOT / "recordings" / f"{bundle}.models")).class_names
    assert learning_runs(config, names)
    assert not learning_runs(config, (*names, "lava"))


def test_the_pixel_labels_travel_without_the_posteriors_unless_those_are_listened_to(small):
    """``terrain/class/<m>/image`` carries the ML labels only (0.3 MB a frame); ``.../posteriors`` the 32FC<k>
    posteriors too (3.7 MB), and its labels are their argmax."""
    rec, models, config = small
    inputs = [e for f in frames(rec, 2) for e in f]
    labels_only = list(run_in_process(config, iter(inputs), models, listeners=(T.CLASS_IMAGE["color"],)))
    both = list(run_in_process(config, iter(inputs), models, listeners=(T.CLASS_POSTERIORS["color"],)))
    images = [e.decode() for e in labels_only if e.topic == T.CLASS_IMAGE["color"]]
    posteriors = [e.decode() for e in both if e.topic == T.CLASS_POSTERIORS["color"]]
    assert len(images) == len(posteriors) == 2
    assert not any(e.topic == T.CLASS_POSTERIORS["color"] for e in labels_only)
    assert not any(e.topic == T.CLASS_IMAGE["color"] for e in both)
    for image, full in zip(images, posteriors, strict=True):
        assert image.probabilities.width == image.probabilities.height == 0
        probabilities = image_array(full.probabilities)
        assert probabilities.dtype == np.float32 and probabilities.shape[2] == len(full.class_names)
        np.testing.assert_array_equal(image_array(image.labels), image_array(full.labels))
        np.testing.assert_array_equal(image_array(full.labels), np.argmax(probabilities, axis=2))
