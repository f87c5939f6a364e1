"""Tests of schemas.topics: the pipeline's topic names, namespacing and each topic's message type."""

from __future__ import annotations

import pytest

from pipeline import classes
from schemas import codec, topics
from schemas.errors import SchemaError, UnknownTopicError
from schemas.topics import TOPIC_TYPES, relative, topic, topic_type, topic_types

# every topic of the pipeline, as ARCHITECTURE.md and docs/usage.md name them
PIPELINE_TOPICS = {
    "rover/stereo/left/image_raw": "sensor_msgs/msg/Image",
    "rover/stereo/right/image_raw": "sensor_msgs/msg/Image",
    "rover/stereo/left/camera_info": "sensor_msgs/msg/CameraInfo",
    "rover/stereo/right/camera_info": "sensor_msgs/msg/CameraInfo",
    "rover/odom": "nav_msgs/msg/Odometry",
    "rover/stereo/left/labels": "sensor_msgs/msg/Image",
    "rover/stereo/disparity": "stereo_msgs/msg/DisparityImage",
    "rover/stereo/points2": "sensor_msgs/msg/PointCloud2",
    "rover/terrain/features": "terrain_msgs/msg/PatchFeatures",
    "rover/terrain/class/color": "terrain_msgs/msg/PatchClasses",
    "rover/terrain/class/texture": "terrain_msgs/msg/PatchClasses",
    "rover/terrain/class/range": "terrain_msgs/msg/PatchClasses",
    "rover/terrain/fused/bayes": "terrain_msgs/msg/PatchClasses",
    "rover/terrain/fused/meta": "terrain_msgs/msg/PatchClasses",
    "rover/terrain/fused/data": "terrain_msgs/msg/PatchClasses",
    "rover/terrain/map": "grid_map_msgs/msg/GridMap",
    "rover/terrain/map/occupancy": "nav_msgs/msg/OccupancyGrid",
    "rover/terrain/done": "terrain_msgs/msg/FrameDone",
    "rover/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
    "tf_static": "tf2_msgs/msg/TFMessage",
}


def test_every_design_topic_is_there_with_its_type():
    full = topic_types()
    for name, typename in PIPELINE_TOPICS.items():
        assert full[name] == typename, name
        assert topic_type(name) == typename


def test_constants():
    assert topic(topics.LEFT_IMAGE) == "rover/stereo/left/image_raw"
    assert topic(topics.RIGHT_CAMERA_INFO) == "rover/stereo/right/camera_info"
    assert topic(topics.DONE) == "rover/terrain/done"
    assert topics.FUSED == {"bayes": "terrain/fused/bayes", "meta": "terrain/fused/meta", "data": "terrain/fused/data"}
    assert topics.CLASS == {
        "color": "terrain/class/color",
        "texture": "terrain/class/texture",
        "range": "terrain/class/range",
        "block": "terrain/class/block",
    }
    assert topics.CLASS_IMAGE == {"color": "terrain/class/color/image", "texture": "terrain/class/texture/image"}
    assert TOPIC_TYPES[topics.CLASS_IMAGE["color"]] == "terrain_msgs/msg/ClassImage"
    assert topics.CLASS_POSTERIORS["texture"] == "terrain/class/texture/posteriors"
    assert TOPIC_TYPES[topics.CLASS_POSTERIORS["texture"]] == "terrain_msgs/msg/ClassImage"
    assert TOPIC_TYPES[topics.MAP_CELLS] == "terrain_msgs/msg/MapCells"
    assert TOPIC_TYPES[topics.LEFT_IMAGE_COMPRESSED] == "sensor_msgs/msg/CompressedImage"
    assert TOPIC_TYPES[topics.LEFT_DEPTH] == "sensor_msgs/msg/CompressedImage"
    assert len(TOPIC_TYPES) == 68  # 38 + stereo_image_proc's image_rect[_color][/compressed] per camera, the view's
    # shown frames, for Foxglove 8 class-id images, 8 overlays and the patch cloud, 2 pixel posteriors, the
    # patches-only features and the features stage's rectified left image
    assert TOPIC_TYPES[topics.PATCH_FEATURES] == TOPIC_TYPES[topics.FEATURES] == "terrain_msgs/msg/PatchFeatures"
    assert topics.FEATURES_IMAGE == "terrain/features/image_rect_color"
    assert TOPIC_TYPES[topics.FEATURES_IMAGE] == "sensor_msgs/msg/Image"
    assert TOPIC_TYPES[topics.CLASS_IDS["bayes"]] == "sensor_msgs/msg/Image"
    assert topics.CLASS_IDS["bayes"] == "terrain/fused/bayes/ids"
    assert topics.CLASS_OVERLAY["learned"] == "terrain/class/learned/overlay/compressed"
    assert TOPIC_TYPES[topics.CLASS_OVERLAY["color"]] == "sensor_msgs/msg/CompressedImage"
    assert TOPIC_TYPES[topics.PATCH_CLOUD] == "sensor_msgs/msg/PointCloud2"
    assert TOPIC_TYPES[topics.LEFT_IMAGE_RECT_COLOR] == "sensor_msgs/msg/Image"
    assert TOPIC_TYPES[topics.RIGHT_IMAGE_RECT_COMPRESSED] == "sensor_msgs/msg/CompressedImage"
    assert TOPIC_TYPES[topics.LEARN_MODEL] == "terrain_msgs/msg/ModelVersion"
    assert TOPIC_TYPES[topics.CLASS_LEARNED] == "terrain_msgs/msg/PatchClasses"
    assert TOPIC_TYPES[topics.WHEEL_IMU["rear_left"]] == "sensor_msgs/msg/Imu"
    assert topic(topics.WHEEL_STATE["front_right"]) == "rover/wheels/front_right/state"
    assert topics.ACCEPTED_TYPES[topics.LEFT_LABELS] == ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
    for name, typename in TOPIC_TYPES.items():
        assert topics.ACCEPTED_TYPES[name][0] == typename


