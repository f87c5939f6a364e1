"""CPU a wheel message costs the process that receives it, for each way of taking it from zenoh, in one run.

The bundled traverse is 1 Hz frames with 100 Hz wheel IMUs and 10 Hz wheel states (four wheels: 440 messages a
frame); replayed at ``--fps`` frames a second (default 15, 6,600 messages a second) they come as each frame's burst.
This script opens a zenoh router and a publisher here and, for each option, starts a fresh receiving process (a
client of the router) that takes every wheel message of the traverse's first ``--frames`` frames one way; the
receiver reports its own CPU time (every thread: zenoh's and Python's, ``time.process_time``) from the first message
to the last, less what it spends idle over as long (measured before, the subscribers declared), divided by the
messages. Every option must get every message (a count short of that is reported, not hidden).

Options (``--options``; default all):

- ``callback-noop`` / ``callback-read`` / ``callback-today``: one subscriber per topic with a Python callable,
  which zenoh-python runs in its own thread, taking the GIL per message; the callback does nothing / reads the key,
  attachment and payload / is ``Bus.subscribe_samples``'s delivery before issue 31's third slice (attachment,
  type check, the learner's byte readers, a deque append).
- ``direct-noop``: ``zenoh.handlers.Callback(f, indirect=False)``, the callback run in zenoh's receiving thread.
- ``wildcard-callback-noop``: one subscriber on ``<ns>/wheels/**`` with a callable.
- ``fifo-noop`` / ``ring-noop``: one ``FifoChannel`` / ``RingChannel`` per topic, drained with ``try_recv`` every
  10 ms from the receiver's own loop (as a served node's loop would: ``queue.get(timeout=...)``); ``fifo-read``:
  reading key, attachment and payload too.
- ``wildcard-fifo-noop`` / ``wildcard-default-noop``: one subscriber on ``<ns>/wheels/**``, a ``FifoChannel`` / the
  default handler, drained the same way; ``wildcard-fifo-read``: reading key, attachment and payload too;
  ``wildcard-fifo-full``: what ``callback-today`` does per message, drained from the loop.
- ``bus``: the ``Bus`` sample intake (``Bus.subscribe_samples`` + ``Bus.pull_samples``) into the learner's byte
  readers one message at a time (``take_each``).
- ``bus-learner``: the same intake into the learn service's own ``take_samples`` (a pull read in one pass) and its
  windows; ``bus-learner-each``: into its ``take_sample``, one message at a time (as before a pull was read at
  once), and its windows.

Also prints the cost of reading one message's values in this process (the learner's byte readers against rosbags'
decoder, the attachment).

    .venv/bin/python scripts/wheel_intake.py [--frames 64] [--fps 15] [--repeat 3] [--options a,b]
"""

from __future__ import annotations

import argparse
import json
import statistics
import struct
import subprocess
import sys
import threading
import time
import timeit
from collections import deque
from collections.abc import Callable
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import zenoh  # noqa: E402

from schemas import codec  # noqa: E402
from schemas import topics as T  # noqa: E402
from schemas.imu import imu_linear_acceleration, wheel_state_values  # noqa: E402
from services.runtime.bus import SAMPLE_CAPACITY, Bus, BusOptions, attachment  # noqa: E402
from services.runtime.node import Envelope, take_each, wrong_type  # noqa: E402
from services.runtime.router import free_endpoint, open_router  # noqa: E402

BEACH = REPO / "recordings" / "beach.mcap"
WHEEL_TOPICS = (*T.WHEEL_IMU.values(), *T.WHEEL_STATE.values())
OPTIONS = (
    "callback-noop",
    "callback-read",
    "callback-today",
    "direct-noop",
    "wildcard-callback-noop",
    "fifo-noop",
    "fifo-read",
    "ring-noop",
    "wildcard-fifo-noop",
    "wildcard-default-noop",
    "wildcard-fifo-read",
    "wildcard-fifo-full",
    "bus",
    "bus-learner",
    "bus-learner-each",
)
POLL_S = 0.01
CAPACITY = SAMPLE_CAPACITY  # never full here: drained every 10 ms
_ATT = struct.Struct("<QdI")


