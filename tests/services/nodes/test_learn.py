"""The learn service and the learned head's classifier on the bundled traverse's first frames: the same models
whatever order the wheels' samples and the features arrive in, versions swapped in and recorded per frame."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from pipeline.proprio.online import NearToFarLearner
from pipeline.proprio.windows import TIME_JUMP_NS
from schemas import topics as T
from services.io.bundles import load_models, read_bundle_info
from services.io.messages import classes_from_msg, features_from_msg, model_version_from_msg, with_texture_means
from services.nodes.features import FeaturesNode, serving_policy
from services.nodes.learn import UNSEEN
from services.nodes.learned import LearnedClassifyNode, frame_patch_features
from services.nodes.replay import recording_envelopes
from services.nodes.stages import build_node
from services.runtime.config import PipelineConfig
from services.runtime.node import collect
from services.runtime.paths import REPO_ROOT
from services.runtime.sessions import SessionGate

BEACH = REPO_ROOT / "recordings" / "beach.mcap"
FRAMES = 11
WHEELS = {*T.WHEEL_IMU.values(), *T.WHEEL_STATE.values()}


TEXTURE = T.CLASS["texture"]
FRAME = (T.PATCH_FEATURES, TEXTURE)
"""What the learner and its head take of a frame: its features and the texture stage's classes (the texture means)."""


@pytest.fixture(scope="module")
def stream():
    """The first frames' envelopes in replay order, with the features and texture stages' outputs after each frame's
    inputs."""
    config = PipelineConfig()
    info = read_bundle_info(config.models)
    features = build_node("features", config, info)
    texture = build_node("classify", config, load_models(config.models), modality="texture")
    envelopes = []
    for frame in list(recording_envelopes(BEACH))[:FRAMES]:
        envelopes += frame
        taken = [e for e in frame if e.topic in features.inputs]
        made = [e for e in collect(features, taken) if e.topic in (T.FEATURES, T.PATCH_FEATURES, T.FEATURES_IMAGE)]
        envelopes += [e for e in made if e.topic != T.FEATURES_IMAGE]
        envelopes += [e for e in collect(texture, [e for e in made if e.topic in texture.inputs]) if e.topic == TEXTURE]
    return config, info, envelopes


def test_the_learner_takes_the_texture_means_from_the_texture_stage(stream):
    """The features stage leaves the texture to the texture stage (the stream runs one); the means it sends are the
    HDV features of the frame's left image averaged over its patches, as the features stage computes them alone."""
    config, info, envelopes = stream
    assert build_node("learn", config, info).inputs[:2] == FRAME
    feats = [e.parsed(features_from_msg) for e in envelopes if e.topic == T.FEATURES]
    textures = [e.parsed(classes_from_msg) for e in envelopes if e.topic == TEXTURE]
    assert len(feats) == len(textures) == FRAMES and all(f.patch_texture is None for f in feats)
    alone = FeaturesNode(info.feature_config(), policy=serving_policy(config.features), publish_clouds=False)
    own = [
        e.parsed(features_from_msg)
        for e in collect(alone, [e for e in envelopes if e.topic in alone.inputs])
        if e.topic == T.FEATURES
    ]
    for f, c, o in zip(feats, textures, own, strict=True):
        assert c.feature_names == ("H", "D", "V")
        np.testing.assert_array_equal(with_texture_means(f, c).patch_texture, o.patch_texture)


def _models(config, info, envelopes):
    learn = build_node("learn", config, info)
    taken = [e for e in envelopes if e.topic in learn.inputs]
    return [e.parsed(model_version_from_msg) for e in collect(learn, taken)], learn


def _same(a, b) -> bool:
    return (
        a.version == b.version
        and (a.state is None) == (b.state is None)
        and (a.state is None or all(np.array_equal(a.state[k], b.state[k]) for k in a.state))
    )


