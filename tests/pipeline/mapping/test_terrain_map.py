"""Tests of pipeline.mapping.terrain_map: successive-frame fusion (§4.4.1, Eq. 29-34) on a circular-buffer world
grid."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.classes import UNKNOWN
from pipeline.mapping.terrain_map import METHODS, TerrainMap, decide, decide_all

CELL = np.array([[0, 0]])


def _onehot(k: int, K: int = 3) -> np.ndarray:
    p = np.zeros((1, K))
    p[0, k] = 1.0
    return p


def test_majority_tie_goes_to_most_recent_eq_29_30():
    m = TerrainMap(("a", "b", "c"), resolution=1.0, window_cells=(16, 16))
    seen = []
    for seq, k in enumerate([1, 0, 0, 1, 2, 2]):
        m.integrate(CELL, _onehot(k), rover_xy=(0.5, 0.5), sequence=seq)
        seen.append(int(m.lookup(CELL, "majority")[0]))
    # votes b; b,a (tie -> a); a wins 2:1; 2:2 tie -> b; 2:2:1 -> b; 2:2:2 tie -> c
    assert seen == [1, 0, 0, 1, 1, 2]
    assert m.layers()["votes"][8, 8].tolist() == [2, 2, 2]  # window centred on the rover's cell (0, 0)


def test_weighted_distance_prefers_one_near_vote_eq_31():
    m = TerrainMap(("a", "b"), resolution=1.0, window_cells=(32, 32), min_distance=1.0)
    # cell (0, 0) has centre (0.5, 0.5)
    m.integrate(CELL, np.array([[0.9, 0.1]]), rover_xy=(2.5, 0.5), sequence=0)  # d = 2 -> a gets 1/2
    m.integrate(CELL, np.array([[0.4, 0.6]]), rover_xy=(5.5, 0.5), sequence=1)  # d = 5 -> b gets 1/5
    m.integrate(CELL, np.array([[0.3, 0.7]]), rover_xy=(0.5, 5.5), sequence=2)  # d = 5 -> b gets 1/5
    L = {k: v[m.layers()["observations"] > 0][0] for k, v in m.layers().items() if k != "origin"}
    np.testing.assert_allclose(L["distance_votes"], [0.5, 0.4])
    np.testing.assert_allclose(L["posterior_votes"], [0.9, 0.6 + 0.7])  # Eq. 32
    assert m.lookup(CELL, "weighted_distance").tolist() == [0]
    assert m.lookup(CELL, "majority").tolist() == [1]
    assert m.lookup(CELL, "weighted_posterior").tolist() == [1]
    # the floor: the rover on the cell gives weight 1 / min_distance, not 1 / 0
    m.integrate(CELL, np.array([[0.0, 1.0]]), rover_xy=(0.5, 0.5), sequence=3)
    np.testing.assert_allclose(m.layers()["distance_votes"][m.layers()["observations"] > 0], [[0.5, 1.4]])


def test_confidence_sums_are_exact_eq_34():
    m = TerrainMap(("a", "b"), resolution=1.0, window_cells=(8, 8))
    m.integrate(CELL, np.array([[0.7, 0.3]]), confidence=np.array([0.5]), rover_xy=(0.5, 0.5), sequence=0)
    m.integrate(CELL, np.array([[0.2, 0.8]]), confidence=np.array([0.9]), rover_xy=(0.5, 0.5), sequence=1)
    m.integrate(CELL, np.array([[0.9, 0.1]]), confidence=np.array([0.1]), rover_xy=(0.5, 0.5), sequence=2)
    sums = m.layers()["confidence_sums"][4, 4]
    np.testing.assert_allclose(sums, [0.5 * 0.7 + 0.9 * 0.2 + 0.1 * 0.9, 0.5 * 0.3 + 0.9 * 0.8 + 0.1 * 0.1])
    assert m.lookup(CELL, "confidence").tolist() == [1]  # .62 vs .88
    assert m.lookup(CELL, "majority").tolist() == [0]  # a, b, a
    obs = m.layers()
    assert obs["observations"][4, 4] == 3 and obs["last_seen"][4, 4] == 2


def test_repeats_within_a_frame_accumulate_and_nan_rows_are_skipped():
    m = TerrainMap(("a", "b"), resolution=1.0, window_cells=(8, 8))
    cells = np.array([[1, 1], [1, 1], [1, 1], [2, 2]])
    P = np.array([[0.6, 0.4], [0.1, 0.9], [0.2, 0.8], [np.nan, np.nan]])
    ev = m.integrate(cells, P, rover_xy=(0.5, 0.5), sequence=7)
    assert ev.n_integrated == 3 and len(ev) == 0
    L = m.layers()
    a, b = 1 - L["origin"][0], 1 - L["origin"][1]
    assert L["votes"][a, b].tolist() == [1, 2] and L["observations"][a, b] == 3
    assert L["vote_sequence"][a, b].tolist() == [7, 7]
    np.testing.assert_allclose(L["confidence_sums"][a, b], [0.6 + 0.1 + 0.2, 0.4 + 0.9 + 0.8])
    assert m.lookup(np.array([[2, 2]]), "majority").tolist() == [UNKNOWN]


def test_class_map_is_in_window_order():
    m = TerrainMap(("a", "b", "c"), resolution=1.0, window_cells=(6, 4))
    m.integrate(np.array([[10, -3], [12, -2]]), np.vstack([_onehot(2), _onehot(1)]), rover_xy=(11.2, -2.5), sequence=0)
    origin = m.origin
    assert origin.tolist() == [11 - 3, -3 - 2]
    cm = m.class_map("majority")
    assert cm.shape == (6, 4) and cm.dtype == np.uint8
    assert cm[10 - origin[0], -3 - origin[1]] == 2 and cm[12 - origin[0], -2 - origin[1]] == 1
    assert (cm == UNKNOWN).sum() == 6 * 4 - 2


def test_moving_evicts_exactly_the_cells_that_left():
    K = 2
    m = TerrainMap(("a", "b"), resolution=1.0, window_cells=(8, 8))
    ii, jj = np.meshgrid(np.arange(8), np.arange(8), indexing="ij")
    cells = np.column_stack([ii.ravel(), jj.ravel()])
    P = np.tile([[0.25, 0.75]], (64, 1))
    m.integrate(cells, P, rover_xy=(4.5, 4.5), sequence=0)  # origin (0, 0): the whole window observed
    m.integrate(cells[:10], P[:10], rover_xy=(4.5, 4.5), sequence=1)  # cells (0, 0..7), (1, 0..1) twice
    assert m.origin.tolist() == [0, 0]
    ev = m.integrate(np.empty((0, 2), np.int64), np.empty((0, K)), rover_xy=(6.5, 3.5), sequence=2)
    # origin (2, -1): rows 0, 1 leave, then column 7 of rows 2..7
    expect = {(i, j) for i in (0, 1) for j in range(8)} | {(i, 7) for i in range(2, 8)}
    assert {tuple(c) for c in ev.cells.tolist()} == expect and len(ev) == 22
    counts = dict(zip(map(tuple, ev.cells.tolist()), ev.layers["observations"].tolist(), strict=True))
    assert counts[(0, 5)] == 2 and counts[(1, 1)] == 2 and counts[(1, 2)] == 1 and counts[(5, 7)] == 1
    assert ev.layers["votes"].shape == (22, K) and (ev.layers["votes"][:, 0] == 0).all()
    assert (ev.layers["votes"][:, 1] == ev.layers["observations"]).all()
    assert (ev.labels("majority") == 1).all()
    assert ev.n_scanned == 2 * 8 + 8  # only the strips that left were read (a row strip, a column strip)
    # the evicted cells are gone, the rest kept, the entering cells are empty
    assert (m.lookup(ev.cells, "majority") == UNKNOWN).all()
    kept = np.array([[i, j] for i in range(2, 8) for j in range(7)])
    assert (m.lookup(kept, "majority") == 1).all()
    assert m.layers()["observations"].sum() == 64 + 10 - sum(counts.values())
    entering = np.array([[8, 0], [9, 3], [4, -1]])
    assert (m.lookup(entering, "majority") == UNKNOWN).all()
    # re-observing an entering cell starts from zero (the buffer slot it reuses was cleared)
    m.integrate(np.array([[8, 0]]), np.array([[1.0, 0.0]]), rover_xy=(6.5, 3.5), sequence=3)
    assert m.lookup(np.array([[8, 0]]), "majority").tolist() == [0]
    # a jump beyond the window evicts everything once
    held = m.layers()["observations"]
    assert (held > 0).sum() == 64 - 22 + 1
    ev = m.integrate(np.empty((0, 2), np.int64), np.empty((0, K)), rover_xy=(100.0, 100.0), sequence=4)
    assert len(ev) == 43 and ev.layers["observations"].sum() == held.sum()
    assert m.layers()["observations"].sum() == 0


def test_long_traverse_work_is_bounded_and_nothing_is_lost():
    rng = np.random.default_rng(0)
    res, n_frames, n_cells = 0.2, 2000, 300
    m = TerrainMap(("rock", "sand", "grass"), resolution=res, window_cells=(128, 64))
    evicted_obs, max_scanned, max_evicted = 0, 0, 0
    for t in range(n_frames):
        rover = np.array([0.04 * t, 0.0])  # 4 cm per frame along x: 80 m, 400 cells
        pts = rover + np.column_stack([rng.uniform(2.0, 8.0, n_cells), rng.uniform(-3.0, 3.0, n_cells)])
        cells = m.world_to_cell(pts)
        P = rng.dirichlet(np.ones(3), n_cells)
        ev = m.integrate(cells, P, confidence=rng.random(n_cells), rover_xy=rover, sequence=t)
        assert ev.n_integrated == n_cells and ev.n_outside == 0
        max_scanned = max(max_scanned, ev.n_scanned)
        max_evicted = max(max_evicted, len(ev))
        evicted_obs += int(ev.layers["observations"].sum())
    # rover moves < 1 cell per frame: at most one row strip of 64 cells is read per frame
    assert max_scanned == 64 and max_evicted <= 64
    assert evicted_obs + m.layers()["observations"].sum() == n_frames * n_cells
    assert evicted_obs > n_frames * n_cells // 2  # most of the traverse has left the window


def test_outside_window_is_counted_not_stored():
    m = TerrainMap(("a", "b"), resolution=1.0, window_cells=(4, 4))
    ev = m.integrate(np.array([[0, 0], [50, 50]]), np.array([[0.5, 0.5], [0.5, 0.5]]), rover_xy=(0.5, 0.5), sequence=0)
    assert ev.n_outside == 1 and ev.n_integrated == 1
    assert m.lookup(np.array([[50, 50]]), "confidence").tolist() == [UNKNOWN]


def test_validation():
    m = TerrainMap(("a", "b"))
    with pytest.raises(ValueError, match="cells"):
        m.integrate(np.zeros((2, 2)), np.ones((2, 2)) / 2, rover_xy=(0, 0), sequence=0)
    with pytest.raises(ValueError, match="posteriors"):
        m.integrate(np.zeros((2, 2), np.int64), np.ones((2, 3)) / 3, rover_xy=(0, 0), sequence=0)
    with pytest.raises(ValueError, match="rover_xy"):
        m.integrate(np.zeros((2, 2), np.int64), np.ones((2, 2)) / 2, rover_xy=(0, np.nan), sequence=0)
    with pytest.raises(ValueError, match="method"):
        m.class_map("vote")
    with pytest.raises(ValueError, match="window_cells"):
        TerrainMap(("a",), window_cells=(0, 4))
    assert set(METHODS) == {"majority", "weighted_distance", "weighted_posterior", "confidence"}


def test_memory_of_default_map():
    m = TerrainMap(("rock", "sand", "mixed"))
    # per cell: K x (int32 + int64 + 3 float64) + int32 + int64, and a uint8 label per method
    assert m.nbytes == 512 * 512 * (3 * (4 + 8 + 24) + 12 + len(METHODS))


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_decide_picks_the_maximum(seed):
    rng = np.random.default_rng(seed)
    n, K = 20, 3
    layers = {
        "votes": rng.integers(0, 3, (n, K)).astype(np.int32),
        "vote_sequence": rng.permutation(n * K).reshape(n, K).astype(np.int64),
        "distance_votes": rng.random((n, K)),
        "posterior_votes": rng.random((n, K)),
        "confidence_sums": rng.random((n, K)),
        "observations": rng.integers(0, 2, n).astype(np.int32),
    }
    for method in METHODS:
        lab = decide(layers, method)
        seen = layers["observations"] > 0
        assert (lab[~seen] == UNKNOWN).all()
    votes = layers["votes"]
    lab = decide(layers, "majority")
    ok = (layers["observations"] > 0) & (votes.max(axis=1) > 0)
    rows = np.nonzero(ok)[0]
    assert (votes[rows, lab[rows]] == votes[rows].max(axis=1)).all()
    tied = votes[rows] == votes[rows].max(axis=1, keepdims=True)
    latest = np.where(tied, layers["vote_sequence"][rows], -1).max(axis=1)
    assert (layers["vote_sequence"][rows, lab[rows]] == latest).all()


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), K=st.integers(1, 6))
def test_decide_all_is_decide_for_every_method_bit_for_bit(seed, K):
    """Scores with many ties (few distinct values, zeros), vote sequences repeated and -1 (never voted), cells
    never observed: decide_all's one pass gives every method's decide, for any leading shape."""
    rng = np.random.default_rng(seed)
    shape = (7, 5)
    small = lambda: rng.integers(0, 3, (*shape, K)).astype(np.float64) / rng.choice([1.0, 3.0])  # noqa: E731
    layers = {
        "votes": rng.integers(0, 3, (*shape, K)).astype(np.int32),
        "vote_sequence": rng.integers(-1, 3, (*shape, K)).astype(np.int64),
        "distance_votes": small(),
        "posterior_votes": small(),
        "confidence_sums": rng.choice([0.0, 0.25, 1 / 3, 0.5], (*shape, K)),
        "observations": rng.integers(0, 3, shape).astype(np.int32),
    }
    got = decide_all(layers)
    assert got.shape == (len(METHODS), *shape) and got.dtype == np.uint8
    for k, method in enumerate(METHODS):
        np.testing.assert_array_equal(got[k], decide(layers, method), err_msg=method)
    rows = {n: a.reshape(-1, *a.shape[2:]) for n, a in layers.items()}  # (n, K) rows: the same labels
    np.testing.assert_array_equal(decide_all(rows), got.reshape(len(METHODS), -1))


class _RowByRow:
    """The straightforward successive-frame state (Eq. 29-34) a :class:`TerrainMap` must hold bit for bit: a dict of
    world cells summed one observation at a time in Python, the cells outside the window evicted first."""

    def __init__(self, K: int, window: tuple[int, int], resolution: float, min_distance: float) -> None:
        self.K, self.window, self.res, self.min_distance = K, np.array(window), resolution, min_distance
        self.cells: dict[tuple[int, int], dict[str, np.ndarray]] = {}

    def _new(self) -> dict[str, np.ndarray]:
        K = self.K
        return {
            "votes": np.zeros(K, np.int32),
            "vote_sequence": np.full(K, -1, np.int64),
            "distance_votes": np.zeros(K),
            "posterior_votes": np.zeros(K),
            "confidence_sums": np.zeros(K),
            "observations": np.zeros((), np.int32),
            "last_seen": np.full((), -1, np.int64),
        }

    def integrate(self, cells, P, conf, rover_xy, seq) -> tuple[np.ndarray, dict]:
        origin = np.floor(rover_xy / self.res).astype(np.int64) - self.window // 2
        inside = lambda c: bool(((c - origin >= 0) & (c - origin < self.window)).all())  # noqa: E731
        gone = {c: s for c, s in self.cells.items() if not inside(np.array(c))}
        for c in gone:
            del self.cells[c]
        conf = np.nan_to_num(conf, nan=0.0)
        centre = (cells + 0.5) * self.res
        dist = np.maximum(np.hypot(*(centre - rover_xy).T), self.min_distance)  # the weights as the map has them
        for i in range(len(cells)):
            if np.isnan(P[i]).any() or not inside(cells[i]):
                continue
            s = self.cells.setdefault(tuple(cells[i].tolist()), self._new())
            k = int(np.argmax(P[i]))
            s["votes"][k] += 1
            s["vote_sequence"][k] = max(s["vote_sequence"][k], seq)
            s["distance_votes"][k] += 1.0 / dist[i]
            s["posterior_votes"][k] += P[i, k]
            for j in range(self.K):
                s["confidence_sums"][j] += conf[i] * P[i, j]
            s["observations"] += 1
            s["last_seen"] = max(int(s["last_seen"]), seq)
        return origin, gone


def test_a_traverse_holds_the_row_by_row_sums_and_the_labels_decide_gives():
    """A seeded traverse (steps of up to 3 cells: strips evicted every frame, a jump beyond the window; repeated
    cells, NaN rows, cells outside the window, tied posteriors, NaN and zero confidences): after every frame the
    layers equal the row-by-row sums exactly, the evicted cells are the ones that left with their sums, and every
    read-out (lookup, class_map, region_labels, the evicted cells' labels) is decide on those layers."""
    rng = np.random.default_rng(31)
    K, window, res = 3, (24, 20), 0.5
    m = TerrainMap(("a", "b", "c"), resolution=res, window_cells=window, min_distance=1.0)
    ref = _RowByRow(K, window, res, 1.0)
    rover = np.array([3.3, -1.2])
    for seq in range(60):
        rover = rover + (np.array([30.0, -4.0]) if seq == 40 else rng.uniform(-1.5, 1.5, 2))
        n = int(rng.integers(0, 80))
        cells = m.world_to_cell(rover) + rng.integers(-14, 15, (n, 2))
        cells[n // 2 : n // 2 + n // 8] = cells[: n // 8]  # repeats within the frame
        P = rng.dirichlet(np.ones(K), n)
        P[rng.random(n) < 0.1] = np.nan
        P[rng.random(n) < 0.2] = [0.4, 0.4, 0.2]  # tied decisions (the first class wins the argmax)
        conf = rng.random(n)
        conf[rng.random(n) < 0.1] = np.nan
        conf[rng.random(n) < 0.1] = 0.0
        ev = m.integrate(cells, P, confidence=conf, rover_xy=rover, sequence=seq)
        origin, gone = ref.integrate(cells, P, conf, rover, seq)
        # the evicted cells, with their sums and labels
        assert {tuple(c) for c in ev.cells.tolist()} == set(gone)
        for i, c in enumerate(map(tuple, ev.cells.tolist())):
            for name, a in ev.layers.items():
                assert np.array_equal(a[i], gone[c][name]), (seq, c, name)
        for method in METHODS:
            np.testing.assert_array_equal(ev.labels(method), decide(ev.layers, method))
        # the window's layers, cell by cell
        L = m.layers()
        assert L["origin"].tolist() == origin.tolist()
        expected = {n: np.zeros_like(a) for n, a in L.items() if n != "origin"}
        expected["vote_sequence"][...] = -1
        expected["last_seen"][...] = -1
        for c, s in ref.cells.items():
            a, b = np.array(c) - origin
            for name in expected:
                expected[name][a, b] = s[name]
        for name, a in expected.items():
            assert a.tobytes() == L[name].tobytes(), (seq, name)
        # every read-out is decide on those layers
        lo = origin - 3  # a rectangle over the window's edge: the cells outside it are UNKNOWN
        region = m.region_labels(lo, (window[0] + 6, window[1] + 5))
        ii, jj = np.meshgrid(np.arange(window[0] + 6) + lo[0], np.arange(window[1] + 5) + lo[1], indexing="ij")
        probe = np.column_stack([ii.ravel(), jj.ravel()])
        for k, method in enumerate(METHODS):
            want = decide(L, method)
            np.testing.assert_array_equal(m.class_map(method), want)
            padded = np.full(region.shape[1:], UNKNOWN, np.uint8)
            padded[3 : 3 + window[0], 3 : 3 + window[1]] = want
            np.testing.assert_array_equal(region[k], padded)
            np.testing.assert_array_equal(m.lookup(probe, method), padded.ravel())


def test_from_state_decides_the_labels_again():
    rng = np.random.default_rng(3)
    m = TerrainMap(("a", "b"), resolution=1.0, window_cells=(16, 16))
    for seq in range(5):
        cells = rng.integers(-6, 7, (30, 2))
        m.integrate(cells, rng.dirichlet(np.ones(2), 30), rover_xy=(0.5 * seq, 0.0), sequence=seq)
    back = TerrainMap.from_state(m.state())
    assert back._labels.tobytes() == m._labels.tobytes()
    for method in METHODS:
        np.testing.assert_array_equal(back.class_map(method), decide(back.layers(), method))
