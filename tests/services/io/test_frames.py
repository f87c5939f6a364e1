"""Frame assembly: pairing, waiting and giving up, poses at the image stamp, one assembler for training and serving."""

import cv2
import numpy as np
import pytest

from pipeline.features.frame import FeatureConfig, extract_features
from pipeline.sensors.camera import PinholeCamera
from pipeline.sensors.stereo import compute_disparity
from schemas import codec
from schemas import topics as T
from schemas.errors import DecodeError
from schemas.geometry import tf_message
from schemas.images import image_msg
from services.io.camera_info import camera_info_for
from services.io.frames import (
    INCOMPLETE,
    MISMATCHED,
    NO_POSE,
    UNPAIRED,
    UNRECTIFIABLE,
    Assembled,
    FrameAssembler,
    FramePolicy,
    FrameStats,
    Refusal,
    input_plan,
    read_stereo_frames,
)
from services.io.pose_messages import odometry_msg, transform_stamped
from services.io.recording_writer import RecordingWriter
from services.nodes.features import FeaturesNode
from services.nodes.replay import recording_envelopes
from services.runtime.node import Envelope, collect
from services.runtime.paths import REPO_ROOT

BEACH = REPO_ROOT / "recordings" / "beach.mcap"

S = 1_000_000_000


def _pose(x: float) -> np.ndarray:
    p = np.eye(4)
    p[0, 3] = x
    return p


# ------------------------------------------------------------------------------------------------ frame assembly

CAM = PinholeCamera(8, 6, 10.0, 10.0, 4.0, 3.0)
MOUNT = np.eye(4)
MOUNT[2, 3] = 0.5  # the camera 0.5 m above base_link


def _info(side: str, stamp: int = 0):
    p = np.array([[10.0, 0, 4, 0], [0, 10, 3, 0], [0, 0, 1, 0]])
    if side == "right":
        p[0, 3] = -10.0 * 0.2  # 0.2 m baseline
    return camera_info_for(CAM, stamp_ns=stamp, frame_id=f"{side}_camera_optical_frame", P=p)


def _img(stamp: int, value: int, shape=(6, 8)):
    return image_msg(np.full(shape, value, np.uint8), stamp_ns=stamp, frame_id="x")


IMAGE = "sensor_msgs/msg/Image"


def _feed(assembler: FrameAssembler, items) -> list:
    """Feed (topic, msg, sequence) items; every outcome in order."""
    outcomes = []
    for topic, msg, seq in items:
        outcomes += assembler.add(topic, codec.typename_of(msg), msg, sequence=seq)
    return outcomes


def _calibration():
    mount = transform_stamped(MOUNT, stamp_ns=0, frame_id="base_link", child_frame_id="left_camera_optical_frame")
    return [
        (T.TF_STATIC, tf_message([mount]), 0),
        (T.LEFT_CAMERA_INFO, _info("left"), 0),
        (T.RIGHT_CAMERA_INFO, _info("right"), 0),
    ]


def test_pairs_within_the_tolerance_and_refuses_a_left_whose_right_is_later():
    a = FrameAssembler(FramePolicy(tolerance_ns=3, wait_for_pose=False))
    out = _feed(
        a,
        [
            *_calibration(),
            (T.LEFT_IMAGE, _img(100, 1), 1),
            (T.RIGHT_IMAGE, _img(102, 2), 1),
            (T.LEFT_IMAGE, _img(200, 3), 2),
            (T.RIGHT_IMAGE, _img(210, 4), 2),
        ],
    )
    frame, refusal = out
    assert isinstance(frame, Assembled) and frame.frame.sequence == 1 and frame.frame.stamp_ns == 100
    assert frame.frame.left[0, 0].tolist() == [1, 1, 1] and frame.frame.right[0, 0].tolist() == [2, 2, 2]
    assert frame.frame.baseline == pytest.approx(0.2) and frame.frame.camera == CAM
    assert frame.frame_id == "left_camera_optical_frame"
    np.testing.assert_allclose(frame.frame.camera_to_world, MOUNT)  # no odometry: identity ∘ mount
    assert refusal == Refusal(2, 200, UNPAIRED, "left image at 200 ns never paired with a right image within 3e-06 ms")
    assert (a.stats.frames, a.stats.unpaired, a.stats.without_pose) == (1, 1, 1)
    assert a.flush() == [] and a.stats.unpaired == 2  # the right image at 210 made no frame


