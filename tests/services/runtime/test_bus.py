"""The bus over a real zenoh router on loopback: another robot's keys taken as our topics (``--remap``), and a
``with`` block that closes it."""

import queue
import threading
import time

import numpy as np
import pytest

from schemas import codec
from schemas import topics as T
from schemas.images import image_msg
from services.runtime.bus import IDLE_S, POLL_S, Bus, BusOptions, _drain
from services.runtime.bus_flags import input_remap
from services.runtime.node import out, take_each


def test_a_remapped_key_arrives_as_our_topic_and_ours_still_does(router):
    remap = input_remap(["/camera/left/image_raw=rover/stereo/left/image_raw"], "rover")
    assert remap == {"camera/left/image_raw": T.LEFT_IMAGE}
    theirs = Bus(BusOptions(mode="client", connect=(router,), namespace=""))
    ours = Bus(BusOptions(mode="client", connect=(router,)))
    sink = Bus(BusOptions(mode="client", connect=(router,), remap=remap))
    try:
        inbox: queue.Queue = queue.Queue()
        sink.subscribe([T.LEFT_IMAGE], inbox)
        time.sleep(0.5)  # the subscriptions reach the router
        img = image_msg(np.full((2, 3, 3), 7, np.uint8), stamp_ns=5, frame_id="cam")
        theirs.publish(out("camera/left/image_raw", img, 3, 1.5))
        ours.publish(out(T.LEFT_IMAGE, img, 4, 2.5))
        got = sorted((inbox.get(timeout=5.0) for _ in range(2)), key=lambda e: e.sequence)
        assert [(e.topic, e.sequence, e.source_time) for e in got] == [(T.LEFT_IMAGE, 3, 1.5), (T.LEFT_IMAGE, 4, 2.5)]
        assert got[0].decode().data.tobytes() == bytes([7] * 18)
    finally:
        for bus in (theirs, ours, sink):
            bus.close()


def test_a_with_block_closes_the_bus_even_when_it_raises_and_closing_again_does_nothing(router):
    with pytest.raises(RuntimeError, match="in the block"):
        with Bus(BusOptions(mode="client", connect=(router,), ros2_domain=3), node_name="probe") as bus:
            inbox: queue.Queue = queue.Queue()
            bus.subscribe([T.LEFT_IMAGE], inbox)
            assert not bus.closed and not bus.session.is_closed()
            raise RuntimeError("in the block")
    assert bus.closed and bus.session.is_closed()
    bus.close()  # its ROS 2 tokens and subscribers are gone already: nothing raises
    with Bus(BusOptions(mode="client", connect=(router,))) as plain:
        pass
    assert plain.closed and plain.session.is_closed()


@pytest.mark.parametrize(
    "item, error", [("camera/left", "expected FROM=TO"), ("a=stereo/left/nope", "is not one of our topics")]
)
def test_a_bad_remap_is_refused_naming_it(item, error):
    with pytest.raises(ValueError, match=error):
        input_remap([item], "rover")


def test_served_health_keeps_the_stages_own_drops_beside_the_queues(router):
    """The heartbeat once overwrote a stage's drop count with its queue's (so 'never paired' frames read 0)."""
    import threading

    from services.runtime.bus import serve
    from services.runtime.node import Node

    class Dropping(Node):
        name = "dropping"
        inputs = (T.FEATURES,)

        def handle(self, env):
            self.stats.dropped += 1
            return ()

    options = BusOptions(mode="client", connect=(router,))
    probe = Bus(options)
    stop = threading.Event()
    node = Dropping()
    server = threading.Thread(target=serve, args=(node, options), kwargs={"stop": stop}, daemon=True)
    try:
        inbox: queue.Queue = queue.Queue()
        probe.subscribe([T.DIAGNOSTICS], inbox)
        server.start()
        time.sleep(1.0)
        for seq in range(3):
            probe.publish(out(T.FEATURES, codec.make("terrain_msgs/msg/PatchFeatures"), seq, 0.0))
        deadline, values = time.monotonic() + 10.0, {}
        while time.monotonic() < deadline and values.get("dropped") != "3":
            status = inbox.get(timeout=5.0).decode().status[0]
            if status.name == "dropping":
                values = {kv.key: kv.value for kv in status.values}
        assert (values["dropped"], values["dropped_by_stage"], values["dropped_from_queue"]) == ("3", "3", "0")
    finally:
        stop.set()
        server.join(timeout=10.0)
        probe.close()


