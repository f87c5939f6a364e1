"""Fixtures shared by the service tests."""

from collections.abc import Callable
from pathlib import Path

import pytest

from services.cli import main
from services.runtime.router import free_endpoint, open_router


@pytest.fixture
def router():
    """A zenoh router on a free loopback port for one test; yields its endpoint."""
    endpoint = free_endpoint()
    session = open_router(endpoint)
    yield endpoint
    session.close()


@pytest.fixture(scope="session")
def small_trained_traverse(tmp_path_factory) -> tuple[Path, Path]:
    """A small synthesised traverse (8 stereo frames at 160x120, seed 5, its first half the training segment) and
    the bundle ``terrain train --max-pixels 2000`` makes of it: (recording, models folder).

    Synthesised and trained once per session: the stages' tests (tests/services/nodes/test_stages.py) and the
    recording's scoring (tests/services/commands/eval/test_eval_recording.py) take the same one. Read only.
    """
    folder = tmp_path_factory.mktemp("small_trained_traverse")
    config = folder / "beach.toml"
    config.write_text("training_fraction = 0.5\n")
    rec = folder / "small.mcap"
    synth = ["synth", "--config", str(config), "--frames", "8", "--scale", "0.25", "--seed", "5", "--out", str(rec)]
    assert main(synth) == 0
    models = folder / "models"
    assert main(["train", str(rec), "--out", str(models), "--max-pixels", "2000"]) == 0
    return rec, models


@pytest.fixture(scope="session")
def corpus_recordings(tmp_path_factory) -> Callable[[str], Path]:
    """``corpus_recordings(name) -> Path``: the corpus recording ``name`` (tests/services/corpus.py, its
    ``N_FRAMES`` frames), built the first time a test asks for it and shared by the rest of the session.

    Read only: the corpus tests (tests/services/test_corpus.py) and ``terrain info``'s (tests/services/commands/
    tools/test_info.py) read the same recordings; a test that writes beside one builds its own.
    """
    from tests.services.corpus import CORPUS

    folder = tmp_path_factory.mktemp("corpus")
    paths: dict[str, Path] = {}

    def get(name: str) -> Path:
        if name not in paths:
            paths[name] = CORPUS[name](folder)
        return paths[name]

    return get
