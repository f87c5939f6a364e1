"""The supervisor restarts a service that dies and stops the run, with its last error, when one keeps dying."""

from __future__ import annotations

import time

import pytest

from services.runtime.launch import wait_listening
from services.runtime.router import free_endpoint
from services.runtime.supervisor import ServiceFailed, ServiceSpec, Supervisor


def test_a_service_that_keeps_dying_stops_the_run_with_its_last_error(tmp_path):
    spec = ServiceSpec("broken", ["info", str(tmp_path / "missing.mcap")])  # exits 2 at once, every time
    sup = Supervisor([spec], log_dir=tmp_path / "logs", max_restarts=3, window_s=60)
    sup.start()
    deadline = time.monotonic() + 60
    with pytest.raises(ServiceFailed, match=r"(?s)broken died 3 times.*missing\.mcap"):
        while time.monotonic() < deadline:
            sup.poll()
            time.sleep(0.2)
    assert sup.restarts()["broken"] == 2  # restarted twice, then given up on the third death
    sup.stop()


def test_stop_interrupts_every_service(tmp_path):
    endpoint = free_endpoint()
    sup = Supervisor([ServiceSpec("router", ["service", "router", "--listen", endpoint])], log_dir=tmp_path / "logs")
    sup.start()
    wait_listening(endpoint, sup)  # up (signal handlers installed), however loaded the machine is
    codes = sup.stop(timeout=30)
    assert codes == {"router": 0}
    assert sup.restarts() == {"router": 0}


def test_a_restart_group_starts_after_the_restarted_service_serves(tmp_path):
    """The dead router comes back first; the service restarted with it starts only once the router's ready file
    exists (a fresh upstream stage would otherwise re-publish the frames in flight before anyone subscribes)."""
    endpoint = free_endpoint()
    specs = [
        ServiceSpec("router", ["service", "router", "--listen", endpoint], restart_with=("follower",)),
        ServiceSpec("follower", ["service", "router", "--listen", free_endpoint()]),
    ]
    sup = Supervisor(specs, log_dir=tmp_path / "logs")
    sup.start()
    try:
        wait_listening(endpoint, sup)
        ready = tmp_path / "logs" / "router.ready"
        deadline = time.monotonic() + 60
        while not ready.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert ready.exists(), "a serving router signals that it is ready"
        follower_pid = sup.pids()["follower"]
        spawned = []  # (name, whether the router's ready file existed) at each start of a process
        real_spawn = sup._spawn

        def spawn(spec):
            spawned.append((spec.name, ready.exists()))
            return real_spawn(spec)

        sup._spawn = spawn
        sup.kill("router")
        sup.running["router"].process.wait(timeout=10)
        sup.poll()  # returns once the new router is ready, then restarts the follower
        assert ready.exists() and sup.pids()["follower"] != follower_pid
        assert spawned == [("router", True), ("follower", True)]  # the old router's file, then the new one's
        assert sup.restarts() == {"router": 1, "follower": 1}
    finally:
        sup.stop(timeout=30)
