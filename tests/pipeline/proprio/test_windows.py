"""Streamed wheel windows: the same windows and features as the whole-track cut, each once, gaps refused."""

import numpy as np
import pytest

from pipeline.proprio.classifier import window_features, window_starts
from pipeline.proprio.windows import TIME_JUMP_NS, WheelWindows

MS = 1_000_000


def _track(n: int, seed: int = 3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.standard_normal(n), rng.uniform(0.0, 0.03, n), rng.uniform(0.05, 0.15, n)


def _feed(windows: WheelWindows, vibration, sinkage, speed, *, lost: int | None = None) -> None:
    """100 Hz samples (10 ms apart from 0) and a state at every 10th sample averaging the last 10, as synth."""
    for i, v in enumerate(vibration):
        if i != lost:
            windows.add_sample(i * 10 * MS, float(v))
        if i % 10 == 9:
            windows.add_state(i * 10 * MS, float(sinkage[i - 9 : i + 1].mean()), float(speed[i - 9 : i + 1].mean()))


def test_streamed_windows_are_the_whole_track_cut_with_their_times():
    vibration, sinkage, speed = _track(1000)
    w = WheelWindows()
    _feed(w, vibration, sinkage, speed)
    got = w.windows(until_ns=10_000 * MS)
    starts = window_starts(1000)
    assert [x.start_ns for x in got] == [int(s) * 10 * MS for s in starts]
    assert [x.end_ns - x.start_ns for x in got] == [1000 * MS] * len(starts)
    assert [x.centre_ns for x in got] == [(int(s) + 50) * 10 * MS for s in starts]
    whole = window_features(vibration, sinkage)
    for x, row in zip(got, whole, strict=True):  # the state means average to the samples' mean
        streamed = window_features(x.vibration, np.full(100, x.sinkage))[0]
        np.testing.assert_allclose(streamed, row, rtol=1e-12, atol=1e-9)
    s0 = starts[3]
    assert got[3].speed == pytest.approx(speed[s0 : s0 + 100].mean())
    assert w.windows(until_ns=10_000 * MS) == []  # each handed out once


def test_a_window_comes_out_once_it_has_ended_and_stale_samples_are_dropped():
    vibration, sinkage, speed = _track(300)
    w = WheelWindows()
    _feed(w, vibration, sinkage, speed)
    assert not w.add_sample(100 * MS, 0.0)  # not newer than the last: a re-sent frame's copy
    assert not w.add_sample(5_000 * MS, float("nan"))
    assert w.windows(until_ns=999 * MS) == []
    assert [x.start_ns for x in w.windows(until_ns=1_500 * MS)] == [0, 500 * MS]
    assert [x.start_ns for x in w.windows(until_ns=3_000 * MS)] == [1_000 * MS, 1_500 * MS, 2_000 * MS]


def test_windows_across_lost_samples_are_skipped_and_counted():
    vibration, sinkage, speed = _track(300)
    w = WheelWindows()
    _feed(w, vibration, sinkage, speed, lost=120)
    got = w.windows(until_ns=3_000 * MS)
    # the windows starting at 0.5 and 1 s hold sample 120's gap; those after it are cut as before
    assert [x.start_ns for x in got] == [0, 1_500 * MS, 2_000 * MS] and w.gaps == 2
    with pytest.raises(ValueError, match="fewer than 2"):
        WheelWindows(rate_hz=1.0, window_s=1.0)


def _same_windows(a, b) -> bool:
    return [(x.start_ns, x.end_ns, x.centre_ns, x.sinkage, x.speed) for x in a] == [
        (x.start_ns, x.end_ns, x.centre_ns, x.sinkage, x.speed) for x in b
    ] and all(np.array_equal(x.vibration, y.vibration) for x, y in zip(a, b, strict=True))


def test_time_going_back_more_than_the_jump_starts_the_windows_over_as_a_second_pass():
    """A looped replay's next pass: the same 25 s track again from 0. Its windows are the first pass's, cut again;
    a re-sent copy (less than TIME_JUMP_NS older) is still dropped; a frame of the pass before waits for none."""
    vibration, sinkage, speed = _track(2500)
    w = WheelWindows()
    _feed(w, vibration, sinkage, speed)
    first = w.windows(until_ns=25_000 * MS)
    assert len(first) == 49 and w.jumps == 0
    assert not w.add_sample(24_990 * MS - TIME_JUMP_NS, 0.0)  # 10 s back: a copy, not a jump
    assert not w.before_jump(24_500 * MS)
    _feed(w, vibration[:300], sinkage[:300], speed[:300])  # the next pass's first 3 s
    assert w.jumps == 1 and w.jumped_from_ns == 24_990 * MS and w.latest_ns == 2_990 * MS
    # the old pass's last frame; the new pass's; one 13 s on, which the wheels of the new pass have yet to reach
    assert w.before_jump(24_500 * MS) and not w.before_jump(2_000 * MS) and not w.before_jump(12_000 * MS)
    again = w.windows(until_ns=3_000 * MS)
    assert _same_windows(again, first[: len(again)]) and len(again) == 5
    _feed(w, vibration, sinkage, speed)  # the rest of the pass (its first 3 s dropped as copies)
    assert w.jumps == 1
    assert _same_windows(again + w.windows(until_ns=25_000 * MS), first)


def _fed(batches, *, one_by_one: bool) -> tuple[WheelWindows, list, list[int]]:
    """A wheel fed ``batches`` of (stamps, values, sinkage, speed): each batch at once, or sample by sample; its
    windows after each batch and how many of each batch it kept."""
    w, windows, kept = WheelWindows(), [], []
    for stamps, values, sinkage, speed in batches:
        if one_by_one:
            kept.append(sum(w.add_sample(int(t), float(v)) for t, v in zip(stamps, values, strict=True)))
            for t, k, v in zip(stamps[::8], sinkage, speed, strict=True):
                w.add_state(int(t), float(k), float(v))
        else:
            kept.append(w.add_samples(stamps, values))
            w.add_states(stamps[::8], sinkage, speed)
        windows.append(w.windows(int(stamps.max()) + 1))
    return w, windows, kept


def test_a_batch_keeps_what_its_samples_one_by_one_keep():
    """Rising batches (a driver's), one with a re-sent copy in it, one with a NaN, one that jumps back in time
    and a stale one: the same samples kept, the same windows, the same states and jumps as one sample at a time."""
    rng = np.random.default_rng(3)
    period = 10_000_000

    def batch(start_ns, n):
        stamps = start_ns + period * np.arange(n, dtype=np.int64)
        m = len(stamps[::8])
        return stamps, rng.normal(size=n), rng.uniform(0, 0.05, m), rng.uniform(0.05, 0.2, m)

    t0 = 2500 * period  # 25 s in
    batches = [batch(t0, 120), batch(t0 + 120 * period, 150)]
    copy = batch(t0 + 270 * period, 60)
    copy[0][30:] -= 5 * period  # the last 30 overlap the first: re-sent copies among them
    nan = batch(t0 + 400 * period, 80)
    nan[1][17] = np.nan
    jump = batch(10 * period, 200)  # 29 s back: the next pass
    batches += [copy, nan, jump, batch(5 * period, 40), batch(210 * period, 100)]
    a, windows_a, kept_a = _fed(batches, one_by_one=False)
    b, windows_b, kept_b = _fed(batches, one_by_one=True)
    assert kept_a == kept_b and kept_a[:2] == [120, 150] and kept_a[2] < 60 and kept_a[3] == 79
    assert (a.jumps, a.jumped_from_ns, a.latest_ns, a.gaps) == (b.jumps, b.jumped_from_ns, b.latest_ns, b.gaps)
    assert a.jumps >= 1 and a._states == b._states and a._stamps == b._stamps and a._values == b._values
    for got, want in zip(windows_a, windows_b, strict=True):
        assert len(got) == len(want)
        for x, y in zip(got, want, strict=True):
            assert (x.start_ns, x.end_ns, x.centre_ns) == (y.start_ns, y.end_ns, y.centre_ns)
            assert np.array_equal(x.vibration, y.vibration)
            assert (x.sinkage, x.speed) == (y.sinkage, y.speed) or np.isnan([x.sinkage, y.sinkage]).all()
    assert sum(map(len, windows_a)) >= 8  # windows of both passes compared