def test_the_models_do_not_depend_on_arrival_order(stream):
    config, info, envelopes = stream
    in_order, learn = _models(config, info, envelopes)
    assert [m.sequence for m in in_order] == list(range(FRAMES))
    assert [m.version for m in in_order][:8] == [0] * 8 and in_order[-1].version == 3  # two classes by frame 8
    labelled = {
        tuple(c)
        for m in in_order
        for c, k in zip(m.labelled_cells.tolist(), m.labelled_classes, strict=True)
        if k != UNSEEN
    }
    assert in_order[-1].n_labelled == learn.learner.n_labelled == len(labelled) > 0  # the labels published
    assert sum((m.labelled_classes != UNSEEN).sum() for m in in_order) > 0
    assert in_order[0].labelled_cells.shape == (0, 2)  # no window has ended at the first frame
    features = [e for e in envelopes if e.topic in FRAME]
    wheels = [e for e in envelopes if e.topic in WHEELS]
    rest = [e for e in envelopes if e.topic not in WHEELS and e.topic not in FRAME]
    # every frame's features before any wheel sample: each frame waits until every wheel has passed its stamp
    late_wheels, _ = _models(config, info, rest + features + wheels)
    # the wheels long ahead of the cameras: each frame takes only the windows ended by its stamp
    early_wheels, _ = _models(config, info, rest + wheels + features)
    # the odometry behind the wheels and the frames (its queue behind their channels on a loaded machine): each frame
    # waits for the pose at its stamp, so its windows are placed where the wheels were
    late = [e for e in rest if e.topic == T.ODOM][1:]  # the first came: the stream has a pose source
    late_pose, _ = _models(config, info, [e for e in rest if e not in late] + wheels + features + late)
    for a, b, c, d in zip(in_order, late_wheels, early_wheels, late_pose, strict=True):
        assert _same(a, b) and _same(a, c) and _same(a, d)
        np.testing.assert_array_equal(a.labelled_cells, c.labelled_cells)
        np.testing.assert_array_equal(a.labelled_cells, d.labelled_cells)


def test_the_head_is_swapped_in_per_frame_and_its_version_recorded(stream):
    config, info, envelopes = stream
    models = collect(build_node("learn", config, info), envelopes)
    features = [e for e in envelopes if e.topic == T.PATCH_FEATURES]
    textures = [e for e in envelopes if e.topic == TEXTURE]
    node = build_node("classify", config, info, modality=T.LEARNED)
    assert isinstance(node, LearnedClassifyNode)
    out = collect(node, [*reversed(models), *textures, *features])  # the models first: gathered by frame all the same
    assert [e.topic for e in out] == [T.CLASS_LEARNED] * FRAMES
    for env, model_env, feats, texture in zip(out, models, features, textures, strict=True):
        c, m = env.parsed(classes_from_msg), model_env.parsed(model_version_from_msg)
        assert c.model_version == m.version and c.method == T.LEARNED
        if m.state is None:  # no model yet: every patch unknown, nothing scored as if valid
            assert (c.labels == 255).all() and np.isnan(c.posteriors).all()
            continue
        head = NearToFarLearner.head_from_state(m.state)
        f = with_texture_means(feats.parsed(features_from_msg), texture.parsed(classes_from_msg))
        expected = head.predict_proba(frame_patch_features(f))
        np.testing.assert_allclose(c.posteriors, expected, atol=1e-6)
        np.testing.assert_array_equal(c.labels, expected.argmax(axis=1))
    assert node.head.version == models[-1].parsed(model_version_from_msg).version


def test_a_stream_without_wheels_learns_nothing_and_says_so(stream):
    config, info, envelopes = stream
    config = replace(config, learn=replace(config.learn, max_wait_s=0.0))
    learn = build_node("learn", config, info)
    taken = [e for e in envelopes if e.topic in learn.inputs and e.topic not in WHEELS]
    assert collect(learn, taken) == []  # every frame waits for the wheels
    out = [e.parsed(model_version_from_msg) for e in learn.idle()]
    assert [m.sequence for m in out] == list(range(FRAMES)) and {m.version for m in out} == {0}
    assert learn.stats.reasons["late.wheels"] == FRAMES


def test_the_wheels_100_hz_stamps_do_not_move_the_learners_data_clock(stream):
    """Its health is stamped with the stamps of its frames and poses; the wheel samples between them are read for
    their windows only (no header read per 100 Hz message for the clock)."""
    config, info, envelopes = stream
    learn = build_node("learn", config, info)
    features = [e for e in envelopes if e.topic == T.PATCH_FEATURES]
    collect(learn, [e for e in envelopes if e.topic in WHEELS])
    assert learn.clock.now_ns == 0  # wheel samples alone: no clock yet
    collect(learn, features)
    assert learn.clock.now_ns == max(e.parsed(features_from_msg).stamp_ns for e in features)


