"""House rules: the arrows between the rooms (ARCHITECTURE.md, "Arrows"), module docstrings, short functions.

``pipeline/`` is pure (numpy in, numpy out: no zenoh, rerun, mcap, rosbags, matplotlib, services or schemas);
``schemas/`` imports nothing of ours; in ``services/`` the streaming nodes, I/O and runtime never import the
offline commands, and the command line imports only argparse-level code. Imports inside functions count too.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
FORBIDDEN_IN_PIPELINE = {"zenoh", "rerun", "mcap", "mcap_ros2", "rosbags", "services", "schemas", "matplotlib"}

#: room -> the rooms of our own packages it may import (besides itself). A room is a dotted module prefix; the
#: longest matching prefix names a module's room.
ALLOWED: dict[str, set[str]] = {
    "pipeline": {"pipeline"},  # pipeline/__init__, classes, errors: the shared vocabulary
    "pipeline.sensors": {"pipeline.classes", "pipeline.errors"},
    "pipeline.features": {"pipeline.classes", "pipeline.errors", "pipeline.sensors"},
    "pipeline.mapping": {"pipeline.classes", "pipeline.errors"},
    "pipeline.classify": {"pipeline.classes", "pipeline.errors", "pipeline.sensors", "pipeline.features"},
    "pipeline.evaluation": {"pipeline"},
    "pipeline.proprio": {"pipeline.classes", "pipeline.errors", "pipeline.features"},  # learns on ground cells
    "pipeline.beach": {"pipeline.classes", "pipeline.errors", "pipeline.sensors", "pipeline.proprio"},
    "schemas": {"schemas"},
    "services": {"services", "pipeline", "schemas"},  # services/__init__
    "services.errors": {"pipeline.errors"},
    "services.runtime": {"services.errors", "pipeline", "schemas"},
    "services.io": {"services.errors", "services.runtime", "pipeline", "schemas"},
    "services.nodes": {"services.errors", "services.runtime", "services.io", "services.viewer", "pipeline", "schemas"},
    "services.viewer": {"services.errors", "services.runtime", "services.io", "pipeline", "schemas"},
    "services.commands": {"services", "pipeline", "schemas"},
    "services.cli": {
        "services.errors",
        "services.runtime.bus_flags",
        "services.runtime.config",
        "services.runtime.numerics",
        "services.runtime.paths",
        "services.runtime.signals",
        "schemas.topics",
        "schemas.errors",
        "pipeline.errors",
        "pipeline.classes",
    },
}


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def room_of(module: str) -> str:
    matches = [room for room in ALLOWED if module == room or module.startswith(room + ".")]
    return max(matches, key=len)


def imports(path: Path) -> set[str]:
    """Modules imported anywhere in ``path`` (also inside functions), absolute names."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            out |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            submodules = {f"{node.module}.{a.name}" for a in node.names if _is_module(f"{node.module}.{a.name}")}
            out |= submodules if len(submodules) == len(node.names) else {node.module, *submodules}
    return out


def _is_module(name: str) -> bool:
    """``from services.io import datasets`` imports a module; ``from pipeline.classes import UNKNOWN`` does not."""
    path = ROOT / name.replace(".", "/")
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def violations(path: Path) -> list[str]:
    """Our modules that ``path`` imports against :data:`ALLOWED` (and I/O libraries in ``pipeline/``)."""
    own = module_name(path)
    room = room_of(own)
    bad = []
    for name in sorted(imports(path)):
        root = name.split(".")[0]
        if room.startswith("pipeline") and root in FORBIDDEN_IN_PIPELINE:
            bad.append(name)
            continue
        if root in ("pipeline", "schemas", "services") and violations_of(name, room):
            bad.append(name)
    return bad


def violations_of(module: str, room: str) -> bool:
    """Whether a module of ``room`` may not import ``module``."""
    return room_of(module) != room and not any(module == a or module.startswith(a + ".") for a in ALLOWED[room])


MODULES = sorted(p for pkg in ("pipeline", "schemas", "services") for p in (ROOT / pkg).rglob("*.py"))


def test_every_package_has_modules():
    assert len(MODULES) >= 100
    assert {room_of(module_name(p)) for p in MODULES} == set(ALLOWED)


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(ROOT)))
def test_module_imports_only_what_its_room_may(path):
    bad = violations(path)
    assert not bad, f"{module_name(path)} ({room_of(module_name(path))}) imports {bad}"


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(ROOT)))
def test_module_says_what_it_is(path):
    doc = ast.get_docstring(ast.parse(path.read_text()))
    if path.name == "__init__.py" and not path.read_text().strip():
        return  # an empty package marker; its folder is described in ARCHITECTURE.md
    assert doc and doc.split("\n")[0].strip(), f"{path} has no one-line docstring"


def test_checker_catches_wrong_arrows(tmp_path, monkeypatch):
    assert room_of("services.nodes.features") == "services.nodes"
    assert violations_of("services.commands.eval.summary", "services.nodes")
    assert violations_of("pipeline.evaluation.experiment", "pipeline.classify")
    assert not violations_of("pipeline.features.frame", "pipeline.classify")
    assert not violations_of("schemas.topics", "services.cli")
    assert violations_of("services.io.recording_reader", "services.cli")
    sample = ROOT / "pipeline" / "sensors" / "_layering_probe.py"
    try:
        sample.write_text('"""probe."""\n\ndef f():\n    import zenoh\n    from pipeline.features import frame\n')
        assert violations(sample) == ["pipeline.features.frame", "zenoh"]  # `from package import module` too
    finally:
        sample.unlink()


MAX_FUNCTION_LINES = 80
"""Lines of code (the docstring not counted) a function in ``services/`` may have, unless its docstring says why it
is longer (``Long because ...``)."""


def _long_functions(path: Path) -> list[str]:
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            continue
        doc = ast.get_docstring(node) or ""
        first = node.body[1] if doc and len(node.body) > 1 else node.body[0]
        lines = node.end_lineno - first.lineno + 1
        if lines > MAX_FUNCTION_LINES and "Long because" not in doc:
            out.append(f"{node.name} ({lines} lines)")
    return out


def test_services_functions_are_short():
    services = [p for p in MODULES if p.relative_to(ROOT).parts[0] == "services"]
    long = {str(p.relative_to(ROOT)): f for p in services if (f := _long_functions(p))}
    assert not long, f"functions over {MAX_FUNCTION_LINES} lines with no reason in their docstring: {long}"


def test_only_the_batch_room_imports_ray():
    """Ray is the optional ``fleet`` extra of ``terrain batch``: no streaming service, I/O or pipeline module may
    need it (a ``make demo`` install has no Ray)."""
    users = [
        p.relative_to(ROOT).as_posix() for p in MODULES if any(m == "ray" or m.startswith("ray.") for m in imports(p))
    ]
    assert users and all(u.startswith("services/commands/batch/") for u in users), users
