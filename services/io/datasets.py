"""Loaders for the real labelled Mars image sets (MarsScapes, AI4Mars), mapped to the thesis's class ids."""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from pipeline.classes import MARS, UNKNOWN, ClassSet

log = logging.getLogger(__name__)

MARSSCAPES_COLORS: dict[tuple[int, int, int], str] = {
    (0, 0, 255): "soil",
    (0, 255, 0): "bedrock",
    (255, 0, 0): "gravel",
    (255, 0, 255): "sand",
    (255, 255, 0): "big rock",
    (0, 255, 255): "steep slope",
    (34, 56, 19): "sky",
    (170, 85, 0): "unknown",
    (0, 0, 0): "unlabelled",
}
"""MarsScapes label colours (RGB) to its class names (``../shared/data/README.md``)."""

MARSSCAPES_TO_MARS: dict[str, str] = {
    "bedrock": "rock",
    "big rock": "rock",
    "sand": "sand",
    "soil": "sand",
    "gravel": "mixed",
}
"""The thesis's Mars classes (§4.2): rock = bedrock + big rock, sand = sand + soil, mixed = gravel; rest ignored."""

MARSSCAPES_SPLIT: dict[str, tuple[str, ...]] = {
    "train": ("125_1", "340_1", "432_2", "456_1"),
    "test": ("147_1", "388_4", "412_1", "527_1"),
}
"""The fixed split by panorama: each side holds rock-rich (125_1 / 147_1, 412_1), sand-rich (340_1 / 388_4) and
gravel-rich (432_2, 456_1 / 527_1) panoramas, so every class is trained and tested on different panoramas."""

AI4MARS_NAMES = {0: "soil", 1: "bedrock", 2: "sand", 3: "big rock"}
AI4MARS_CLASS_SETTINGS: dict[str, dict[int, str]] = {
    "soil,bedrock,sand": {0: "soil", 1: "bedrock", 2: "sand", 3: "bedrock"},
    "rock,sand": {0: "sand", 1: "rock", 2: "sand", 3: "rock"},
}
"""AI4Mars mask values to each supported class setting (big rock, 0.02 % of pixels, folds into bedrock / rock)."""


@dataclass(frozen=True)
class LabelledImage:
    """One real image with its per-pixel truth.

    Attributes
    ----------
    id : str
        Image id (file stem).
    image : (H, W, 3) uint8 RGB, or (H, W) uint8 for grayscale sets
    labels : (H, W) uint8
        Class ids of ``classes``; ``UNKNOWN`` (255) where ignored.
    classes : ClassSet
    """

    id: str
    image: np.ndarray
    labels: np.ndarray
    classes: ClassSet


def read_rgb(path: Path) -> np.ndarray:
    """Read an image file as (H, W, 3) uint8 RGB; raises ``FileNotFoundError``/``ValueError`` naming the file."""
    if not path.is_file():
        raise FileNotFoundError(f"no image file {path}")
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError(f"{path}: not a readable image")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def marsscapes_labels(label_rgb: np.ndarray, classes: ClassSet = MARS) -> np.ndarray:
    """Map a MarsScapes colour label image (H, W, 3) RGB to class ids of ``classes`` (H, W) uint8.

    Colours outside the legend (a few files hold (128,128,128) or (0,85,0)) and classes that ``classes`` does not
    contain become ``UNKNOWN``.
    """
    if label_rgb.ndim != 3 or label_rgb.shape[2] != 3:
        raise ValueError(f"label_rgb must be (H, W, 3), got {label_rgb.shape}")
    key = (label_rgb[..., 0].astype(np.int32) << 16) | (label_rgb[..., 1].astype(np.int32) << 8) | label_rgb[..., 2]
    out = np.full(key.shape, UNKNOWN, dtype=np.uint8)
    for (r, g, b), name in MARSSCAPES_COLORS.items():
        mars = MARSSCAPES_TO_MARS.get(name)
        if mars is not None and mars in classes.names:
            out[key == ((r << 16) | (g << 8) | b)] = classes.index(mars)
    return out


def marsscapes_ids(root: Path) -> list[str]:
    """Panorama ids present under ``root/image``."""
    return sorted(p.stem for p in (root / "image").glob("*.png"))


