"""``terrain demo`` (the main job) and ``terrain up``: every service as its own process around a zenoh router.

``demo`` starts a zenoh router on a free loopback port, the processing services (features, one classifier per
modality, fuse, map), the recorder and the Rerun sink, each as a supervised process connected as a client; replays
the bundled traverse in lockstep (frame N+1 only after the map has integrated frame N); records to
``results/<name>.mcap`` and ``results/<name>.rrd``; prints the summary (per-modality and fusion accuracy, Table 4-3's
successive-frame statistics, frames/s, drops, restarts) and exits 0. ``up`` starts the same services for a user's
recording or a live source and runs until Ctrl-C.
"""

from __future__ import annotations

import argparse
import logging
import queue
import shutil
import socket
import threading
import time
import urllib.parse
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from schemas import topics as T
from services.errors import TerrainError
from services.io.bundles import BundleInfo
from services.io.recording import open_recording, parse_remaps
from services.nodes.mapping import CHECKPOINT_ENV
from services.nodes.record import DEFAULT_TOPICS
from services.nodes.stages import learning_runs, stream_models
from services.runtime.bus import Bus, BusOptions
from services.runtime.bus_flags import RERUN_GRPC_PORT, WEB_VIEWER_PORT, input_remap
from services.runtime.config import load_config
from services.runtime.paths import BUNDLED_TRAVERSE, REPO_ROOT
from services.runtime.router import free_endpoint
from services.runtime.signals import stop_on_signals
from services.runtime.supervisor import ServiceFailed, ServiceSpec, Supervisor

log = logging.getLogger(__name__)

BEACH = BUNDLED_TRAVERSE
READY_TIMEOUT_S = 90.0


def service_specs(
    endpoint: str,
    config_path: Path | None,
    modalities: tuple[str, ...],
    *,
    record: Path | None,
    rrd: Path | None,
    live_view: LiveView | None = None,
    live: bool = False,
    checkpoint_dir: Path | None = None,
    remap: Sequence[str] = (),
    learning: bool = False,
    record_wheels: bool = True,
) -> list[ServiceSpec]:
    """The router, the processing services and the optional recorder and viewer, as supervised processes.

    Restart groups (``ServiceSpec.restart_with``): every stage drops re-sent frames it has already handled, so the
    frames that were in flight when a stage died must flow again through the stages upstream of it: those are
    restarted with it (fresh, they hold no state that matters: calibration, odometry and ``tf_static`` come with
    every re-sent frame). The map confirms a re-sent frame it has integrated, so it is not restarted with others;
    a restarted map resumes from ``checkpoint_dir`` (``services.nodes.mapping``: journal + snapshot; it must be empty at
    the start of a run; None: no checkpoint). The router takes the upstream stages with it (frames lost in the
    restart are re-sent); the map, the recorder and the viewer reconnect by themselves (zenoh clients).
    ``remap`` (``KEY=TOPIC`` items) is given to every service but the router: another robot's keys as our topics.
    The viewer runs when there is an ``rrd`` to write or a ``live_view`` to serve (or both). With ``learning`` the
    near-to-far learner and its head's classifier run too (``learn``, ``classify_learned``). They are off the
    lockstep path (the map's FrameDone does not wait for them), so nothing is re-sent for them: each restarts alone,
    the frames in flight when one died have no learned classes, and a restarted learner starts from nothing.
    ``record_wheels`` False leaves the wheels' 100 Hz samples out of the recording, for a replay that has them in
    its own file (on the bundled 1 Hz traverse replayed at ~10 frames/s they are ~4,400 messages a second, ~30 ms of
    the recorder's CPU a frame); a live run's must be recorded to be replayed.
    """
    remaps = [arg for item in remap for arg in ("--remap", item)]
    common = ["--connect", endpoint, *remaps] + (["--config", str(config_path)] if config_path else [])
    stage = common + (["--live"] if live else [])
    classifiers = tuple(f"classify_{m}" for m in modalities)
    upstream_of_map = ("features", *classifiers, "fuse")
    specs = [ServiceSpec("router", ["service", "router", "--listen", endpoint], restart_with=upstream_of_map)]
    specs.append(ServiceSpec("features", ["service", "features", *stage]))
    specs += [
        ServiceSpec(f"classify_{m}", ["service", "classify", "--modality", m, *stage], restart_with=("features",))
        for m in modalities
    ]
    specs.append(ServiceSpec("fuse", ["service", "fuse", *stage], restart_with=("features", *classifiers)))
    map_env = {CHECKPOINT_ENV: str(checkpoint_dir)} if checkpoint_dir is not None else None
    specs.append(ServiceSpec("map", ["service", "map", *stage], restart_with=upstream_of_map, env=map_env))
    if learning:
        specs.append(ServiceSpec("learn", ["service", "learn", *stage]))
        specs.append(ServiceSpec("classify_learned", ["service", "classify", "--modality", T.LEARNED, *stage]))
    if record is not None:
        # the recorder's defaults plus the patch features, whose pixel → patch ids score the run against its labels
        skipped = set() if record_wheels else {*T.WHEEL_IMU.values(), *T.WHEEL_STATE.values()}
        topics = [*(t for t in DEFAULT_TOPICS if t not in skipped), T.FEATURES]
        specs.append(
            ServiceSpec(
                "record",
                ["service", "record", "--out", str(record), "--connect", endpoint, *remaps, "--topics", *topics],
            )
        )
    if rrd is not None or live_view is not None:
        save = ["--save", str(rrd)] if rrd is not None else []
        serve = live_view.flags() if live_view is not None else []
        specs.append(ServiceSpec("view", ["service", "view", *save, *serve, "--zenoh-connect", endpoint, *remaps]))
    return specs