def wheel_frames(frames: int) -> list[list[Envelope]]:
    """The wheel envelopes of the traverse's first ``frames`` frames, each frame's in replay order."""
    from services.nodes.replay import recording_envelopes

    out = []
    for frame in recording_envelopes(BEACH):
        out.append([e for e in frame if e.topic in WHEEL_TOPICS])
        if len(out) == frames:
            break
    return out


# ------------------------------------------------------------------------------------------------ the receiver


class _Taker:
    """The learner's ``take_sample``: the byte readers and a deque append (what the loop absorbs later)."""

    def __init__(self) -> None:
        self.imu = set(T.WHEEL_IMU.values())
        self.samples: deque = deque()

    def take(self, topic: str, data: bytes, source: int) -> bool:
        if topic in self.imu:
            stamp, _, _, z = imu_linear_acceleration(data, topic=topic)
            self.samples.append((source, topic, stamp, z, None))
        else:
            stamp, sinkage, speed = wheel_state_values(data, topic=topic)
            self.samples.append((source, topic, stamp, sinkage, speed))
        return False


def _learner():
    """The learn service's node, as the demo builds it (its ``take_samples`` and windows)."""
    from services.io.bundles import read_bundle_info
    from services.nodes.stages import build_node
    from services.runtime.config import PipelineConfig

    config = PipelineConfig()
    return build_node("learn", config, read_bundle_info(config.models))


