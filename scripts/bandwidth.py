"""Per-topic bandwidth of the pipeline at 640x480: CDR bytes per frame and MB/s at a frame rate (default 15/s).

Runs the first ``--frames`` frames of a recording (default: the bundled beach traverse) through the in-process chain
(``services.nodes.stages.run_in_process`` with the default configuration) and measures ``Envelope.encode()`` of every
message, i.e. the zenoh payload (the attachment adds 16 bytes plus the type name). The recording carries JPEG
images; a live camera (``terrain service capture`` or a ROS 2 driver) may publish ``image_raw`` instead, so the size
of an uncompressed 640x480 rgb8 ``sensor_msgs/Image`` is added as two rows. Diagnostics (one DiagnosticArray per
service per second) are not per frame and not listed. The map grows with the part of the window observed so far:
run more frames (``--frames 64``) for its size at the end of the traverse.

    .venv/bin/python scripts/bandwidth.py [--frames 8] [--fps 15] [--recording FILE] [--markdown]
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from schemas import codec  # noqa: E402
from schemas import topics as T  # noqa: E402
from services.nodes.record import DEFAULT_TOPICS  # noqa: E402
from services.nodes.replay import recording_envelopes  # noqa: E402
from services.nodes.stages import run_in_process  # noqa: E402
from services.runtime.config import load_config  # noqa: E402

RAW = "stereo/{side}/image_raw"
LOCAL = {
    T.LEFT_IMAGE,
    T.RIGHT_IMAGE,
    T.DISPARITY,
    T.POINTS,
    T.LEFT_DEPTH,
    T.FEATURES,
    T.FEATURES_IMAGE,
    *T.CLASS_IMAGE.values(),
    *T.CLASS_POSTERIORS.values(),
}
"""Topics that stay on the host that makes them and are not recorded by default: raw images (the camera's side),
disparity, point clouds, pixel class images (labels and posteriors), the patch features (pixel → patch ids) and the
features stage's rectified left image, ground-truth depth."""


def raw_image_bytes(width: int = 640, height: int = 480) -> int:
    """CDR size of an uncompressed rgb8 ``sensor_msgs/Image`` of ``width`` x ``height``."""
    msg = codec.make(
        "sensor_msgs/msg/Image",
        header=codec.header(0, "left_camera_optical_frame"),
        height=height,
        width=width,
        encoding="rgb8",
        step=3 * width,
        data=np.zeros(3 * width * height, np.uint8),
    )
    return len(codec.encode(msg))


def measure(recording: Path, frames: int) -> tuple[dict[str, list[int]], dict[str, str], int]:
    """Per relative topic, the payload sizes per frame (summed over the frame's messages); topic → type; frames."""
    config = load_config(None)
    counted = 0

    def inputs():
        nonlocal counted
        for i, envs in enumerate(recording_envelopes(recording)):
            if i >= frames:
                return
            counted += 1
            yield from envs

    per_frame: dict[str, dict[int, int]] = defaultdict(lambda: defaultdict(int))
    types: dict[str, str] = {}
    for env in run_in_process(config, inputs()):
        per_frame[env.topic][env.sequence] += len(env.encode())
        types[env.topic] = env.typename
    return {t: list(v.values()) for t, v in per_frame.items()}, types, counted


def side_of(topic: str) -> str:
    """Whether the topic should cross the rover-ground link."""
    if topic in LOCAL:
        return "local"
    if topic == T.LEFT_LABELS:
        return "recordings only (ground truth)"
    return "radio"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--recording", type=Path, default=REPO / "recordings" / "beach.mcap")
    p.add_argument("--frames", type=int, default=8, help="frames to run through the chain (default 8)")
    p.add_argument("--fps", type=float, default=15.0, help="frame rate for the MB/s column (default 15)")
    p.add_argument("--markdown", action="store_true", help="print a Markdown table")
    args = p.parse_args(argv)
    if args.frames < 1 or args.fps <= 0:
        p.error("--frames must be >= 1 and --fps > 0")

    sizes, types, n = measure(args.recording, args.frames)
    raw = raw_image_bytes()
    for side in ("left", "right"):
        sizes[RAW.format(side=side)] = [raw]
        types[RAW.format(side=side)] = "sensor_msgs/msg/Image"
    rows = []
    for topic in sorted(sizes, key=lambda t: -np.mean(sizes[t])):
        mean, peak = float(np.mean(sizes[topic])), max(sizes[topic])
        recorded = "yes" if topic in DEFAULT_TOPICS else "no"
        rows.append(
            (T.topic(topic), types[topic].split("/")[-1], mean, peak, mean * args.fps / 1e6, side_of(topic), recorded)
        )
    compressed_in = {
        T.LEFT_IMAGE_COMPRESSED,
        T.RIGHT_IMAGE_COMPRESSED,
        T.LEFT_CAMERA_INFO,
        T.RIGHT_CAMERA_INFO,
        T.ODOM,
        T.TF_STATIC,
    }
    radio = sum(r[4] for r in rows if r[5] == "radio")
    total = sum(r[4] for r in rows if not r[0].endswith("image_raw"))  # what this recording's run moves
    inputs = sum(r[4] for r in rows if T.relative(r[0]) in compressed_in)

    head = f"{n} frames of {args.recording.name}, 640x480, at {args.fps:g} frames/s"
    if args.markdown:
        print(f"Per-topic payload ({head}):\n")
        print("| Topic | Type | Bytes/frame (mean) | Bytes/frame (max) | MB/s | Where | Recorded by default |")
        print("|:---|:---|---:|---:|---:|:---|:---|")
        for topic, typ, mean, peak, mbs, side, rec in rows:
            print(f"| `{topic}` | {typ} | {mean:,.0f} | {peak:,} | {mbs:.2f} | {side} | {rec} |")
    else:
        print(head)
        print(f"{'topic':44s} {'type':18s} {'B/frame':>11s} {'max':>11s} {'MB/s':>7s}  where")
        for topic, typ, mean, peak, mbs, side, _ in rows:
            print(f"{topic:44s} {typ:18s} {mean:11,.0f} {peak:11,} {mbs:7.2f}  {side}")
    print(
        f"\nevery topic of this run (JPEG input, no raw images): {total:.1f} MB/s; over the radio "
        f"(compressed stereo + calibration + odometry in, patch classes, fused classes, map, done out): "
        f"{radio:.2f} MB/s, of which the compressed inputs {inputs:.2f} MB/s"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
