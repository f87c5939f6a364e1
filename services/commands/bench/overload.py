"""``terrain overload``: a live source faster than the pipeline; memory, drops and latency must stay bounded.

Every service runs as its own process in live mode (``--live``: each stage's inbox holds the messages of at most
``services.runtime.live_inbox.LIVE_FRAMES`` frames and drops the oldest frame whole, so the newest frame wins, and
odometry, tf and calibration up to ``STATE_LIMIT``); the bundled
traverse is replayed at ``--fps`` (30 by default, about twice what two cores can process) for ``--seconds``, not in
lockstep. Measured: frames sent and mapped, drops per stage (their diagnostics), RSS of every service every
``--sample-s`` s (``/proc/<pid>/status`` VmRSS), and the source-to-map latency (the map's FrameDone) p50/p99 over the
first and the last 20 s. Memory is bounded by construction: per stage at most a few frames' messages (at 640x480 a
compressed image is ~100 kB and a frame's patch features ~0.5 MB) and 4,096 small state messages, plus the map's fixed
window.
"""

from __future__ import annotations

import argparse
import json
import logging
import queue
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from schemas import topics as T
from services.commands.demo import BEACH, service_specs, watching
from services.nodes import replay as replay_mod
from services.nodes.stages import stream_models
from services.runtime.config import load_config
from services.runtime.launch import running_pipeline
from services.runtime.router import free_endpoint
from services.runtime.supervisor import Supervisor

log = logging.getLogger(__name__)


def rss_mb(pid: int) -> float:
    """Resident set size of a process now, MB (NaN when it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


def run_overload(
    recording: Path = BEACH,
    *,
    fps: float = 30.0,
    seconds: float = 60.0,
    window_s: float = 20.0,
    sample_s: float = 2.0,
    drain_s: float = 3.0,
    log_dir: Path | None = None,
) -> dict:
    """Replay ``recording`` (looped) at ``fps`` frames/s for ``seconds`` into live-mode services and measure.

    Parameters
    ----------
    recording : Path
        Its stamps set the pace: ``rate = fps / recording frame rate`` (the bundled traverse is 1 frame/s).
    fps : float
        Source frames per second.
    seconds : float
        How long the source runs.
    window_s : float
        Latency is reported over the first and the last ``window_s`` seconds of FrameDones.
    sample_s : float
        RSS sampling period.
    drain_s : float
        Seconds to wait after the source stops for what is still queued.
    log_dir : Path, optional
        Service logs (default: a temporary folder).

    Returns
    -------
    dict
        ``frames_sent``, ``frames_mapped``, ``dropped`` (per stage, from diagnostics), ``rss_mb`` (per service:
        samples over time), ``latency`` (p50/p99 ms, first and last window), ``restarts``.
    """
    models = stream_models(load_config(None))
    endpoint = free_endpoint()
    specs = service_specs(endpoint, None, models.modalities_, record=None, rrd=None, live=True)
    done: list[tuple[float, int, float]] = []  # (wall time, sequence, latency s)
    diags: dict[str, dict[str, str]] = {}
    rss: dict[str, list[tuple[float, float]]] = {}
    stats = None
    with (
        tempfile.TemporaryDirectory() as tmp,
        running_pipeline(Supervisor(specs, log_dir=log_dir or Path(tmp) / "logs"), endpoint) as run,
    ):
        sup = run.supervisor
        inbox: queue.Queue = queue.Queue()
        run.bus.subscribe([T.DONE, T.DIAGNOSTICS], inbox)
        finished = threading.Event()
        t0 = time.time()

        def consume() -> None:
            while not finished.is_set() or not inbox.empty():
                try:
                    env = inbox.get(timeout=0.2)
                except queue.Empty:
                    continue
                msg = env.decode()
                now = time.time()
                if env.topic == T.DONE:
                    done.append((now - t0, env.sequence, now - msg.source_publish_time))
                else:
                    for st in msg.status:
                        diags[st.name] = {kv.key: kv.value for kv in st.values}

        def sample() -> None:
            while not finished.wait(sample_s):
                t = time.time() - t0
                for name, r in sup.running.items():
                    rss.setdefault(name, []).append((round(t, 1), round(rss_mb(r.process.pid), 1)))

        threads = [threading.Thread(target=f, daemon=True) for f in (consume, sample)]
        for th in threads:
            th.start()
        meta_rate = 1.0  # the bundled traverse: one frame a second (frame_rate of its metadata)
        with watching(sup) as stop:
            stats = replay_mod.replay(
                recording, run.bus, rate=fps / meta_rate, loop=True, max_frames=int(round(fps * seconds)), stop=stop
            )
            time.sleep(drain_s)
        finished.set()
        for th in threads:
            th.join()
    end = max((t for t, _, _ in done), default=0.0)
    first = [lat * 1000 for t, _, lat in done if t <= window_s]
    last = [lat * 1000 for t, _, lat in done if t >= end - window_s]
    return {
        "fps": fps,
        "seconds": seconds,
        "frames_sent": stats.frames if stats else 0,
        "source_seconds": round(stats.seconds, 1) if stats else 0.0,
        "frames_mapped": len({s for _, s, _ in done}),
        "last_sequence_mapped": max((s for _, s, _ in done), default=-1),
        "dropped": {n: int(float(d.get("dropped", "nan"))) for n, d in sorted(diags.items()) if "dropped" in d},
        "received": {n: int(float(d.get("in", "nan"))) for n, d in sorted(diags.items()) if "in" in d},
        "rss_mb": rss,
        "latency": {
            "first_p50_ms": round(_pct(first, 50), 1),
            "first_p99_ms": round(_pct(first, 99), 1),
            "last_p50_ms": round(_pct(last, 50), 1),
            "last_p99_ms": round(_pct(last, 99), 1),
        },
        "restarts": sup.restarts(),
    }


def main(args: argparse.Namespace) -> int:
    r = run_overload(args.recording, fps=args.fps, seconds=args.seconds)
    print(
        f"terrain overload: {r['frames_sent']} frames sent at {args.fps:g} frames/s in {r['source_seconds']} s, "
        f"{r['frames_mapped']} mapped"
    )
    print("| service | in | dropped | RSS first MB | RSS max MB | RSS last MB |")
    print("|:---|---:|---:|---:|---:|---:|")
    for name, samples in r["rss_mb"].items():
        mb = [m for _, m in samples]
        print(
            f"| {name} | {r['received'].get(name, '-')} | {r['dropped'].get(name, '-')} | {mb[0]:.0f} | "
            f"{max(mb):.0f} | {mb[-1]:.0f} |"
        )
    lat = r["latency"]
    print(
        f"latency source → map: first 20 s p50 {lat['first_p50_ms']} ms, p99 {lat['first_p99_ms']} ms; "
        f"last 20 s p50 {lat['last_p50_ms']} ms, p99 {lat['last_p99_ms']} ms; restarts {r['restarts']}"
    )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(r, indent=1))
    return 0
