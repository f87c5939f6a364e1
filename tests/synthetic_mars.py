"""Synthetic Mars-like labelled scenes for end-to-end tests: dark rock, bright smooth sand, speckled gravel."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from pipeline.classes import UNKNOWN

# MarsScapes legend colours (RGB) for the three thesis classes and an ignored one
LEGEND = {0: (0, 255, 0), 1: (255, 0, 255), 2: (255, 0, 0), UNKNOWN: (34, 56, 19)}


def scene(rng: np.random.Generator, shape: tuple[int, int] = (96, 192)) -> tuple[np.ndarray, np.ndarray]:
    """An RGB uint8 scene and its label ids: vertical bands of rock (0), sand (1), mixed (2), and a sky strip."""
    h, w = shape
    labels = np.ones(shape, np.uint8)
    edges = np.sort(rng.choice(np.arange(16, w - 16, 16), 2, replace=False))
    order = rng.permutation(3)
    bands = np.digitize(np.arange(w), edges)
    labels[:] = order[bands][None, :]
    labels[:8] = UNKNOWN
    base = np.empty((h, w, 3), np.float32)
    base[labels == 0] = (70, 55, 45)  # dark rock
    base[labels == 1] = (190, 150, 110)  # bright sand
    base[labels == 2] = (170, 130, 95)
    base[labels == UNKNOWN] = (200, 180, 160)
    smooth = cv2.GaussianBlur(rng.normal(0, 6, shape).astype(np.float32), (0, 0), 3)
    speckle = np.where(rng.random(shape) < 0.25, -80.0, 0.0).astype(np.float32)
    img = base + smooth[..., None]
    img[labels == 2] += speckle[labels == 2][:, None]  # gravel: sharp dark pebbles on sand
    img += rng.normal(0, 2, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8), labels


def write_marsscapes(folder: Path, ids: list[str], seed: int = 0) -> Path:
    """Write scenes in the MarsScapes layout (``image/<id>.png``, ``semantic/<id>_color.png``)."""
    rng = np.random.default_rng(seed)
    (folder / "image").mkdir(parents=True, exist_ok=True)
    (folder / "semantic").mkdir(parents=True, exist_ok=True)
    for pid in ids:
        img, labels = scene(rng)
        color = np.zeros((*labels.shape, 3), np.uint8)
        for k, rgb in LEGEND.items():
            color[labels == k] = rgb
        cv2.imwrite(str(folder / "image" / f"{pid}.png"), img[..., ::-1])
        cv2.imwrite(str(folder / "semantic" / f"{pid}_color.png"), color[..., ::-1])
    return folder
