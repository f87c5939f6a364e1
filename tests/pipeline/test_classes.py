"""Tests of pipeline.classes: class sets and their display colours."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.classes import BEACH, GREY, MARS, PALETTE, UNKNOWN, class_colors, color_table


def test_class_colors_by_name_then_by_position():
    assert class_colors(["rock", "sand", "grass", "gravel"]) == [*BEACH.colors, PALETTE[3]]
    assert class_colors(["smooth", "rough"]) == [(200, 200, 255), (90, 60, 30)]
    assert class_colors(["mixed", "rock"]) == [MARS.colors[2], BEACH.colors[0]]  # BEACH's rock wins over MARS's
    assert class_colors([]) == []


def test_color_table():
    table = color_table(("rock", "mixed", "bogus"), unknown=(255, 255, 255))
    assert table.shape == (256, 3) and table.dtype == np.uint8
    assert tuple(table[0]) == BEACH.colors[0] and tuple(table[1]) == MARS.colors[2] and tuple(table[2]) == PALETTE[2]
    assert tuple(table[3]) == GREY and tuple(table[UNKNOWN]) == (255, 255, 255)
    assert tuple(color_table(())[UNKNOWN]) == GREY
    with pytest.raises(ValueError, match="do not fit"):
        color_table([f"c{i}" for i in range(256)])
