"""The Rerun ``view``'s CPU a frame, by thread: in this process, and as the ``terrain service view`` process behind a
loopback zenoh router, fed the real messages of the bundled traverse as the demo's services publish them.

The first ``--frames`` frames of a recording (default: the bundled beach traverse) go through the in-process chain
(:func:`scripts.sink_costs.published`: every output made, each message kept as its CDR bytes), with the health
every stage reports (``diagnostics``, one ``DiagnosticArray`` per stage a second: ``--health`` of them a frame, the
demo's twelve services at about ten frames/s). Then:

* in-process (``--runs`` fresh nodes saving an ``.rrd``, the first ``--warm`` frames untimed): the node's main
  thread and each of Rerun's threads (the recording stream's chunk batcher, the ``.rrd`` file writer), CPU ms a
  frame from ``/proc/self/task``, medians of the runs;
* with ``--bus PASSES``: a ``terrain service view --save`` process, the frames published PASSES times (new
  sequences each pass) in lockstep with ``--window`` frames in flight (the next frame once the view has shown one:
  ``terrain/shown``, as the demo's replay), the health at one a stage a second; its CPU ms a frame by thread
  (``/proc/PID/task``) from its first frame to its last, less what it spends idle over as long. ``--serve`` also
  serves the recording over gRPC (``terrain demo --view``).

``--compare REV`` measures the code of git revision REV (exported to a temporary folder) against this tree's (or
``--against REV2``'s), one run of each in turn in fresh processes fed the same messages, and prints both medians.
``--rr-log`` measures in-process the scene's logging through ``rr.log`` against its fast path, in turn.

    PYTHONPATH=. .venv/bin/python scripts/view_cost.py [--frames 30] [--warm 5] [--runs 5]
        [--bus 3 [--window 3] [--serve]] [--no-inproc] [--compare REV [--against REV2]] [--rr-log]
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import queue
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
CODE = Path(sys.argv[sys.argv.index("--code") + 1]) if "--code" in sys.argv else REPO  # the code measured
for path in (REPO / "scripts", CODE):
    if str(path) not in sys.path:
        sys.path.insert(0, str(path))

from sink_costs import published  # noqa: E402

from schemas import topics as T  # noqa: E402
from services.nodes.view import ViewNode  # noqa: E402
from services.runtime.node import Envelope, NodeStats, diagnostics_envelope, run  # noqa: E402
from services.viewer.layout import blueprint  # noqa: E402
from services.viewer.sinks import open_sink  # noqa: E402

STAGES = (
    "features",
    "classify_color",
    "classify_texture",
    "classify_range",
    "classify_learned",
    "fuse",
    "map",
    "learn",
    "ros_images",
    "record",
    "replay",
    "view",
)
"""The services whose health the demo's view receives (one ``DiagnosticArray`` each a second)."""


def thread_cpu(pid: int | str = "self") -> Counter:
    """CPU seconds so far of each thread of process ``pid``, by thread name (digits dropped: ``rx-0`` -> ``rx``;
    the process's first thread is ``main``, its system time apart as ``main (system)``), and of threads that have
    ended as ``ended``."""
    tick = os.sysconf("SC_CLK_TCK")
    task = Path(f"/proc/{pid}/task")
    first = str(os.getpid() if pid == "self" else pid)
    out: Counter = Counter()
    for tid in os.listdir(task):
        try:
            stat = (task / tid / "stat").read_text()
        except OSError:  # the thread ended
            continue
        name, fields = stat[stat.index("(") + 1 : stat.rindex(")")], stat.rsplit(")", 1)[1].split()
        if tid == first:
            out["main"] += int(fields[11]) / tick
            out["main (system)"] += int(fields[12]) / tick
        else:
            out[re.sub(r"[-_]?\d+$", "", name)] += (int(fields[11]) + int(fields[12])) / tick
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    out["ended"] = (int(fields[11]) + int(fields[12])) / tick - sum(out.values())
    return out


def health(k: int, seq: int, wall_ns: int) -> Envelope:
    """The ``k``-th health message (the stages in turn) at frame ``seq``, made at ``wall_ns``: a busy stage's
    summary (counters, latencies and processing times)."""
    stats = NodeStats(received=3 * seq, published=seq)
    stats.processing_ms.extend(40.0 + (i % 9) for i in range(seq + 1))
    stats.latency_ms.extend(60.0 + (i % 7) for i in range(seq + 1))
    return diagnostics_envelope(STAGES[k % len(STAGES)], stats, int(1e8 * seq), wall_ns=wall_ns)


def health_rows(per_frame: float, frames: list[int]) -> list[tuple]:
    """Health messages (as ``published`` rows) spread over ``frames``, ``per_frame`` a frame on average, made a
    twelfth of a second apart (each stage's once a second)."""
    rows, owed, k = [], 0.0, 0
    for seq in frames:
        owed += per_frame
        while owed >= 1.0:
            owed -= 1.0
            env = health(k, seq, int(1e9 * (1.7e9 + k / len(STAGES))))
            k += 1
            rows.append((env.topic, env.typename, seq, env.source_time, env.encode(), env.source))
    return rows


