"""Robot style profiles: how the robot drives, drawn per window by ``stars generate``.

A style file (TOML; the built-in one is ``scenarios/robot_styles.toml``) holds one table per
profile::

    [detouring]
    weight = 0.3                 # relative draw weight (>= 0; at least one positive)
    description = "wanders off the direct path"
    speed_scale = [0.9, 1.1]     # x the family's drawn speed (or `speed = [a, b]` m/s, not both)
    clearance = [0.3, 0.6]       # m kept from people (beyond the bodies)
    hesitation = [0.0, 0.0]      # short (0.6 s) stops per second
    jerkiness = [0.0, 0.05]      # AR(1) velocity noise, fraction of speed
    weave = [75.0, 85.0]         # degrees: the planned heading swings +- this around the goal bearing
    weave_period = [5.0, 6.0]    # seconds per full swing (required with weave)
    weave_at = [2.0, 3.0]        # seconds into the episode the weave begins (default 0)
    pause = [2.0, 3.0]           # one planned stop of this many seconds ...
    pause_at = [1.0, 4.0]        # ... starting this many seconds into the episode (required with pause)

Every key but ``weight`` is optional; a key left out keeps the family's own value (speed,
clearance, hesitation, jerkiness) or is off (weave, pause). :func:`draw_robot_style` picks a
profile by weight and draws each range uniformly, in the fixed order of :data:`STYLE_KEYS` (so
the order of keys in the file does not matter); :func:`apply_robot_style` puts the draw into an
episode. Errors name the file and key.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from scenarios.schema import _check_keys, _fail, _number, _range, read_toml

STYLES_FILE = Path(__file__).parent / "robot_styles.toml"
"""The built-in profiles (``--robot-style varied``)."""

STYLE_KEYS: dict[str, tuple[float, float]] = {
    "speed": (0.05, 2.5),
    "speed_scale": (0.05, 3.0),
    "clearance": (0.0, 3.0),
    "hesitation": (0.0, 1.0),
    "jerkiness": (0.0, 1.0),
    "weave": (0.0, 90.0),
    "weave_period": (0.5, 600.0),
    "weave_at": (0.0, 600.0),
    "pause": (0.0, 600.0),
    "pause_at": (0.0, 600.0),
}
"""Range keys of a profile and their allowed bounds (the same as a family's ``[robot]`` where
both have them), in draw order."""
_KEYS = {"weight", "description", *STYLE_KEYS}
NEW_DIMENSIONS = ("weave", "weave_period", "weave_at", "pause", "pause_at")
"""Style values only profiles set (0 = off); always present in a varied episode's style."""


@dataclass(frozen=True)
class RobotStyle:
    """One profile of the style file."""

    name: str
    weight: float
    """Relative draw weight."""
    ranges: tuple[tuple[str, tuple[float, float]], ...]
    """``(key, (min, max))`` for the keys the profile sets, in :data:`STYLE_KEYS` order."""
    description: str = ""


def parse_robot_styles(data: dict, where: str) -> tuple[RobotStyle, ...]:
    """Validate a parsed style file (``where`` names it in errors)."""
    if not isinstance(data, dict) or not data:
        _fail(where, "(top level)", "no profile: expected one table per profile, e.g. [efficient]")
    out = []
    for name, prof in data.items():
        _check_keys(where, name, prof, _KEYS)
        if "weight" not in prof:
            _fail(where, f"{name}.weight", "missing")
        weight = _number(where, f"{name}.weight", prof["weight"], 0.0)
        desc = prof.get("description", "")
        if not isinstance(desc, str):
            _fail(where, f"{name}.description", f"expected a string, got {desc!r}")
        if "speed" in prof and "speed_scale" in prof:
            _fail(where, f"{name}.speed_scale", "give speed (m/s) or speed_scale (x the family's), not both")
        for key, needs in (("weave", "weave_period"), ("pause", "pause_at")):
            if key in prof and needs not in prof:
                _fail(where, f"{name}.{needs}", f"missing (required with {key})")
        for key, part in (("weave_period", "weave"), ("weave_at", "weave"), ("pause_at", "pause")):
            if key in prof and part not in prof:
                _fail(where, f"{name}.{key}", f"given without {part}")
        ranges = tuple((k, _range(where, f"{name}.{k}", prof[k], *STYLE_KEYS[k])) for k in STYLE_KEYS if k in prof)
        out.append(RobotStyle(name=name, weight=weight, ranges=ranges, description=desc))
    if sum(s.weight for s in out) <= 0:
        _fail(where, "weight", "every profile has weight 0; at least one must be positive")
    return tuple(out)


def load_robot_styles(path: str | Path | None = None) -> tuple[RobotStyle, ...]:
    """The profiles of a style file (default: the built-in :data:`STYLES_FILE`)."""
    path = STYLES_FILE if path is None else Path(path)
    return parse_robot_styles(read_toml(path), str(path))


def draw_robot_style(styles, rng: np.random.Generator) -> tuple[str, dict[str, float]]:
    """``(profile name, values)``: a profile by weight, then each of its ranges uniformly."""
    w = np.array([s.weight for s in styles], float)
    prof = styles[int(rng.choice(len(styles), p=w / w.sum()))]
    return prof.name, {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in prof.ranges}


def apply_robot_style(spec, values: dict[str, float]):
    """The episode ``spec`` (:class:`scenarios.catalogue.EpisodeSpec`) with the robot's speed and
    style replaced by a draw of :func:`draw_robot_style` (the family's where the draw is silent).

    The robot's top speed stays 1.2 x its preferred speed, as the catalogue sets it.
    """
    speed = spec.speed.copy()
    max_speed = spec.max_speed.copy()
    if "speed" in values:
        speed[0] = values["speed"]
    elif "speed_scale" in values:
        speed[0] = speed[0] * values["speed_scale"]
    max_speed[0] = 1.2 * speed[0]
    style = dict(spec.style)
    style.update({k: 0.0 for k in NEW_DIMENSIONS})
    style.update({k: v for k, v in values.items() if k not in ("speed", "speed_scale")})
    assert all(math.isfinite(v) for v in style.values())
    return replace(spec, speed=speed, max_speed=max_speed, style=style)
