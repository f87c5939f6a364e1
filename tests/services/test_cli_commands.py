"""Tests of the small ``terrain`` commands on the committed real crops: demo fallback, stereo-eval, pds-info."""

from __future__ import annotations

import json

import pytest

from services.cli import build_parser, main


def test_help_lists_every_command(capsys):
    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for command in ("demo", "eval", "eval-all", "stereo-eval", "pds-info", "service"):
        assert command in out


def test_stereo_eval_on_committed_strip(test_data, tmp_path, capsys):
    out = tmp_path / "stereo.json"
    assert main(["stereo-eval", str(test_data / "middlebury_cones_strip"), "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["image"]["width"] == 450 and report["image"]["height"] == 150
    assert report["sgbm"]["bad_nonocc"] < 0.11  # measured 9.2 % on this strip
    assert "| sgbm |" in capsys.readouterr().out


def test_pds_info_on_committed_product(test_data, capsys):
    assert main(["pds-info", str(test_data / "mer_hazcam_crop.IMG")]) == 0
    out = capsys.readouterr().out
    assert "Opportunity, Forward HAZCAM Left eye" in out
    assert "CAHVORE" in out and "HAZCAM sequences" in out
    assert "image 64x64 uint16" in out


def test_missing_file_is_a_clear_error(tmp_path, capsys):
    assert main(["pds-info", str(tmp_path / "nope.IMG")]) == 2
    assert "nope.IMG" in capsys.readouterr().err


def test_eval_all_without_real_data_uses_the_committed_crops(tmp_path, monkeypatch, capsys):
    from services.commands.eval import eval_all

    monkeypatch.setenv("TERRAIN_DATA", str(tmp_path / "no-data-here"))
    # not the bundled traverse too (25-36 s): test_eval_recording.py tests `terrain eval recording`
    monkeypatch.setattr(eval_all, "BEACH", tmp_path / "no-traverse-here.mcap")
    assert main(["eval-all", "--out", str(tmp_path / "demo")]) == 0
    out = capsys.readouterr().out
    assert "MarsScapes crops rock,sand,mixed" in out and "committed Cones strip" in out
    assert "Beach traverse" not in out
    result = json.loads((tmp_path / "demo" / "0_marsscapes_crops.json").read_text())
    assert result["test"] == ["147_1", "388_4", "412_1", "527_1"]
    # real Mars pixels: the low-level classifiers beat the 1/3 of always guessing one class
    for method in ("color", "texture"):
        assert result["methods"][method]["mean_balanced_accuracy"] > 0.55
    assert (tmp_path / "demo" / "0_marsscapes_crops" / "report.md").is_file()