def in_process(rows: list[tuple], *, warm: int, runs: int, tmp: Path, through_rr_log: bool = False) -> dict[str, float]:
    """Median CPU ms a frame by thread of ``runs`` fresh view nodes fed ``rows`` (from frame ``warm`` on);
    ``through_rr_log``: the scene logs through ``rr.log`` (its fast path off)."""
    per_run: list[Counter] = []
    for _ in range(runs):
        path = tmp / f"view_{time.monotonic_ns()}.rrd"
        node = ViewNode(open_sink(save=path, default_blueprint=blueprint()))
        if through_rr_log:
            node._scene._native = None
        envs = [Envelope(t, ty, s, st, data, source=so) for t, ty, s, st, data, so in rows if t in node.inputs]
        run(node, [e for e in envs if e.sequence < warm], lambda e: None)
        node.rec.flush()
        timed = [e for e in envs if e.sequence >= warm]
        before = thread_cpu()
        run(node, timed, lambda e: None)
        node.close()
        spent = thread_cpu() - before
        n = len({e.sequence for e in timed})
        per_run.append(Counter({k: 1000 * v / n for k, v in spent.items()}))
        path.unlink()
    return _medians(per_run)


def _medians(per_run: list[Counter]) -> dict[str, float]:
    names = {k for c in per_run for k in c}
    out = {k: statistics.median(c.get(k, 0.0) for c in per_run) for k in names}
    out["total"] = statistics.median(sum(c.values()) for c in per_run)
    return out


