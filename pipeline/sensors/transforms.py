"""A tf2-style [1]_ transform buffer: static and time-stamped parent → child transforms, looked up at a stamp.

The rover pose at an image's stamp is a chain of transforms (odom → base_link from odometry or ``/tf``, base_link
→ camera from ``tf_static``), each a 4x4 homogeneous matrix ``T_parent_child`` (it maps points of the child frame
into the parent frame). Time-stamped transforms are interpolated between the two stamps around the lookup
(translation linearly, rotation by spherical linear interpolation, as tf2 does); outside them a lookup holds the
nearest transform within ``max_extrapolation_ns`` and refuses beyond, naming the edge and how far it is.

References
----------
.. [1] Foote, T. (2013). tf: The transform library. IEEE International Conference on Technologies for Practical
   Robot Applications (TePRA).
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field

import numpy as np

from pipeline.sensors.quaternions import quaternion_from_matrix, quaternion_matrix, slerp

#: Lookup outcomes: interpolated (or held within the extrapolation limit), waiting for a later transform that may
#: still come, refused (the reason says why).
OK, WAIT, REFUSED = "ok", "wait", "refused"


@dataclass(frozen=True)
class Lookup:
    """The outcome of :meth:`TransformBuffer.lookup`.

    Attributes
    ----------
    status : {"ok", "wait", "refused"}
    matrix : (4, 4) float64 array or None
        ``T_target_source`` at the stamp (``status == "ok"``).
    detail : str
        What is awaited (``"wait"``) or why it was refused; ``""`` when ok.
    """

    status: str
    matrix: np.ndarray | None = None
    detail: str = ""


@dataclass
class _History:
    """One time-stamped edge: stamps ascending, translations (N, 3), quaternions (N, 4) x y z w."""

    stamps: list[int] = field(default_factory=list)
    translations: list[np.ndarray] = field(default_factory=list)
    rotations: list[np.ndarray] = field(default_factory=list)
    #: the history before time last went back (this one then started over), None while it never did: a lookup from
    #: then (a looped replay's last frame of the previous pass, its images late) is answered from it
    previous: _History | None = None


def _matrix(translation: np.ndarray, quaternion: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = quaternion_matrix(*quaternion)
    out[:3, 3] = translation
    return out


def _seconds(ns: int) -> str:
    return f"{ns / 1e9:.3f} s"


class TransformBuffer:
    """Transforms between named frames, each child with one parent (a tree, as tf2 requires).

    Parameters
    ----------
    max_gap_ns : int
        Largest time between the two transforms an interpolation uses; a wider gap refuses the lookup.
    max_extrapolation_ns : int
        How far before the first or after the last transform of an edge a lookup may hold it.
    cache_ns : int
        How much history an edge keeps behind its newest transform (tf2's cache time is 10 s); time going back by
        more than this (a looped replay, another recording) starts the edge's history again.
    """

    def __init__(
        self,
        *,
        max_gap_ns: int = 1_000_000_000,
        max_extrapolation_ns: int = 100_000_000,
        cache_ns: int = 10_000_000_000,
    ) -> None:
        if max_gap_ns <= 0 or max_extrapolation_ns < 0 or cache_ns <= 0:
            raise ValueError("max_gap_ns and cache_ns must be positive, max_extrapolation_ns >= 0")
        self.max_gap_ns, self.max_extrapolation_ns, self.cache_ns = max_gap_ns, max_extrapolation_ns, cache_ns
        self.parents: dict[str, str] = {}
        self.static: dict[str, np.ndarray] = {}
        self.dynamic: dict[str, _History] = {}

    # ---- inputs

    def set_static(self, parent: str, child: str, matrix: np.ndarray) -> None:
        """A transform valid at every time (``tf_static``); replaces the child's previous parent edge."""
        self.parents[child] = parent
        self.static[child] = np.asarray(matrix, dtype=np.float64)
        self.dynamic.pop(child, None)

    def add(self, parent: str, child: str, stamp_ns: int, matrix: np.ndarray) -> None:
        """A transform at ``stamp_ns`` (odometry, ``/tf``); one at a stamp already held replaces it."""
        history = self.dynamic.get(child)
        if history is None or self.parents.get(child) != parent:
            history = self.dynamic[child] = _History()
            self.parents[child] = parent
            self.static.pop(child, None)
        if history.stamps and stamp_ns < history.stamps[-1] - self.cache_ns:
            history = self.dynamic[child] = _History(
                previous=_History(history.stamps, history.translations, history.rotations)
            )
        m = np.asarray(matrix, dtype=np.float64)
        translation, quaternion = m[:3, 3].copy(), np.array(quaternion_from_matrix(m[:3, :3]))
        i = bisect.bisect_left(history.stamps, stamp_ns)
        if i < len(history.stamps) and history.stamps[i] == stamp_ns:
            history.translations[i], history.rotations[i] = translation, quaternion
            return
        history.stamps.insert(i, stamp_ns)
        history.translations.insert(i, translation)
        history.rotations.insert(i, quaternion)
        self._trim(history)

    def _trim(self, history: _History) -> None:
        cut = bisect.bisect_left(history.stamps, history.stamps[-1] - self.cache_ns)
        if cut > 0:
            del history.stamps[:cut], history.translations[:cut], history.rotations[:cut]

    # ---- queries

    def knows(self, frame: str) -> bool:
        """Whether ``frame`` is the parent or child of any edge."""
        return frame in self.parents or frame in self.parents.values()

    def path_to(self, frame: str, root: str) -> list[str] | None:
        """The frames from ``frame`` up to ``root`` (both included), or None when ``root`` is not above it."""
        path, seen = [frame], {frame}
        while path[-1] != root:
            parent = self.parents.get(path[-1])
            if parent is None or parent in seen:
                return None
            path.append(parent)
            seen.add(parent)
        return path

    def lookup(self, target: str, source: str, stamp_ns: int, *, final: bool = False) -> Lookup:
        """``T_target_source`` at ``stamp_ns``: the chain from ``source`` up to ``target`` composed.

        Parameters
        ----------
        target, source : str
            Frames; ``target`` must be an ancestor of ``source`` (the rover's odom above its camera).
        stamp_ns : int
            The time of the lookup.
        final : bool
            No later transform will come: a stamp past an edge's last transform is then held within
            ``max_extrapolation_ns`` or refused, instead of waited for.

        Returns
        -------
        Lookup
            ``wait`` while a time-stamped edge has no transform at or after ``stamp_ns`` (unless ``final``);
            ``refused`` when ``target`` is not above ``source``, or an edge's transforms are too far from the stamp.
        """
        path = self.path_to(source, target)
        if path is None:
            return Lookup(REFUSED, detail=f"no transform chain from {source!r} up to {target!r}")
        out = np.eye(4)
        for child in path[:-1]:
            edge = self._edge(child, stamp_ns, final=final)
            if edge.status != OK:
                return edge
            out = edge.matrix @ out
        return Lookup(OK, out)

    def _edge(self, child: str, stamp_ns: int, *, final: bool) -> Lookup:
        """``T_parent_child`` of one edge at ``stamp_ns``."""
        if child in self.static:
            return Lookup(OK, self.static[child])
        return self._on(self.dynamic[child], f"{self.parents[child]} -> {child}", stamp_ns, final=final)

    def _on(self, h: _History, name: str, stamp_ns: int, *, final: bool) -> Lookup:
        """The transform of the edge ``name`` at ``stamp_ns`` from its history ``h``."""
        i = bisect.bisect_left(h.stamps, stamp_ns)
        if i < len(h.stamps) and h.stamps[i] == stamp_ns:
            return Lookup(OK, _matrix(h.translations[i], h.rotations[i]))
        if i == len(h.stamps):  # after the last transform
            late = stamp_ns - h.stamps[-1]
            before = h.previous
            if (
                before is not None
                and late > self.cache_ns
                and stamp_ns <= before.stamps[-1] + self.max_extrapolation_ns
            ):
                # from before time went back (a looped replay's previous pass, its images late): answered from what
                # came then, all of which came
                return self._on(before, name, stamp_ns, final=True)
            if not final:
                return Lookup(WAIT, detail=f"{name} at {_seconds(stamp_ns)}")
            return self._held(h, -1, late, f"{name}: {_seconds(late)} after its last transform")
        if i == 0:  # before the first
            early = h.stamps[0] - stamp_ns
            if early > self.cache_ns and not final:  # time went back (a looped replay): its transforms start over
                return Lookup(WAIT, detail=f"{name} at {_seconds(stamp_ns)} (time went back {_seconds(early)})")
            return self._held(h, 0, early, f"{name}: {_seconds(early)} before its first transform")
        t0, t1 = h.stamps[i - 1], h.stamps[i]
        if t1 - t0 > self.max_gap_ns:
            return Lookup(
                REFUSED,
                detail=f"{name}: a {_seconds(t1 - t0)} gap around {_seconds(stamp_ns)} "
                f"(interpolation limit {_seconds(self.max_gap_ns)})",
            )
        return Lookup(OK, self._interpolated(h, i, (stamp_ns - t0) / (t1 - t0)))

    def _held(self, h: _History, i: int, distance_ns: int, what: str) -> Lookup:
        if distance_ns > self.max_extrapolation_ns:
            return Lookup(REFUSED, detail=f"{what} (extrapolation limit {_seconds(self.max_extrapolation_ns)})")
        return Lookup(OK, _matrix(h.translations[i], h.rotations[i]))

    @staticmethod
    def _interpolated(h: _History, i: int, w: float) -> np.ndarray:
        """Between transforms ``i - 1`` and ``i`` at fraction ``w``: translation lerp, rotation slerp."""
        translation = (1 - w) * h.translations[i - 1] + w * h.translations[i]
        return _matrix(translation, slerp(h.rotations[i - 1], h.rotations[i], w))
