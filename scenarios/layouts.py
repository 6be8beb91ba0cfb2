"""Layouts: the static maps scenario families are written over.

A layout is code (walls and free space from a few parameters); a family file (TOML) picks one by
name and may override its parameters. Coordinates are metres; the free space is a union of
axis-aligned rectangles, used to check that a family's start and goal regions are reachable.

============  =======================================================  ==========================
name          shape                                                    parameters (default)
============  =======================================================  ==========================
corridor      straight corridor along x, centred at the origin         length (20), width (3)
cross         two corridors crossing at the origin (intersection)      length (20), width (3)
corner        L-shaped corridor: west arm along x, north arm along y   length (12), width (2.5)
doorway       two rooms side by side, joined by a door in x = 0        size (12), door (1.2)
open          square room centred at the origin                       size (14)
============  =======================================================  ==========================
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stars.vocab import ACTIONS

LATERAL_MODES = ("avoid", "overtake")
"""Modes that move a pedestrian sideways past or away from the robot: they need lateral room."""
MIN_LATERAL_WIDTH = 2.4
"""Narrowest passage (m) in which avoid and overtake can still be expressed."""


@dataclass(frozen=True)
class Layout:
    """A built layout: wall segments, free-space rectangles and the modes it can express."""

    name: str
    walls: np.ndarray
    """``[W, 4]`` float64 segments ``x0, y0, x1, y1``."""
    free: np.ndarray
    """``[R, 4]`` free-space rectangles ``xmin, xmax, ymin, ymax``."""
    min_width: float
    """Narrowest passage of the layout, metres."""
    params: dict

    @property
    def modes(self) -> tuple[str, ...]:
        """Robot-relative modes this layout can express."""
        if self.min_width < MIN_LATERAL_WIDTH:
            return tuple(m for m in ACTIONS if m not in LATERAL_MODES)
        return ACTIONS

    def inside(self, pts: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """``pts [..., 2]`` -> ``[...]`` bool: inside one free rectangle, ``margin`` from its edges."""
        p = np.asarray(pts, dtype=float)[..., None, :]
        f = self.free
        ok = ((p[..., 0] >= f[:, 0] + margin) & (p[..., 0] <= f[:, 1] - margin)
              & (p[..., 1] >= f[:, 2] + margin) & (p[..., 1] <= f[:, 3] - margin))
        return ok.any(axis=-1)


def _box(x0, x1, y0, y1) -> list[list[float]]:
    return [[x0, y0, x1, y0], [x1, y0, x1, y1], [x1, y1, x0, y1], [x0, y1, x0, y0]]


def corridor(length: float = 20.0, width: float = 3.0) -> Layout:
    h, w = length / 2, width / 2
    walls = _box(-h, h, -w, w)
    return Layout("corridor", np.array(walls, float), np.array([[-h, h, -w, w]], float), width,
                  {"length": length, "width": width})


def cross(length: float = 20.0, width: float = 3.0) -> Layout:
    h, w = length / 2, width / 2
    walls = []
    for sx in (-1, 1):
        for sy in (-1, 1):
            walls.append([sx * w, sy * w, sx * h, sy * w])
            walls.append([sx * w, sy * w, sx * w, sy * h])
    walls += [[-h, -w, -h, w], [h, -w, h, w], [-w, -h, w, -h], [-w, h, w, h]]
    free = [[-h, h, -w, w], [-w, w, -h, h]]
    return Layout("cross", np.array(walls, float), np.array(free, float), width,
                  {"length": length, "width": width})


def corner(length: float = 12.0, width: float = 2.5) -> Layout:
    w, L = width / 2, length
    walls = [
        [-L, -w, w, -w], [w, -w, w, L],  # outer
        [-L, w, -w, w], [-w, w, -w, L],  # inner (the blind corner is at (-w, w))
        [-L, -w, -L, w], [-w, L, w, L],  # caps
    ]
    free = [[-L, w, -w, w], [-w, w, -w, L]]
    return Layout("corner", np.array(walls, float), np.array(free, float), width,
                  {"length": length, "width": width})


def doorway(size: float = 12.0, door: float = 1.2) -> Layout:
    h, hy, d = size / 2, size / 4, door / 2
    walls = _box(-h, h, -hy, hy) + [[0.0, -hy, 0.0, -d], [0.0, d, 0.0, hy]]
    free = [[-h, 0.0, -hy, hy], [0.0, h, -hy, hy], [-1.0, 1.0, -d, d]]
    return Layout("doorway", np.array(walls, float), np.array(free, float), door,
                  {"size": size, "door": door})


def open_room(size: float = 14.0) -> Layout:
    h = size / 2
    return Layout("open", np.array(_box(-h, h, -h, h), float), np.array([[-h, h, -h, h]], float),
                  size, {"size": size})


LAYOUTS = {"corridor": corridor, "cross": cross, "corner": corner, "doorway": doorway,
           "open": open_room}
"""Layout name -> builder; a builder's keyword arguments are the layout's parameters."""

LAYOUT_PARAMS = {
    "corridor": {"length": (4.0, 200.0), "width": (1.0, 20.0)},
    "cross": {"length": (4.0, 200.0), "width": (1.0, 20.0)},
    "corner": {"length": (3.0, 100.0), "width": (1.0, 20.0)},
    "doorway": {"size": (4.0, 100.0), "door": (0.6, 10.0)},
    "open": {"size": (2.0, 200.0)},
}
"""Layout name -> parameter -> allowed (min, max)."""