@dataclass(frozen=True)
class LiveView:
    """The viewer serving the run live: gRPC for native viewers on ``grpc_port``, and with ``web`` Rerun's web
    viewer on ``web_port``, both on loopback."""

    web: bool = False
    grpc_port: int = RERUN_GRPC_PORT
    web_port: int = WEB_VIEWER_PORT

    def flags(self) -> list[str]:
        """The ``terrain service view`` flags."""
        web = ["--web", "--web-port", str(self.web_port)] if self.web else []
        return ["--serve", "--serve-port", str(self.grpc_port), *web]

    def how_to_watch(self) -> list[str]:
        """What to run or open to watch."""
        url = f"rerun+http://127.0.0.1:{self.grpc_port}/proxy"
        lines = [f"watch natively: rerun {url}"]
        if self.web:
            page = f"http://127.0.0.1:{self.web_port}/?url={urllib.parse.quote(url, safe='')}"
            lines.append(f"watch in a browser: {page}")
        return lines


def live_view_of(args: argparse.Namespace) -> LiveView | None:
    """The ``--view`` / ``--web`` flags of ``demo`` and ``up`` as a :class:`LiveView` (None: no live viewer)."""
    if not (getattr(args, "view", False) or getattr(args, "web", False)):
        return None
    return LiveView(web=args.web, grpc_port=args.view_port, web_port=args.web_port)


def linger(live_view: LiveView, seconds: float | None, supervisor: Supervisor) -> None:
    """Keep the viewer serving after the run: ``seconds`` (None: until Ctrl-C / SIGTERM)."""
    for line in live_view.how_to_watch():
        print(line)
    print("the viewer keeps serving " + ("until Ctrl-C" if seconds is None else f"for {seconds:.0f} s (--linger)"),
          flush=True)
    deadline = None if seconds is None else time.monotonic() + seconds
    with stop_on_signals(threading.Event()) as stop:
        while not stop.wait(0.5) and (deadline is None or time.monotonic() < deadline):
            supervisor.poll()


def fresh_folder(path: Path) -> Path:
    """``path`` as an empty folder (the map's checkpoint of a new run must not resume an old one)."""
    if path.exists():
        shutil.rmtree(path)
    path.mkdir(parents=True)
    return path


def wait_listening(endpoint: str, supervisor: Supervisor, *, timeout: float = READY_TIMEOUT_S) -> None:
    """Block until the router accepts TCP connections on ``endpoint`` (``tcp/HOST:PORT``)."""
    host, port = endpoint.removeprefix("tcp/").rsplit(":", 1)
    deadline = time.monotonic() + timeout
    while True:
        supervisor.poll()
        try:
            with socket.create_connection((host, int(port)), timeout=0.5):
                return
        except OSError:
            if time.monotonic() > deadline:
                raise ServiceFailed(f"the zenoh router did not listen on {endpoint} within {timeout:.0f} s") from None
            time.sleep(0.2)


def wait_ready(bus: Bus, names: set[str], supervisor: Supervisor, *, timeout: float = READY_TIMEOUT_S) -> None:
    """Block until every service in ``names`` has published its first diagnostics (it is subscribed)."""
    inbox: queue.Queue = queue.Queue()
    bus.subscribe([T.DIAGNOSTICS], inbox)
    seen: set[str] = set()
    deadline = time.monotonic() + timeout
    while not names <= seen:
        supervisor.poll()
        if time.monotonic() > deadline:
            raise ServiceFailed(f"services not ready after {timeout:.0f} s: {sorted(names - seen)}")
        try:
            env = inbox.get(timeout=0.5)
        except queue.Empty:
            continue
        seen |= {s.name for s in env.decode().status}


