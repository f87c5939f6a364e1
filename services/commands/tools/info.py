"""``terrain info``: what a recording holds (topics, rates, span, metadata) and what the pipeline can do with it."""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import re
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from schemas import topics
from services.io.frames import input_plan, recording_namespace
from services.io.recording import (
    RecordingError,
    RecordingSummary,
    open_recording,
    parse_remaps,
    parse_time,
    recording_start_ns,
)

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
ODOMETRY = "nav_msgs/msg/Odometry"
TFMESSAGE = "tf2_msgs/msg/TFMessage"
IMAGE_TYPES = (IMAGE, COMPRESSED)

ROLES: dict[str, tuple[str, ...]] = {
    "left_image": (topics.LEFT_IMAGE, topics.LEFT_IMAGE_COMPRESSED),
    "right_image": (topics.RIGHT_IMAGE, topics.RIGHT_IMAGE_COMPRESSED),
    "left_info": (topics.LEFT_CAMERA_INFO,),
    "right_info": (topics.RIGHT_CAMERA_INFO,),
    "odometry": (topics.ODOM,),
    "tf": (topics.TF,),
    "tf_static": (topics.TF_STATIC,),
    "labels": (topics.LEFT_LABELS,),
}
"""Pipeline inputs: role -> the relative topic names (schemas.topics) that fill it, the first one preferred."""


# ------------------------------------------------------------------------------------------------ what it allows


def _ns_topic(namespace: str, rel: str) -> str:
    return topics.topic(rel, namespace.strip("/"))


def find_roles(types: Mapping[str, str], *, namespace: str = topics.DEFAULT_NAMESPACE) -> dict[str, str]:
    """The pipeline inputs present among ``{topic: typename}``: ``{role: topic}`` for the roles of :data:`ROLES`, as
    frame assembly takes them (:func:`services.io.frames.input_plan`: under ``namespace`` or at the root, of a type
    it reads; raw images before compressed ones, odometry before ``/tf``)."""
    plan = input_plan(types, namespace)
    found = {role: plan.topic(*names) for role, names in ROLES.items()}
    return {role: t for role, t in found.items() if t is not None}


def _pose_notes(roles: Mapping[str, str], types: Mapping[str, str]) -> list[str]:
    """Where the rover pose and the camera mount come from, as the features stage takes them."""
    tf = next((t for t, ty in types.items() if t.strip("/").endswith(topics.TF) and ty == TFMESSAGE
               and not t.strip("/").endswith(topics.TF_STATIC)), None)
    if "odometry" in roles:
        notes = [f"pose: odometry on {roles['odometry']}, interpolated at each image stamp"
                 + (f" ({tf} not read: odometry wins)" if tf else "")]
    elif "tf" in roles:
        notes = [f"pose: {roles['tf']} (odom -> base_link; no odometry), interpolated at each image stamp"]
    else:
        notes = ["no odometry or /tf: no rover pose (identity), no successive-frame map"]
    if "tf_static" in roles:
        notes.append(f"camera mount: {roles['tf_static']} (base_link -> the camera_info's frame)")
    else:
        notes.append("no tf_static: the features service waits for the camera mount and refuses every frame without "
                     "it (`terrain service features --no-pose` does without); training and evaluation take the "
                     "camera at the rover's base frame")
    return notes


def capabilities(types: Mapping[str, str], *, namespace: str = topics.DEFAULT_NAMESPACE) -> dict[str, Any]:
    """What the pipeline will use of a recording whose topics are ``{topic: typename}``, and what it can do.

    Returns
    -------
    dict
        ``mode`` ("full", "mono" or "none"), ``map`` and ``evaluation`` (bool), ``roles`` ({role: topic}),
        ``pose_source`` ("odom", "tf" or None), ``ignored`` (topics not read) and ``notes`` (sentences explaining
        the verdict: the camera pair, the pose source, the mount, what is ignored).
    """
    plan = input_plan(types, namespace)
    roles = find_roles(types, namespace=namespace)
    notes: list[str] = []
    stereo_images = "left_image" in roles and "right_image" in roles
    calibrated = "left_info" in roles and "right_info" in roles
    if stereo_images and calibrated:
        mode = "full"
        notes.append("stereo pair with camera_info: full pipeline (color, texture, range, all fusion methods)")
        notes.append(f"camera pair: {roles['left_image']} + {roles['right_image']}")
    elif "left_image" in roles:
        mode = "mono"
        if stereo_images:
            missing = [r.split("_")[0] for r in ("left_info", "right_info") if r not in roles]
            notes.append(f"stereo images but no {' or '.join(missing)} camera_info: mono mode (no rectification)")
        else:
            notes.append(f"left camera only ({roles['left_image']}): mono mode (color and texture, no range)")
    else:
        mode = "none"
        notes.append(f"no left camera image on {_ns_topic(namespace, topics.LEFT_IMAGE)}: nothing to classify")
    notes += _pose_notes(roles, types)
    if "labels" in roles:
        notes.append(f"evaluation: ground-truth labels on {roles['labels']}")
    if plan.ignored:
        notes.append(f"ignored: {', '.join(plan.ignored)}")
    return {"mode": mode, "map": plan.pose_source is not None, "evaluation": "labels" in roles, "roles": roles,
            "pose_source": plan.pose_source, "ignored": list(plan.ignored), "notes": notes}


