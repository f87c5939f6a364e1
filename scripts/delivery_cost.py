"""CPU a receiving process spends per zenoh message, by how its loop is woken, and what one wakeup costs here.

On a virtual machine a thread that sleeps and is woken costs tens of microseconds of CPU (the guest's idle exit and
timer), far more than the Python it then runs. A served stage is woken per message twice: zenoh-python's callback
thread (one per subscriber), then the loop's ``queue.Queue.get``. This script sends ``--frames`` bursts of
``--per-frame`` messages of ``--bytes`` (1 ms apart, a frame every ~34 ms, as a frame's results trickle in) on
``--keys`` keys through a loopback router to a fresh receiver for each way of taking them:

- ``callback-queue``: a callback per subscriber puts into a ``queue.Queue``, the loop blocks on ``get`` (a stage);
- ``callback-arrivals``: the callbacks append to :class:`services.runtime.bus.Arrivals`, the loop takes what came
  every 10 ms (the recorder, ``services.nodes.record.TAKE_S``);
- ``fifo-poll``: a FIFO channel per subscriber, the loop drains them every 10 ms (the learner's wheels).

Each receiver reports its own CPU time (every thread) from its first message to its last, over the messages. Also
printed: the CPU of one ``time.sleep(0.002)``, one ``queue.get`` that times out after 10 ms, and one message handed
from a thread to a blocked ``queue.get``.

    PYTHONPATH=. .venv/bin/python scripts/delivery_cost.py [--frames 60] [--per-frame 30] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import queue
import statistics
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import zenoh

from services.runtime.bus import Arrivals, BusOptions, open_session
from services.runtime.router import free_endpoint, open_router

sys.path.insert(0, str(Path(__file__).resolve().parent))
from wheel_intake import add_receiver_flags, measured_receiver

OPTIONS = ("callback-queue", "callback-arrivals", "fifo-poll")
TAKE_S = 0.01


def _session(endpoint: str) -> zenoh.Session:
    return open_session(BusOptions(mode="client", connect=(endpoint,)))


def receive(option: str, endpoint: str, count: int, keys: int) -> dict:
    """Take ``count`` messages on ``keys`` keys one way (:data:`OPTIONS`); the CPU a message cost."""
    session = _session(endpoint)
    inbox: queue.Queue = queue.Queue()
    arrivals = Arrivals()
    got = 0
    if option == "fifo-poll":
        subs = [session.declare_subscriber(f"cost/{k}", zenoh.handlers.FifoChannel(4096)) for k in range(keys)]
    else:
        sink = inbox if option == "callback-queue" else arrivals
        subs = [
            session.declare_subscriber(f"cost/{k}", lambda s, sink=sink: sink.put(s.payload.to_bytes()))
            for k in range(keys)
        ]
    print("ready", flush=True)
    started = None
    deadline = time.monotonic() + 120.0
    while got < count and time.monotonic() < deadline:
        if option == "callback-queue":
            try:
                inbox.get(timeout=0.1)
                got += 1
            except queue.Empty:
                pass
        elif option == "callback-arrivals":
            for _ in range(len(arrivals)):
                arrivals.popleft()
                got += 1
            time.sleep(TAKE_S)
        else:
            for sub in subs:
                while (sample := sub.try_recv()) is not None:
                    sample.payload.to_bytes()
                    got += 1
            time.sleep(TAKE_S)
        if started is None and got:
            started, first = time.process_time(), got
    cpu = time.process_time() - (started or time.process_time())
    for sub in subs:
        sub.undeclare()
    session.close()
    return {"option": option, "got": got, "us_per_msg": 1e6 * cpu / max(got - first, 1) if started else float("nan")}


def wakeup_costs(n: int = 300) -> dict[str, float]:
    """Microseconds of CPU of one sleep, one timed-out get and one message handed to a blocked get."""
    c = time.process_time()
    for _ in range(n):
        time.sleep(0.002)
    sleep_us = 1e6 * (time.process_time() - c) / n
    q: queue.Queue = queue.Queue()
    c = time.process_time()
    for _ in range(n // 3):
        try:
            q.get(timeout=0.01)
        except queue.Empty:
            pass
    timeout_us = 1e6 * (time.process_time() - c) / (n // 3)
    consumer = threading.Thread(target=lambda: [q.get() for _ in range(n)])
    consumer.start()
    time.sleep(0.05)
    c = time.process_time()
    for i in range(n):
        q.put(i)
        time.sleep(0.002)
    consumer.join()
    handed_us = 1e6 * (time.process_time() - c) / n - sleep_us
    return {
        "time.sleep(0.002)": sleep_us,
        "queue.get timing out (10 ms)": timeout_us,
        "a put to a blocked get": handed_us,
    }


def run_option(option: str, endpoint: str, pubs: list, args: argparse.Namespace) -> dict:
    count = args.frames * args.per_frame
    argv = [__file__, "--receive", option, "--connect", endpoint, "--count", str(count), "--keys", str(args.keys)]

    def send() -> None:
        blob = bytes(args.bytes)
        for _ in range(args.frames):
            for i in range(args.per_frame):
                pubs[i % len(pubs)].put(blob)
                time.sleep(0.001)
            time.sleep(0.004)

    return measured_receiver(argv, send)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--per-frame", type=int, default=30)
    parser.add_argument("--keys", type=int, default=10)
    parser.add_argument("--bytes", type=int, default=20_000)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--options", default=",".join(OPTIONS))
    add_receiver_flags(parser)
    args = parser.parse_args()
    if args.receive:
        print(json.dumps(receive(args.receive, args.connect, args.count, args.keys)), flush=True)
        return 0
    for name, us in wakeup_costs().items():
        print(f"wakeup  {name:32s} {us:6.0f} us CPU")
    endpoint = free_endpoint()
    router = open_router(endpoint)
    session = _session(endpoint)
    pubs = [session.declare_publisher(f"cost/{k}") for k in range(args.keys)]
    results: dict[str, list[float]] = {o: [] for o in args.options.split(",")}
    try:
        for r in range(args.repeat):
            for option in results:
                got = run_option(option, endpoint, pubs, args)
                lost = "" if got["got"] == args.frames * args.per_frame else f"  LOST: got {got['got']}"
                print(f"  run {r + 1} {option:20s} {got['us_per_msg']:7.1f} us/msg{lost}", flush=True)
                results[option].append(got["us_per_msg"])
    finally:
        session.close()
        router.close()
    print(
        f"\n{args.per_frame} messages of {args.bytes} B a frame (1 ms apart, a frame every ~34 ms), "
        f"{args.frames} frames"
    )
    print(f"{'option':22s} us/msg (median)  runs")
    for option, v in results.items():
        print(f"{option:22s} {statistics.median(v):15.1f}  " + " ".join(f"{x:.0f}" for x in v))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