@contextmanager
def watching(supervisor: Supervisor, period_s: float = 0.5) -> Iterator[threading.Event]:
    """Poll the supervisor in a thread while the body runs (restarting dead services); a service that keeps
    dying sets the yielded stop event, and its ServiceFailed is raised when the body ends."""
    stop, done, failure = threading.Event(), threading.Event(), []

    def watch() -> None:
        while not done.wait(period_s):
            try:
                supervisor.poll()
            except ServiceFailed as exc:
                failure.append(exc)
                stop.set()
                return

    thread = threading.Thread(target=watch, name="supervisor", daemon=True)
    thread.start()
    try:
        yield stop
    finally:
        done.set()
        thread.join()
    if failure:
        raise failure[0]


def health_lines(diagnostics: dict[str, dict[str, str]]) -> list[str]:
    """One line per service that dropped or refused anything, counted per reason (its last health values)."""
    lines = []
    for name, values in sorted(diagnostics.items()):
        reasons = {k: v for k, v in values.items() if k.startswith(("dropped.", "bad.")) and v not in ("0", "")}
        if reasons or values.get("dropped_from_queue", "0") != "0":
            counts = ", ".join(f"{k} {v}" for k, v in reasons.items())
            lines.append(f"  {name}: dropped {values.get('dropped', '?')}, bad {values.get('bad', '?')}"
                         + (f" ({counts})" if counts else "")
                         + (f", from its queue {values['dropped_from_queue']}" if values.get("dropped_from_queue",
                                                                                              "0") != "0" else ""))
    return lines


def print_refused(refused: dict[int, str], given_up: dict[int, str], unanswered: int, *, shown: int = 20) -> None:
    """The frames a stage refused, with the reason (the first ``shown``), those lockstep gave up, and how many no
    stage answered."""
    for seq, why in list(refused.items())[:shown]:
        print(f"  frame {seq} refused by {why}")
    if len(refused) > shown:
        print(f"  ... and {len(refused) - shown} more (terrain/done in the results)")
    for seq, why in [(s, w) for s, w in given_up.items() if s not in refused][:shown]:  # if the recorder missed it
        print(f"  frame {seq} given up: {why}")
    if unanswered > 0:
        print(f"  {unanswered} frames neither mapped nor refused (see the service logs)")


def run_demo(args: argparse.Namespace) -> int:
    """The streaming demo: start, replay in lockstep, stop, score, print (and with ``--view`` / ``--web`` keep the
    viewer serving afterwards)."""
    t_start = time.perf_counter()
    remap = parse_remaps(getattr(args, "remap", []))  # a bad FROM=TO is refused before anything starts
    config = load_config(args.config)
    models = stream_models(config)
    results = Path(args.results)
    results.mkdir(parents=True, exist_ok=True)
    mcap_out, rrd_out = results / f"{args.name}.mcap", (None if args.no_rrd else results / f"{args.name}.rrd")
    for p in (mcap_out, rrd_out):
        if p is not None and p.exists():
            p.unlink()
    live_view = live_view_of(args)
    endpoint = free_endpoint()
    checkpoint = fresh_folder(results / f"{args.name}_logs" / "map_checkpoint")
    specs = service_specs(endpoint, args.config, models.modalities_, record=mcap_out, rrd=rrd_out,
                          live_view=live_view, checkpoint_dir=checkpoint,
                          learning=learning_runs(config, BundleInfo.of(models).class_names), record_wheels=False)
    supervisor = Supervisor(specs, log_dir=results / f"{args.name}_logs")
    print(f"starting {len(specs)} services around a zenoh router at {endpoint} (logs in {supervisor.log_dir})")
    supervisor.start()
    codes: dict[str, int | None] = {}
    try:
        stats, t_replay, interrupted = _replay_demo(args, supervisor, specs, endpoint, config, remap, live_view)
        codes = supervisor.stop([s.name for s in specs if s.name != "view"] if live_view else None)
        _print_demo_summary(args, config, models, mcap_out, stats, t_replay, supervisor)
        if live_view is not None and not interrupted and args.linger != 0:
            linger(live_view, args.linger, supervisor)
    finally:
        codes.update(supervisor.stop())
    if rrd_out is not None and rrd_out.exists():
        _optimize(rrd_out)
    print(
        f"results: {mcap_out} ({mcap_out.stat().st_size / 1e6:.1f} MB)"
        + (f", {rrd_out} ({rrd_out.stat().st_size / 1e6:.1f} MB)" if rrd_out and rrd_out.exists() else "")
        + f"; total {time.perf_counter() - t_start:.0f} s; exit codes {codes}"
    )
    return 130 if interrupted else 0


def _optimize(rrd: Path) -> None:
    """Merge the live stream's small chunks of the saved ``.rrd`` (the viewer loads it faster); a failure only
    warns."""
    from services.viewer.sinks import optimize_rrd  # noqa: PLC0415

    try:
        before, after = optimize_rrd(rrd)
    except TerrainError as exc:
        log.warning("%s (the .rrd is kept as recorded)", exc)
        return
    log.info("%s: optimized %.1f -> %.1f MB", rrd, before / 1e6, after / 1e6)