def over_the_bus(
    rows: list[tuple], passes: int, *, window: int, serve: bool, health_per_s: float, tmp: Path
) -> tuple[dict[str, float], float]:
    """CPU ms a frame by thread of a ``terrain service view`` process fed the frames ``passes`` times in lockstep
    over a loopback router (less its idle CPU), and the frames/s it showed them at."""
    from services.runtime.bus import Bus, BusOptions
    from services.runtime.router import free_endpoint, free_port, open_router

    endpoint = free_endpoint()
    router = open_router(endpoint)
    cmd = [sys.executable, "-m", "services.cli", "service", "view", "--save", str(tmp / "bus.rrd")]
    cmd += ["--zenoh-connect", endpoint, *(["--serve", "--serve-port", str(free_port())] if serve else [])]
    env = {**os.environ, "PYTHONPATH": str(CODE)}
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    bus = Bus(BusOptions(connect=(endpoint,), mode="client"))
    frames: dict[int, list[tuple]] = {}
    for row in rows:
        if row[0] != T.DIAGNOSTICS:
            frames.setdefault(row[2], []).append(row)
    try:
        shown: queue.Queue = queue.Queue()
        seen: queue.Queue = queue.Queue()
        bus.subscribe([T.SHOWN], shown)
        bus.subscribe([T.DIAGNOSTICS], seen)
        seen.get(timeout=90)  # its first health: subscribed
        time.sleep(3.0)
        idle0, t_idle = thread_cpu(proc.pid), time.monotonic()
        time.sleep(4.0)
        idle = thread_cpu(proc.pid) - idle0
        idle_s = time.monotonic() - t_idle
        stop = threading.Event()

        def publish_health() -> None:  # one a stage a second, the stages in turn
            k = 0
            while not stop.wait(1.0 / health_per_s):
                bus.publish(health(k, k // len(STAGES), time.time_ns()))
                k += 1

        beat = threading.Thread(target=publish_health, daemon=True)
        order = [(p, seq) for p in range(passes) for seq in sorted(frames)]
        before, t0 = thread_cpu(proc.pid), time.monotonic()
        beat.start()
        in_flight = 0
        for p, seq in order:
            if in_flight >= window:
                shown.get(timeout=60)
                in_flight -= 1
            for t, ty, s, _st, data, so in frames[seq]:  # a new sequence each pass: a new frame, not a re-send
                bus.publish(Envelope(t, ty, s + 1000 * p, time.time(), data=data, source=so))
            in_flight += 1
        for _ in range(in_flight):
            shown.get(timeout=60)
        elapsed = time.monotonic() - t0
        spent = thread_cpu(proc.pid) - before
        stop.set()
        beat.join()
    finally:
        bus.close()
        proc.terminate()
        proc.wait(timeout=60)
        router.close()
    n = len(order)
    busy = Counter({k: 1000 * (v - idle.get(k, 0.0) * elapsed / idle_s) / n for k, v in spent.items()})
    out = dict(busy)
    out["total"] = sum(busy.values())
    return out, n / elapsed


def show(title: str, ms: dict[str, float]) -> None:
    parts = sorted(((k, v) for k, v in ms.items() if k != "total" and abs(v) >= 0.05), key=lambda kv: -kv[1])
    print(f"{title}: {ms['total']:5.1f} ms a frame  (" + ", ".join(f"{k} {v:.1f}" for k, v in parts) + ")")


def _export(rev: str, folder: Path) -> Path:
    """The tree of git revision ``rev`` in ``folder`` (without the recordings)."""
    folder.mkdir()
    archive = subprocess.run(["git", "-C", str(REPO), "archive", rev], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(folder), "--exclude=recordings"], input=archive, check=True)
    return folder


def compare(rev: str, args: argparse.Namespace, rows: list[tuple], tmp: Path) -> None:
    """``args.runs`` runs of the code of ``rev`` and of this tree (``args.against``'s) in turn, each in a fresh
    process; the medians."""
    old = _export(rev, tmp / "old")
    new = _export(args.against, tmp / "new") if args.against else REPO
    this = args.against or "this tree"
    (tmp / "rows.pkl").write_bytes(pickle.dumps(rows))
    flags = ["--rows", str(tmp / "rows.pkl"), "--runs", "1", "--warm", str(args.warm)]
    flags += ["--bus", str(args.bus), "--window", str(args.window), *(["--serve"] if args.serve else [])]
    flags += ["--no-inproc"] if args.no_inproc else []
    results: dict[str, list[dict]] = {rev: [], this: []}
    for i in range(args.runs):
        for name, code in ((rev, old), (this, new)):
            out = tmp / f"{i}.json"
            cmd = [sys.executable, str(Path(__file__).resolve()), "--code", str(code), *flags, "--json", str(out)]
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, env={**os.environ, "PYTHONPATH": str(code)})
            results[name].append(json.loads(out.read_text()))
    for name, runs in results.items():
        for mode in runs[0]:
            ms = _medians([Counter({k: v for k, v in r[mode].items() if k not in ("total", "fps")}) for r in runs])
            fps = [r[mode]["fps"] for r in runs if "fps" in r[mode]]
            at = f" at {statistics.median(fps):.1f} frames/s" if fps else ""
            show(f"{name:>10s} {mode}{at} (median of {len(runs)} runs)", ms)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--recording", type=Path, default=REPO / "recordings" / "beach.mcap")
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--warm", type=int, default=5, help="first frames fed untimed (in-process)")
    parser.add_argument("--runs", type=int, default=5, help="in-process runs")
    parser.add_argument("--health", type=float, default=1.2, help="health messages a frame (in-process)")
    parser.add_argument("--no-inproc", action="store_true", help="only the service")
    parser.add_argument("--bus", type=int, default=0, metavar="PASSES", help="also the service over zenoh")
    parser.add_argument("--window", type=int, default=3, help="frames in flight over the bus")
    parser.add_argument("--serve", action="store_true", help="the service also serves gRPC (demo --view)")
    parser.add_argument("--rr-log", action="store_true", help="in-process: rr.log against the fast path, in turn")
    parser.add_argument("--compare", metavar="REV", help="also the code of git revision REV, in turn")
    parser.add_argument("--against", metavar="REV2", help="with --compare: REV2's code instead of this tree's")
    parser.add_argument("--code", type=Path, help=argparse.SUPPRESS)  # the tree measured (read at import)
    parser.add_argument("--rows", type=Path, help=argparse.SUPPRESS)  # the messages, pickled by --compare
    parser.add_argument("--json", type=Path, help=argparse.SUPPRESS)  # where a --compare run writes its figures
    args = parser.parse_args()
    if args.rows is not None:
        rows = pickle.loads(args.rows.read_bytes())
    else:
        rows, _ = published(args.recording, args.frames)
        seqs = sorted({r[2] for r in rows})
        rows = sorted(rows + health_rows(args.health, seqs), key=lambda r: r[2])  # stable: in order per frame
    seqs = sorted({r[2] for r in rows})
    figures: dict[str, dict[str, float]] = {}
    with tempfile.TemporaryDirectory(prefix="view_cost_") as tmp:
        if args.compare:
            compare(args.compare, args, rows, Path(tmp))
            return 0
        if args.rr_log:  # one run of each in turn
            both: dict[bool, list[Counter]] = {False: [], True: []}
            for _ in range(args.runs):
                for slow in (True, False):
                    ms = in_process(rows, warm=args.warm, runs=1, tmp=Path(tmp), through_rr_log=slow)
                    both[slow].append(Counter({k: v for k, v in ms.items() if k != "total"}))
            for slow, name in ((True, "rr.log"), (False, "Scene.log's fast path")):
                show(f"in-process, {name} (median of {args.runs})", _medians(both[slow]))
            return 0
        if not args.no_inproc:
            ms = in_process(rows, warm=args.warm, runs=args.runs, tmp=Path(tmp))
            figures["in-process"] = ms
            show(f"in-process ({len(seqs) - args.warm} frames x {args.runs} runs, medians)", ms)
        if args.bus:
            ms, fps = over_the_bus(
                rows, args.bus, window=args.window, serve=args.serve, health_per_s=len(STAGES), tmp=Path(tmp)
            )
            figures["service"] = {**ms, "fps": fps}
            show(f"service ({args.bus} x {len(seqs)} frames at {fps:.1f} frames/s)", ms)
    if args.json is not None:
        args.json.write_text(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
