"""Latency of a fresh session's first large messages through a loopback router, with and without
:meth:`services.runtime.bus.Bus.warm_transport`, in one run.

Each round starts a router (``terrain service router``), opens a publishing and a subscribing bus on it (the two
warmed first, or not), and publishes ``--messages`` payloads of ``--bytes`` (the patch features are ~0.65 MB) 0.1 s
apart; the subscriber's receive time less the publish time (one clock) is each message's latency. Rounds alternate
cold and warmed, ``--rounds`` of each; printed: every round's latencies, and the median of each message's position.

    .venv/bin/python scripts/transport_warmup.py [--rounds 3] [--messages 5] [--bytes 650000]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import zenoh  # noqa: E402

from services.runtime.bus import Bus, BusOptions  # noqa: E402
from services.runtime.router import free_endpoint  # noqa: E402


def one_round(warm: bool, messages: int, nbytes: int) -> list[float]:
    """Milliseconds from publish to receipt of each message of a fresh pair of sessions."""
    endpoint = free_endpoint()
    router = subprocess.Popen(
        [sys.executable, "-m", "services.cli", "service", "router", "--listen", endpoint],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        time.sleep(2.0)  # the router listens
        options = BusOptions(mode="client", connect=(endpoint,))
        with Bus(options) as sub, Bus(options) as pub:
            if warm:
                sub.warm_transport()
                pub.warm_transport()
            latencies: list[float] = []
            sub.session.declare_subscriber(
                "bench/**",
                lambda s: latencies.append(1000 * (time.time() - float(s.attachment.to_bytes().decode()))),
            )
            publisher = pub.session.declare_publisher(
                "bench/a", congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE
            )
            time.sleep(0.5)  # the subscription reaches the router
            for _ in range(messages):
                publisher.put(os.urandom(nbytes), attachment=str(time.time()).encode())
                time.sleep(0.1)
            time.sleep(0.5)
            return latencies
    finally:
        router.terminate()
        router.wait()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--messages", type=int, default=5)
    parser.add_argument("--bytes", type=int, default=650_000)
    args = parser.parse_args()
    runs: dict[bool, list[list[float]]] = {False: [], True: []}
    for _ in range(args.rounds):
        for warm in (False, True):
            runs[warm].append(one_round(warm, args.messages, args.bytes))
            print(f"{'warmed' if warm else 'cold  '}: " + " ".join(f"{ms:6.1f}" for ms in runs[warm][-1]) + " ms")
    for warm, rounds in runs.items():
        medians = [statistics.median(r[i] for r in rounds if len(r) > i) for i in range(args.messages)]
        print(f"median {'warmed' if warm else 'cold  '}: " + " ".join(f"{ms:6.1f}" for ms in medians) + " ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
