"""Transform buffer: chains of static and stamped edges, interpolation, waiting, extrapolation and gap limits."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.sensors.transforms import OK, REFUSED, WAIT, TransformBuffer

S = 1_000_000_000


def _pose(x: float, yaw_deg: float = 0.0, z: float = 0.0) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = Rotation.from_euler("z", yaw_deg, degrees=True).as_matrix()
    m[:3, 3] = (x, 0.0, z)
    return m


@pytest.fixture
def rover() -> TransformBuffer:
    """odom -> base_link at 0, 1, 2 s (x = 0, 1, 2 m, yaw 0, 30, 60 deg); base_link -> camera 0.5 m up."""
    buf = TransformBuffer(max_gap_ns=int(1.5 * S), max_extrapolation_ns=S // 10)
    buf.set_static("base_link", "camera", _pose(0.0, z=0.5))
    for t in range(3):
        buf.add("odom", "base_link", t * S, _pose(t, 30.0 * t))
    return buf


def test_chain_composes_odometry_and_mount_at_an_exact_stamp(rover):
    got = rover.lookup("odom", "camera", S)
    assert got.status == OK
    np.testing.assert_allclose(got.matrix, _pose(1.0, 30.0) @ _pose(0.0, z=0.5), atol=1e-12)
    assert rover.path_to("camera", "odom") == ["camera", "base_link", "odom"]


def test_interpolation_is_linear_in_translation_and_slerp_in_rotation(rover):
    got = rover.lookup("odom", "base_link", int(1.25 * S))
    assert got.status == OK
    np.testing.assert_allclose(got.matrix[:3, 3], [1.25, 0, 0], atol=1e-12)
    yaw = Rotation.from_matrix(got.matrix[:3, :3]).as_euler("xyz", degrees=True)[2]
    assert yaw == pytest.approx(37.5)


def test_past_the_last_transform_waits_then_holds_within_the_limit_or_refuses(rover):
    assert rover.lookup("odom", "camera", 2 * S + 1).status == WAIT
    held = rover.lookup("odom", "base_link", 2 * S + S // 20, final=True)
    assert held.status == OK and held.matrix[0, 3] == pytest.approx(2.0)
    far = rover.lookup("odom", "base_link", 2 * S + S // 2, final=True)
    assert far.status == REFUSED and "0.500 s after its last transform" in far.detail
    assert "extrapolation limit 0.100 s" in far.detail


def test_before_the_first_transform_and_across_a_gap_are_refused():
    buf = TransformBuffer(max_gap_ns=S, max_extrapolation_ns=0)
    buf.add("odom", "base_link", 10 * S, _pose(0))
    buf.add("odom", "base_link", 13 * S, _pose(3))
    assert "before its first transform" in buf.lookup("odom", "base_link", 9 * S).detail
    gap = buf.lookup("odom", "base_link", 11 * S)
    assert gap.status == REFUSED and "3.000 s gap" in gap.detail


def test_unknown_chain_is_refused_and_a_static_edge_replaces_a_dynamic_one(rover):
    assert rover.lookup("map", "camera", S).status == REFUSED
    assert not rover.knows("right_camera") and rover.knows("odom")
    rover.set_static("odom", "base_link", _pose(5.0))
    assert rover.lookup("odom", "base_link", 99 * S).matrix[0, 3] == 5.0


def test_same_stamp_replaces_and_time_going_far_back_starts_over():
    buf = TransformBuffer(cache_ns=10 * S)
    buf.add("odom", "base_link", 20 * S, _pose(1))
    buf.add("odom", "base_link", 20 * S, _pose(2))  # a re-sent frame
    assert buf.dynamic["base_link"].stamps == [20 * S]
    assert buf.lookup("odom", "base_link", 20 * S).matrix[0, 3] == 2
    buf.add("odom", "base_link", 25 * S, _pose(3))
    # an image of the next pass before its odometry (zenoh orders per key): waited for, not refused
    early = buf.lookup("odom", "base_link", 0)
    assert early.status == WAIT and "time went back 20.000 s" in early.detail  # before the first it holds
    assert buf.lookup("odom", "base_link", 0, final=True).status == REFUSED  # nothing more comes: refused
    assert buf.lookup("odom", "base_link", 15 * S).status == REFUSED  # within the cache: before its first, refused
    buf.add("odom", "base_link", 0, _pose(0))  # 25 s back: a looped replay
    assert buf.lookup("odom", "base_link", 0).matrix[0, 3] == 0
    # the previous pass's last image, late (its right image came after the next pass's odometry): its pose came
    late = buf.lookup("odom", "base_link", 25 * S)
    assert late.status == OK and late.matrix[0, 3] == 3
    assert buf.lookup("odom", "base_link", 25 * S + 50_000_000).matrix[0, 3] == 3  # held within the 0.1 s limit
    assert buf.lookup("odom", "base_link", 30 * S).status == WAIT  # later than anything before: waited for
    assert buf.dynamic["base_link"].stamps == [0]
    for t in range(1, 40):  # history kept for cache_ns behind the newest
        buf.add("odom", "base_link", t * S, _pose(t))
    assert buf.dynamic["base_link"].stamps[0] == 29 * S


def test_interpolation_agrees_with_scipy_slerp_over_random_rotations():
    from scipy.spatial.transform import Slerp

    rng = np.random.default_rng(3)
    rots = Rotation.random(2, random_state=rng)
    buf = TransformBuffer(max_gap_ns=2 * S)
    for i, r in enumerate(rots):
        m = np.eye(4)
        m[:3, :3] = r.as_matrix()
        buf.add("a", "b", i * S, m)
    for w in rng.random(5):
        got = buf.lookup("a", "b", int(w * S)).matrix[:3, :3]
        want = Slerp([0, 1], rots)([int(w * S) / S])[0].as_matrix()
        np.testing.assert_allclose(got, want, atol=1e-9)