def test_after_time_went_back_a_right_image_of_before_does_not_refuse_the_left_waiting_for_its_own():
    """A looped replay's next pass: the previous pass's last right image is still pending (its left was dropped),
    the new pass's left comes before its right (zenoh orders per key): the left waits and pairs."""
    a = FrameAssembler(FramePolicy(tolerance_ns=3, wait_for_pose=False))
    out = _feed(
        a,
        [
            *_calibration(),
            (T.RIGHT_IMAGE, _img(63 * S, 9), 63),  # the end of the previous pass, never paired
            (T.LEFT_IMAGE, _img(S, 1), 64),  # the next pass starts at 1 s
            (T.RIGHT_IMAGE, _img(S + 1, 2), 64),
            (T.LEFT_IMAGE, _img(2 * S, 3), 65),
            (T.RIGHT_IMAGE, _img(2 * S + 50, 4), 65),  # lost: one later than the tolerance came next
            (T.RIGHT_IMAGE, _img(3 * S, 5), 66),
        ],
    )
    frame, refusal = out
    assert isinstance(frame, Assembled) and (frame.frame.sequence, frame.frame.stamp_ns) == (64, S)
    assert frame.frame.right[0, 0].tolist() == [2, 2, 2]
    assert isinstance(refusal, Refusal) and (refusal.sequence, refusal.reason) == (65, UNPAIRED)