def _replay_demo(args: argparse.Namespace, supervisor: Supervisor, specs: list[ServiceSpec], endpoint: str,
                 config: Any, remap: dict[str, str], live_view: LiveView | None) -> tuple[Any, float, bool]:
    """Wait for the services, replay the recording in lockstep (``--window`` frames in flight); returns the replay
    statistics, its duration [s] and whether Ctrl-C / SIGTERM cut it short."""
    from services.nodes import replay as replay_mod  # noqa: PLC0415 - needs the zenoh session setup above

    bus = None
    try:
        wait_listening(endpoint, supervisor)
        bus = Bus(BusOptions(mode="client", connect=(endpoint,)))
        wait_ready(bus, {s.name for s in specs if s.name != "router"}, supervisor)  # health each second
        t_ready = time.perf_counter()
        print(f"all services ready; replaying {args.recording.name} in lockstep ({args.window} frames in flight)")
        for line in live_view.how_to_watch() if live_view is not None else []:
            print(line, flush=True)
        with watching(supervisor) as stop, stop_on_signals(stop):  # SIGINT/SIGTERM: stop replaying, then finish
            stats = replay_mod.replay(
                args.recording, bus, rate=None, lockstep=True, window=args.window, max_frames=args.max_frames,
                remap=remap, timeout_s=config.replay.lockstep_timeout_s,
                tolerance_ns=int(config.features.sync_tolerance_ms * 1e6), max_resends=config.replay.max_resends,
                stop=stop,
            )
        t_replay = time.perf_counter() - t_ready
        if stop.is_set():
            print(f"interrupted after {stats.frames} frames: stopping the services, scoring what ran")
        time.sleep(1.0)  # the recorder and viewer drain their queues
        return stats, t_replay, stop.is_set()
    finally:
        if bus is not None:
            bus.close()


def _print_demo_summary(args: argparse.Namespace, config: Any, models: Any, mcap_out: Path, stats: Any,
                        t_replay: float, supervisor: Supervisor) -> None:
    """Score the recorded results on the test segment and print the tables, rates, refusals and health."""
    from services.commands.eval.summary import summarize_run  # noqa: PLC0415

    meta = {name: dict(v) for name, v in open_recording(args.recording).summary().metadata}
    first_test = int(meta.get("terrain_traverse", {}).get("training_frames", 0))
    summary = summarize_run(mcap_out, models.setup, stream=config.map.stream, first_sequence=first_test)
    print()
    print(summary.markdown(stream=config.map.stream))
    drops = {n: d.get("dropped", "?") for n, d in summary.diagnostics.items()}
    print(
        f"\n{stats.frames} frames replayed in lockstep in {t_replay:.1f} s = {stats.frames / t_replay:.2f} frames/s; "
        f"{stats.resent} re-sent; {summary.frames} frames mapped; {len(summary.refused)} refused; "
        f"drops per service {drops}; restarts {supervisor.restarts()}"
    )
    print_refused(summary.refused, stats.given_up, stats.frames - summary.frames - len(summary.refused))
    for line in health_lines(summary.diagnostics):
        print(line)


def run_up(args: argparse.Namespace) -> int:
    """Start the services and supervise them until Ctrl-C (with ``--view`` / ``--web`` the viewer serves the run
    live)."""
    config = load_config(args.config)
    models = stream_models(config)
    endpoint = args.listen or free_endpoint()
    checkpoint = fresh_folder(REPO_ROOT / "results" / "up_logs" / "map_checkpoint")
    input_remap(args.bus_remap, T.DEFAULT_NAMESPACE)  # a bad KEY=TOPIC is refused before anything starts
    live_view = live_view_of(args)
    specs = service_specs(
        endpoint, args.config, models.modalities_, record=args.record, rrd=args.save_rrd, live=args.live,
        checkpoint_dir=checkpoint, remap=args.bus_remap, live_view=live_view,
        learning=learning_runs(config, BundleInfo.of(models).class_names),
    )
    supervisor = Supervisor(specs, log_dir=REPO_ROOT / "results" / "up_logs")
    supervisor.start()
    print(
        f"{len(specs)} services up around the zenoh router at {endpoint}; connect a source with "
        f"`terrain service replay FILE --connect {endpoint}` (Ctrl-C stops everything)"
    )
    for line in live_view.how_to_watch() if live_view is not None else []:
        print(line)
    try:
        with stop_on_signals(threading.Event()) as stop:
            while not stop.wait(1.0):
                supervisor.poll()
            print("stopping")
    finally:
        codes = supervisor.stop()
        print(f"restarts: {supervisor.restarts()}; exit codes {codes}")
    return 0