_SLOW_WARM_UP = """
import signal, sys, time
from services.runtime.bus import BusOptions, serve
from services.runtime.node import Node

class Compiling(Node):
    name = "compiling"
    inputs = ("terrain/features",)

    def warm_up(self):
        print("warming up", flush=True)
        time.sleep(120)  # a cold cache's kernel compilation

    def handle(self, env):
        return ()

signal.signal(signal.SIGTERM, signal.default_int_handler)  # as services.cli.main does
try:
    serve(Compiling(), BusOptions(mode="client", connect=(sys.argv[1],)))
except KeyboardInterrupt:
    sys.exit(130)
"""


def test_a_service_still_warming_up_stops_at_sigterm(router):
    """A warm-up that compiles kernels for a minute on a cold cache once ran on to its end after SIGTERM (the
    stop request waited for serving): the supervisor killed it after 15 s. It ends at the signal now."""
    import signal
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-c", _SLOW_WARM_UP, router], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline() == "warming up\n"
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=60) == 130
        assert time.monotonic() - t0 < 10.0
    finally:
        proc.kill()


def test_sampled_topics_go_to_take_sample_as_bytes_and_bad_ones_are_counted_in_order(router):
    """A node's high-rate inputs skip the envelope and the queue (``Node.sampled_topics``): every message of its
    wheels reaches ``take_sample`` once, with its bytes and session; a wheel it did not ask for does not; bytes it
    cannot read come through the loop and are counted bad there."""
    import threading

    from schemas.imu import IMU_TYPE, imu_linear_acceleration
    from services.runtime.bus import serve
    from services.runtime.node import Node, wrong_type

    wanted = (T.WHEEL_IMU["front_left"], T.WHEEL_IMU["rear_right"])

    class Sampling(Node):
        name = "sampling"
        inputs = (T.FEATURES, *wanted)
        sampled_topics = frozenset(wanted)

        def __init__(self):
            super().__init__()
            self.taken = []

        def take_sample(self, topic, data, source):
            self.taken.append((topic, imu_linear_acceleration(data, topic=topic)[0], source))
            return False

        def handle(self, env):  # as the learner's: a wrong type named, bad bytes read as an Imu raise
            if wrong_type(env) is not None:
                env.decode()  # raises, naming the type
            imu_linear_acceleration(env.encode(), topic=env.topic)
            return ()

    options = BusOptions(mode="client", connect=(router,))
    probe = Bus(options)
    stop, node = threading.Event(), Sampling()
    server = threading.Thread(target=serve, args=(node, options), kwargs={"stop": stop}, daemon=True)
    try:
        server.start()
        deadline = time.monotonic() + 15.0
        while not probe.has_subscribers(wanted[0]) and time.monotonic() < deadline:
            time.sleep(0.05)
        sent = []
        for i in range(200):
            topic = (*wanted, T.WHEEL_IMU["front_right"])[i % 3]  # front_right: not asked for
            env = out(topic, codec.make(IMU_TYPE, header=codec.header(1000 + i, "wheel")), 0, 0.0)
            env.source = 7
            probe.publish(env)
            if topic in wanted:
                sent.append((topic, 1000 + i, 7))
        bad = out(wanted[1], codec.make(IMU_TYPE, header=codec.header(5, "w")), 0, 0.0)
        bad.data, bad.source = bad.encode()[:-8], 7
        probe.publish(bad)
        deadline = time.monotonic() + 10.0
        while (len(node.taken) < len(sent) or not node.stats.bad) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert sorted(node.taken) == sorted(sent)
        assert node.stats.bad == 1 and "cannot hold an Imu" in node.stats.last_error
        # a CameraInfo on a wheel's topic: never read as an Imu, counted bad by the loop (a type the topic lacks)
        info = out(wanted[0], codec.make("sensor_msgs/msg/CameraInfo", header=codec.header(6, "w")), 0, 0.0)
        info.source = 7
        probe.publish(info)
        deadline = time.monotonic() + 10.0
        while node.stats.bad < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert node.stats.bad == 2 and "CameraInfo" in node.stats.last_error and len(node.taken) == len(sent)
    finally:
        stop.set()
        server.join(timeout=10.0)
        probe.close()


