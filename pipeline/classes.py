"""Terrain class sets and the label conventions every module shares.

Label images are ``uint8`` arrays of class ids ``0 .. n-1`` in the order of a :class:`ClassSet`;
``UNKNOWN`` (255) marks pixels or patches with no usable truth (the thesis's "unknown", §4.2.1).
"""

from __future__ import annotations

from dataclasses import dataclass

UNKNOWN: int = 255
"""Label id of unknown / ignored pixels and patches."""


@dataclass(frozen=True)
class ClassSet:
    """An ordered set of terrain class names with display colours.

    Parameters
    ----------
    names : tuple of str
        Class names; the position of a name is its id in label images and probability columns.
    colors : tuple of (int, int, int)
        RGB display colour per class, same order.
    """

    names: tuple[str, ...]
    colors: tuple[tuple[int, int, int], ...]

    def __post_init__(self) -> None:
        if len(self.names) != len(self.colors):
            raise ValueError(f"ClassSet: {len(self.names)} names but {len(self.colors)} colors")
        if len(set(self.names)) != len(self.names):
            raise ValueError(f"ClassSet: duplicate class names in {self.names}")

    def __len__(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        """Id of class ``name``; raises ``ValueError`` naming the known classes."""
        try:
            return self.names.index(name)
        except ValueError:
            raise ValueError(f"unknown class {name!r}; known: {', '.join(self.names)}") from None

    def subset(self, names: tuple[str, ...] | list[str]) -> ClassSet:
        """The classes ``names`` (in that order) with their colours."""
        return ClassSet(tuple(names), tuple(self.colors[self.index(n)] for n in names))


MARS = ClassSet(("rock", "sand", "mixed"), ((40, 40, 40), (235, 220, 180), (160, 120, 90)))
"""The thesis's Mars classes (§4.2): rock, sand, mixed (small rocks over sand)."""

COLOR_MARS = MARS.subset(("rock", "sand"))
"""Class space of the Mars color and range classifiers (§4.2.2, §4.2.4)."""

TEXTURE = ClassSet(("smooth", "rough"), ((200, 200, 255), (90, 60, 30)))
"""Class space of the texture classifier (§4.2.3): smooth = sand, rough = mixed."""

BEACH = ClassSet(("rock", "sand", "grass"), ((90, 80, 70), (230, 215, 170), (70, 150, 60)))
"""The Wingaersheek Beach classes (§4.3)."""
