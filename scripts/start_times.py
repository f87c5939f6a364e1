"""Where each service's start goes: CPU seconds and wall seconds to ready, per phase, per service of ``terrain demo``.

``python scripts/start_times.py`` starts the demo's services (the bundled traverse's specs, :func:`service_specs`)
around a router, as ``terrain demo`` does, and prints each service's CPU s and wall s to ready (its ready file,
``services.runtime.supervisor.signal_ready``), and the demo's own ready time. ``--alone`` starts them one at a time
(each with the router only): uncontended figures. ``--phases`` runs each service once alone under a tracer that
splits its start into phases, by CPU s (robust to a loaded machine) and wall s: interpreter start, imports (per
heavy package: numba, sklearn, scipy, cv2, rerun, zenoh, matplotlib, ...), the model bundle, the numba kernels,
the zenoh session, the codecs, the node's warm-up. ``--repeat N`` repeats the all-at-once start.

The tracer (``--child``) is this script run as the service's process: it wraps ``__import__`` and a few named
functions, and exits once the service would serve.
"""

from __future__ import annotations

import argparse
import builtins
import importlib
import importlib.abc
import importlib.util
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
HEAVY = (
    "numba",
    "llvmlite",
    "sklearn",
    "scipy",
    "cv2",
    "rerun",
    "pyarrow",
    "zenoh",
    "matplotlib",
    "numpy",
    "rosbags",
    "mcap",
    "PIL",
    "threadpoolctl",
    "joblib",
)
"""Packages whose import time is shown on its own (the rest is ``import (other)``)."""


def _clock() -> tuple[float, float]:
    return time.process_time(), time.perf_counter()


class _Phases:
    """Exclusive CPU and wall seconds per phase: time goes to the innermost phase running."""

    def __init__(self) -> None:
        self.cpu: dict[str, float] = defaultdict(float)
        self.wall: dict[str, float] = defaultdict(float)
        self.stack: list[str] = ["start"]
        self.last = _clock()

    def _charge(self) -> None:
        now = _clock()
        self.cpu[self.stack[-1]] += now[0] - self.last[0]
        self.wall[self.stack[-1]] += now[1] - self.last[1]
        self.last = now

    def push(self, name: str) -> None:
        self._charge()
        self.stack.append(name)

    def pop(self) -> None:
        self._charge()
        self.stack.pop()

    def wrap(self, name: str, fn):
        def wrapped(*args, **kwargs):
            self.push(name)
            try:
                return fn(*args, **kwargs)
            finally:
                self.pop()

        wrapped.__wrapped__ = fn  # type: ignore[attr-defined]
        return wrapped


