"""The user errors of ``services``: one root, :class:`TerrainError`, whose subclasses name what was wrong and where.

``terrain`` prints any of them (and ``pipeline.PipelineError``, ``schemas.SchemaError``, ``ValueError``,
``OSError``) as one line with exit status 2; anything else is a bug and keeps its traceback. This module imports
nothing heavy, so the command line can catch them without loading what raises them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pipeline.errors import ModelMismatchError


class TerrainError(Exception):
    """A user error with context: the message is ``"<where>: <reason>"`` when context is given.

    Parameters
    ----------
    reason : str
        What is wrong.
    **context
        Where: ``path``, ``topic``, ``field``, ``key``, ``service``, ``frame``, ``offset`` ... (None values are
        left out); kept as attributes of the same names.
    """

    def __init__(self, reason: str, **context: Any) -> None:
        self.reason = reason
        self.context = {k: v for k, v in context.items() if v is not None}
        for name, value in context.items():
            setattr(self, name, value)
        where = ", ".join(_where(k, v) for k, v in self.context.items())
        super().__init__(f"{where}: {reason}" if where else reason)


def _where(key: str, value: Any) -> str:
    if key == "path":
        return str(value)
    if key == "offset":
        return f"byte {value}"
    return f"{key} {value!r}"


class ConfigError(TerrainError, ValueError):
    """A configuration file with an unknown key or a bad value; the message names the key."""


class RecordingError(TerrainError):
    """A recording cannot be written or read: names the file and, where known, the topic and byte offset."""

    def __init__(self, message: str, *, path: str | Path, topic: str | None = None, offset: int | None = None):
        super().__init__(message, path=Path(path), topic=topic, offset=offset)


class BundleError(TerrainError, ModelMismatchError):
    """A model bundle that cannot be read (missing, corrupt) or does not fit; the message names the file."""


class ServiceFailed(TerrainError, RuntimeError):
    """A service died too often or never became ready; the message names it and quotes its last error lines."""


class ReplayTimeout(TerrainError, RuntimeError):
    """Lockstep gave up on a frame after ``max_resends`` re-sends (nothing answers on ``terrain/done``)."""


class DeviceError(TerrainError, RuntimeError):
    """A camera cannot be used (no library, no camera, a refused setting): the message says what to do."""


class DeviceLost(DeviceError):
    """The camera disappeared while streaming (unplugged, bus reset): close and re-open it."""


class EndOfStream(DeviceError):
    """A file-backed source has no more frames."""


class CertError(TerrainError, RuntimeError):
    """``openssl`` is missing or failed; the message says which step and what openssl printed."""
