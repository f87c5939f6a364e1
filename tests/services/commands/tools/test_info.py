"""``terrain info``: topics, rates and span of a recording, and what the pipeline can do with it."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1

from pipeline.sensors.camera import PinholeCamera
from schemas.codec import header, make
from schemas.images import compressed_image_msg, image_msg
from services.cli import build_parser
from services.commands.tools import info
from services.io.camera_info import camera_info_for
from services.io.recording_writer import RecordingWriter
from tests.services.io.recording_samples import DT, T0, frames, write
from tests.services.test_interop import ROS1, _ros1_image, _ros1_odometry


def parse(argv: list[str]) -> argparse.Namespace:
    return build_parser().parse_args(["info", *argv])


def run(argv: list[str], capsys) -> tuple[int, str, str]:
    args = parse(argv)
    rc = args.func(args)
    out = capsys.readouterr()
    return rc, out.out, out.err


@pytest.fixture(scope="module")
def ours(tmp_path_factory) -> Path:
    """Our standard frames: left image, right compressed image, left camera_info only, odom, tf, diagnostics."""
    return write(tmp_path_factory.mktemp("info") / "run.mcap", frames())


@pytest.fixture(scope="module")
def full(tmp_path_factory) -> Path:
    """A complete stereo recording with both camera_infos and ground-truth labels."""
    rng = np.random.default_rng(5)
    path = tmp_path_factory.mktemp("info") / "full.mcap"
    camera = PinholeCamera(width=32, height=24, fx=30.0, fy=30.0, cx=16.0, cy=12.0)
    with RecordingWriter(path) as rec:
        for i in range(5):
            t = T0 + i * DT
            img = rng.integers(0, 256, (24, 32, 3), dtype=np.uint8)
            rec.write("rover/stereo/left/image_raw", image_msg(img, stamp_ns=t, frame_id="left"))
            rec.write(
                "rover/stereo/right/image_raw/compressed",
                compressed_image_msg(img, fmt="png", stamp_ns=t, frame_id="right"),
            )
            for side in ("left", "right"):
                rec.write(
                    f"rover/stereo/{side}/camera_info",
                    camera_info_for(camera, stamp_ns=t, frame_id=side),
                )
            rec.write("rover/stereo/left/labels", image_msg(np.zeros((24, 32), np.uint8), stamp_ns=t, frame_id="left"))
            rec.write("rover/odom", make("nav_msgs/msg/Odometry", header=header(t, "odom")))
    return path


@pytest.fixture(scope="module")
def ros1_bag(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("info") / "theirs.bag"
    rng = np.random.default_rng(2)
    with Writer1(path) as bag:
        cam = bag.add_connection("/camera/left/image_raw", "sensor_msgs/msg/Image", typestore=ROS1)
        odo = bag.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=ROS1)
        for i in range(6):
            img, t = _ros1_image(i, rng)
            bag.write(cam, t, ROS1.serialize_ros1(img, "sensor_msgs/msg/Image"))
            bag.write(odo, t + 500, ROS1.serialize_ros1(_ros1_odometry(i, t + 500), "nav_msgs/msg/Odometry"))
    return path


def test_text_report_of_our_recording(ours, capsys):
    rc, out, err = run([str(ours)], capsys)
    assert rc == 0 and err == ""
    assert "mcap" in out and "60 messages" in out and "0.600 s" in out
    line = next(x for x in out.splitlines() if x.startswith("rover/stereo/left/image_raw "))
    assert "sensor_msgs/msg/Image" in line and " 10 " in line and "15.00" in line
    assert "training segment: start_ns=" in out
    assert "pipeline: mono (left camera only)" in out  # right camera_info missing
    assert "no right camera_info: the features stage waits for it and refuses every frame (incomplete)" in out
    # ... as the stage's own frame assembly says, frame by frame: no claim it does not check
    refused = [x for x in out.splitlines() if x.startswith("  frame ")]
    assert len(refused) == 6 and all("refused: incomplete: no stereo/right/camera_info" in x for x in refused)
    assert "0 of 6 frames assembled (6 incomplete refused)" in out and "full pipeline" not in out
    assert "pose: odometry on rover/odom, interpolated at each image stamp (tf not read: odometry wins)" in out
    assert "no tf_static: the features service waits for the camera mount and refuses every frame" in out
    assert "ignored: rover/diagnostics, tf" in out


def test_json_report_of_a_full_recording(full, capsys):
    rc, out, _ = run([str(full), "--json"], capsys)
    assert rc == 0
    doc = json.loads(out)
    assert doc["format"] == "mcap" and doc["message_count"] == 30 and doc["file_size"] == full.stat().st_size
    caps = doc["capabilities"]
    assert caps["mode"] == "full" and caps["map"] and caps["evaluation"]
    assert caps["roles"]["right_image"] == "rover/stereo/right/image_raw/compressed"
    assert doc["remap_hints"] == {} and doc["truncation"] is None
    left = next(t for t in doc["topics"] if t["topic"] == "rover/stereo/left/image_raw")
    assert left["count"] == 5 and left["rate_hz"] == pytest.approx(15.0, rel=1e-6)
    assert left["first_ns"] == T0 and left["last_ns"] == T0 + 4 * DT
    assert doc["duration_s"] == pytest.approx(4 * DT / 1e9)


def test_ros1_bag_with_hints_then_remapped(ros1_bag, capsys):
    rc, out, _ = run([str(ros1_bag)], capsys)
    assert rc == 0
    assert "ros1" in out and "12 messages" in out
    assert "pipeline: nothing to classify" in out
    assert "--remap /camera/left/image_raw=rover/stereo/left/image_raw" in out
    assert "--remap /odom=rover/odom" in out
    assert "remapping hints (then: mono (left camera only), map)" in out
    # the frames, read with those hints: a left camera alone, which [features] (stereo by default) cannot pair
    assert "frames (the first 6 through the features stage's frame assembly: stereo pairs within 5 ms" in out
    assert "with the remapping hints above" in out
    assert "    [features]\n    mono = true" in out
    rc, out, _ = run(
        [
            str(ros1_bag),
            "--json",
            "--remap",
            "/camera/left/image_raw=rover/stereo/left/image_raw",
            "--remap",
            "odom=rover/odom",
        ],
        capsys,
    )
    doc = json.loads(out)
    assert doc["capabilities"]["mode"] == "mono" and doc["capabilities"]["map"] and doc["remap_hints"] == {}
    assert {t["source"] for t in doc["topics"]} == {"/camera/left/image_raw", "/odom"}


def test_time_range(ours, capsys):
    rc, out, _ = run([str(ours), "--json", "--start", "0.1", "--end", "0.3"], capsys)
    doc = json.loads(out)
    # frames 2, 3 and 4 start at 0.133, 0.2 and 0.267 s
    assert rc == 0 and doc["message_count"] == 18 and doc["start_ns"] == T0 + 2 * DT


def test_truncated_file_is_reported_not_an_error(tmp_path, ours, capsys):
    data = ours.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 3])
    rc, out, _ = run([str(cut)], capsys)
    assert rc == 0 and "TRUNCATED at byte" in out


@pytest.mark.parametrize("content", [b"", b"hello world, not a recording"])
def test_unreadable_file_one_line_error(tmp_path, content, capsys):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(content)
    rc, out, err = run([str(bad)], capsys)
    assert rc == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith("terrain info: error: ") and "bad.mcap" in err
    assert "Traceback" not in err


def test_bad_remap_is_a_one_line_error(ours, capsys):
    rc, _, err = run([str(ours), "--remap", "nonsense"], capsys)
    assert rc == 2 and "expected FROM=TO" in err and err.count("\n") == 1


def test_remap_hints_for_a_typical_ros_stereo_driver():
    types = {
        "stereo/left/image_raw": "sensor_msgs/msg/Image",
        "stereo/left/image_rect_color": "sensor_msgs/msg/Image",
        "stereo/right/image_raw": "sensor_msgs/msg/Image",
        "stereo/left/camera_info": "sensor_msgs/msg/CameraInfo",
        "stereo/right/camera_info": "sensor_msgs/msg/CameraInfo",
        "camera/depth/image": "sensor_msgs/msg/Image",
        "semantic/left/labels": "sensor_msgs/msg/Image",
        "wheel_odom": "nav_msgs/msg/Odometry",
        "tf": "tf2_msgs/msg/TFMessage",
    }
    hints = info.remap_hints(types)
    # the camera topics are taken at the root as they are; the others are renamed beside them
    assert hints == {"semantic/left/labels": "stereo/left/labels", "wheel_odom": "odom"}
    after = info.capabilities({hints.get(t, t): ty for t, ty in types.items()})
    assert after["mode"] == "full" and after["map"] and after["evaluation"]


def test_hints_for_a_lone_compressed_camera_and_another_namespace():
    types = {"front_cam/image_raw/compressed": "sensor_msgs/msg/CompressedImage"}
    assert info.remap_hints(types, namespace="rover2") == {
        "front_cam/image_raw/compressed": "rover2/stereo/left/image_raw/compressed"
    }
    assert (
        info.capabilities(
            {"rover2/stereo/left/image_raw/compressed": "sensor_msgs/msg/CompressedImage"}, namespace="rover2"
        )["mode"]
        == "mono"
    )


# ------------------------------------------------------------------------------------------------ info = what is used


@pytest.fixture(scope="module")
def corpus(corpus_recordings):
    """Every corpus recording (tests/services/corpus.py), built once per session (tests/services/conftest.py)."""
    from tests.services.corpus import CORPUS

    return {name: corpus_recordings(name) for name in CORPUS}


def test_info_states_what_the_features_stage_then_takes_from_another_robots_bag(corpus):
    from services.nodes.features import FeaturesNode
    from services.nodes.replay import recording_envelopes
    from services.runtime.node import run

    for name, path in corpus.items():
        hints = info.info(path, frames=0)["remap_hints"]  # another driver's names: as info suggests them
        doc = info.info(path, remap=hints)
        caps = doc["capabilities"]
        node = FeaturesNode(publish_clouds=False)
        taken = set()
        for envs in recording_envelopes(path, remap=hints):
            taken |= {e.topic for e in envs if e.topic in node.inputs}
            run(node, (e for e in envs if e.topic in node.inputs), lambda _: None)
        # the pose source and the camera pair that info names are what the stage used, and nothing else
        assert caps["pose_source"] == node.frames.poses.source, name
        roles = {
            k: v.removeprefix("rover/")
            for k, v in caps["roles"].items()  # remapped under the namespace
            if k in ("left_image", "right_image", "odometry", "tf")
        }
        assert set(roles.values()) <= taken, name
        if caps["pose_source"] == "tf":
            assert "odometry" not in caps["roles"] and any("pose: tf (odom -> base_link" in n for n in caps["notes"])
        assert caps["mode"] == ("mono" if name == "ros2_sqlite_left_only" else "full") and caps["map"], name
        # every left image made a frame, was refused or bad (counted), or waits (the idle turn would end it)
        ended = node.frames.stats.frames + node.stats.dropped + node.stats.reasons.get("bad.frame", 0)
        assert ended + node.frames.pending == 6, name
        if "tf_static" not in caps["roles"]:  # as info says: the stage waits for the mount
            assert node.frames.stats.frames == 0 and node.frames.waiting_for().startswith("tf_static")


#: What the features stage does with the first six frames of each corpus recording (the others: every frame
#: assembled): refused frames -> the stage's reason.
PREVIEW_REFUSALS = {
    # a right image lost on the way (frame 1); the odometry stops at 3.5 s: frames 4 and 5 lie past its last pose
    "ros2_mcap_odom_stops_right_lost": {1: "unpaired", 4: "no_pose", 5: "no_pose"},
    "ros2_sqlite_no_tf_static": {k: "incomplete" for k in range(6)},
    # every header stamp 0: frame 0 lies decades before the odometry, the others repeat its stamp
    "ros2_sqlite_unstamped_camera": {0: "no_pose", **{k: "duplicate_stamp" for k in range(1, 6)}},
    # no right camera, and [features] pairs stereo by default: every frame waits for the right camera_info
    "ros2_sqlite_left_only": {k: "incomplete" for k in range(6)},
}


def test_info_says_what_the_features_stage_does_with_each_of_the_first_frames(corpus):
    for name, path in corpus.items():
        preview = info.info(path)["frames"]
        assert [f["sequence"] for f in preview["frames"]] == list(range(6)), name
        refused = {f["sequence"]: f["reason"] for f in preview["frames"] if not f["assembled"]}
        assert refused == PREVIEW_REFUSALS.get(name, {}), name
    lost = {f["sequence"]: f for f in info.info(corpus["ros2_mcap_odom_stops_right_lost"])["frames"]["frames"]}
    assert "never paired with a right image within 5 ms" in lost[1]["detail"]
    assert "0.507 s after its last transform (extrapolation limit 0.100 s)" in lost[4]["detail"]
    assert lost[0]["detail"] == "640x480 stereo pair, baseline 0.190 m" and lost[0]["left"].startswith("compressed")
    text = info.format_info(info.info(corpus["ros2_sqlite_no_tf_static"]))
    assert (
        "  frame 0 at -0.020 s (compressed rgb8; jpeg compressed bgr8): refused: incomplete: no tf_static "
        "('left_camera_optical_frame') for it" in text
    )
    assert "0 of 6 frames assembled (6 incomplete refused); `terrain demo` would map none" in text


def test_a_left_only_rig_is_told_the_two_lines_it_needs(corpus):
    from services.runtime.config import FeaturesSection

    path = corpus["ros2_sqlite_rgb8_odom50"]
    left_only = {"/stereo/right/image_raw": "/unused/right"}  # the right camera out of the pipeline's sight
    doc = info.info(path, remap=left_only)
    assert doc["capabilities"]["mode"] == "mono"
    assert {f["reason"] for f in doc["frames"]["frames"]} == {"unpaired"}  # stereo [features]: nothing pairs
    assert doc["advice"][-2:] == ["    [features]", "    mono = true"]
    assert "--config pipeline.toml" in doc["advice"][0]
    mono = info.info(path, remap=left_only, features=FeaturesSection(mono=True))
    assert mono["advice"] == [] and mono["frames"]["policy"].startswith("mono (left image only)")
    assert [f["detail"] for f in mono["frames"]["frames"]] == ["640x240 left image (mono), baseline 0.000 m"] * 6
    inputs = {i["role"]: i["topic"] for i in mono["inputs"]}
    assert inputs["left image"] == "stereo/left/image_raw" and inputs["right image"] == "none (no right camera)"
    assert inputs["pose source"] == "odom (odometry)" and inputs["labels"] == "stereo/left/labels"