def _child(argv: list[str], report: Path) -> None:
    """Run ``terrain ARGV`` in this process, its start split into phases; write them to ``report`` at ready."""
    import json

    boot_cpu = time.process_time()  # the interpreter's own start, before this line
    ticks = os.sysconf("SC_CLK_TCK")
    start_ticks = int(Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()[19])
    uptime = float(Path("/proc/uptime").read_text().split()[0])
    boot_wall = max(0.0, uptime - start_ticks / ticks)
    ph = _Phases()
    ph.cpu["interpreter"], ph.wall["interpreter"] = boot_cpu, boot_wall
    ph.last = _clock()
    real_import, real_import_module = builtins.__import__, importlib.import_module

    def phase_of(name: str) -> str | None:
        top = name.partition(".")[0]
        if top in HEAVY:
            return f"import {top}"
        return None if ph.stack[-1].startswith("import") else "import (other)"

    def traced_import(name, globals=None, locals=None, fromlist=(), level=0):
        if level or name in sys.modules:
            return real_import(name, globals, locals, fromlist, level)
        phase = phase_of(name)
        if phase is None or phase == ph.stack[-1]:
            return real_import(name, globals, locals, fromlist, level)
        ph.push(phase)
        try:
            return real_import(name, globals, locals, fromlist, level)
        finally:
            ph.pop()

    def traced_import_module(name, package=None):
        phase = None if name in sys.modules else phase_of(name)
        if phase is None:
            return real_import_module(name, package)
        ph.push(phase)
        try:
            return real_import_module(name, package)
        finally:
            ph.pop()

    builtins.__import__, importlib.import_module = traced_import, traced_import_module

    def ready() -> None:
        ph._charge()
        ph.stack = ["start"]
        data = {"cpu": dict(ph.cpu), "wall": dict(ph.wall), "modules": sorted(m for m in sys.modules if "." not in m)}
        report.write_text(json.dumps(data))
        os._exit(0)

    # the functions whose time is a phase of their own, wrapped once their module is loaded
    targets = {
        "services.commands.service": [("stream_models", "model bundle"), ("read_bundle_info", "model bundle")],
        "services.io.bundles": [("load_models", "model bundle")],
        "pipeline.features.kernels": [("warm_up", "numba kernels")],
        "pipeline.classify.mog_kernel": [("warm_up", "numba kernels")],
        "services.runtime.bus": [("configure_process", "process settings"), ("signal_ready", None)],
        "services.runtime.router": [("signal_ready", None)],
        "schemas.codec": [("warm_up", "codecs")],
    }

    def patch(module: object, name: str) -> None:
        for attr, phase in targets.get(name, []):
            if hasattr(module, attr):
                setattr(
                    module, attr, (lambda *a, **k: ready()) if phase is None else ph.wrap(phase, getattr(module, attr))
                )
        if name == "services.runtime.bus":
            bus_cls = module.Bus  # type: ignore[attr-defined]
            # Bus() opens its session in __init__ through the module's open_session (its __enter__ only returns it)
            module.open_session = ph.wrap("zenoh session", module.open_session)  # type: ignore[attr-defined]
            start = module._start  # type: ignore[attr-defined]

            def traced_start(node, *a, **k):
                node.warm_up = ph.wrap("node warm-up", node.warm_up)
                return start(node, *a, **k)

            module._start = traced_start  # type: ignore[attr-defined]
            if argv[:2] == ["service", "record"]:  # the recorder serves once it has subscribed (no serve())
                subscribe = bus_cls.subscribe

                def subscribed(*a, **k):
                    subscribe(*a, **k)
                    ready()

                bus_cls.subscribe = subscribed

    class Finder(importlib.abc.MetaPathFinder):
        def find_spec(self, fullname, path, target=None):
            if fullname not in targets:
                return None
            sys.meta_path.remove(self)
            try:
                spec = importlib.util.find_spec(fullname)
            finally:
                sys.meta_path.insert(0, self)
            if spec is None or spec.loader is None:
                return spec
            loader = spec.loader
            real_exec = loader.exec_module

            def exec_module(module):
                real_exec(module)
                patch(module, fullname)

            loader.exec_module = exec_module  # type: ignore[method-assign]
            return spec

    sys.meta_path.insert(0, Finder())
    sys.argv = ["terrain", *argv]
    from services.cli import main

    main()
    ready()  # exited without serving (an error): what it did so far


def demo_specs(endpoint: str, out: Path) -> list:
    """The services ``terrain demo`` starts on the bundled traverse (its default config and bundle)."""
    from services.commands.demo import service_specs
    from services.io.bundles import read_bundle_info
    from services.nodes.stages import learning_runs
    from services.runtime.config import load_config

    config = load_config(None)
    info = read_bundle_info(config.models)
    modalities = tuple(load_modalities(config))
    return service_specs(
        endpoint,
        None,
        modalities,
        record=out / "rec",
        rrd=out / "run.rrd",
        checkpoint_dir=out / "ckpt",
        models=config.models,
        learning=learning_runs(config, info.class_names),
        record_wheels=False,
        session=0x1234,
    )


def load_modalities(config) -> list[str]:
    from services.nodes.stages import stream_models

    return list(stream_models(config).modalities_)