def test_sampled_topics_wait_in_bounded_channels_and_every_message_is_pulled_in_order(router):
    """Sampled topics wait in zenoh's FIFO channels until the loop pulls them (``Bus.pull_samples``): nothing comes
    before a pull, and a channel far smaller than what is sent loses nothing and reorders nothing (a full channel
    holds zenoh's receiving thread, so the rest waits upstream); channels are pulled in the order of the topics."""
    from schemas.imu import IMU_TYPE, WHEEL_STATE_TYPE, imu_linear_acceleration, wheel_state_values

    imu, state = T.WHEEL_IMU["front_left"], T.WHEEL_STATE["front_left"]
    taken = []

    def take(topic, data, source):
        read = imu_linear_acceleration if topic == imu else wheel_state_values
        taken.append((topic, read(data, topic=topic)[0], source))
        return topic == imu and len(taken) == 1  # a turn asked for once

    sink = Bus(BusOptions(mode="client", connect=(router,)))
    probe = Bus(BusOptions(mode="client", connect=(router,)))
    try:
        sink.subscribe_samples((imu, state), take_each(take), capacity=8)
        deadline = time.monotonic() + 15.0
        while not probe.has_subscribers(state) and time.monotonic() < deadline:
            time.sleep(0.05)
        sent = []
        for i in range(300):  # a state every 10th message: 270 IMUs, 30 states through channels of 8
            topic = state if i % 10 == 9 else imu
            if topic == imu:
                msg = codec.make(IMU_TYPE, header=codec.header(1000 + i, "front_left_wheel"))
            else:
                msg = codec.make(WHEEL_STATE_TYPE, header=codec.header(1000 + i, "w"), sinkage=0.01, speed=0.2)
            env = out(topic, msg, 0, 0.0)
            env.source = 5
            probe.publish(env)
            sent.append((topic, 1000 + i, 5))
        time.sleep(0.3)
        assert taken == []  # nothing runs in zenoh's thread: the messages wait for a pull
        bad, wake = sink.pull_samples()
        assert bad == [] and wake and taken[:8] == [s for s in sent if s[0] == imu][:8]  # the IMUs' channel first
        deadline = time.monotonic() + 10.0
        while len(taken) < len(sent) and time.monotonic() < deadline:
            bad, wake = sink.pull_samples()
            assert bad == [] and not wake
            time.sleep(0.01)
        assert len(taken) == len(sent)
        for topic in (imu, state):  # each topic whole and in its order
            assert [t for t in taken if t[0] == topic] == [s for s in sent if s[0] == topic]
    finally:
        sink.close()
        probe.close()


def test_a_pulled_message_of_another_session_is_refused_each_time_and_never_taken(router):
    """A pinned stage's check (``admit``) sees every message of another session (each one counted there) and the
    first of its own in a pull; only its own session's reach ``take``, in order."""
    from schemas.imu import IMU_TYPE, imu_linear_acceleration

    imu = T.WHEEL_IMU["rear_left"]
    taken, refused, asked = [], [], []

    def admit(env):
        asked.append(env.source)
        if env.source != 5:
            refused.append(env.source)
            return False
        return True

    sink = Bus(BusOptions(mode="client", connect=(router,)))
    probe = Bus(BusOptions(mode="client", connect=(router,)))
    try:
        sink.subscribe_samples(
            (imu,), take_each(lambda t, d, s: taken.append((imu_linear_acceleration(d)[0], s))), admit=admit
        )
        deadline = time.monotonic() + 15.0
        while not probe.has_subscribers(imu) and time.monotonic() < deadline:
            time.sleep(0.05)
        sources = [5, 5, 6, 5, 6, 6, 5, 5]
        for i, source in enumerate(sources):
            env = out(imu, codec.make(IMU_TYPE, header=codec.header(100 + i, "w")), 0, 0.0)
            env.source = source
            probe.publish(env)
        deadline = time.monotonic() + 10.0
        while len(taken) + len(refused) < len(sources) and time.monotonic() < deadline:
            sink.pull_samples()
            time.sleep(0.05)
        assert taken == [(100 + i, 5) for i, s in enumerate(sources) if s == 5]
        assert refused == [6, 6, 6] and asked.count(5) <= 4  # its own: asked once after each refusal at most
    finally:
        sink.close()
        probe.close()


