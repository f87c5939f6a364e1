"""The wait for services to start, over real processes: no fixed timeout, but a slow service is named with its
phase, and a hung one fails the start within the bound; the services are forked from the zygote."""

from __future__ import annotations

import json
import logging
import signal
import time

import pytest

from services.errors import ServiceFailed
from services.nodes.warm import WARM_DELAY_ENV, WARMING
from services.runtime.bus import Bus, BusOptions
from services.runtime.launch import wait_listening, wait_ready
from services.runtime.router import free_endpoint
from services.runtime.start_status import StartHistory
from services.runtime.supervisor import ServiceSpec, Supervisor
from services.runtime.zygote import ForkedProcess


def _features(tmp_path, endpoint, *, delay_s=0.0, fork=None):
    env = {WARM_DELAY_ENV: str(delay_s)} if delay_s else None
    specs = [
        ServiceSpec("router", ["service", "router", "--listen", endpoint]),
        ServiceSpec("features", ["service", "features", "--connect", endpoint], env=env),
    ]
    return Supervisor(specs, log_dir=tmp_path / "logs", fork=fork)


def test_a_service_slow_in_its_warm_up_is_named_with_its_phase_and_logged_slower_than_usual(tmp_path, capsys, caplog):
    endpoint = free_endpoint()
    sup = _features(tmp_path, endpoint, delay_s=4.0)
    history_path = tmp_path / "start_times.json"
    history_path.write_text(json.dumps({"features": {WARMING: 0.2}}))  # its usual warm-up: 0.2 s
    history = StartHistory(history_path)
    sup.start()
    try:
        assert isinstance(sup.running["features"].process, ForkedProcess)  # forked from the zygote
        wait_listening(endpoint, sup)
        with Bus(BusOptions(mode="client", connect=(endpoint,))) as bus, caplog.at_level(logging.WARNING):
            wait_ready(bus, {"features"}, sup, stall_s=30.0, report_s=1.0, history=history)
    finally:
        sup.stop()
    out = capsys.readouterr().out
    assert f"features ({WARMING} for " in out  # the report line named it and what it did
    slow = [r.getMessage() for r in caplog.records if "slow to start" in r.getMessage()]
    assert slow and slow[0].startswith(f"features is slow to start: {WARMING} for ")
    assert "(usually 0.2 s)" in slow[0]
    kept = json.loads(history_path.read_text())["features"]
    assert kept[WARMING] > 0.5 * (4.0 + 0.2) * 0.9  # this run's ~4 s folded in (half weight)
    # the phases seen (a short one may pass between two reads of the status file), each timed
    assert set(kept) <= {
        "importing",
        "forked: loading its configuration and models",
        "opening its zenoh session",
        WARMING,
    }


def test_a_hung_service_fails_the_start_within_the_bound_naming_it_and_its_phase(tmp_path):
    endpoint = free_endpoint()
    sup = _features(tmp_path, endpoint)
    sup.start()
    try:
        wait_listening(endpoint, sup)
        sup.kill("features", signal.SIGSTOP)  # hung: no CPU, no word, from now on
        with Bus(BusOptions(mode="client", connect=(endpoint,))) as bus:
            t0 = time.monotonic()
            with pytest.raises(ServiceFailed, match=r"features made no progress for 3 s: features \(") as failed:
                wait_ready(bus, {"features"}, sup, stall_s=3.0, report_s=60.0)
            took = time.monotonic() - t0
    finally:
        sup.kill("features", signal.SIGCONT)
        sup.stop()
    assert 3.0 <= took < 3.0 + 3.0
    assert "s of CPU)" in str(failed.value)


def test_a_router_that_never_listens_fails_once_it_shows_no_progress(tmp_path):
    listens, waited = free_endpoint(), free_endpoint()  # it listens elsewhere than where it is waited for
    sup = Supervisor([ServiceSpec("router", ["service", "router", "--listen", listens])], log_dir=tmp_path / "logs")
    sup.start()
    try:
        sup.kill("router", signal.SIGSTOP)  # and shows no progress (no CPU) from now on
        t0 = time.monotonic()
        with pytest.raises(ServiceFailed, match="did not listen on .*: no progress for 2 s"):
            wait_listening(waited, sup, stall_s=2.0)
        assert time.monotonic() - t0 < 2.0 + 3.0
    finally:
        sup.kill("router", signal.SIGCONT)
        sup.stop()


def test_a_forked_service_reports_its_exit_and_restarts_forked(tmp_path):
    endpoint = free_endpoint()
    sup = _features(tmp_path, endpoint)
    sup.start()
    try:
        wait_listening(endpoint, sup)
        first = sup.running["features"].process
        sup.kill("features")
        assert first.wait(timeout=10) == -signal.SIGKILL  # as Popen says it
        sup.poll()
        assert sup.restarts()["features"] == 1
        assert isinstance(sup.running["features"].process, ForkedProcess)
        assert sup.running["features"].process.pid != first.pid
    finally:
        codes = sup.stop()
    assert set(codes) == {"router", "features"}
    assert sup.zygote is None  # closed with its last child


def test_without_the_zygote_every_service_is_a_process_of_its_own(tmp_path):
    endpoint = free_endpoint()
    sup = _features(tmp_path, endpoint, fork=False)
    sup.start()
    try:
        assert sup.zygote is None and not isinstance(sup.running["features"].process, ForkedProcess)
        wait_listening(endpoint, sup)
        with Bus(BusOptions(mode="client", connect=(endpoint,))) as bus:
            wait_ready(bus, {"features"}, sup, stall_s=60.0)
    finally:
        sup.stop()


def test_a_zygote_that_dies_takes_its_services_along_and_they_restart_as_processes_of_their_own(tmp_path):
    endpoint = free_endpoint()
    sup = _features(tmp_path, endpoint)
    sup.start()
    try:
        wait_listening(endpoint, sup)
        forked = dict(sup.pids())
        sup.zygote.process.kill()  # the services get their parent-death signal
        for name in forked:
            assert sup.running[name].process.wait(timeout=30) is not None, name
        sup.poll()
        assert sup.restarts() == {"router": 1, "features": 1}
        assert not any(isinstance(r.process, ForkedProcess) for r in sup.running.values())
        wait_listening(endpoint, sup)  # the router serves again, as a process of its own
        with Bus(BusOptions(mode="client", connect=(endpoint,))) as bus:
            wait_ready(bus, {"features"}, sup, stall_s=60.0)
    finally:
        sup.stop()