def _cpu(pid: int) -> float:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def start_all(out: Path, names: list[str] | None = None, fork: bool | None = None) -> dict[str, tuple[float, float]]:
    """Start the demo's services (or ``names`` with the router) as ``terrain demo`` does (:func:`running_pipeline`);
    (wall s, CPU s) of each to its ready file (the recorder, which has none: to the end of the wait), plus ``"all"``
    (the demo's ready time) and ``"zygote"`` (its loading, when the services are forked)."""
    import threading

    from services.runtime.launch import ROUTER, running_pipeline
    from services.runtime.router import free_endpoint
    from services.runtime.supervisor import Supervisor

    endpoint = free_endpoint()
    specs = demo_specs(endpoint, out)
    if names is not None:
        specs = [s for s in specs if s.name == ROUTER or s.name in names]
    sup = Supervisor(specs, log_dir=out / "logs", fork=fork)
    result: dict[str, tuple[float, float]] = {}
    done = threading.Event()
    t0 = time.monotonic()

    def sample() -> None:
        while not done.wait(0.02):
            for name, r in list(sup.running.items()):
                if name not in result and (sup.log_dir / f"{name}.ready").exists():
                    result[name] = (time.monotonic() - t0, _cpu(r.process.pid))

    thread = threading.Thread(target=sample, daemon=True)
    thread.start()
    with running_pipeline(sup, endpoint) as run:
        done.set()
        thread.join()
        for name, r in sup.running.items():
            result.setdefault(name, (run.ready_s, _cpu(r.process.pid)))
        if sup.zygote is not None:
            result["zygote"] = (float("nan"), sup.zygote.cpu_seconds())
        result["all"] = (run.ready_s, float("nan"))
    return result


