"""The Rerun recording as every stage logger shares it: entity paths, the frame / stamp time cursor, annotation
contexts with the legend, and static entities logged again only when they change."""

from __future__ import annotations

from collections.abc import Sequence
from functools import cache
from typing import Any

import attrs
import numpy as np
import pyarrow as pa
import rerun as rr
from rerun._baseclasses import Archetype, ComponentDescriptor

try:  # rerun's native module, what rr.log ends in (rerun >= 0.23); without it Scene.log goes through rr.log
    from rerun_bindings import log_arrow_msg as _log_arrow_msg
except ImportError:  # pragma: no cover - another rerun layout
    _log_arrow_msg = None

from pipeline.classes import ClassSet
from schemas import codec
from schemas import topics as T
from services.runtime.node import Envelope
from services.viewer.layout import ViewPaths, annotation_context, legend

__all__ = ["FRAMELESS", "Scene"]

FRAMELESS = frozenset({T.DIAGNOSTICS, T.TF_STATIC})
"""Topics of messages of no frame: shown on the latest frame."""


class Scene:
    """The recording and the state the stage loggers share.

    Parameters
    ----------
    recording : rerun.RecordingStream
        Where to log.
    namespace : str
        Topic namespace; entity paths are the full topic keys (:class:`~services.viewer.layout.ViewPaths`).
    world_frame : str
        Frame of 3-D entities whose header has no ``frame_id``.
    label_classes : ClassSet
        Class names of the ground-truth label ids: always on the legend.
    """

    def __init__(
        self, recording: rr.RecordingStream, *, namespace: str, world_frame: str, label_classes: ClassSet
    ) -> None:
        self.rec = recording
        self.paths = ViewPaths(namespace)
        self.world_frame = world_frame
        self.label_classes = label_classes
        self._contexts: dict[str, tuple[str, ...]] = {}
        self._statics: dict[str, Any] = {}
        self._last_frame, self._last_stamp_ns = 0, 0
        self._time: tuple[int, int] | None = None  # the (frame, stamp ns) the recording's time is set to
        self._native = recording.to_native() if _log_arrow_msg is not None else None

    def set_time(self, env: Envelope, msg: Any) -> None:
        """``frame`` = the envelope's sequence (frame 0 included), ``stamp`` = its header stamp; a message of no
        frame (:data:`FRAMELESS`) goes on the latest frame and its stamp, so everything shares one timeline."""
        frameless = env.topic in FRAMELESS
        if not frameless:
            self._last_frame = max(self._last_frame, int(env.sequence))
        header = getattr(msg, "header", None)
        ns = codec.stamp_ns(header) if header is not None else 0
        if not frameless and ns > 0:
            self._last_stamp_ns = max(self._last_stamp_ns, ns)
        else:
            ns = self._last_stamp_ns
        frame = self._last_frame if frameless else int(env.sequence)
        if self._time == (frame, ns):  # most messages of a frame: the time is set already
            return
        self._time = (frame, ns)
        self.rec.reset_time()
        self.rec.set_time("frame", sequence=frame)
        if ns > 0:
            self.rec.set_time("stamp", timestamp=np.datetime64(ns, "ns"))

    def log(self, path: str, *archetypes: Any, static: bool = False) -> None:
        """``rr.log(path, *archetypes, static=static)`` to the recording, the same components in one row, for less.

        ``rr.log`` builds every archetype's component descriptors anew and wraps each step in its error handler,
        ~70 us a call before the native call (a frame logs forty to sixty); here the descriptors are made once
        per archetype class and the arrays go straight to the native call ``rr.log`` ends in. An error raises
        (``rr.log`` warns and logs nothing)."""
        if self._native is None:
            self.rec.log(path, *archetypes, static=static)
            return
        components: dict[ComponentDescriptor, pa.Array] = {}
        for archetype in archetypes:
            cls = type(archetype)
            for name in _component_fields(cls):
                batch = getattr(archetype, name)
                if batch is not None:
                    components.setdefault(_descriptor(cls, name, type(batch)), batch.as_arrow_array())
        _log_arrow_msg(path, components=components, static_=static, recording=self._native)

    def scalar(self, path: str, value: float) -> None:
        """``rr.log(path, rr.Scalars(value))`` for less (one float64, no archetype built)."""
        if self._native is None:
            self.rec.log(path, rr.Scalars(value))
            return
        array = pa.array(np.array([value], dtype=np.float64))
        _log_arrow_msg(path, components={_SCALARS: array}, static_=False, recording=self._native)

    def frame_of(self, msg: Any) -> rr.CoordinateFrame:
        """The transform frame of a 3-D entity: its header's ``frame_id``, else the world frame."""
        return rr.CoordinateFrame(str(msg.header.frame_id) or self.world_frame)

    def context(self, path: str, class_names: Sequence[str], *, unknown_alpha: int = 255) -> None:
        """Log the annotation context of ``path`` (static) when its class names change."""
        names = tuple(str(n) for n in class_names)
        if self._contexts.get(path) != names:
            self.log(path, annotation_context(names, unknown_alpha=unknown_alpha), static=True)
            self._contexts[path] = names
            self.legend()

    def legend(self) -> None:
        """The legend panel: every class name of the labels and of any class map seen so far."""
        names: list[str] = list(self.label_classes.names)
        for path, classes in self._contexts.items():
            if path != self.paths.patches:
                names += [n for n in classes if n not in names]
        if self._statics.get(self.paths.legend) != names:
            self._statics[self.paths.legend] = names
            for part, archetypes in legend(names).items():
                self.log(f"{self.paths.legend}/{part}", *archetypes, static=True)

    def static_changed(self, path: str, key: Any) -> bool:
        """Whether the static entity ``path`` is to be logged again: ``key`` differs from the last one it was."""
        if path in self._statics and self._statics[path] == key:
            return False
        self._statics[path] = key
        return True

    def clear(self, path: str) -> None:
        """Nothing at ``path`` from the current time on (its children stay)."""
        self.log(path, rr.Clear(recursive=False))


@cache
def _component_fields(cls: type[Archetype]) -> tuple[str, ...]:
    """The names of an archetype class's component fields, in their order."""
    return tuple(f.name for f in attrs.fields(cls) if "component" in f.metadata)


@cache
def _descriptor(cls: type[Archetype], name: str, batch_type: type) -> ComponentDescriptor:
    """The descriptor ``Archetype.as_component_batches`` gives the component ``name`` of an archetype of ``cls``
    holding a batch of ``batch_type``."""
    return ComponentDescriptor(
        f"{cls.archetype_short_name()}:{name}", component_type=batch_type._COMPONENT_TYPE, archetype=cls.archetype()
    )


_SCALARS = _descriptor(rr.Scalars, "scalars", type(rr.Scalars(0.0).scalars))