def _today(taker: _Taker, ns: str):
    """``Bus.subscribe_samples``'s delivery before the third slice (zenoh's thread, per message)."""

    def deliver(sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        topic = T.relative(key, ns)
        att = sample.attachment.to_bytes()
        source = _ATT.unpack_from(att)[2]
        if wrong_type(Envelope(topic, att[_ATT.size :].decode())) is not None:
            raise ValueError("wrong type")
        taker.take(topic, sample.payload.to_bytes(), source)

    return deliver


def receive(option: str, connect: str, count: int, idle_s: float) -> dict:
    """Take ``count`` wheel messages one way (:data:`OPTIONS`); the CPU they cost."""
    ns = T.DEFAULT_NAMESPACE
    options = BusOptions(mode="client", connect=(connect,))
    bus = Bus(options)
    session = bus.session
    keys = [T.topic(t, ns) for t in WHEEL_TOPICS]
    wildcard = f"{ns}/wheels/**"
    got = [0]
    taker = _Taker()
    channels: list = []
    subs: list = []

    def noop(sample: zenoh.Sample) -> None:
        got[0] += 1

    def read(sample: zenoh.Sample) -> None:
        str(sample.key_expr)
        sample.attachment.to_bytes()
        sample.payload.to_bytes()
        got[0] += 1

    today = _today(taker, ns)

    def full(sample: zenoh.Sample) -> None:
        today(sample)
        got[0] += 1

    drain = None
    if option in ("callback-noop", "callback-read", "callback-today"):
        cb = {"callback-noop": noop, "callback-read": read, "callback-today": full}[option]
        subs = [session.declare_subscriber(k, cb) for k in keys]
    elif option == "direct-noop":
        subs = [session.declare_subscriber(k, zenoh.handlers.Callback(noop, indirect=False)) for k in keys]
    elif option == "wildcard-callback-noop":
        subs = [session.declare_subscriber(wildcard, noop)]
    elif option in ("fifo-noop", "fifo-read", "ring-noop"):
        kind = zenoh.handlers.RingChannel if option == "ring-noop" else zenoh.handlers.FifoChannel
        channels = [session.declare_subscriber(k, kind(CAPACITY)) for k in keys]
        drain = read if option == "fifo-read" else noop
    elif option.startswith("wildcard-fifo") or option == "wildcard-default-noop":
        handler = None if option == "wildcard-default-noop" else zenoh.handlers.FifoChannel(CAPACITY)
        channels = [session.declare_subscriber(wildcard, handler)]
        drain = {"noop": noop, "read": read, "full": full}[option.rsplit("-", 1)[1]]
    elif option == "bus":
        bus.subscribe_samples(WHEEL_TOPICS, take_each(taker.take))

        def drain_bus() -> None:
            bus.pull_samples()  # into taker.take, one message at a time
            got[0] = len(taker.samples)

        drain = drain_bus
    elif option in ("bus-learner", "bus-learner-each"):
        learner = _learner()
        each = option == "bus-learner-each"
        take_pull = take_each(learner.take_sample) if each else learner.take_samples

        def take(topic: str, datas: list[bytes], sources: list[int]) -> tuple[bool, list[int]]:
            got[0] += len(datas)
            return take_pull(topic, datas, sources)

        bus.subscribe_samples(WHEEL_TOPICS, take)

        def drain_learner() -> None:
            bus.pull_samples()  # a channel's pull at a time, read in one pass
            learner._absorb()  # into the wheels' windows, as the learner's loop does before each frame

        drain = drain_learner
    else:
        raise SystemExit(f"unknown option {option}")

    def poll() -> None:
        if option.startswith("bus"):
            drain()
            return
        for ch in channels:
            while (s := ch.try_recv()) is not None:
                drain(s)

    wait = threading.Event()
    time.sleep(0.3)
    t0, c0 = time.monotonic(), time.process_time()
    while time.monotonic() - t0 < idle_s:  # the same loop, no messages: what the process costs idle
        poll()
        wait.wait(POLL_S)
    idle_rate = (time.process_time() - c0) / (time.monotonic() - t0)
    print("ready", flush=True)
    deadline = time.monotonic() + 120.0
    while got[0] == 0 and time.monotonic() < deadline:
        poll()
        wait.wait(POLL_S / 10)
    t0, c0 = time.monotonic(), time.process_time()
    while got[0] < count and time.monotonic() < deadline:
        poll()
        wait.wait(POLL_S)
    poll()
    wall, cpu = time.monotonic() - t0, time.process_time() - c0
    for s in (*subs, *(channels or ())):
        s.undeclare()
    bus.close()
    return {
        "option": option,
        "got": got[0],
        "wall_s": wall,
        "cpu_s": cpu,
        "idle_cpu_s": idle_rate * wall,
        "us_per_msg": 1e6 * (cpu - idle_rate * wall) / max(got[0], 1),
    }


# ------------------------------------------------------------------------------------------------ the sender


def publish_frames(bus: Bus, frames: list[list[Envelope]], fps: float) -> None:
    """Each frame's wheel messages as one burst, a frame every 1/fps s (as ``terrain replay --rate`` sends)."""
    t0 = time.monotonic()
    for i, frame in enumerate(frames):
        due = t0 + i / fps
        time.sleep(max(0.0, due - time.monotonic()))
        for e in frame:
            bus.publish(e)


def add_receiver_flags(parser: argparse.ArgumentParser) -> None:
    """The hidden flags a measuring script gives the receiving copy of itself that :func:`measured_receiver` starts."""
    parser.add_argument("--receive", help=argparse.SUPPRESS)
    parser.add_argument("--connect", help=argparse.SUPPRESS)
    parser.add_argument("--count", type=int, help=argparse.SUPPRESS)


def measured_receiver(argv: list[str], send: Callable[[], None]) -> dict:
    """Start a receiving process (``argv``; it prints ``ready`` once subscribed, then one JSON line), ``send`` to it,
    and return what it reported."""
    proc = subprocess.Popen([sys.executable, *argv], stdout=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        if line.strip() != "ready":
            raise RuntimeError(f"{' '.join(argv)}: the receiver said {line!r}")
        time.sleep(0.3)
        send()
        out, _ = proc.communicate(timeout=150)
        return json.loads(out.strip().splitlines()[-1])
    finally:
        proc.kill()
        proc.wait()


def run_option(option: str, endpoint: str, bus: Bus, frames: list[list[Envelope]], fps: float) -> dict:
    count = sum(len(f) for f in frames)
    argv = [__file__, "--receive", option, "--connect", endpoint, "--count", str(count)]
    return measured_receiver(argv, lambda: publish_frames(bus, frames, fps))


def parse_costs() -> dict[str, float]:
    """Microseconds to read one message's values: the learner's readers, rosbags' decode, the attachment."""
    imu_msg = codec.make("sensor_msgs/msg/Imu", header=codec.header(123, "front_left_wheel"))
    imu = codec.encode(imu_msg, topic=T.WHEEL_IMU["front_left"])
    env = Envelope(T.WHEEL_IMU["front_left"], "sensor_msgs/msg/Imu", 3, 1.0, imu, source=9)
    att = attachment(env)
    state_msg = codec.make(
        "rover_msgs/msg/WheelState", header=codec.header(123, "front_left_wheel"), sinkage=0.01, speed=0.2
    )
    state = codec.encode(state_msg, topic=T.WHEEL_STATE["front_left"])
    cases = {
        "imu_linear_acceleration": lambda: imu_linear_acceleration(imu),
        "wheel_state_values": lambda: wheel_state_values(state),
        "rosbags decode (Imu)": lambda: codec.decode(imu, "sensor_msgs/msg/Imu"),
        "attachment unpack + type check": lambda: wrong_type(
            Envelope(env.topic, att[_ATT.size :].decode(), source=_ATT.unpack_from(att)[2])
        ),
    }
    n = 20000
    return {k: 1e6 * min(timeit.repeat(f, number=n, repeat=5)) / n for k, f in cases.items()}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=64)
    parser.add_argument("--fps", type=float, default=15.0)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--options", default=",".join(OPTIONS))
    add_receiver_flags(parser)
    parser.add_argument("--idle-s", type=float, default=1.0, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.receive:
        print(json.dumps(receive(args.receive, args.connect, args.count, args.idle_s)), flush=True)
        return 0
    for name, us in parse_costs().items():
        print(f"parse {name:34s} {us:6.2f} us")
    frames = wheel_frames(args.frames)
    count = sum(len(f) for f in frames)
    print(
        f"{count} wheel messages in {len(frames)} frames ({count / len(frames):.0f} a frame) at {args.fps:g} frames/s"
    )
    endpoint = free_endpoint()
    router = open_router(endpoint)
    results: dict[str, list[dict]] = {}
    try:
        with Bus(BusOptions(mode="client", connect=(endpoint,))) as bus:
            options = args.options.split(",")
            for r in range(args.repeat):
                for option in options:  # interleaved: the machine's load drifts alike for every option
                    res = run_option(option, endpoint, bus, frames, args.fps)
                    results.setdefault(option, []).append(res)
                    print(
                        f"  run {r + 1} {option:24s} {res['us_per_msg']:6.2f} us/msg ({res['got']}/{count})", flush=True
                    )
    finally:
        router.close()
    per_frame = count / len(frames)
    print(f"\n{'option':24s} {'us/msg (median)':>16s} {'ms a frame':>11s}  runs")
    for option, runs in results.items():
        us = statistics.median(r["us_per_msg"] for r in runs)
        lost = [r["got"] for r in runs if r["got"] != count]
        note = f"  LOST: got {lost} of {count}" if lost else ""
        runs_text = " ".join(f"{r['us_per_msg']:.1f}" for r in runs)
        print(f"{option:24s} {us:16.2f} {us * per_frame / 1000:11.2f}  {runs_text}{note}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
