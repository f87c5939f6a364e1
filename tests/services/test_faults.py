"""Faults over real zenoh: kill -9 each service in turn, restart the router, kill the recorder, a
service that keeps failing. Lockstep replay still ends with every frame processed once and the results equal an
undisturbed (in-process) run's, compared as ``terrain regress`` does."""

from __future__ import annotations

import queue
import threading
import time
from dataclasses import replace

import numpy as np
import pytest

from schemas import topics as T
from services.commands.demo import BEACH, service_specs, watching
from services.commands.results.regress import RESULT_TOPICS, compare, run_outputs, write_results
from services.io.bundles import load_models
from services.io.recording_reader import open_recording
from services.nodes import replay as replay_mod
from services.nodes.mapping import MapNode
from services.runtime.bus import Bus
from services.runtime.config import load_config
from services.runtime.launch import READY_LIMIT_S, STALL_S, running_pipeline
from services.runtime.node import STARTING, collect
from services.runtime.router import free_endpoint
from services.runtime.supervisor import ServiceFailed, ServiceSpec, Supervisor

FRAMES = 10
LEFT = "rover/stereo/left/image_raw/compressed"


@pytest.fixture(scope="module")
def undisturbed(tmp_path_factory):
    """The first FRAMES frames of the bundled traverse through the stages in one process: (results file, fused)."""
    folder = tmp_path_factory.mktemp("undisturbed")
    # the chain the replay waits for: the near-to-far learner is off the lockstep path (nothing is re-sent for it,
    # a killed one starts over), so these runs leave it out
    config = load_config(None)
    envs = list(run_outputs(BEACH, replace(config, learn=replace(config.learn, enabled=False)), max_frames=FRAMES))
    path = folder / "undisturbed.mcap"
    write_results(envs, path)
    return path, [e for e in envs if e.topic == T.FUSED["bayes"]]


class _Progress:
    """What the services report while a faulty run goes on, from one subscription: the results, the frames done, and
    when each service last said it serves (its first health that is not ``starting``) or that it is starting."""

    def __init__(self, bus: Bus) -> None:
        self.results: list = []
        self.done: list[int] = []
        self.serving: dict[str, float] = {}  # service -> monotonic time of its last health that is not "starting"
        self.last = time.monotonic()  # the last sign of progress: a frame done, or a service starting
        self._inbox: queue.Queue = queue.Queue()
        bus.subscribe([*RESULT_TOPICS, T.DIAGNOSTICS], self._inbox)
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while (env := self._inbox.get()) is not None:
            now = time.monotonic()
            if env.topic == T.DIAGNOSTICS:
                for status in env.decode().status:
                    if str(status.message).startswith(STARTING):
                        self.last = now
                    else:
                        self.serving[str(status.name)] = now
                continue
            self.results.append(env)
            if env.topic == T.DONE:
                self.done.append(env.sequence)
                self.last = now

    def frames_done(self) -> int:
        return len(set(self.done))

    def close(self) -> list:
        """Stop collecting; the results."""
        self._inbox.put(None)
        self._thread.join()
        return list(self.results)


def _until(condition, progress: _Progress, finished: threading.Event, what: str) -> None:
    """Wait for ``condition`` as long as the services show progress (a frame done, a service starting) within
    STALL_S: a loaded machine makes the wait longer, a hung run fails it; returns early once the replay ended."""
    while not condition() and not finished.is_set():
        if time.monotonic() - progress.last > STALL_S:
            raise AssertionError(
                f"no frame done and no service starting for {STALL_S:.0f} s while waiting for "
                f"{what} ({progress.frames_done()} frames done)"
            )
        time.sleep(0.05)


def _kill_and_wait_back(
    sup: Supervisor, progress: _Progress, name: str, finished: threading.Event, serving: set[str]
) -> None:
    """kill -9 ``name``; return once its restarted process (a new pid, from the watching supervisor) serves again —
    for the router: once every service is heard again through it. Its CPU time growing while it starts is progress
    (as in :func:`~services.runtime.launch.wait_ready`)."""
    pid = sup.kill(name)
    _until(lambda: sup.pids()[name] != pid, progress, finished, f"{name} to be restarted")
    progress.last = restarted = time.monotonic()
    back = serving if name == "router" else {name}
    cpu = [0.0]

    def back_yet() -> bool:
        seconds = sup.cpu_seconds().get(name, float("nan"))
        if seconds > cpu[0]:  # importing, compiling, resuming: progress (NaN compares False)
            cpu[0], progress.last = seconds, time.monotonic()
        assert time.monotonic() - restarted < READY_LIMIT_S, f"{name} still not serving {READY_LIMIT_S:.0f} s on"
        return all(progress.serving.get(n, 0.0) > restarted for n in back)

    _until(back_yet, progress, finished, f"{', '.join(sorted(back))} to serve again after the restart")


