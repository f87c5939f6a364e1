"""The layering rules: ``pipeline/`` is pure (no I/O library, no sibling package) and ``schemas/`` imports
nothing of ``pipeline/`` or ``services/``."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PIPELINE = ROOT / "pipeline"
SCHEMAS = ROOT / "schemas"
FORBIDDEN = {"zenoh", "rerun", "mcap", "mcap_ros2", "rosbags", "services", "schemas", "matplotlib"}
SCHEMAS_FORBIDDEN = {"pipeline", "services"}


def imported_modules(path: Path) -> set[str]:
    """Dotted names of the modules imported anywhere in ``path`` (also inside functions)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
    return names


def imported_roots(path: Path) -> set[str]:
    """Top-level package names imported anywhere in ``path``."""
    return {name.split(".")[0] for name in imported_modules(path)}


MODULES = sorted(PIPELINE.rglob("*.py"))
SCHEMA_MODULES = sorted(SCHEMAS.rglob("*.py"))


def test_pipeline_has_modules():
    assert len(MODULES) >= 3 and len(SCHEMA_MODULES) >= 3


@pytest.mark.parametrize("module", MODULES, ids=lambda p: str(p.relative_to(PIPELINE)))
def test_pipeline_module_is_pure(module):
    bad = imported_roots(module) & FORBIDDEN
    assert not bad, f"{module.name} imports {sorted(bad)}: pipeline/ must stay free of I/O and services"


@pytest.mark.parametrize("module", SCHEMA_MODULES, ids=lambda p: str(p.relative_to(SCHEMAS)))
def test_schemas_module_imports_no_pipeline_or_services(module):
    bad = imported_roots(module) & SCHEMAS_FORBIDDEN
    assert not bad, f"{module.name} imports {sorted(bad)}: schemas/ must not depend on pipeline/ or services/"


@pytest.mark.parametrize("module", sorted((PIPELINE / "classify").glob("*.py")), ids=lambda p: p.name)
def test_classifiers_import_no_evaluation(module):
    bad = {name for name in imported_modules(module) if name.startswith("pipeline.evaluation")}
    assert not bad, f"{module.name} imports {sorted(bad)}: pipeline/classify must not depend on pipeline/evaluation"


def test_checker_catches_a_forbidden_import(tmp_path):
    sample = tmp_path / "bad.py"
    sample.write_text("def f():\n    import zenoh\n    from services.cli import main\n")
    assert imported_roots(sample) & FORBIDDEN == {"zenoh", "services"}