def test_a_frame_waits_for_odometry_up_to_its_stamp_and_takes_the_pose_interpolated_then():
    a = FrameAssembler(FramePolicy(max_gap_ns=2 * S))
    assert _feed(a, [*_calibration(), (T.LEFT_IMAGE, _img(S, 1), 0), (T.RIGHT_IMAGE, _img(S, 1), 0)]) == []
    assert a.waiting_for() == "odom"
    assert a.add(T.ODOM, "nav_msgs/msg/Odometry", odometry_msg(_pose(1.0), stamp_ns=S // 2)) == []
    assert a.waiting_for() == "odom -> base_link at 1.000 s"
    (got,) = a.add(T.ODOM, "nav_msgs/msg/Odometry", odometry_msg(_pose(2.0), stamp_ns=2 * S))
    # a third of the way from x = 1 m at 0.5 s to x = 2 m at 2 s, as tf2 interpolates
    np.testing.assert_allclose(got.frame.camera_to_world, _pose(1.0 + 1.0 / 3.0) @ MOUNT, atol=1e-12)


def test_given_up_frames_are_refused_without_a_required_pose_and_take_the_identity_otherwise():
    items = [(T.LEFT_CAMERA_INFO, _info("left"), 0), (T.LEFT_IMAGE, _img(S, 1), 0), (T.LEFT_IMAGE, _img(2 * S, 1), 1)]
    strict = FrameAssembler(FramePolicy(stereo=False, max_pending=1))
    (refusal,) = _feed(strict, items)
    assert refusal.reason == INCOMPLETE and refusal.detail == "no odom, tf_static ('left_camera_optical_frame') for it"
    lenient = FrameAssembler(FramePolicy(stereo=False, max_pending=1, require_pose=False))
    (frame,) = _feed(lenient, items)
    assert frame.frame.right is None and frame.frame.baseline == 0.0
    np.testing.assert_array_equal(frame.frame.camera_to_world, np.eye(4))
    assert [o.frame.sequence for o in lenient.flush()] == [1] and lenient.stats.without_pose == 2


def test_labels_are_waited_for_until_a_later_label_image():
    a = FrameAssembler(FramePolicy(wait_for_pose=False, wait_for_mount=False, wait_for_labels=True))
    labels = image_msg(np.full((6, 8), 7, np.uint8), stamp_ns=S, frame_id="x")
    out = _feed(a, [*_calibration(), (T.LEFT_IMAGE, _img(S, 1), 0), (T.RIGHT_IMAGE, _img(S, 1), 0)])
    assert out == [] and a.waiting_for() == "stereo/left/labels"
    (frame,) = a.add(T.LEFT_LABELS, IMAGE, labels)
    assert frame.frame.labels.shape == (6, 8) and int(frame.frame.labels[0, 0]) == 7
    later = image_msg(np.zeros((6, 8), np.uint8), stamp_ns=3 * S, frame_id="x")
    out = _feed(a, [(T.LEFT_IMAGE, _img(2 * S, 1), 1), (T.RIGHT_IMAGE, _img(2 * S, 1), 1), (T.LEFT_LABELS, later, 1)])
    assert [o.frame.labels for o in out] == [None]  # a later label image: this frame has none
    assert a.flush() == [] and a.stats.unpaired == 1  # the labels at 3 s made no frame


def test_left_and_right_images_of_different_sizes_are_refused():
    a = FrameAssembler(FramePolicy(wait_for_pose=False))
    narrow = camera_info_for(
        PinholeCamera(4, 6, 10.0, 10.0, 2.0, 3.0),
        stamp_ns=0,
        frame_id="r",
        P=np.array([[10.0, 0, 2, -2], [0, 10, 3, 0], [0, 0, 1, 0]]),
    )
    items = [
        *_calibration(),
        (T.RIGHT_CAMERA_INFO, narrow, 0),
        (T.LEFT_IMAGE, _img(S, 1), 4),
        (T.RIGHT_IMAGE, _img(S, 1, (6, 4)), 4),
    ]
    (refusal,) = _feed(a, items)
    assert refusal == Refusal(4, S, MISMATCHED, "left 8x6 and right 4x6 images differ in size")
    assert (a.stats.bad, a.stats.unpaired, a.pending) == (1, 0, 0)
    a = FrameAssembler(FramePolicy(stereo=False, wait_for_pose=False))
    wrong = _feed(a, [*_calibration(), (T.LEFT_IMAGE, _img(2 * S, 1, (6, 4)), 5)])  # its own camera_info may come
    assert wrong == [] and a.pending == 1
    (refusal,) = a.flush()
    assert refusal == Refusal(
        5,
        2 * S,
        MISMATCHED,
        "stereo/left/image_raw: image is 4x6 but stereo/left/camera_info says 8x6 (fields width, height)",
    )


def test_frames_in_flight_each_take_their_own_calibration():
    """Imported images of different sizes, each frame with its camera_info, three frames in flight: each image was
    checked against the newest frame's camera_info (3 of 10 MarsScapes test panoramas refused ``bad_input: image
    is 816x133 but stereo/left/camera_info says 593x145``), and would have been rectified with it."""
    a = FrameAssembler(FramePolicy(stereo=False, wait_for_pose=False, wait_for_mount=False, require_pose=False))
    sizes = [(6, 8), (4, 10), (8, 6)]  # (height, width) of frames 0, 1, 2
    items = []
    for seq, (h, w) in enumerate(sizes):  # as a replay with a window of 3 sends them: calibration first
        cam = PinholeCamera(w, h, 10.0, 10.0, w / 2, h / 2)
        items.append((T.LEFT_CAMERA_INFO, camera_info_for(cam, stamp_ns=seq * S, frame_id="left_camera"), seq))
    for seq, shape in enumerate(sizes):
        items.append((T.LEFT_IMAGE, _img(seq * S, seq + 1, shape), seq))
    out = _feed(a, items)
    assert [type(o).__name__ for o in out] == ["Assembled"] * 3
    assert [(o.frame.left.shape[:2], o.frame.camera.width, o.frame.camera.height) for o in out] == [
        ((h, w), w, h) for h, w in sizes
    ]
    own = camera_info_for(PinholeCamera(8, 6, 10.0, 10.0, 4.0, 3.0), stamp_ns=10 * S, frame_id="left_camera")
    (refusal,) = _feed(a, [(T.LEFT_CAMERA_INFO, own, 10), (T.LEFT_IMAGE, _img(10 * S, 1, (4, 10)), 10)])
    assert refusal.reason == MISMATCHED and "image is 10x4 but stereo/left/camera_info says 8x6" in refusal.detail
    later = [(T.LEFT_IMAGE, _img(11 * S, 1, (6, 8)), 11), (T.LEFT_CAMERA_INFO, own, 11)]  # its own comes after it
    assert [type(o).__name__ for o in _feed(a, later)] == ["Assembled"]


def test_bad_calibration_is_refused_on_arrival_naming_the_field():
    a = FrameAssembler(FramePolicy())
    info = _info("right")
    info.k[1] = 2.0
    with pytest.raises(DecodeError, match="stereo/right/camera_info.*skew"):
        a.add(T.RIGHT_CAMERA_INFO, "sensor_msgs/msg/CameraInfo", info)
    assert T.RIGHT_CAMERA_INFO not in a.infos
    odom = odometry_msg(_pose(1.0), stamp_ns=0)
    odom.pose.pose.orientation.w = 0.0
    with pytest.raises(ValueError, match="odom: pose.pose orientation is not a rotation"):
        a.add(T.ODOM, "nav_msgs/msg/Odometry", odom)
    assert a.poses.source is None


def test_training_and_serving_assemble_the_same_frames_of_the_bundled_traverse():
    stats = FrameStats()
    training = list(read_stereo_frames(BEACH, stats=stats))
    node = FeaturesNode()
    serving = [
        a.frame for envs in recording_envelopes(BEACH) for e in envs if e.topic in node.inputs for a in node.assemble(e)
    ]
    assert len(training) == len(serving) == 64 and stats.unpaired == node.unpaired == 0
    for t, s in zip(training, serving, strict=True):
        assert (t.sequence, t.stamp_ns) == (s.sequence, s.stamp_ns)
        np.testing.assert_array_equal(t.left, s.left)
        np.testing.assert_array_equal(t.right, s.right)
        np.testing.assert_allclose(t.camera_to_world, s.camera_to_world, rtol=0, atol=1e-12)
        assert t.camera == s.camera and t.baseline == s.baseline
    assert training[10].stamp_ns == 10 * S and training[10].baseline == pytest.approx(0.19)
    assert training[10].labels is not None and node.stats.dropped == node.stats.bad == 0


def test_a_bag_logged_after_its_stamps_gives_every_frame(tmp_path):
    # another robot's bag: each message logged when it was received, milliseconds after its stamp
    path = tmp_path / "late.mcap"
    with RecordingWriter(path) as w:
        w.write(T.TF_STATIC, _calibration()[0][1], log_time_ns=0)
        for k in range(3):
            stamp, ms = (k + 1) * S, 1_000_000
            w.write(T.topic(T.LEFT_CAMERA_INFO), _info("left", stamp), log_time_ns=stamp + 1 * ms)
            w.write(T.topic(T.RIGHT_CAMERA_INFO), _info("right", stamp), log_time_ns=stamp + 1 * ms)
            w.write(T.topic(T.LEFT_IMAGE), _img(stamp, 10 + k), log_time_ns=stamp + 5 * ms)
            w.write(T.topic(T.RIGHT_IMAGE), _img(stamp, 20 + k), log_time_ns=stamp + 7 * ms)
            w.write(T.topic(T.ODOM), odometry_msg(_pose(k), stamp_ns=stamp), log_time_ns=stamp + 9 * ms)
    stats = FrameStats()
    frames = list(read_stereo_frames(path, stats=stats))
    assert [(f.sequence, f.stamp_ns, int(f.left[0, 0, 0]), int(f.right[0, 0, 0])) for f in frames] == [
        (0, S, 10, 20),
        (1, 2 * S, 11, 21),
        (2, 3 * S, 12, 22),
    ]
    assert frames[2].camera_to_world[0, 3] == 2.0 and frames[2].camera_to_world[2, 3] == 0.5
    assert (stats.unpaired, stats.without_pose) == (0, 0)


# ------------------------------------------------------------------------------------------------ poses


def _stereo(stamp: int, seq: int):
    return [(T.LEFT_IMAGE, _img(stamp, 1), seq), (T.RIGHT_IMAGE, _img(stamp, 1), seq)]


def test_pose_from_tf_when_there_is_no_odometry():
    a = FrameAssembler(FramePolicy())
    tf = [
        (
            T.TF,
            tf_message(
                [transform_stamped(_pose(float(t)), stamp_ns=t * S, frame_id="odom", child_frame_id="base_link")]
            ),
            0,
        )
        for t in (0, 1)
    ]
    (got,) = _feed(a, [*_calibration(), *_stereo(S // 4, 0), *tf])
    np.testing.assert_allclose(got.frame.camera_to_world, _pose(0.25) @ MOUNT, atol=1e-12)
    assert a.poses.source == T.TF and a.stats.without_pose == 0


def test_odometry_wins_over_tf_for_the_same_transform():
    a = FrameAssembler(FramePolicy())
    odom = [(T.ODOM, odometry_msg(_pose(float(t)), stamp_ns=t * S), 0) for t in (0, 1)]
    tf = (T.TF, tf_message([transform_stamped(_pose(9.0), stamp_ns=S, frame_id="odom", child_frame_id="base_link")]), 0)
    (got,) = _feed(a, [*_calibration(), *odom, tf, *_stereo(S, 0)])
    assert got.frame.camera_to_world[0, 3] == pytest.approx(1.0)


def test_a_gap_in_the_odometry_refuses_the_frame_naming_it():
    a = FrameAssembler(FramePolicy(max_gap_ns=S // 2))
    odom = [(T.ODOM, odometry_msg(_pose(float(t)), stamp_ns=t * S), 0) for t in (0, 2)]
    (refusal,) = _feed(a, [*_calibration(), *_stereo(S, 3), *odom])
    assert (refusal.sequence, refusal.reason) == (3, NO_POSE)
    assert refusal.detail == (
        "no pose at 1000000000 ns: odom -> base_link: a 2.000 s gap around 1.000 s (interpolation limit 0.500 s)"
    )


def test_a_frame_past_the_last_pose_waits_and_is_given_up_by_expire_with_the_reason():
    a = FrameAssembler(FramePolicy(max_wait_s=2.0, max_extrapolation_ns=S // 10))
    odom = [(T.ODOM, odometry_msg(_pose(float(t)), stamp_ns=t * S), 0) for t in (0, 1)]
    assert _feed(a, [*_calibration(), *odom, *_stereo(S + S // 20, 0), *_stereo(2 * S, 1)]) == []
    left_arrived = a.lefts[0].arrived
    assert a.expire(left_arrived + 1.0) == []  # still waiting for odometry
    held, refused = a.expire(left_arrived + 5.0)
    assert held.frame.camera_to_world[0, 3] == pytest.approx(1.0)  # 50 ms past the last pose: held
    assert refused.reason == NO_POSE
    assert "1.000 s after its last transform (extrapolation limit 0.100 s)" in refused.detail
    assert FrameAssembler(FramePolicy()).expire(1e12) == []  # no limit offline


def test_features_answers_a_frame_it_refuses_with_a_frame_done_so_lockstep_moves_on():
    node = FeaturesNode(policy=FramePolicy(max_gap_ns=S // 2, max_wait_s=1.0))
    odom = [(T.ODOM, odometry_msg(_pose(float(t)), stamp_ns=t * S), 0) for t in (0, 2)]
    items = [*_calibration(), *_stereo(S, 3), *odom]
    envs = [Envelope(t, codec.typename_of(m), seq, 12.5, msg=m) for t, m, seq in items]
    published = collect(node, envs)
    (done,) = [e for e in published if e.topic == T.DONE]
    msg = done.decode()
    assert (done.sequence, msg.sequence, msg.stage, msg.ok, msg.source_publish_time) == (3, 3, "features", False, 12.5)
    assert msg.message.startswith("no_pose: no pose at 1000000000 ns: odom -> base_link: a 2.000 s gap")
    assert node.stats.dropped == 1
    # a frame that waits for what never comes is ended by the idle turn once it has waited max_wait_s
    collect(node, [Envelope(t, codec.typename_of(m), 4, 0.0, msg=m) for t, m, _ in _stereo(3 * S, 4)])
    node.frames.lefts[0].arrived -= 2.0
    (late,) = node.idle()
    assert late.decode().message.startswith("no_pose: no pose at 3000000000 ns: odom -> base_link: 1.000 s after")


def test_a_left_image_with_another_frames_stamp_is_refused_but_a_re_sent_or_looped_one_is_not():
    from services.io.frames import DUPLICATE_STAMP

    a = FrameAssembler(FramePolicy(wait_for_pose=False))
    out = _feed(a, [*_calibration(), *_stereo(S, 0), *_stereo(S, 1)])  # a camera that stamps every image alike
    assert [type(o).__name__ for o in out] == ["Assembled", "Refusal"]
    assert (out[1].sequence, out[1].reason, out[1].detail) == (
        1,
        DUPLICATE_STAMP,
        "left image stamped 1000000000 ns, as frame 0 is",
    )
    resent = _feed(a, _stereo(S, 0))  # frame 0 re-sent (lockstep): not refused (the stage drops it as seen)
    assert [(type(o).__name__, o.frame.sequence) for o in resent] == [("Assembled", 0)]
    assert not any(isinstance(o, Refusal) for o in _feed(a, _stereo(2 * S, 2)))
    looped = _feed(a, _stereo(S, 3))  # time back at a later sequence: a new pass of a looped replay
    assert [o.frame.sequence for o in looped] == [3]


# ------------------------------------------------------------------------------------------------ rectification

F, CX, CY = 640.0, 319.5, 239.5  # the bundled traverse's rectified camera (baseline 0.19 m)
P_L = np.array([[F, 0, CX, 0], [0, F, CY, 0], [0, 0, 1, 0]])
P_R = P_L + np.array([[0, 0, 0, -F * 0.19], [0, 0, 0, 0], [0, 0, 0, 0]])
RAW = {  # side -> raw camera (distortion), rotation into the rectified frame
    "left": (
        PinholeCamera(640, 480, 600.0, 603.0, 322.0, 236.0, (-0.28, 0.07, 0.001, -0.0005, 0.0)),
        cv2.Rodrigues(np.array([0.012, -0.02, 0.004]))[0],
    ),
    "right": (
        PinholeCamera(640, 480, 605.0, 604.0, 317.0, 242.0, (0.4, 0.05, -0.0008, 0.0006, 0.0, 0.7, 0.1, 0.0)),
        cv2.Rodrigues(np.array([-0.01, 0.015, -0.006]))[0],
    ),
}


def _distorted(
    rectified: np.ndarray,
    camera: PinholeCamera,
    rotation: np.ndarray,
    p: np.ndarray,
    interpolation: int = cv2.INTER_LINEAR,
) -> np.ndarray:
    """The raw image a camera (K, D, R, P) takes of a rectified one, by OpenCV: each raw pixel's rectified place is
    cv2.undistortPoints(pixel, K, D, R=R, P=P); the rectified image is remapped there."""
    v, u = np.mgrid[0:480, 0:640].astype(np.float64)
    pixels = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-9)
    rect = cv2.undistortPoints(pixels, camera.K, camera.D, R=rotation, P=p, criteria=criteria).reshape(480, 640, 2)
    return cv2.remap(
        rectified,
        rect[..., 0].astype(np.float32),
        rect[..., 1].astype(np.float32),
        interpolation,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=255 if rectified.ndim == 2 else 0,
    )


def _raw_info(side: str, p: np.ndarray, stamp: int = 0):
    camera, rotation = RAW[side]
    return camera_info_for(camera, stamp_ns=stamp, frame_id=f"{side}_camera_optical_frame", P=p, R=rotation)


@pytest.fixture(scope="module")
def beach_frame():
    return next(iter(read_stereo_frames(BEACH)))


def _assemble_raw(original, infos):
    """The frame assembled from the raw images of ``original`` and the raw camera_infos ``infos``; the mount puts
    the raw left camera where the rectified one is composed with R (so that the rectified pose is the original)."""
    rot4 = np.eye(4)
    rot4[:3, :3] = RAW["left"][1]
    mount = transform_stamped(
        original.camera_to_world @ rot4, stamp_ns=0, frame_id="base_link", child_frame_id="left_camera_optical_frame"
    )
    raw_l = _distorted(original.left, *RAW["left"], P_L)
    raw_r = _distorted(original.right, *RAW["right"], P_R)
    raw_labels = _distorted(original.labels, *RAW["left"], P_L, cv2.INTER_NEAREST)
    a = FrameAssembler(FramePolicy(wait_for_pose=False, wait_for_labels=True))
    items = [
        (T.TF_STATIC, tf_message([mount]), 0),
        *[(t, info, 0) for t, info in infos],
        (T.LEFT_IMAGE, image_msg(raw_l, stamp_ns=S, frame_id="l"), 0),
        (T.RIGHT_IMAGE, image_msg(raw_r, stamp_ns=S, frame_id="r"), 0),
        (T.LEFT_LABELS, image_msg(raw_labels, stamp_ns=S, frame_id="l"), 0),
    ]
    return _feed(a, items), raw_l


def test_a_distorted_rotated_pair_is_rectified_as_stereo_image_proc_does(beach_frame):
    original = beach_frame
    infos = [(T.LEFT_CAMERA_INFO, _raw_info("left", P_L)), (T.RIGHT_CAMERA_INFO, _raw_info("right", P_R))]
    (got,), raw_l = _assemble_raw(original, infos)
    frame = got.frame
    assert isinstance(got, Assembled) and got.camera_info is infos[0][1]
    assert frame.camera == PinholeCamera(640, 480, F, F, CX, CY) and frame.baseline == pytest.approx(0.19)
    np.testing.assert_allclose(frame.camera_to_world, original.camera_to_world, atol=1e-9)
    assert np.abs(raw_l.astype(int) - original.left).mean() > 20  # the raw image is far from the rectified one
    config = FeatureConfig()
    d0 = compute_disparity(original.left, original.right, config=config.stereo)
    d1 = compute_disparity(frame.left, frame.right, config=config.stereo)
    interior = np.zeros_like(d0, bool)
    interior[40:-40, 140:-40] = True  # the rectified views see past the raw images' borders near the edges
    both = interior & np.isfinite(d0) & np.isfinite(d1)
    diff = np.abs(d1[both] - d0[both])
    assert both.sum() > 0.5 * interior.sum()
    assert np.median(diff) < 0.5 and (diff <= 1.0).mean() > 0.90  # measured: median 0.08 px, 98.5 % within 1 px
    # labels (raw pixels) come back nearest-neighbour, class ids only
    inner = frame.labels[40:-40, 40:-40]
    assert set(np.unique(frame.labels)) <= set(np.unique(original.labels)) | {255}
    assert (inner == original.labels[40:-40, 40:-40]).mean() > 0.97
    # the ground cells land where they are in the world (measured: IoU 0.83 over every cell, 0.87 over those of 20
    # pixels or more, 95 % of the pixels in a patch of both frames in the same cell)
    f0, f1 = extract_features(original, config), extract_features(frame, config)
    for fewest, iou in ((0, 0.8), (20, 0.85)):
        cells0 = {tuple(c) for c, n in zip(f0.grid.cells, f0.grid.counts, strict=True) if n >= fewest}
        cells1 = {tuple(c) for c, n in zip(f1.grid.cells, f1.grid.counts, strict=True) if n >= fewest}
        assert len(cells0 & cells1) / len(cells0 | cells1) > iou
    ids0, ids1 = f0.grid.ids, f1.grid.ids
    in_both = (ids0 >= 0) & (ids1 >= 0)
    same = (f0.grid.cells[ids0[in_both]] == f1.grid.cells[ids1[in_both]]).all(axis=1)
    assert same.mean() > 0.9


def test_an_already_rectified_calibration_passes_through_untouched(beach_frame, monkeypatch):
    original = beach_frame

    def no_remap(*args, **kwargs):
        raise AssertionError("cv2.remap called on an already rectified frame")

    monkeypatch.setattr(cv2, "remap", no_remap)
    infos = [
        (T.LEFT_CAMERA_INFO, camera_info_for(original.camera, stamp_ns=0, frame_id="left_camera_optical_frame", P=P_L)),
        (T.RIGHT_CAMERA_INFO, camera_info_for(original.camera, stamp_ns=0, frame_id="r", P=P_R)),
    ]
    a = FrameAssembler(FramePolicy(wait_for_pose=False, wait_for_mount=False, require_pose=False))
    left = image_msg(original.left, stamp_ns=S, frame_id="l")
    (got,) = _feed(
        a,
        [
            *[(t, i, 0) for t, i in infos],
            (T.LEFT_IMAGE, left, 0),
            (T.RIGHT_IMAGE, image_msg(original.right, stamp_ns=S, frame_id="r"), 0),
        ],
    )
    np.testing.assert_array_equal(got.frame.left, original.left)
    np.testing.assert_array_equal(got.frame.right, original.right)
    assert got.frame.camera == original.camera and got.frame.baseline == original.baseline
    np.testing.assert_array_equal(got.frame.camera_to_world, np.eye(4))


def test_image_rect_topics_are_not_remapped_again_and_image_raw_is_preferred(beach_frame):
    original = beach_frame
    infos = [(T.LEFT_CAMERA_INFO, _raw_info("left", P_L)), (T.RIGHT_CAMERA_INFO, _raw_info("right", P_R))]
    a = FrameAssembler(FramePolicy(wait_for_pose=False, wait_for_mount=False, require_pose=False))
    items = [
        *[(t, i, 0) for t, i in infos],
        (T.LEFT_IMAGE_RECT_COLOR, image_msg(original.left, stamp_ns=S, frame_id="l"), 0),
        (T.RIGHT_IMAGE_RECT_COLOR, image_msg(original.right, stamp_ns=S, frame_id="r"), 0),
    ]
    (got,) = _feed(a, items)
    np.testing.assert_array_equal(got.frame.left, original.left)  # already rectified: as it came
    assert got.frame.camera == PinholeCamera(640, 480, F, F, CX, CY)  # ... but the camera is the rectified one
    np.testing.assert_allclose(got.frame.camera_to_world[:3, :3], RAW["left"][1].T, atol=1e-12)
    # image_raw beside image_rect: one left image per frame, the raw one
    raw = _distorted(original.left, *RAW["left"], P_L)
    items = [
        (T.LEFT_IMAGE_RECT_COLOR, image_msg(original.left, stamp_ns=2 * S, frame_id="l"), 1),
        (T.LEFT_IMAGE, image_msg(raw, stamp_ns=2 * S, frame_id="l"), 1),
        (T.LEFT_IMAGE_RECT_COLOR, image_msg(original.left, stamp_ns=3 * S, frame_id="l"), 2),
        (T.RIGHT_IMAGE_RECT_COLOR, image_msg(original.right, stamp_ns=2 * S, frame_id="r"), 1),
    ]
    (got,) = _feed(a, items)
    assert got.frame.sequence == 1 and not np.array_equal(got.frame.left, original.left)
    # the preference is per frame: frame 2's left came on image_rect only, and waits for its right image
    assert a.pending == 1 and a.lefts[0].sequence == 2
    plan = input_plan(
        {
            T.topic(t): T.TOPIC_TYPES[t]
            for t in (
                T.LEFT_IMAGE_RECT,
                T.LEFT_IMAGE_RECT_COLOR_COMPRESSED,
                T.LEFT_IMAGE,
                T.RIGHT_IMAGE_RECT_COMPRESSED,
                T.RIGHT_IMAGE_RECT,
            )
        }
    )
    assert sorted(plan.inputs.values()) == [T.LEFT_IMAGE, T.RIGHT_IMAGE_RECT]
    plan = input_plan({T.topic(t): T.TOPIC_TYPES[t] for t in (T.LEFT_IMAGE_RECT, T.LEFT_IMAGE_RECT_COLOR_COMPRESSED)})
    assert list(plan.inputs.values()) == [T.LEFT_IMAGE_RECT_COLOR_COMPRESSED]


def _unrectifiable(infos) -> Refusal:
    a = FrameAssembler(FramePolicy(wait_for_pose=False, wait_for_mount=False, require_pose=False))
    (refusal,) = _feed(
        a,
        [
            *[(t, i, 0) for t, i in infos],
            (T.LEFT_IMAGE, _img(S, 1, (480, 640)), 7),
            (T.RIGHT_IMAGE, _img(S, 1, (480, 640)), 7),
        ],
    )
    assert isinstance(refusal, Refusal) and (refusal.sequence, refusal.reason) == (7, UNRECTIFIABLE)
    assert a.pending == 0 and not a.rights
    return refusal


def test_a_calibration_that_cannot_rectify_ends_its_frame_naming_why():
    left, right = _raw_info("left", P_L), _raw_info("right", P_R)
    weird = _raw_info("left", P_L)
    weird.distortion_model = "kannala_brandt_v9"
    assert _unrectifiable([(T.LEFT_CAMERA_INFO, weird), (T.RIGHT_CAMERA_INFO, right)]).detail == (
        "stereo/left/camera_info: unknown distortion model 'kannala_brandt_v9' (known: plumb_bob, "
        "rational_polynomial, equidistant)"
    )
    scaled = _raw_info("right", P_R)
    scaled.r = scaled.r * 1.1
    assert _unrectifiable([(T.LEFT_CAMERA_INFO, left), (T.RIGHT_CAMERA_INFO, scaled)]).detail.startswith(
        "stereo/right/camera_info: R is not a rotation"
    )
    singular = _raw_info("left", np.zeros((3, 4)))
    assert (
        "stereo/left/camera_info: P[:3, :3] is no camera matrix"
        in _unrectifiable([(T.LEFT_CAMERA_INFO, singular), (T.RIGHT_CAMERA_INFO, right)]).detail
    )
    assert (
        "stereo/right/camera_info: P has no baseline"
        in _unrectifiable([(T.LEFT_CAMERA_INFO, left), (T.RIGHT_CAMERA_INFO, _raw_info("right", P_L))]).detail
    )
    away = P_L.copy()
    away[0, 2] = 3000.0
    assert (
        "leave most of the image out"
        in _unrectifiable([(T.LEFT_CAMERA_INFO, _raw_info("left", away)), (T.RIGHT_CAMERA_INFO, right)]).detail
    )
    # the features stage ends such a frame with the reason, so lockstep moves on
    node = FeaturesNode(policy=FramePolicy(wait_for_pose=False, wait_for_mount=False, require_pose=False))
    items = [
        (T.LEFT_CAMERA_INFO, weird, 3),
        (T.RIGHT_CAMERA_INFO, right, 3),
        (T.LEFT_IMAGE, _img(S, 1, (480, 640)), 3),
        (T.RIGHT_IMAGE, _img(S, 1, (480, 640)), 3),
    ]
    published = collect(node, [Envelope(t, codec.typename_of(m), seq, 0.0, msg=m) for t, m, seq in items])
    (done,) = [e.decode() for e in published if e.topic == T.DONE]
    assert not done.ok and done.message.startswith("unrectifiable: stereo/left/camera_info: unknown distortion")


def test_a_looped_replays_last_right_images_do_not_refuse_the_next_pass_near_its_end():
    """The previous pass's rights at 55-63 s still wait (their lefts were dropped by a live queue); the next pass's
    lefts at 53-57 s pair with their own rights, not refused because "a later right came" (one of the pass before)."""
    a = FrameAssembler(FramePolicy(tolerance_ns=3, wait_for_pose=False, max_pending=32))
    stale = [(T.RIGHT_IMAGE, _img(t * S, 9), t) for t in range(55, 64)]
    next_pass = [
        item
        for t in range(0, 58)
        for item in ((T.LEFT_IMAGE, _img(t * S, 1), 64 + t), (T.RIGHT_IMAGE, _img(t * S + 1, 2), 64 + t))
    ]
    out = _feed(a, [*_calibration(), (T.LEFT_IMAGE, _img(50 * S, 1), 50), *stale[:1], *next_pass])
    frames = [o for o in out if isinstance(o, Assembled)]
    refusals = [o for o in out if isinstance(o, Refusal)]
    assert [f.frame.sequence for f in frames] == list(range(64, 64 + 58))
    assert all(f.frame.right[0, 0, 0] == 2 for f in frames)  # each with its own pass's right image
    assert [(r.sequence, r.reason) for r in refusals] == [(50, UNPAIRED)]  # the old pass's left: its right at 55 s


def test_the_previous_pass_last_frame_pairs_with_its_right_image_delivered_after_the_next_pass_began():
    """zenoh orders per key: the next pass's first left (0 s) may come before the previous pass's last right (63 s);
    the right is of the previous pass's epoch and pairs with its own left."""
    a = FrameAssembler(FramePolicy(tolerance_ns=3, wait_for_pose=False))
    out = _feed(
        a,
        [
            *_calibration(),
            (T.LEFT_IMAGE, _img(62 * S, 1), 62),
            (T.RIGHT_IMAGE, _img(62 * S, 2), 62),
            (T.LEFT_IMAGE, _img(63 * S, 3), 63),
            (T.LEFT_IMAGE, _img(0, 5), 64),  # the next pass
            (T.RIGHT_IMAGE, _img(63 * S, 4), 63),  # the previous pass's last right, late
            (T.RIGHT_IMAGE, _img(0, 6), 64),
        ],
    )
    assert [(o.frame.sequence, int(o.frame.right[0, 0, 0])) for o in out] == [(62, 2), (63, 4), (64, 6)]
