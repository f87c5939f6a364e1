"""End to end over zenoh for ``terrain bench --e2e``: the demo's services as processes.

Run A replays as fast as the pipeline allows: lockstep with a window of frames in flight (credit-based flow
control, so the stages overlap successive frames and no bounded queue overflows), frames/s at the map and latency
from the source's publish time to the map's FrameDone, p50/p99; run B paces the source at 15 frames/s with the
stages in live mode (drop the oldest queued frame whole when behind) and counts the frames that never reach the map.
Peak RSS of every service is read from ``/proc/<pid>/status`` (VmHWM). The in-process chain on the same frames
gives the transport overhead.
"""

from __future__ import annotations

import os
import queue
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from schemas import topics as T
from services.commands.demo import service_specs
from services.nodes import replay as replay_mod
from services.runtime.bus import Bus
from services.runtime.launch import running_pipeline
from services.runtime.paths import work_dir
from services.runtime.router import free_endpoint
from services.runtime.supervisor import Supervisor


def _peak_rss_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far (``/proc/<pid>/stat``), NaN when it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def _collect_done(
    bus: Bus, stop: threading.Event, out: list[tuple[int, float, bool]], learned: set[int]
) -> threading.Thread:
    """Collect (sequence, latency s, mapped) of every FrameDone into ``out`` (mapped: the map's ``ok`` one; a
    frame a stage refused ends too, and is not counted mapped) and the sequences the learned head classified into
    ``learned``, until ``stop``."""
    inbox: queue.Queue = queue.Queue()
    bus.subscribe([T.DONE, T.CLASS_LEARNED], inbox)

    def loop() -> None:
        while not stop.is_set() or not inbox.empty():
            try:
                env = inbox.get(timeout=0.2)
            except queue.Empty:
                continue
            if env.topic == T.CLASS_LEARNED:
                learned.add(env.sequence)
            else:
                done = env.decode()
                out.append((env.sequence, time.time() - done.source_publish_time, done.ok and done.stage == "map"))

    t = threading.Thread(target=loop, daemon=True)
    t.start()
    return t


def run_e2e(
    recording: Path,
    *,
    frames: int,
    rate: float | None,
    live: bool,
    modalities: tuple[str, ...],
    window: int | None = None,
    drain_s: float = 10.0,
    learning: bool = False,
    view: bool = False,
    compose: tuple[tuple[str, ...], ...] = (),
) -> dict:
    """One run: start the services, replay ``frames`` frames (looping the recording), measure at the map.

    ``window`` set: lockstep with that many frames in flight; None: the source does not wait for the map. With
    ``learning`` the near-to-far learner and its head run too (counted: the frames the head classified); with
    ``view`` the Rerun viewer service too, saving an ``.rrd``, and a frame ends once it has shown it (as in the
    demo); ``compose``: groups of processing stages run as one process each
    (:func:`~services.commands.demo.composed_specs`)."""
    endpoint = free_endpoint()
    with tempfile.TemporaryDirectory() as tmp:
        specs = service_specs(
            endpoint,
            None,
            modalities,
            record=Path(tmp) / "r.mcap",
            rrd=Path(tmp) / "r.rrd" if view else None,
            live=live,
            learning=learning,
            record_wheels=False,
            record_class_ids=False,
            compose=compose,
        )  # as the demo: the replayed file has the wheels, the recorded patch ids and classes paint the class ids
        sup = Supervisor(specs, log_dir=work_dir() / "bench_logs" / ("live" if live else "fast"))
        done: list[tuple[int, float, bool]] = []
        learned: set[int] = set()
        stop = threading.Event()
        with running_pipeline(sup, endpoint) as run:
            collector = _collect_done(run.bus, stop, done, learned)
            cpu0 = {n: _cpu_s(r.process.pid) for n, r in sup.running.items()}
            t0, source0 = time.perf_counter(), time.process_time()
            stats = replay_mod.replay(
                recording,
                run.bus,
                rate=rate,
                loop=True,
                max_frames=frames,
                lockstep=window is not None,
                window=window or 1,
                timeout_s=30.0,
                acks=("view",) if view else (),
            )
            source_cpu = time.process_time() - source0  # this process: the replay, and the FrameDone collector
            # frames still in the pipeline are not lost: wait until no FrameDone came for drain_s
            last, count = time.monotonic(), len(done)
            while len({s for s, _, _ in done}) < stats.frames and time.monotonic() - last < drain_s:
                time.sleep(0.1)
                if len(done) != count:
                    last, count = time.monotonic(), len(done)
            elapsed = time.perf_counter() - t0 - (time.monotonic() - last if len(done) else 0.0)
            stop.set()
            collector.join()
            rss = {n: _peak_rss_mb(r.process.pid) for n, r in sup.running.items() if n != "router"}
            cpu = {n: _cpu_s(r.process.pid) - cpu0.get(n, float("nan")) for n, r in sup.running.items()}
    mapped = [(s, latency) for s, latency, ok in done if ok]
    seqs = {s for s, _ in mapped}
    refused = {s for s, _, _ in done} - seqs  # ended by a stage that refused them (named on its diagnostics)
    lat = np.array([latency for _, latency in mapped]) * 1000 if mapped else np.array([np.nan])
    return {
        "frames_sent": stats.frames,
        "frames_mapped": len(seqs),
        "seconds": elapsed,
        "fps": len(seqs) / elapsed,
        "latency_p50_ms": float(np.percentile(lat, 50)),
        "latency_p99_ms": float(np.percentile(lat, 99)),
        "dropped": stats.frames - len(seqs),
        "learned_frames": len(learned),
        "latency_ms_by_sequence": {int(seq): round(1000 * lat_s, 1) for seq, lat_s in mapped},
        "refused": len(refused),
        "peak_rss_mb": rss,
        # CPU per mapped frame of every process, ms: where the two cores go
        "cpu_ms_per_frame": {n: 1000 * c / max(len(seqs), 1) for n, c in cpu.items()},
        # the source shares the cores too: the replay in this process (a camera driver's process in a rover)
        "source_cpu_ms_per_frame": 1000 * source_cpu / max(stats.frames, 1),
    }
