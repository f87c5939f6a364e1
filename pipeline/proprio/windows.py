"""One wheel's signals as they stream in, cut into the classifier's windows: the online side of ``window_features``.

:func:`~pipeline.proprio.classifier.window_features` cuts a whole recorded track into 1 s windows [1]_, half
overlapping, from its first sample. A running rover has no whole track: :class:`WheelWindows` takes the wheel leg's
vertical vibration sample by sample (and its sinkage and speed at their own, slower rate) and hands out each window once
it is complete, cut the same way (from the first sample's stamp, every half window), with the time it is known (its
end), the time it describes (its centre sample, where the wheel was) and the states stamped within it. A sample that is
not newer than the last one (a re-sent frame's copy) is dropped, so what comes out depends only on the samples' stamps;
one more than :data:`TIME_JUMP_NS` older is from after a jump back in time (a looped replay's next pass) and starts the
windows over from itself, as the transform buffer starts its history over.

References
----------
.. [1] Brooks, C. A., & Iagnemma, K. (2005). Vibration-based terrain classification for planetary exploration rovers.
   IEEE Transactions on Robotics, 21(6), 1185-1191.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import numpy as np

from pipeline.proprio.classifier import WINDOW_S
from pipeline.proprio.wheel_signals import IMU_RATE_HZ

__all__ = ["TIME_JUMP_NS", "VibrationWindow", "WheelWindows"]

TIME_JUMP_NS = 10_000_000_000
"""A sample this much older than the newest is from after a jump back in time, not a re-sent copy (the transform
buffer's ``cache_ns`` and the frame assembler's epochs take the same 10 s)."""


def _stamp(state: tuple[int, float, float]) -> int:
    return state[0]


@dataclass(frozen=True)
class VibrationWindow:
    """One complete window: its first sample's stamp, its end (first stamp + the window's span: when it is known),
    its centre sample's stamp (ns), the (size,) vibration (m/s²), and the mean sinkage (m) and speed (m/s) of the
    states stamped in [start, end) (NaN without one)."""

    start_ns: int
    end_ns: int
    centre_ns: int
    vibration: np.ndarray
    sinkage: float
    speed: float


class WheelWindows:
    """A wheel's vibration samples and states in, its complete windows out (module docstring).

    Parameters
    ----------
    rate_hz : float
        The IMU's sample rate (the window is ``round(window_s * rate_hz)`` samples).
    window_s : float
        Window span (s); windows start every half window.
    """

    def __init__(self, *, rate_hz: float = IMU_RATE_HZ, window_s: float = WINDOW_S) -> None:
        if not rate_hz > 0 or not window_s > 0:
            raise ValueError(f"rate_hz and window_s must be > 0, got {rate_hz}, {window_s}")
        self.size = int(round(window_s * rate_hz))
        if self.size < 2:
            raise ValueError(f"a window of {window_s} s at {rate_hz} Hz holds fewer than 2 samples")
        self.hop = self.size // 2
        self.span_ns = int(round(window_s * 1e9))
        self.hop_ns = self.span_ns // 2
        self.next_start_ns: int | None = None  # the next window's first stamp
        self._stamps: list[int] = []  # samples from the next window's first on
        self._values: list[float] = []
        self._states: list[tuple[int, float, float]] = []  # (stamp, sinkage, speed), in stamp order
        self.latest_ns: int | None = None  # the newest sample's stamp
        self._latest_state_ns: int | None = None
        self._period_ns = 1e9 / rate_hz
        self.gaps = 0  # windows skipped: fewer samples than they span (samples lost)
        self.jumped_from_ns: int | None = None  # the newest sample's stamp before time last went back
        self.jumps = 0  # times time went back (the windows started over)

    def add_sample(self, stamp_ns: int, vertical: float) -> bool:
        """One vibration sample (m/s², gravity removed); False (dropped) when not finite, or not newer than the last
        and less than :data:`TIME_JUMP_NS` older (a re-sent copy). An older one starts the windows over: the
        samples of the time before, in no complete window, are let go."""
        if not np.isfinite(vertical):
            return False
        if self.latest_ns is not None and stamp_ns <= self.latest_ns:
            if stamp_ns >= self.latest_ns - TIME_JUMP_NS:
                return False
            self.jumped_from_ns, self.jumps = self.latest_ns, self.jumps + 1
            self.next_start_ns, self.latest_ns = None, None
            self._stamps.clear()
            self._values.clear()
            self._states = [s for s in self._states if s[0] <= stamp_ns + TIME_JUMP_NS]  # the new time's only
        if self.next_start_ns is None:
            self.next_start_ns = int(stamp_ns)  # windows are cut from the first sample on
        self._stamps.append(int(stamp_ns))
        self._values.append(float(vertical))
        self.latest_ns = int(stamp_ns)
        return True

    def add_samples(self, stamps_ns: np.ndarray, vertical: np.ndarray) -> int:
        """:meth:`add_sample` of each of (n,) stamps and (n,) values in turn; returns how many were kept. A batch
        that is all finite, rising and newer than the last sample (a wheel's driver's messages) is appended in one
        step; any other goes sample by sample, so what is kept is always what the samples one at a time keep."""
        n = len(stamps_ns)
        if n and self._appends_as_is(stamps_ns, self.latest_ns) and np.isfinite(vertical).all():
            if self.next_start_ns is None:
                self.next_start_ns = int(stamps_ns[0])
            self._stamps += stamps_ns.tolist()
            self._values += vertical.tolist()
            self.latest_ns = self._stamps[-1]
            return n
        return sum(self.add_sample(int(t), float(v)) for t, v in zip(stamps_ns, vertical, strict=True))

    def add_states(self, stamps_ns: np.ndarray, sinkage: np.ndarray, speed: np.ndarray) -> int:
        """:meth:`add_state` of each of (n,) stamps, sinkages and speeds in turn, as :meth:`add_samples`."""
        n = len(stamps_ns)
        if n and self._appends_as_is(stamps_ns, self._latest_state_ns) and np.isfinite(sinkage).all():
            if np.isfinite(speed).all():
                self._states += zip(stamps_ns.tolist(), sinkage.tolist(), speed.tolist(), strict=True)
                self._latest_state_ns = self._states[-1][0]
                return n
        return sum(
            self.add_state(int(t), float(k), float(v)) for t, k, v in zip(stamps_ns, sinkage, speed, strict=True)
        )

    @staticmethod
    def _appends_as_is(stamps_ns: np.ndarray, latest_ns: int | None) -> bool:
        """Whether stamps rise throughout and start after ``latest_ns``: no sample of them is a copy or a jump."""
        return (latest_ns is None or int(stamps_ns[0]) > latest_ns) and bool((np.diff(stamps_ns) > 0).all())

    def add_state(self, stamp_ns: int, sinkage: float, speed: float) -> bool:
        """One state (sinkage m, speed m/s); False (dropped) when not finite or not newer than the last (as
        :meth:`add_sample`: one more than :data:`TIME_JUMP_NS` older starts the states over)."""
        if not (np.isfinite(sinkage) and np.isfinite(speed)):
            return False
        if self._latest_state_ns is not None and stamp_ns <= self._latest_state_ns:
            if stamp_ns >= self._latest_state_ns - TIME_JUMP_NS:
                return False
            self._states.clear()
        self._states.append((int(stamp_ns), float(sinkage), float(speed)))
        self._latest_state_ns = int(stamp_ns)
        return True

    def before_jump(self, stamp_ns: int) -> bool:
        """Whether ``stamp_ns`` is of the time before time last went back: more than :data:`TIME_JUMP_NS` past the
        newest sample since, and no later than that much past the newest before (a looped replay's previous pass's
        last frame, come late). Its windows were handed out or let go: it waits for none."""
        return (
            self.jumped_from_ns is not None
            and self.latest_ns is not None
            and self.latest_ns + TIME_JUMP_NS < stamp_ns <= self.jumped_from_ns + TIME_JUMP_NS
        )

    def windows(self, until_ns: int) -> list[VibrationWindow]:
        """The complete windows that end at or before ``until_ns``, in order, each handed out once. Windows start
        every half window from the first sample's stamp; one with fewer samples than it spans (samples lost) is
        skipped and counted in :attr:`gaps`."""
        out = []
        while self._stamps and self.next_start_ns is not None:
            start, end = self.next_start_ns, self.next_start_ns + self.span_ns
            if end > until_ns or self.latest_ns < end - self._period_ns:
                break  # not ended, or its last sample has not come
            # the samples before ``start`` were dropped, so are the states: the window's are a prefix of what is held
            del self._states[: bisect.bisect_left(self._states, start, key=_stamp)]
            if bisect.bisect_left(self._stamps, end) < self.size:
                self.gaps += 1  # not the spectrum of one whole window
            else:
                states = self._states[: bisect.bisect_left(self._states, end, key=_stamp)]
                sinkage, speed = (np.mean([s[k] for s in states]) if states else float("nan") for k in (1, 2))
                out.append(
                    VibrationWindow(
                        start,
                        end,
                        self._stamps[self.hop],
                        np.array(self._values[: self.size]),
                        float(sinkage),
                        float(speed),
                    )
                )
            self.next_start_ns = start + self.hop_ns
            keep = bisect.bisect_left(self._stamps, self.next_start_ns)
            del self._stamps[:keep], self._values[:keep]
        return out