def phases(out: Path, name: str, spec_argv: list[str], endpoint: str) -> dict:
    """One service's start alone, split into phases by the tracer."""
    import json

    report = out / f"{name}.phases.json"
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", str(report), "--", *spec_argv]
    try:
        subprocess.run(cmd, env=env, timeout=90, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=False)
    except subprocess.TimeoutExpired:  # run() killed it
        print(f"{name}: not ready within 90 s", file=sys.stderr)
    return json.loads(report.read_text()) if report.exists() else {"cpu": {}, "wall": {}, "modules": []}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--alone", action="store_true", help="start the services one at a time (with the router)")
    parser.add_argument("--phases", action="store_true", help="each service alone, its start split into phases")
    parser.add_argument(
        "--compare", action="store_true", help="forked from the zygote and fresh interpreters, alternately"
    )
    parser.add_argument("--repeat", type=int, default=1, help="all-at-once starts (median shown)")
    parser.add_argument("--child", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("argv", nargs="*", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child is not None:
        _child(args.argv, args.child)
        return
    with tempfile.TemporaryDirectory(prefix="start_times_") as tmp:
        out = Path(tmp)
        if args.phases:
            run_phases(out)
            return
        if args.compare:
            compare(out, args.repeat)
            return
        runs = []
        for i in range(args.repeat):
            runs.append(start_all(out / f"all{i}"))
            print(f"all at once, run {i + 1}: every service ready after {runs[-1]['all'][0]:.1f} s", flush=True)
        alone = {}
        if args.alone:
            for name in [n for n in runs[0] if n not in ("router", "all", "zygote")]:
                alone[name] = start_all(out / f"alone_{name}", [name])[name]
        print(
            f"{'service':18s} {'CPU s':>7s} {'wall s':>7s}"
            + (f" {'alone CPU':>9s} {'alone wall':>10s}" if alone else "")
        )
        for name in [n for n in runs[0] if n != "all"]:
            cpu = statistics.median(r[name][1] for r in runs)
            wall = statistics.median(r[name][0] for r in runs)
            extra = f" {alone[name][1]:9.2f} {alone[name][0]:10.2f}" if name in alone else ""
            print(f"{name:18s} {cpu:7.2f} {wall:7.2f}{extra}")
        total = sum(statistics.median(r[n][1] for r in runs) for n in runs[0] if n != "all")  # the zygote's too
        print(f"{'(sum)':18s} {total:7.2f} {statistics.median(r['all'][0] for r in runs):7.2f}")


def compare(out: Path, repeat: int) -> None:
    """The all-at-once start forked from the zygote and as fresh interpreters, alternately (the same noise for
    both): the medians per service, CPU s and wall s to ready."""
    runs: dict[bool, list[dict]] = {True: [], False: []}
    for i in range(repeat):
        for fork in (False, True):
            runs[fork].append(start_all(out / f"cmp{i}{fork}", fork=fork))
            print(f"run {i + 1}, {'forked' if fork else 'fresh '}: ready after {runs[fork][-1]['all'][0]:.1f} s")
    names = [n for n in runs[False][0] if n != "all"] + ["zygote"]
    print(f"{'service':18s} {'fresh CPU':>9s} {'wall':>6s} {'forked CPU':>10s} {'wall':>6s}")

    def med(fork: bool, name: str, k: int) -> float:
        values = [r[name][k] for r in runs[fork] if name in r]
        return statistics.median(values) if values else float("nan")

    for name in names:
        print(
            f"{name:18s} {med(False, name, 1):9.2f} {med(False, name, 0):6.2f} {med(True, name, 1):10.2f} "
            f"{med(True, name, 0):6.2f}"
        )
    total = {f: sum(v for n in names if (v := med(f, n, 1)) == v) for f in (False, True)}
    print(
        f"{'(sum)':18s} {total[False]:9.2f} {med(False, 'all', 0):6.2f} {total[True]:10.2f} {med(True, 'all', 0):6.2f}"
    )


def run_phases(out: Path) -> None:
    """Each service alone under the tracer (a router running), the table of phases (CPU s / wall s)."""
    from services.runtime.launch import ROUTER
    from services.runtime.router import free_endpoint
    from services.runtime.supervisor import Supervisor

    endpoint = free_endpoint()
    specs = demo_specs(endpoint, out)
    router = [s for s in specs if s.name == ROUTER]
    sup = Supervisor(router, log_dir=out / "logs")
    sup.start()
    try:
        from services.runtime.launch import wait_listening

        wait_listening(endpoint, sup)
        results = {s.name: phases(out, s.name, s.argv, endpoint) for s in specs if s.name != ROUTER}
        results[ROUTER] = phases(
            out,
            "router2",
            [
                "service",
                "router",
                "--listen",
                endpoint.replace(endpoint.rsplit(":", 1)[1], str(int(endpoint.rsplit(":", 1)[1]) + 1)),
            ],
            endpoint,
        )
    finally:
        sup.stop()
    order = [
        "interpreter",
        "start",
        *sorted({p for r in results.values() for p in r["cpu"] if p.startswith("import")}),
        "model bundle",
        "numba kernels",
        "process settings",
        "zenoh session",
        "codecs",
        "node warm-up",
    ]
    shown = [p for p in order if any(p in r["cpu"] for r in results.values())]
    print("CPU s (wall s) per phase of each service's start, alone; 'start' is the rest (the CLI, building the node)")
    for name, r in results.items():
        cells = [
            f"{p} {r['cpu'][p]:.2f} ({r['wall'][p]:.2f})"
            for p in shown
            if max(r["cpu"].get(p, 0), r["wall"].get(p, 0)) >= 0.01
        ]
        print(
            f"{name}: total {sum(r['cpu'].values()):.2f} CPU s ({sum(r['wall'].values()):.2f} s): " + ", ".join(cells)
        )
    print("heavy packages loaded per service:")
    for name, r in results.items():
        print(f"  {name}: {', '.join(m for m in r['modules'] if m in HEAVY)}")


if __name__ == "__main__":
    main()