def test_modalities_and_fusion_methods_are_pipelines():
    assert topics.MODALITIES == classes.STREAM_MODALITIES
    assert topics.FUSION_METHODS == classes.FUSION_METHODS
    assert topics.MAP_STREAMS == classes.MAP_STREAMS
    assert tuple(topics.CLASS) == classes.STREAM_MODALITIES and tuple(topics.FUSED) == classes.FUSION_METHODS
    assert topics.map_stream_topic("bayes") == "terrain/fused/bayes"
    assert topics.map_stream_topic("block") == "terrain/class/block"
    with pytest.raises(ValueError, match="map stream"):
        topics.map_stream_topic("color")


def test_every_topic_type_is_a_project_message_type():
    known = set(codec.all_typenames())
    for name, typename in TOPIC_TYPES.items():
        assert typename in known, name
        assert not name.startswith("/") and not name.endswith("/")


def test_namespacing():
    assert topic(topics.LEFT_IMAGE, namespace="") == "stereo/left/image_raw"
    assert topic(topics.ODOM, namespace="fleet/rover2") == "fleet/rover2/odom"
    assert topic(topics.TF_STATIC) == "tf_static"
    assert topic(topics.TF_STATIC, namespace="rover2") == "tf_static"
    assert topic(topics.TF) == "tf"
    assert topic_types("")["terrain/map"] == "grid_map_msgs/msg/GridMap"
    assert set(topic_types("r2")) == {topic(name, "r2") for name in TOPIC_TYPES}


@pytest.mark.parametrize("bad", ["/stereo/left", "stereo//left", "stereo/left/", "terrain/*", "a b", "$x", ""])
def test_invalid_names_are_refused(bad):
    with pytest.raises(ValueError):
        topic(bad)
    if bad:
        with pytest.raises(ValueError, match="namespace"):
            topic(topics.ODOM, namespace=bad)


def test_relative_and_topic_type():
    assert relative("rover/stereo/left/image_raw") == "stereo/left/image_raw"
    assert relative("rover/stereo/left/image_raw/compressed") == "stereo/left/image_raw/compressed"
    assert relative("fleet/rover2/terrain/map/occupancy") == "terrain/map/occupancy"
    assert relative("rover/terrain/map") == "terrain/map"
    assert relative("odom") == "odom"
    assert relative("tf_static") == "tf_static"
    assert relative("rover/odom", namespace="rover") == "odom"
    assert relative("stereo/disparity", namespace="") == "stereo/disparity"
    assert topic_type("rover2/terrain/class/texture/image") == "terrain_msgs/msg/ClassImage"
    assert topic_type("stereo/points2") == "sensor_msgs/msg/PointCloud2"
    for name in TOPIC_TYPES:
        assert relative(topic(name, "x/y")) == name
        assert relative(topic(name)) == name


@pytest.mark.parametrize(
    ("full", "namespace"),
    [("rover/nope", None), ("rover/odom", "other"), ("rover/tf_static", "rover"), ("rover/terrain", None)],
)
def test_unknown_topics(full, namespace):
    with pytest.raises(UnknownTopicError, match=full) as info:
        topic_type(full, namespace)
    assert isinstance(info.value, SchemaError) and isinstance(info.value, KeyError)
    assert info.value.topic == full