def load_marsscapes(root: Path, ids: list[str] | tuple[str, ...] | None = None) -> list[LabelledImage]:
    """Load MarsScapes panoramas ``root/image/<id>.png`` with truth ``root/semantic/<id>_color.png`` in MARS ids."""
    root = Path(root)
    ids = list(ids) if ids is not None else marsscapes_ids(root)
    if not ids:
        raise FileNotFoundError(f"no MarsScapes panoramas under {root / 'image'}")
    out = []
    for pid in ids:
        image = read_rgb(root / "image" / f"{pid}.png")
        labels = marsscapes_labels(read_rgb(root / "semantic" / f"{pid}_color.png"))
        if labels.shape != image.shape[:2]:
            raise ValueError(f"MarsScapes {pid}: label {labels.shape} and image {image.shape[:2]} sizes differ")
        out.append(LabelledImage(pid, image, labels, MARS))
    return out


def ai4mars_labels(mask: np.ndarray, setting: str) -> tuple[np.ndarray, ClassSet]:
    """Map AI4Mars mask values (0 soil, 1 bedrock, 2 sand, 3 big rock, 255 ignore) to a class setting's ids."""
    if setting not in AI4MARS_CLASS_SETTINGS:
        raise ValueError(f"unknown AI4Mars class setting {setting!r}; choose {', '.join(AI4MARS_CLASS_SETTINGS)}")
    names = tuple(setting.split(","))
    classes = ClassSet(names, tuple(MARS.colors[i % 3] for i in range(len(names))))
    lut = np.full(256, UNKNOWN, dtype=np.uint8)
    for value, name in AI4MARS_CLASS_SETTINGS[setting].items():
        lut[value] = classes.index(name)
    return lut[mask], classes


def load_ai4mars(root: Path, setting: str = "soil,bedrock,sand") -> list[LabelledImage]:
    """Load the AI4Mars MSL gold set: ``images_256/<id>.jpg`` (grayscale) and ``masks_256/<id>.png``."""
    root = Path(root)
    images = sorted((root / "images_256").glob("*.jpg"))
    if not images:
        raise FileNotFoundError(f"no AI4Mars images under {root / 'images_256'}")
    out = []
    for path in images:
        gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        mask_path = root / "masks_256" / f"{path.stem}.png"
        mask = cv2.imread(str(mask_path), cv2.IMREAD_GRAYSCALE)
        if gray is None or mask is None:
            raise ValueError(f"AI4Mars {path.stem}: unreadable image or mask ({path}, {mask_path})")
        labels, classes = ai4mars_labels(mask, setting)
        out.append(LabelledImage(path.stem, gray, labels, classes))
    return out


def _sclk(image_id: str) -> tuple[int, str]:
    """Spacecraft clock of an MSL Navcam product id (``NLB_427501146EDR_...`` -> 427501146), for time order."""
    digits = image_id[4:13]
    return (int(digits) if digits.isdigit() else 0, image_id)


_SITE = re.compile(r"_[A-Z](\d{3})\d{4}")


def ai4mars_site(image_id: str) -> str:
    """The MSL site of a Navcam product id (``NLA_409036068EDR_F0051606NCAM...`` -> ``005``), else the id."""
    m = _SITE.search(image_id)
    return m.group(1) if m else image_id


def ai4mars_split(ids: list[str], *, test_fraction: float = 0.5) -> tuple[list[str], list[str]]:
    """The fixed AI4Mars split by site, in time: sites ordered by their first spacecraft clock, whole sites to
    the training side until it holds ``1 - test_fraction`` of the images, the later sites to the test side. No
    site (and so no drive: frames taken seconds apart) is on both sides."""
    ids = sorted(ids, key=_sclk)
    sites = list(dict.fromkeys(ai4mars_site(i) for i in ids))
    want = (1 - test_fraction) * len(ids)
    train_sites: set[str] = set()
    held = 0
    for site in sites:
        n = sum(ai4mars_site(i) == site for i in ids)
        if held and abs(held + n - want) > abs(held - want):
            break
        train_sites.add(site)
        held += n
    return [i for i in ids if ai4mars_site(i) in train_sites], [i for i in ids if ai4mars_site(i) not in train_sites]
