"""Every real stereo camera through ``terrain demo``: a table of frames in / mapped / refused (reason) / exit code.

Builds the recording corpus of ``tests/services/corpus.py`` (rosbag2 and ROS 1 recordings written with rosbags'
own writers the way ``ros2 bag record`` leaves them: gray and colour heads, raw distorted ``image_raw`` pairs with
their camera_info, every ``sensor_msgs`` encoding, a left-only rig, another driver's topic names) into ``--out``,
streams each through ``terrain demo`` (its own ``--remap`` items where its topics need them) and prints a Markdown
table. For the raw distorted pairs it also compares the ground the map saw with the same scene delivered
rectified (``ros2_sqlite_rgb8_odom50``: the same frames, rows and camera): intersection over union of the observed
ground cells (every frame's ``PatchFeatures`` cells in ``odom``).

    .venv/bin/python scripts/camera_corpus.py [--out .terrain-work/camera_corpus] [--only NAME ...] [--json FILE]

About 20 s a recording on two cores (28 recordings: ~10 minutes).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from schemas import topics as T  # noqa: E402
from services.io.results import read_results  # noqa: E402
from tests.services.corpus import ALL_VARIANTS, CORPUS, N_FRAMES  # noqa: E402
from tests.services.demo_runs import run_demo  # noqa: E402

RECTIFIED_REFERENCE = "ros2_sqlite_rgb8_odom50"
RAW_PAIRS = ("ros2_mcap_raw_plumb_bob", "ros2_mcap_raw_rational_polynomial")


def observed_cells(results_mcap: Path) -> set[tuple[int, int]]:
    """Every ground cell (odom grid index) some frame's patches covered."""
    features = read_results(results_mcap, topics=(T.FEATURES,)).features
    return {(int(i), int(j)) for f in features.values() if f.grid.kind == "ground" for i, j in f.grid.cells}


def run_one(name: str, out: Path) -> dict:
    """Build ``name``, stream it, and what came of its frames."""
    recording = CORPUS[name](out / "corpus")
    run = run_demo(recording, name, out / "results", max_frames=N_FRAMES, remaps=ALL_VARIANTS[name].remaps())
    counts = run.counts()
    reasons = Counter(f"{stage}: {reason}" for stage, reason in run.refusals().values())
    row = {"recording": name, "exit": run.returncode, "timed_out": run.timed_out,
           "frames": None if counts is None else counts[0], "mapped": None if counts is None else counts[1],
           "refused": None if counts is None else counts[2], "reasons": dict(reasons)}
    if counts is None:
        lines = [line for line in (run.err or run.out).strip().splitlines() if line.strip()]
        row["said"] = lines[-1] if lines else ""
    return row


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=REPO / ".terrain-work" / "camera_corpus", help="working folder")
    p.add_argument("--only", nargs="*", help="these recordings (default: every one)")
    p.add_argument("--json", type=Path, help="also write the rows here")
    args = p.parse_args(argv)
    names = args.only or sorted(ALL_VARIANTS)
    rows = []
    for k, name in enumerate(names, 1):
        rows.append(run_one(name, args.out))
        print(f"[{k}/{len(names)}] {name}: exit {rows[-1]['exit']}", file=sys.stderr, flush=True)
    print("| Recording | Frames in | Mapped | Refused (reason) | Exit |")
    print("|:---|---:|---:|:---|---:|")
    for r in rows:
        refused = "0" if not r["refused"] else f"{r['refused']} (" + ", ".join(
            f"{n} {why}" for why, n in r["reasons"].items()) + ")"
        if r["frames"] is None:
            refused = f"none started: {r.get('said', '')}"
        print(f"| {r['recording']} | {r['frames'] if r['frames'] is not None else '-'} | "
              f"{r['mapped'] if r['mapped'] is not None else '-'} | {refused} | {r['exit']} |")
    iou = {}
    reference = args.out / "results" / f"{RECTIFIED_REFERENCE}.mcap"
    for raw in RAW_PAIRS:
        mine = args.out / "results" / f"{raw}.mcap"
        if reference.exists() and mine.exists():
            a, b = observed_cells(reference), observed_cells(mine)
            iou[raw] = {"rectified_cells": len(a), "raw_cells": len(b), "both": len(a & b),
                        "iou": len(a & b) / max(len(a | b), 1)}
            print(f"\n{raw} vs {RECTIFIED_REFERENCE}: {len(b)} and {len(a)} observed ground cells, "
                  f"{len(a & b)} in both: IoU {iou[raw]['iou']:.3f}")
    if args.json is not None:
        args.json.write_text(json.dumps({"rows": rows, "iou": iou}, indent=2))
    return 0 if all(r["exit"] == 0 for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