def run_with_faults(tmp_path, kills: list[tuple[int, str]], *, frames: int = FRAMES) -> dict:
    """Start every stage, replay in lockstep (2 frames in flight) and, once frame k is done, kill -9 service s for
    each (k, s) of ``kills``, the next kill once s serves again; returns the results file, restarts and replay stats.

    No fixed budgets: the replay re-sends a frame until it is done (its re-sends wait while a stage is silent:
    :mod:`services.nodes.lockstep`), and the run fails only when the services stop showing progress (no frame
    done and no service starting for STALL_S), so a loaded machine makes it slower, not red."""
    models = load_models(load_config(None).models)
    endpoint = free_endpoint()
    specs = service_specs(
        endpoint, None, models.modalities_, record=None, rrd=None, checkpoint_dir=tmp_path / "map_checkpoint"
    )
    sup = Supervisor(specs, log_dir=tmp_path / "logs", max_restarts=3, window_s=120)
    injected: list[tuple[str, int]] = []  # (service, frames done before its kill)
    failures: list[BaseException] = []
    serving = {s.name for s in specs if s.name != "router"}
    with running_pipeline(sup, endpoint, ready=serving) as run:
        progress = _Progress(run.bus)
        try:
            finished = threading.Event()

            def inject(stop: threading.Event) -> None:
                try:
                    for k, name in kills:
                        _until(lambda k=k: progress.frames_done() > k, progress, finished, f"frame {k} to be done")
                        if finished.is_set():
                            return
                        injected.append((name, progress.frames_done()))
                        _kill_and_wait_back(sup, progress, name, finished, serving)
                    _until(lambda: False, progress, finished, "the last frames")  # a stalled run ends the replay
                except BaseException as exc:  # re-raised by the test thread below
                    failures.append(exc)
                    stop.set()

            with watching(sup, period_s=0.2) as stop:
                injector = threading.Thread(target=inject, args=(stop,), daemon=True)
                injector.start()
                stats = replay_mod.replay(
                    BEACH, run.bus, rate=None, lockstep=True, window=2, timeout_s=2.5, max_frames=frames, stop=stop
                )
                finished.set()
                injector.join()
            if failures:
                raise failures[0]
            time.sleep(0.5)  # the last frame's results, published before its FrameDone by other stages
        finally:
            results = progress.close()
    path = tmp_path / "results.mcap"
    write_results(results, path)
    return {
        "results": path,
        "restarts": sup.restarts(),
        "stats": stats,
        "injected": injected,
        "done": sorted(set(progress.done)),
        "checkpoint": tmp_path / "map_checkpoint",
    }


def _assert_equal_to_undisturbed(run: dict, undisturbed_path) -> None:
    report = compare(run["results"], undisturbed_path)
    assert report.passed, report.first_difference
    assert run["done"] == list(range(FRAMES))
    assert run["stats"].frames == FRAMES


FIRST, SECOND = ("features", "classify_color", "fuse"), ("classify_texture", "classify_range", "map")
KILLS = {
    # the router restarted between the first run's kills (every service heard again through the new router before
    # the next kill): one start of every service fewer than a run of its own
    FIRST: [(1, FIRST[0]), (3, "router"), (5, FIRST[1]), (7, FIRST[2])],
    SECOND: [(1, SECOND[0]), (4, SECOND[1]), (7, SECOND[2])],
}
"""The faults of each faulty run: (frames done before the kill, the service killed -9 or the router restarted)."""


@pytest.fixture(scope="module")
def faulty_run(tmp_path_factory):
    """``faulty_run(victims)``: :func:`run_with_faults` with ``KILLS[victims]``, run once for the module (the
    router's test and the kill test of ``FIRST`` check the same run)."""
    runs: dict[tuple[str, ...], dict] = {}

    def get(victims: tuple[str, ...]) -> dict:
        if victims not in runs:
            runs[victims] = run_with_faults(tmp_path_factory.mktemp("faults"), KILLS[victims])
        return runs[victims]

    return get


@pytest.mark.parametrize("victims", [FIRST, SECOND])
def test_kill_9_each_service_in_turn_loses_nothing(faulty_run, undisturbed, victims):
    run = faulty_run(victims)
    assert [name for name, _ in run["injected"]] == [name for _, name in KILLS[victims]]
    for name in victims:
        assert run["restarts"][name] >= 1, run["restarts"]
    assert run["stats"].resent >= 1
    _assert_equal_to_undisturbed(run, undisturbed[0])
    if "map" in victims:
        # exactly once: the map's state rebuilt from its checkpoint equals the undisturbed map's, bit for bit
        config = load_config(None)
        models = load_models(config.models)
        names, res = models.setup.classes.names, models.feature_config.cell_size
        ref = MapNode(names, config.map, resolution=res)
        collect(ref, undisturbed[1])
        resumed = MapNode(names, config.map, resolution=res, checkpoint_dir=run["checkpoint"])
        assert resumed.frames == ref.frames == FRAMES
        a, b = ref.terrain.state(), resumed.terrain.state()
        assert all(np.array_equal(a[k], b[k]) for k in a)


