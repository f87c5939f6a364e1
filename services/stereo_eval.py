"""``terrain stereo-eval``: SGBM and BM bad-pixel rates on a Middlebury pair with ground truth (App. C's stereo)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from services.paths import data_set
from services.stereo_data import middlebury_report


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``terrain stereo-eval``."""
    p = sub.add_parser(
        "stereo-eval",
        help="bad-pixel rate (> 1 px) of the stereo matchers on Middlebury Cones",
        description="Run the project's SGBM (3-way) and BM matchers on a rectified Middlebury pair and report the "
        "share of pixels with known ground truth whose disparity is off by more than 1 px (invalid estimates count "
        "as bad), over all known pixels and over non-occluded ones, with coverage and run time.",
    )
    p.add_argument("dir", nargs="?", type=Path, help="Middlebury folder (default: $TERRAIN_DATA/middlebury_cones)")
    p.add_argument("--json", type=Path, help="write the figures as JSON here")
    p.set_defaults(func=run)


def format_report(report: dict) -> str:
    """The stereo figures as a Markdown table."""
    img = report["image"]
    lines = [
        f"Middlebury {img['width']}x{img['height']}: {img['known_pixels']} pixels with ground truth, "
        f"{img['nonoccluded_pixels']} non-occluded",
        "",
        "| Matcher | Bad > 1 px, all (%) | Bad > 1 px, non-occluded (%) | Coverage (%) | Time (ms) |",
        "|:---|---:|---:|---:|---:|",
    ]
    for name in ("sgbm", "bm"):
        r = report[name]
        lines.append(
            f"| {name} | {100 * r['bad_all']:.1f} | {100 * r['bad_nonocc']:.1f} | "
            f"{100 * r['coverage']:.1f} | {1000 * r['seconds']:.1f} |"
        )
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Compute, print and optionally write the Middlebury figures."""
    report = middlebury_report(args.dir or data_set("middlebury_cones"))
    print(format_report(report))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=1))
    return 0