_SIDE = {"left": re.compile(r"(^|[/_])(left|l)([/_]|$)"), "right": re.compile(r"(^|[/_])(right|r)([/_]|$)")}
_LABEL = re.compile(r"label|semantic|segment|class|mask|truth")
_IMAGE_PREFERENCE = ("image_raw", "image_color", "image_mono", "image_rect_color", "image_rect", "image")


def _image_score(name: str) -> int:
    for i, key in enumerate(_IMAGE_PREFERENCE):
        if key in name:
            return len(_IMAGE_PREFERENCE) - i
    return 0


def remap_hints(types: Mapping[str, str], *, namespace: str = topics.DEFAULT_NAMESPACE) -> dict[str, str]:
    """Suggested ``{topic in the file: pipeline topic}`` for inputs with non-standard names.

    Camera images and camera_info are matched by ``left``/``right`` in the name (a lone camera counts as left;
    ``*_raw`` is preferred over colour/rectified variants), label images by ``label``/``semantic``/``mask``,
    odometry by its type.  Roles already present under their standard name get no hint; the targets are under the
    namespace the camera topics are (the root for another robot's ``/stereo/left/image_raw``).
    """
    present = find_roles(types, namespace=namespace)
    namespace = recording_namespace(types, namespace)
    taken = set(present.values())
    hints: dict[str, str] = {}

    def pick(role: str, candidates: list[str], target: str) -> None:
        if role in present or not candidates:
            return
        best = max(candidates, key=lambda n: (_image_score(n), -len(n)))
        if role in ("left_image", "right_image") and types[best] == COMPRESSED:
            target += "/compressed"
        hints[best] = target
        taken.add(best)

    free = {t: ty for t, ty in types.items() if t not in taken}
    labels = [t for t, ty in free.items() if ty == IMAGE and _LABEL.search(t.lower())]
    pick("labels", labels, _ns_topic(namespace, topics.LEFT_LABELS))
    cameras = [t for t, ty in free.items() if ty in IMAGE_TYPES and t not in labels and "depth" not in t.lower()]
    infos = [t for t, ty in free.items() if ty == CAMERA_INFO]
    for kind, found, rel in (("image", cameras, "image_raw"), ("info", infos, "camera_info")):
        sides = {s: [t for t in found if _SIDE[s].search(t.lower())] for s in ("left", "right")}
        if not sides["left"] and not sides["right"] and len(found) == 1:
            sides["left"] = found  # one camera, no side in its name: the mono camera
        for side in ("left", "right"):
            pick(f"{side}_{kind}", sides[side], _ns_topic(namespace, f"stereo/{side}/{rel}"))
    odoms = [t for t, ty in free.items() if ty == ODOMETRY]
    pick("odometry", odoms, _ns_topic(namespace, topics.ODOM))
    return hints


# ------------------------------------------------------------------------------------------------ report