def _pulls(learn, wheels, source):
    """``take_samples`` of what the bus's channels would hold between two inputs: each wheel topic's messages in one
    call, in the node's order of its inputs (``Bus.pull_samples``); True when one asked for a turn."""
    wake = False
    for topic in (t for t in learn.inputs if t in learn.sampled_topics):
        datas = [e.encode() for e in wheels if e.topic == topic]
        if datas:
            woke, unread = learn.take_samples(topic, datas, [source] * len(datas))
            assert unread == []
            wake = woke or wake
    return wake


@pytest.mark.parametrize("pulled", [False, True], ids=["one by one", "a pull at a time"])
def test_the_wheels_taken_straight_from_the_bus_make_the_same_models_and_wait_for_their_session(stream, pulled):
    """Behind zenoh the wheels come to ``take_sample`` as bytes, not through the loop (``Node.sampled_topics``), a
    channel's pull at a time (``take_samples``, read in one pass): the models are the loop's, every wheel message is
    counted in; a new run's wheels that come before its first frame (another source session) wait for it rather
    than going into the old run's windows."""
    config, info, envelopes = stream
    in_loop, _ = _models(config, info, envelopes)

    def sampled(learn, source):
        outputs, pending = [], []
        for e in (e for e in envelopes if e.topic in learn.inputs):
            if e.topic in learn.sampled_topics:
                if pulled:
                    pending.append(e)
                elif learn.take_sample(e.topic, e.encode(), source):
                    outputs += list(learn.idle())
            else:
                if pending and _pulls(learn, pending, source):
                    outputs += list(learn.idle())
                pending = []
                e = replace(e, source=source)
                if learn.admit(e):
                    outputs += list(learn.handle(e))
        if pending and _pulls(learn, pending, source):
            outputs += list(learn.idle())
        return [o.parsed(model_version_from_msg) for o in outputs], learn

    learn = build_node("learn", config, info)
    learn.gate = SessionGate(quiet_s=0.0)  # a run that ends is quiet at once: the next session is taken then
    direct, learn = sampled(learn, 7)
    assert [m.sequence for m in direct] == list(range(FRAMES))
    assert all(_same(a, b) for a, b in zip(in_loop, direct, strict=True))
    wheels = sum(e.topic in learn.sampled_topics for e in envelopes)
    assert learn.stats.received == wheels > 1000  # each one counted in (the loop counts the rest; not run here)
    second, _ = sampled(learn, 9)  # the same stream as a new session of the same learner: wheels first
    assert [m.sequence for m in second] == list(range(FRAMES))
    assert all(_same(a, b) for a, b in zip(in_loop, second, strict=True))


@pytest.mark.parametrize("pulled", [False, True], ids=["one by one", "a pull at a time"])
def test_a_new_runs_wheels_that_come_while_the_old_runs_frame_waits_are_held_for_it(stream, pulled):
    config, info, envelopes = stream
    in_loop, _ = _models(config, info, envelopes)
    # the old run's frame must wait through the new run's wheels however slow the machine (not give up after
    # max_wait_s: that is the idle turn's timeout, not what this test is about)
    learn = build_node("learn", replace(config, learn=replace(config.learn, max_wait_s=600.0)), info)
    learn.gate = SessionGate(quiet_s=0.0)
    inputs = [e for e in envelopes if e.topic in learn.inputs]
    for first in (next(e for e in inputs if e.topic == topic) for topic in FRAME):
        assert learn.admit(replace(first, source=7)) and not list(learn.handle(replace(first, source=7)))  # it waits
    wheels = [e for e in inputs if e.topic in learn.sampled_topics]  # the new run's wheels, before any frame of it
    if pulled:
        _pulls(learn, wheels, 9)
        assert not list(learn.idle())
    for e in [] if pulled else wheels:
        if learn.take_sample(e.topic, e.encode(), 9):
            assert not list(learn.idle())
    assert learn._held and all(w.latest_ns is None for w in learn.wheels.values())  # not in the old run's windows
    outputs = []
    for e in (replace(e, source=9) for e in inputs if e.topic not in learn.sampled_topics):
        if learn.admit(e):
            outputs += list(learn.handle(e))
    models = [o.parsed(model_version_from_msg) for o in outputs]
    assert [m.sequence for m in models] == list(range(FRAMES))
    assert all(_same(a, b) for a, b in zip(in_loop, models, strict=True))


