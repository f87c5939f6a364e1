"""``terrain demo`` stopped as ``timeout``, ``docker stop`` and systemd stop it: every service ends, results finalised.

Real processes: the demo, its router and services; the signal goes to the demo alone (as ``kill PID`` sends it),
never to its process group.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest
from mcap.reader import make_reader

from services.runtime.bus import DRAIN_S
from services.runtime.paths import REPO_ROOT

RUN_MARK = "TERRAIN_TEST_RUN"
"""An environment variable every process of a run started here inherits: the demo, its router, the zygote and the
services it forks (a forked child's ``/proc/<pid>/environ`` is its parent's; its command line is the zygote's, so
the services cannot be told by their command lines)."""


def _run_env() -> tuple[dict[str, str], str]:
    """The environment of one run, marked, and its mark."""
    mark = f"{RUN_MARK}={uuid.uuid4().hex}"
    return {**os.environ, "OMP_NUM_THREADS": "1", RUN_MARK: mark.split("=", 1)[1]}, mark


def _services_of(mark: str) -> list[int]:
    """Pids of the live processes of the run marked ``mark`` (zombies, which hold nothing, left out)."""
    pids = []
    needle = mark.encode() + b"\0"
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            marked = needle in (entry / "environ").read_bytes()
            zombie = (entry / "stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
        except OSError:
            continue
        if marked and not zombie:
            pids.append(int(entry.name))
    return pids


def _start_demo(tmp_path: Path) -> tuple[subprocess.Popen, str]:
    """The demo over the whole traverse, once its services are ready; the mark of its processes."""
    cmd = [sys.executable, "-m", "services.cli", "demo", "--name", "s", "--results", str(tmp_path), "--no-rrd"]
    env, mark = _run_env()
    proc = subprocess.Popen(cmd, cwd=REPO_ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 90
    for line in proc.stdout:
        if "all services ready" in line or time.monotonic() > deadline:
            break
    # the demo, its router and a dozen services (forked or not)
    assert len(_services_of(mark)) >= 10, "the demo did not start its services"
    return proc, mark


def _gone(mark: str, within_s: float) -> list[str]:
    """The processes of the run still alive after ``within_s`` (their command lines, to name the one that stayed)."""
    deadline = time.monotonic() + within_s
    while (left := _services_of(mark)) and time.monotonic() < deadline:
        time.sleep(0.2)
    return [_cmdline(pid) for pid in left]


def _cmdline(pid: int) -> str:
    try:
        return f"{pid}: " + Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return f"{pid}: (gone)"


def _finalised(path: Path) -> bool:
    with open(path, "rb") as f:
        return make_reader(f).get_summary() is not None


# SIGINT slow: 40 s more of the whole demo (SIGTERM checks the same path by default)
@pytest.mark.parametrize("sig", [signal.SIGTERM, pytest.param(signal.SIGINT, marks=pytest.mark.slow)])
def test_a_stop_signal_mid_demo_ends_every_service_and_scores_what_ran(tmp_path, sig):
    proc, mark = _start_demo(tmp_path)
    time.sleep(2.0)  # a few frames in
    proc.send_signal(sig)
    out, _ = proc.communicate(timeout=90)
    assert proc.returncode == 130, out[-2000:]
    frames = int(re.search(r"interrupted after (\d+) frames", out).group(1))
    assert 0 < frames < 64 and f"{frames} frames replayed in lockstep" in out
    assert _gone(mark, 5.0) == []
    assert _finalised(tmp_path / "s" / "s_0.mcap")


def test_services_stop_when_the_demo_is_killed_outright(tmp_path):
    proc, mark = _start_demo(tmp_path)
    proc.kill()  # SIGKILL: no handler runs in the demo
    proc.communicate(timeout=30)
    # each service sees its parent go and stops itself; a sink first handles what it has queued (DRAIN_S at most:
    # the learner's wheel backlog on a loaded machine), then closes; CI once saw one still draining at 15 s
    assert _gone(mark, DRAIN_S + 15.0) == []
    assert _finalised(tmp_path / "s" / "s_0.mcap")  # the recorder finished its file on the way out


@pytest.mark.parametrize("after_s", [0.05, 0.8])
def test_a_demo_killed_while_its_services_start_leaves_no_orphan(tmp_path, after_s):
    """SIGKILL of the demo ~50 ms after "starting N services" (the services are still in the interpreter's start:
    none has reached its main) and later, while they import: the kernel's parent-death signal and the check at
    start stop every one of them."""
    cmd = [sys.executable, "-m", "services.cli", "demo", "--name", "k", "--results", str(tmp_path), "--no-rrd"]
    env, mark = _run_env()
    proc = subprocess.Popen(cmd, cwd=REPO_ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    line = ""
    while re.search(r"router at (tcp/\S+)", line) is None:
        line = proc.stdout.readline()
        assert line, "the demo printed no router line"
    time.sleep(after_s)
    proc.kill()
    proc.communicate(timeout=30)
    assert _gone(mark, 15.0) == []


def test_terrain_up_started_from_a_background_shell_stops_on_sigterm_at_once():
    """A background shell starts its jobs with SIGINT ignored, and children inherit it: the supervisor stops its
    services with SIGTERM, which ``terrain`` takes as Ctrl-C from its first line, even while a service starts."""
    env, mark = _run_env()
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.cli", "up"],
        cwd=REPO_ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),
    )
    line = ""
    while re.search(r"router at (tcp/\S+?);", line) is None:  # after the bundle's line
        line = proc.stdout.readline()
        assert line, "terrain up printed no router line"
    time.sleep(1.0)  # services still importing
    t0 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=60)
    assert time.monotonic() - t0 < 12, out  # not the 15 s kill timeout
    assert "-9" not in out.split("exit codes")[-1], out
    assert _gone(mark, 5.0) == []


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow  # 23-32 s: the whole demo; the web viewer's page is also checked in tests/services/viewer (slow)
def test_demo_web_keeps_serving_after_the_run_until_ctrl_c(tmp_path):
    """``--web``: after the last frame the viewer serves on (native gRPC and the web page), until Ctrl-C; then it
    stops and the saved .rrd is complete."""
    import urllib.request

    grpc_port, web_port = _free_port(), _free_port()
    cmd = [
        sys.executable,
        "-m",
        "services.cli",
        "demo",
        "--max-frames",
        "2",
        "--name",
        "w",
        "--results",
        str(tmp_path),
        "--web",
        "--view-port",
        str(grpc_port),
        "--web-port",
        str(web_port),
    ]
    proc = subprocess.Popen(
        cmd,
        cwd=REPO_ROOT,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    printed = []
    try:
        for line in proc.stdout:
            printed.append(line)
            if "keeps serving until Ctrl-C" in line:
                break
        text = "".join(printed)
        assert "2 frames replayed in lockstep" in text, text[-2000:]
        assert f"rerun rerun+http://127.0.0.1:{grpc_port}/proxy" in text
        page = f"http://127.0.0.1:{web_port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc_port}%2Fproxy"
        assert page in text
        time.sleep(2.0)  # still serving, well after the run
        with urllib.request.urlopen(page, timeout=5) as response:
            assert b"Rerun" in response.read()
        import socket

        with socket.create_connection(("127.0.0.1", grpc_port), timeout=2):
            pass
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out[-2000:]
    assert "w.rrd" in out and (tmp_path / "w.rrd").stat().st_size > 100_000
    with pytest.raises(OSError):
        urllib.request.urlopen(page, timeout=2)