def test_warming_the_transport_delivers_nothing_and_ends_at_once(router):
    """The warm-up's large queries go to the router and back with no answer: a subscriber of every key, a queryable
    of another key and the session's own queryable of the warm-up key (remote destinations only) see nothing, and it
    takes far less than its timeouts."""
    from services.runtime.bus import WARM_TIMEOUT_S

    seen: list = []
    options = BusOptions(mode="client", connect=(router,))
    with Bus(options) as watcher, Bus(options) as bus:
        watcher.session.declare_subscriber("**", seen.append)
        other = watcher.session.declare_queryable("rover/terrain/other/**", seen.append)
        own = bus.session.declare_queryable("rover/terrain/warmup/**", seen.append)
        time.sleep(0.5)  # the declarations reach the router
        took = bus.warm_transport(rounds=3)
        time.sleep(0.3)
        other.undeclare()
        own.undeclare()
    assert seen == [] and took < WARM_TIMEOUT_S


def test_a_pull_hands_a_channels_messages_to_take_at_once_and_returns_the_unread_in_the_order_they_came(router):
    """``take`` gets a channel's pull in one call (payloads and sources in arrival order); the messages it could
    not read and those of a type the topic does not carry come back as envelopes, in the order they came."""
    from schemas.imu import IMU_TYPE, imu_linear_acceleration

    imu = T.WHEEL_IMU["front_left"]
    calls = []

    def take(topic, datas, sources):
        stamps = [imu_linear_acceleration(d)[0] for d in datas]
        calls.append((topic, stamps, sources))
        return False, [i for i, t in enumerate(stamps) if t % 5 == 0]  # unreadable: every stamp divisible by 5

    sink = Bus(BusOptions(mode="client", connect=(router,)))
    probe = Bus(BusOptions(mode="client", connect=(router,)))
    try:
        sink.subscribe_samples((imu,), take, capacity=64)
        deadline = time.monotonic() + 15.0
        while not probe.has_subscribers(imu) and time.monotonic() < deadline:
            time.sleep(0.05)
        expected_bad = []
        for i in range(1, 21):
            typename = "sensor_msgs/msg/CameraInfo" if i in (3, 12) else IMU_TYPE  # a type the topic lacks
            env = out(imu, codec.make(typename, header=codec.header(i, "w")), i, 0.0)
            env.source = 4
            probe.publish(env)
            if i % 5 == 0 or i in (3, 12):
                expected_bad.append(i)
        time.sleep(0.5)
        bad, wake = sink.pull_samples()
        assert not wake and len(calls) == 1
        topic, stamps, sources = calls[0]
        assert topic == imu and stamps == [i for i in range(1, 21) if i not in (3, 12)] and set(sources) == {4}
        assert [e.sequence for e in bad] == expected_bad == [3, 5, 10, 12, 15, 20]
        assert sink.pull_samples() == ([], False) and len(calls) == 1  # nothing left: take is not called empty
    finally:
        sink.close()
        probe.close()


def test_sampled_channels_are_pulled_every_poll_only_while_the_node_waits_on_them():
    """``_drain`` waits ``POLL_S`` for the next input (a pull after each wait) while ``waits_on_samples()``, else
    ``IDLE_S``: a learner with no frame waiting for the wheels is not woken a hundred times a second."""
    waiting = [True]
    timeouts: list[float] = []
    pulls: list[bool] = []
    stop = threading.Event()

    class Recording(queue.Queue):
        def get(self, block=True, timeout=None):
            timeouts.append(timeout)
            if len(timeouts) == 3:
                waiting[0] = False  # the frame went: nothing waits on the wheels any more
            if len(timeouts) == 6:
                stop.set()
            raise queue.Empty

    def pull():
        pulls.append(waiting[0])
        return [], False

    list(_drain(Recording(), stop, None, pull, lambda: waiting[0]))
    assert timeouts == [POLL_S] * 3 + [IDLE_S] * 3 and POLL_S < IDLE_S
    assert len(pulls) == 6  # still pulled after every wait: nothing is left in the channels for long