def test_router_restart_mid_run_completes(faulty_run, undisturbed):
    run = faulty_run(FIRST)  # the router restarted once frame 3 was done, between kills of the stages
    assert [name for name, _ in run["injected"]].count("router") == 1
    assert run["restarts"]["router"] == 1
    _assert_equal_to_undisturbed(run, undisturbed[0])


def test_map_checkpoint_snapshot_and_journal_resume_bit_for_bit(tmp_path, undisturbed):
    config = load_config(None)
    models = load_models(config.models)
    fused = undisturbed[1]

    def node(folder=None):
        return MapNode(
            models.setup.classes.names,
            config.map,
            resolution=models.feature_config.cell_size,
            checkpoint_dir=folder,
            checkpoint_every=3,
        )

    ref = node()
    collect(ref, fused)
    first = node(tmp_path)
    collect(first, fused[:7])  # snapshots after 3 and 6 frames, frame 6 in the journal; then "killed"
    (tmp_path / "map_journal.bin").open("ab").write(b"\x01\x02\x03")  # a record cut by the kill
    resumed = node(tmp_path)
    assert resumed.restored == 1 and resumed.frames == 7
    outs = collect(resumed, fused[5:])  # 5, 6 re-sent (already integrated), then the rest
    done = [(e.sequence, e.decode().message) for e in outs if e.topic == T.DONE]
    assert done[0] == (5, "duplicate")
    assert done[1] == (6, "")  # the last journalled frame: its outputs again (they may never have left)
    assert [s for s, _ in done] == list(range(5, FRAMES))
    a, b = ref.terrain.state(), resumed.terrain.state()
    assert all(np.array_equal(a[k], b[k]) for k in a)


def _left_frames_on_disk(path, snapshot) -> int:
    """Left images readable in a copy of a recording being written (0 while it has none)."""
    try:
        snapshot.write_bytes(path.read_bytes())
        return sum(m.topic == LEFT for m in open_recording(snapshot).messages())
    except Exception:  # not yet a readable MCAP: nothing flushed
        return 0


def test_a_killed_recorder_leaves_a_file_readable_up_to_the_cut(tmp_path):
    endpoint = free_endpoint()
    out = tmp_path / "rec.mcap"
    specs = [
        ServiceSpec("router", ["service", "router", "--listen", endpoint]),
        ServiceSpec("record", ["service", "record", "--out", str(out), "--connect", endpoint], restart=False),
    ]
    sup = Supervisor(specs, log_dir=tmp_path / "logs")
    with running_pipeline(sup, endpoint, ready={"record"}) as run:
        # 16 frames of the bundled traverse (7 messages, ~230 kB a frame) at 4 frames/s; kill -9 the recorder once
        # its file holds 12 of them (it flushes every second; how far behind the sender it writes depends on the
        # machine's load, so the test waits for the file as long as it grows, not for a time)
        stats = replay_mod.replay(BEACH, run.bus, rate=4.0, max_frames=16)
        assert stats.frames == 16
        grew, flushed = time.monotonic(), 0
        while flushed < 12 and time.monotonic() - grew < STALL_S:
            time.sleep(0.25)
            on_disk = _left_frames_on_disk(out, tmp_path / "snapshot.mcap")
            if on_disk > flushed:
                grew, flushed = time.monotonic(), on_disk
        sup.kill("record")
    assert flushed >= 12, f"the recorder's file held {flushed} of 16 frames and did not grow for {STALL_S:.0f} s"
    cut = open_recording(out)
    kept = [(m.log_time_ns, m.data) for m in cut.messages() if m.topic == LEFT]
    assert cut.truncation is not None, "a recorder killed -9 writes no footer: the reader must report the cut"
    assert len(kept) >= flushed  # what was on disk before the kill is still readable after it
    # and it is what was sent: the traverse's first frames, in order, byte for byte, none missing or repeated
    sent = [(m.log_time_ns, m.data) for m in open_recording(BEACH).messages() if m.topic == LEFT][:16]
    assert kept == sent[: len(kept)]


def test_a_service_that_keeps_failing_is_reported_with_its_last_error(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[map]\nno_such_key = 1\n")  # refused at start, every time
    spec = ServiceSpec("map", ["service", "map", "--config", str(bad), "--connect", free_endpoint()])
    sup = Supervisor([spec], log_dir=tmp_path / "logs", max_restarts=3, window_s=600)
    sup.start()
    try:
        # each start imports the package before the config is refused: on a loaded machine that takes longer, so the
        # wait lasts as long as the supervisor keeps restarting it (a new pid within STALL_S), not for a fixed time
        pid, changed = sup.pids()["map"], time.monotonic()
        with pytest.raises(ServiceFailed, match=r"(?s)map died 3 times.*last error: .*no_such_key"):
            while time.monotonic() - changed < STALL_S:
                sup.poll()
                if sup.pids()["map"] != pid:
                    pid, changed = sup.pids()["map"], time.monotonic()
                time.sleep(0.2)
        assert sup.restarts()["map"] == 2  # restarted twice, then given up, not restarted forever
        time.sleep(1.0)
        assert sup.running["map"].process.poll() is not None  # nothing left running
    finally:
        sup.stop()
