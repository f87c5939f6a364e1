"""Every real stereo camera through ``terrain demo``: a table of frames in / mapped / refused (reason) / exit code.

Builds the recording corpus of ``tests/services/corpus.py`` (rosbag2 and ROS 1 recordings written with rosbags'
own writers the way ``ros2 bag record`` leaves them: gray and colour heads, raw distorted ``image_raw`` pairs with
their camera_info, every ``sensor_msgs`` encoding, a left-only rig, another driver's topic names) into ``--out``,
streams each through ``terrain demo`` (its own ``--remap`` items where its topics need them) and prints a Markdown
table (the left-only rig a second time with ``[features] mono = true``). For the raw distorted pairs it also
compares the ground the map saw with the same scene delivered rectified (``ros2_sqlite_rgb8_odom50``: the same
frames, rows and camera): intersection over union of the observed ground cells (every frame's ``PatchFeatures``
cells in ``odom``), as sets, of the cells seen with 50 pixels or more, and weighted by pixels.

    .venv/bin/python scripts/camera_corpus.py [--out .terrain-work/camera_corpus] [--only NAME ...] [--json FILE]

About 20 s a recording on two cores (28 recordings: ~10 minutes).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections import Counter
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from schemas import topics as T  # noqa: E402
from services.io.results import read_results  # noqa: E402
from tests.services.corpus import ALL_VARIANTS, CORPUS, N_FRAMES  # noqa: E402
from tests.services.demo_runs import run_demo  # noqa: E402

RECTIFIED_REFERENCE = "ros2_sqlite_rgb8_odom50"
RAW_PAIRS = ("ros2_mcap_raw_plumb_bob", "ros2_mcap_raw_rational_polynomial")
LEFT_ONLY = "ros2_sqlite_left_only"
MONO_CONFIG = "[features]\nmono = true\n"
ABSTAINED = re.compile(r"^(\w+) abstained from (.+): not scored", re.M)
BAYES = re.compile(r"^\| bayes \| \d+ \| \d+ \| ([\d.]+) ", re.M)
WELL_SEEN_PX = 50  # a cell "well seen" in a frame: at least this many of its pixels in the image


def observed_cells(results: Path) -> Counter:
    """Every ground cell (odom grid index) some frame's patches covered, with its pixels summed over the frames."""
    features = read_results(results, topics=(T.FEATURES,)).features
    seen: Counter = Counter()
    for f in features.values():
        if f.grid.kind != "ground":
            continue
        pixels = np.bincount(f.grid.ids[f.grid.ids >= 0].ravel(), minlength=f.grid.n_patches)
        for (i, j), n in zip(f.grid.cells.tolist(), pixels.tolist(), strict=True):
            seen[(int(i), int(j))] += n
    return seen


def overlap(a: Counter, b: Counter) -> dict:
    """IoU of two runs' observed cells: as sets, of the cells seen with :data:`WELL_SEEN_PX` pixels or more, and
    weighted by pixels."""
    well_a, well_b = ({c for c, n in x.items() if n >= WELL_SEEN_PX} for x in (a, b))
    inter = sum(min(a[c], b[c]) for c in a.keys() & b.keys())
    return {
        "cells": (len(a), len(b)),
        "both": len(a.keys() & b.keys()),
        "iou": len(a.keys() & b.keys()) / max(len(a.keys() | b.keys()), 1),
        "iou_well_seen": len(well_a & well_b) / max(len(well_a | well_b), 1),
        "iou_pixels": inter / max(sum(a.values()) + sum(b.values()) - inter, 1),
    }