def test_the_learner_served_behind_zenoh_takes_every_wheel_message_and_makes_the_same_models(stream, router):
    """Behind a real router the wheels wait in the bus's channels and are pulled between the loop's inputs: every
    message published reaches the learner (its count), in order (the models are those of the loop in one
    process), and each frame's ``ModelVersion`` goes out."""
    import queue
    import threading
    import time

    from services.runtime.bus import Bus, BusOptions, serve

    config, info, envelopes = stream
    in_loop, _ = _models(config, info, envelopes)
    learn = build_node("learn", config, info)
    options = BusOptions(mode="client", connect=(router,))
    probe = Bus(options)
    stop = threading.Event()
    server = threading.Thread(target=serve, args=(learn, options), kwargs={"stop": stop}, daemon=True)
    try:
        models: queue.Queue = queue.Queue()
        probe.subscribe([T.LEARN_MODEL], models)
        server.start()
        deadline = time.monotonic() + 60.0  # its warm-up, then its subscriptions
        while not all(probe.has_subscribers(t) for t in (T.PATCH_FEATURES, *WHEELS)) and time.monotonic() < deadline:
            time.sleep(0.05)
        taken = [replace(e, source=7) for e in envelopes if e.topic in learn.inputs]
        for e in taken:
            probe.publish(e)
        served = [models.get(timeout=60.0).parsed(model_version_from_msg) for _ in range(FRAMES)]
    finally:
        stop.set()
        server.join(timeout=10.0)
        probe.close()
    assert [m.sequence for m in served] == list(range(FRAMES))
    assert all(_same(a, b) for a, b in zip(in_loop, served, strict=True))
    wheels = sum(e.topic in WHEELS for e in taken)
    assert wheels > 1000 and learn.stats.received == len(taken) and learn.stats.bad == 0


def test_a_looped_replays_next_pass_goes_on_labelling_and_updating(stream):
    """A looped replay sends the same stamps again, the sequences going on: the wheels' windows and the update clock
    start over at the jump back, so the second pass takes in the same wheel labels as the first and refits the head
    every period again (before, every sample of the second pass was dropped as older than the last: it learned
    nothing more)."""
    config, info, envelopes = stream
    wheel_stamps = [e.decode().header.stamp for e in envelopes if e.topic in T.WHEEL_IMU.values()]
    ns = [s.sec * 1_000_000_000 + s.nanosec for s in wheel_stamps]
    assert max(ns) - min(ns) > TIME_JUMP_NS  # the pass is long enough for its next one to be a jump back
    again = [e if e.topic == T.TF_STATIC else replace(e, sequence=e.sequence + FRAMES) for e in envelopes]
    models, learn = _models(config, info, envelopes + again)
    first, second = models[:FRAMES], models[FRAMES:]
    assert [m.sequence for m in second] == list(range(FRAMES, 2 * FRAMES))
    assert all(w.jumps == 1 for w in learn.wheels.values())
    for a, b in zip(first, second, strict=True):  # the same windows, labelled on the same cells
        np.testing.assert_array_equal(a.labelled_cells, b.labelled_cells)
        np.testing.assert_array_equal(a.labelled_confidence, b.labelled_confidence)
    assert sum(len(m.labelled_cells) for m in second) > 0
    updates = [m.version for m in second]
    assert updates[-1] > first[-1].version and len(set(updates)) > 1  # refitted on the way, not held


WARM_CHECK = """
from pipeline.proprio.softmax_kernel import gradient_steps
from services.io.bundles import read_bundle_info
from services.nodes.stages import build_node
from services.runtime.config import PipelineConfig
config = PipelineConfig()
learn = build_node("learn", config, read_bundle_info(config.models))
before = len(gradient_steps.signatures)
learn.warm_up()
print(before, len(gradient_steps.signatures), learn.learner.version, learn.learner.n_seen)
"""


def test_warm_up_loads_the_refits_kernel_and_leaves_the_learner_untouched():
    """A learn service started on its own (a compose container) loads the refit's compiled gradient steps before
    it serves, not at its first refit on a frame's handler; the learner itself learns nothing from it. In a fresh
    interpreter: nothing else in it has called the kernel."""
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-c", WARM_CHECK], cwd=REPO_ROOT, capture_output=True, text=True, timeout=300, check=True
    )
    assert out.stdout.split() == ["0", "1", "0", "0"]
