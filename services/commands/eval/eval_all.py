"""``terrain eval-all``: every offline evaluation of the algorithms on the real data present, in one run.

Runs ``terrain eval`` on every labelled set present under ``$TERRAIN_DATA`` (MarsScapes, its 31 panoramas split by
sol, in both class settings; AI4Mars in both), ``terrain eval recording`` on the bundled beach traverse
(``recordings/beach.mcap``, with its models) and the stereo check on Middlebury Cones; with no data present, on the
real crops committed in ``tests/data/``. Writes JSON, Markdown reports and plots under ``out/eval/`` and prints one
summary table.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from pipeline.evaluation.metrics import METHODS
from services.cli import build_parser  # each evaluation runs as `terrain eval ARGV` would, with its defaults
from services.commands.eval import evaluate, stereo_eval
from services.io.datasets import MARSSCAPES_SETS
from services.runtime.paths import REPO_ROOT, data_root

CROPS = REPO_ROOT / "tests" / "data" / "marsscapes_crops"
STEREO_STRIP = REPO_ROOT / "tests" / "data" / "middlebury_cones_strip"
BEACH = REPO_ROOT / "recordings" / "beach.mcap"
"""The bundled traverse, evaluated with its own models when it is there."""


def _jobs(out: Path) -> list[tuple[str, list[str]]]:
    """(label, ``terrain eval`` arguments) of every evaluation the data present allows."""
    root = data_root()
    jobs = []
    if any((root / name).is_dir() for name in MARSSCAPES_SETS):
        for classes in ("rock,sand,mixed", "rock,sand"):
            jobs.append((f"MarsScapes {classes}", ["marsscapes", str(root), "--classes", classes]))
    else:
        crops = ["marsscapes", str(CROPS), "--split", "legacy", "--tile-px", "0"]
        jobs.append(("MarsScapes crops rock,sand,mixed", crops))
    if (root / "ai4mars_msl_gold256").is_dir():
        for classes in ("soil,bedrock,sand", "rock,sand"):
            jobs.append((f"AI4Mars {classes}", ["ai4mars", str(root / "ai4mars_msl_gold256"), "--classes", classes]))
    if BEACH.is_file():
        jobs.append(
            (
                "Beach traverse (bundled, test segment)",
                ["recording", str(BEACH), "--models", str(BEACH.with_suffix(".models"))],
            )
        )
    for i, (label, argv) in enumerate(jobs):
        setting = (
            argv[argv.index("--classes") + 1] if "--classes" in argv else {"marsscapes": "crops"}.get(argv[0], argv[0])
        )
        name = f"{i}_{label.split()[0].lower()}_{setting}"
        name = name.replace(",", "-")
        argv += ["--json", str(out / f"{name}.json"), "--report", str(out / name)]
    return jobs


def _pct(value: float | None) -> str:
    return "–" if value is None else f"{100 * value:.1f}"


def run(args: argparse.Namespace) -> int:
    """Run every evaluation, then print the summary of mean balanced accuracy per method and setting (and the
    CV-selected block method's pixel accuracy and mIoU)."""
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    parser = build_parser()
    rows = []
    t0 = time.perf_counter()
    for label, argv in _jobs(out):
        print(f"\n=== {label} ===")
        ev_args = parser.parse_args(["eval", *argv])
        evaluate.run(ev_args)
        result = json.loads(ev_args.json.read_text())
        rows.append((label, result["methods"], result.get("block", {}).get("selected")))
    cones = data_root() / "middlebury_cones"
    print(f"\n=== Stereo: {'Middlebury Cones' if cones.is_dir() else 'committed Cones strip'} ===\n")
    stereo = stereo_eval.mode_report(cones if cones.is_dir() else STEREO_STRIP, modes=("sgbm", "bm"), repeats=3)
    (out / "stereo_middlebury.json").write_text(json.dumps(stereo, indent=1))
    print(stereo_eval.format_report(stereo))
    print(f"\n=== Summary: mean balanced accuracy over test images (%), {time.perf_counter() - t0:.0f} s ===\n")
    print(
        "| Setting | " + " | ".join(METHODS) + " | block method (CV-selected) | its accuracy | its pixel acc / mIoU |"
    )
    print("|:---|" + "---:|" * len(METHODS) + ":---|---:|---:|")
    for label, res, selected in rows:
        cells = [_pct(res[m]["mean_balanced_accuracy"]) if m in res else "–" for m in METHODS]
        if selected in res:
            best = res[selected]
            cells += [
                f"{selected} {_pct(best['mean_balanced_accuracy'])}",
                _pct(best["mean_accuracy"]),
                f"{_pct(best.get('pixel_accuracy'))} / {_pct(best.get('mean_iou'))}",
            ]
        else:
            cells += ["–", "–", "–"]
        print(f"| {label} | " + " | ".join(cells) + " |")
    print(f"\nReports, plots and JSON in {out}")
    return 0