def _iso(ns: int | None) -> str | None:
    if ns is None:
        return None
    return _dt.datetime.fromtimestamp(ns / 1e9, tz=_dt.UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def describe(summary: RecordingSummary, *, namespace: str = topics.DEFAULT_NAMESPACE) -> dict[str, Any]:
    """The ``terrain info`` document (JSON-ready) for a recording summary."""
    types = {t: s.typename for t, s in summary.topics.items()}
    hinted = remap_hints(types, namespace=namespace)
    remapped = {hinted.get(t, t): ty for t, ty in types.items()}
    hints = {summary.topics[t].source: dst for t, dst in hinted.items()}  # named as in the file
    trunc = summary.truncation
    return {
        "path": str(summary.path),
        "format": summary.format,
        "file_size": summary.file_size,
        "message_count": summary.message_count,
        "start_ns": summary.start_ns,
        "end_ns": summary.end_ns,
        "start": _iso(summary.start_ns),
        "duration_s": summary.duration_s,
        "topics": [
            {
                "topic": s.topic,
                "type": s.typename,
                "count": s.count,
                "first_ns": s.first_ns,
                "last_ns": s.last_ns,
                "rate_hz": s.rate_hz,
                "source": s.source,
            }
            for s in summary.topics.values()
        ],
        "metadata": [{"name": name, "data": data} for name, data in summary.metadata],
        "truncation": None
        if trunc is None
        else {"offset": trunc.offset, "file_size": trunc.file_size, "messages": trunc.messages, "reason": trunc.reason},
        "capabilities": capabilities(types, namespace=namespace),
        "remap_hints": hints,
        "capabilities_after_remap": capabilities(remapped, namespace=namespace) if hints else None,
    }


def _size(n: int) -> str:
    for unit in ("B", "kB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n} B"  # pragma: no cover


MODE_TEXT = {"full": "full pipeline", "mono": "mono mode", "none": "nothing to classify"}


def format_info(doc: Mapping[str, Any]) -> str:
    """``terrain info`` as readable text."""
    lines = [
        f"{doc['path']}: {doc['format']}, {_size(doc['file_size'])}, {doc['message_count']} messages, "
        f"{doc['duration_s']:.3f} s" + (f" from {doc['start']}" if doc["start"] else ""),
    ]
    if doc["truncation"]:
        t = doc["truncation"]
        lines.append(
            f"TRUNCATED at byte {t['offset']} of {t['file_size']} ({t['reason']}): "
            f"{t['messages']} messages before the cut"
        )
    start = doc["start_ns"] or 0
    if doc["topics"]:
        width = max(len("topic"), *(len(t["topic"]) for t in doc["topics"]))
        twidth = max(len("type"), *(len(t["type"]) for t in doc["topics"]))
        lines += ["", f"{'topic':<{width}}  {'type':<{twidth}}  {'count':>7}  {'first s':>9}  {'last s':>9}  {'Hz':>7}"]
        for t in doc["topics"]:
            rate = f"{t['rate_hz']:.2f}" if t["rate_hz"] is not None else "-"
            lines.append(
                f"{t['topic']:<{width}}  {t['type']:<{twidth}}  {t['count']:>7}  "
                f"{(t['first_ns'] - start) / 1e9:>9.3f}  "
                f"{(t['last_ns'] - start) / 1e9:>9.3f}  {rate:>7}"
                + (f"  (from {t['source']})" if t["source"].strip("/") != t["topic"] else "")
            )
    else:
        lines.append("no messages")
    if doc["metadata"]:
        lines += ["", "metadata:"]
        lines += [f"  {m['name']}: " + ", ".join(f"{k}={v}" for k, v in m["data"].items()) for m in doc["metadata"]]
    lines += ["", f"pipeline: {MODE_TEXT[doc['capabilities']['mode']]}"]
    lines += [f"  {n}" for n in doc["capabilities"]["notes"]]
    if doc["remap_hints"]:
        after = doc["capabilities_after_remap"]
        lines += [
            "",
            f"remapping hints (then: {MODE_TEXT[after['mode']]}"
            f"{', map' if after['map'] else ''}{', evaluation' if after['evaluation'] else ''}):",
        ]
        lines += [f"  --remap {src}={dst}" for src, dst in doc["remap_hints"].items()]
    return "\n".join(lines)


def info(
    path: str | Path,
    *,
    remap: Mapping[str, str] | None = None,
    start: str | None = None,
    end: str | None = None,
    namespace: str = topics.DEFAULT_NAMESPACE,
) -> dict[str, Any]:
    """Read a recording and build its ``terrain info`` document (see :func:`describe`).

    Raises
    ------
    RecordingError
        If the file cannot be read.
    ValueError
        For a bad time.
    """
    start_ns = end_ns = None
    if start is not None or end is not None:
        origin = recording_start_ns(path)
        start_ns = None if start is None else parse_time(start, start_ns=origin)
        end_ns = None if end is None else parse_time(end, start_ns=origin)
    rec = open_recording(path, remap=remap, start_ns=start_ns, end_ns=end_ns)
    return describe(rec.summary(), namespace=namespace)


def run(args: argparse.Namespace) -> int:
    """Print the description of ``args.file``; a one-line error and exit status 2 if it cannot be read."""
    try:
        doc = info(args.file, remap=parse_remaps(args.remap), start=args.start, end=args.end, namespace=args.namespace)
    except (RecordingError, ValueError, OSError) as exc:
        print(f"terrain info: error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(doc, indent=1) if args.json else format_info(doc))
    return 0