def run_one(name: str, out: Path, *, config: str | None = None) -> dict:
    """Build ``name``, stream it (with a pipeline.toml of ``config``), and what came of its frames."""
    built = [p for p in (out / "corpus" / name, out / "corpus" / f"{name}.bag") if p.exists()]
    recording = built[0] if built else CORPUS[name](out / "corpus")
    extra, label = [], name
    if config is not None:
        (out / "pipeline.toml").write_text(config)
        extra, label = ["--config", str(out / "pipeline.toml")], f"{name} + mono = true"
    run = run_demo(
        recording,
        label.replace(" + mono = true", "_mono"),
        out / "results",
        max_frames=N_FRAMES,
        remaps=ALL_VARIANTS[name].remaps(),
        extra=extra,
    )
    counts = run.counts()
    reasons = Counter(f"{stage}: {reason}" for stage, reason in run.refusals().values())
    bayes = BAYES.search(run.out)
    row = {
        "recording": label,
        "exit": run.returncode,
        "timed_out": run.timed_out,
        "frames": None if counts is None else counts[0],
        "mapped": None if counts is None else counts[1],
        "refused": None if counts is None else counts[2],
        "reasons": dict(reasons),
        "abstained": {m: why for m, why in ABSTAINED.findall(run.out)},
        "bayes_accuracy": float(bayes.group(1)) if bayes else None,
    }
    if counts is None:
        said = [line for line in (run.out + run.err).splitlines() if "no right image" in line or "no topic" in line]
        row["said"] = said[0].split(":")[0] if said else (run.err.strip().splitlines() or [""])[-1]
    return row


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=REPO / ".terrain-work" / "camera_corpus", help="working folder")
    p.add_argument("--only", nargs="*", help="these recordings (default: every one)")
    p.add_argument("--json", type=Path, help="also write the rows here")
    args = p.parse_args(argv)
    names = args.only or sorted(ALL_VARIANTS)
    runs = [(n, None) for n in names] + ([(LEFT_ONLY, MONO_CONFIG)] if LEFT_ONLY in names else [])
    rows = []
    for k, (name, config) in enumerate(runs, 1):
        rows.append(run_one(name, args.out, config=config))
        print(f"[{k}/{len(runs)}] {rows[-1]['recording']}: exit {rows[-1]['exit']}", file=sys.stderr, flush=True)
    print("| Recording | Frames in | Mapped | Refused (reason) | Abstained | Bayes acc. (%) | Exit |")
    print("|:---|---:|---:|:---|:---|---:|---:|")
    for r in rows:
        refused = (
            "0"
            if not r["refused"]
            else f"{r['refused']} (" + ", ".join(f"{n} {why}" for why, n in r["reasons"].items()) + ")"
        )
        if r["frames"] is None:
            refused = f"none started: {r.get('said', '')}"
        abstained = "; ".join(f"{m}: {why}" for m, why in r["abstained"].items()) or "-"
        accuracy = "-" if r["bayes_accuracy"] is None else f"{r['bayes_accuracy']:.1f}"
        print(
            f"| {r['recording']} | {r['frames'] if r['frames'] is not None else '-'} | "
            f"{r['mapped'] if r['mapped'] is not None else '-'} | {refused} | {abstained} | {accuracy} | "
            f"{r['exit']} |"
        )
    iou = {}
    reference = args.out / "results" / RECTIFIED_REFERENCE  # terrain demo's results: a rosbag2 folder each
    for raw in (r for r in RAW_PAIRS if r in names):
        mine = args.out / "results" / raw
        if not (reference.exists() and mine.exists()):
            print(f"\n{raw}: no IoU against {RECTIFIED_REFERENCE} (run both: {reference} or {mine} is missing)")
            continue
        iou[raw] = o = overlap(observed_cells(reference), observed_cells(mine))
        print(
            f"\n{raw} vs {RECTIFIED_REFERENCE}: {o['cells'][1]} and {o['cells'][0]} observed ground cells, "
            f"{o['both']} in both: IoU {o['iou']:.3f}; of the cells seen with >= {WELL_SEEN_PX} px "
            f"{o['iou_well_seen']:.3f}; weighted by pixels {o['iou_pixels']:.3f}"
        )
    if args.json is not None:
        args.json.write_text(json.dumps({"rows": rows, "iou": iou}, indent=2))
    return 0 if all(r["exit"] == expected_exit(r["recording"]) for r in rows) else 1


def expected_exit(label: str) -> int:
    """The exit code a row should end with: 3 (nothing could start) for the left-only rig streamed as a stereo pair,
    which the features stage refuses by design; 0 for every other."""
    return 3 if label == LEFT_ONLY else 0


if __name__ == "__main__":
    raise SystemExit(main())
