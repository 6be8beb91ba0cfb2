"""The scenario catalogue: families declared in TOML, validated on load, sampled per episode.

A family file (see ``docs/simulator.md`` for the full format) names a layout, the robot's start,
goal, speed and style ranges, and one or more pedestrian groups with counts, start and goal
regions, speeds, timing and a mixture of robot-relative modes. ``load_family(path)`` checks
every key and range and raises :class:`stars.errors.UserError` naming the file and key.
``Family.sample(rng)`` draws one :class:`EpisodeSpec`: plain arrays the simulator turns into
bodies. Nothing here imports the simulator.

This module holds the loader (``load_family``, ``load_catalogue``) and the selection
(``focus_weights``, ``select``), and re-exports the public names of the modules it was split
into, so ``from scenarios.catalogue import ...`` serves every caller: ``scenarios.spec`` (the
constants, :class:`Region`, :class:`RobotSpec`, :class:`GroupSpec`, :class:`EpisodeSpec`),
``scenarios.family`` (:class:`Family` and its sampler) and ``scenarios.schema`` (the TOML
validation: ``parse_family``, ``check_rate``, ``read_toml``, the start-density limit).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from scenarios.family import Family
from scenarios.schema import (
    MAX_START_DENSITY,
    SAME_DIRECTION_MODES,
    check_rate,
    parse_family,
    read_toml,
    start_area,
    start_density,
)
from scenarios.spec import (
    LINK_CODE,
    LINKS,
    PED_MASS,
    PED_MAX_ACCEL,
    PED_RADIUS,
    PHYSICS_RATE,
    ROBOT_MASS,
    ROBOT_MAX_ACCEL,
    ROBOT_RADIUS,
    EpisodeSpec,
    GroupSpec,
    Region,
    RobotSpec,
)
from stars.errors import UserError
from stars.vocab import ACTIONS

__all__ = [
    "FAMILIES_DIR", "LINKS", "LINK_CODE", "MAX_START_DENSITY", "PED_MASS", "PED_MAX_ACCEL",
    "PED_RADIUS", "PHYSICS_RATE", "ROBOT_MASS", "ROBOT_MAX_ACCEL", "ROBOT_RADIUS",
    "SAME_DIRECTION_MODES", "EpisodeSpec", "Family", "GroupSpec", "Region", "RobotSpec",
    "check_rate", "focus_weights", "load_catalogue", "load_family", "parse_family", "read_toml",
    "select", "start_area", "start_density",
]

FAMILIES_DIR = Path(__file__).parent / "families"
"""Where the built-in catalogue lives (one ``*.toml`` file per family)."""


def load_family(path: str | Path) -> Family:
    """Read and validate one family file; errors name the file and key."""
    path = Path(path)
    return parse_family(read_toml(path), str(path), default_name=path.stem)


def load_catalogue(paths=None) -> dict[str, Family]:
    """Families by name, in file-name order.

    ``paths``: ``None`` (the built-in catalogue), or files and folders (every ``*.toml`` in a
    folder). Two families with the same name are an error.
    """
    if paths is None:
        paths = [FAMILIES_DIR]
    if isinstance(paths, str | Path):
        paths = [paths]
    files: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            files += sorted(p.glob("*.toml"))
        elif p.exists():
            files.append(p)
        else:
            raise UserError(f"{p}: no such scenario file or folder")
    out: dict[str, Family] = {}
    for f in files:
        fam = load_family(f)
        if fam.name in out:
            raise UserError(f"{f}: name: family {fam.name!r} is already defined in {out[fam.name].path}")
        out[fam.name] = fam
    if not out:
        raise UserError(f"no scenario families found in {', '.join(map(str, paths))}")
    return out


def focus_weights(families: list[Family], label_mix: dict[str, float]) -> dict[str, float]:
    """Probabilities of drawing each focus intent so that windows carry pedestrians in the
    proportions of ``label_mix``, counting everyone: focus groups *and* the others (background
    crowds, the second group of a two-group family), which take their own mixtures.

    A window focused on ``m`` picks uniformly among the families that can express it; its
    expected per-mode counts (:meth:`Family.expected_counts`) form column ``m`` of ``A``, and
    the weights solve ``A p = label_mix`` by non-negative least squares (normalised). Intents
    no family can focus on get 0. Counts are assigned modes: a mode that never engages is
    stored as not_consider, so measured not_consider counts run a little higher.
    """
    from scipy.optimize import nnls

    names = [m for m in ACTIONS if any(g.focus and g.modes.get(m, 0) > 0 for f in families for g in f.groups)]
    if not names:
        return {m: 0.0 for m in ACTIONS}
    cols = []
    for m in names:
        ks = [f for f in families if any(g.focus and g.modes.get(m, 0) > 0 for g in f.groups)]
        w = np.array([f.weight for f in ks], float)
        rows = [f.expected_counts(m, label_mix) for f in ks]
        if np.all(w == w[0]) or w.sum() <= 0:  # as the family draw: uniform
            cols.append(np.mean(rows, axis=0))
        else:
            cols.append(np.average(rows, axis=0, weights=w))
    a = np.stack(cols, 1)
    t = np.array([max(float(label_mix.get(m, 0.0)), 0.0) for m in ACTIONS])
    p, _ = nnls(a, t / max(t.sum(), 1e-12))
    p = np.where(np.array([label_mix.get(m, 0.0) > 0 for m in names]), p, 0.0)
    if p.sum() <= 0:
        p = np.array([float(label_mix.get(m, 0.0) > 0) for m in names])
    p = p / p.sum()
    out = dict.fromkeys(ACTIONS, 0.0)
    out.update({m: float(w) for m, w in zip(names, p, strict=True)})
    return out


def select(catalogue: dict[str, Family], names: str | list[str] | None) -> list[Family]:
    """Pick families by name (comma-separated string or list); ``None`` = all, in catalogue order."""
    if names is None or names == "" or names == "all":
        return list(catalogue.values())
    given = names
    if isinstance(names, str):
        names = [n.strip() for n in names.split(",") if n.strip()]
    else:
        names = [str(n).strip() for n in names if str(n).strip()]
    if not names:
        raise UserError(f"--scenarios: no family named in {given!r}; known: {', '.join(catalogue)}")
    missing = [n for n in names if n not in catalogue]
    if missing:
        raise UserError(f"--scenarios: unknown family {missing[0]!r}; known: {', '.join(catalogue)}")
    return [catalogue[n] for n in names]
