"""Soak: 1e5 env steps over random families with hostile actions; NaNs, wall crossings, overlaps.

Episodes of ``--episode`` steps (10 Hz) run one after another, each from a random family of the
built-in catalogue plus one family at the start-density cap
(``scenarios.catalogue.MAX_START_DENSITY``: a corridor packed with oncoming pedestrians), until
``--steps`` env steps are done. Every step each agent's action (desired velocity) is drawn from
a hostile mix: its built-in action times 3, a uniform draw from the whole action box
(+-2.5 m/s), full speed toward its nearest wall, full speed toward its nearest neighbour, a
direction reversal every step, or (rarely) NaN / +-inf components. Measured on every step:

- non-finite values in positions, velocities or observations;
- wall crossings: an agent's centre passed through a wall segment between two steps, or stands
  outside the layout's free space by more than 5 cm;
- wall penetration: how far a body reaches into a wall (its radius minus the distance from its
  centre to the segment), the largest seen;
- body overlap: the largest overlap (sum of radii minus centre distance) of two agents in the
  scene, robot-pedestrian and pedestrian-pedestrian separately.

The same figures also come from the built-in policies alone, on fresh episodes: times 3 (as
tests/test_sim_env.py drives them) and as they are (as ``stars generate`` does).

    OMP_NUM_THREADS=1 python bench/bench_soak.py [--steps 100000] [--seed 0] [--json out.json]
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

HOSTILE = ("builtin x3", "uniform", "at wall", "at neighbour", "reverse", "nan/inf")
WEIGHTS = np.array([0.3, 0.25, 0.15, 0.15, 0.14, 0.01])


def dense_family():
    """A corridor whose oncoming group starts at the density cap."""
    import tomllib

    from scenarios.catalogue import FAMILIES_DIR, MAX_START_DENSITY, parse_family

    d = tomllib.loads((FAMILIES_DIR / "frontal_approach.toml").read_text())
    rect = [2.0, 8.0, -1.4, 1.4]
    count = int(MAX_START_DENSITY * (rect[1] - rect[0]) * (rect[3] - rect[2])) + 1
    d["pedestrians"] = [dict(d["pedestrians"][0], count=[count, count], start={"rect": rect})]
    return parse_family(d, "soak: corridor at the density cap", "corridor_at_density_cap")


def _segments_cross(p, q, walls):
    """``[N]`` does the move p -> q cross any wall segment (proper intersection)?"""
    a, b = walls[None, :, :2], walls[None, :, 2:]
    p, q = p[:, None, :], q[:, None, :]

    def orient(u, v, w):
        return np.sign((v[..., 0] - u[..., 0]) * (w[..., 1] - u[..., 1]) - (v[..., 1] - u[..., 1]) * (w[..., 0] - u[..., 0]))

    return ((orient(p, q, a) * orient(p, q, b) < 0) & (orient(a, b, p) * orient(a, b, q) < 0)).any(-1)


def _wall_dist(pos, walls):
    a, b = walls[:, :2], walls[:, 2:]
    ab = b - a
    t = np.clip(((pos[:, None] - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0, 1)
    return np.linalg.norm(pos[:, None] - (a + t[..., None] * ab), axis=-1)  # [N, W]


def hostile_actions(env, rng, prev):
    n = len(env.possible_agents)
    kind = rng.choice(len(HOSTILE), size=n, p=WEIGHTS / WEIGHTS.sum())
    v = env.builtin_actions() * 3.0
    pos = env.pos
    uni = rng.uniform(-2.5, 2.5, (n, 2))
    v = np.where((kind == 1)[:, None], uni, v)
    if len(env.walls):
        a, b = env.walls[:, :2], env.walls[:, 2:]
        ab = b - a
        t = np.clip(((pos[:, None] - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0, 1)
        q = a + t[..., None] * ab
        k = np.argmin(np.linalg.norm(q - pos[:, None], axis=-1), axis=1)
        d = q[np.arange(n), k] - pos
        v = np.where((kind == 2)[:, None], 2.5 * d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9), v)
    d = pos[None] - pos[:, None]
    dist = np.linalg.norm(d, axis=-1) + np.eye(n) * 1e9
    j = np.argmin(dist, axis=1)
    to = d[np.arange(n), j]
    v = np.where((kind == 3)[:, None], 2.5 * to / np.maximum(np.linalg.norm(to, axis=1, keepdims=True), 1e-9), v)
    v = np.where((kind == 4)[:, None], -prev, v)
    bad = rng.choice(np.array([np.nan, np.inf, -np.inf]), size=(n, 2))
    return np.where((kind == 5)[:, None], bad, v)


def soak(steps: int, episode: int, seed: int, mode: str) -> dict:
    """``mode``: ``"hostile"``, ``"builtin_x3"`` or ``"builtin"`` (as ``stars generate`` drives)."""
    from scenarios.catalogue import load_catalogue
    from sim.env import CrowdEnv

    cat = load_catalogue()
    fams = [cat[k] for k in sorted(cat)] + [dense_family()]
    rng = np.random.default_rng(seed)
    out = {"steps": 0, "episodes": 0, "nonfinite": 0, "wall_crossings": 0, "outside": 0,
           "max_wall_penetration_m": 0.0, "max_overlap_robot_ped_m": 0.0, "max_overlap_ped_ped_m": 0.0,
           "worst": {}}
    t0 = time.process_time()
    while out["steps"] < steps:
        fam = fams[int(rng.integers(len(fams)))]
        spec = fam.sample(rng)
        env = CrowdEnv(spec=spec, max_cycles=min(episode, steps - out["steps"]))
        env.reset(seed=int(rng.integers(2**31)))
        prev = np.zeros((spec.num_agents, 2))
        walls, lay = env.walls, fam.layout
        while env.agents:
            before = env.pos.copy()
            if mode == "hostile":
                v = hostile_actions(env, rng, prev)
            else:
                v = env.builtin_actions() * (3.0 if mode == "builtin_x3" else 1.0)
            obs, *_ = env.step_array(v)
            prev = np.nan_to_num(v)
            out["steps"] += 1
            pos, act, r = env.pos, env.active, env.radius
            if not (np.isfinite(pos).all() and np.isfinite(env.vel).all()
                    and all(np.isfinite(o).all() for o in obs.values())):
                out["nonfinite"] += 1
                continue
            p, b0 = pos[act], before[act]
            if len(walls):
                out["wall_crossings"] += int(_segments_cross(b0, p, walls).sum())
                pen = (r[act][:, None] - _wall_dist(p, walls)).max()
                if pen > out["max_wall_penetration_m"]:
                    out["max_wall_penetration_m"] = float(pen)
                    out["worst"]["wall"] = fam.name
            out["outside"] += int((~lay.inside(p, margin=-0.05)).sum())
            d = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
            ov = r[:, None] + r[None] - d
            ok = act[:, None] & act[None] & ~np.eye(len(r), dtype=bool)
            ov = np.where(ok, ov, -np.inf)
            rp, pp = float(ov[0, 1:].max(initial=-np.inf)), float(ov[1:, 1:].max(initial=-np.inf))
            if rp > out["max_overlap_robot_ped_m"]:
                out["max_overlap_robot_ped_m"] = rp
                out["worst"]["robot_ped"] = fam.name
            if pp > out["max_overlap_ped_ped_m"]:
                out["max_overlap_ped_ped_m"] = pp
                out["worst"]["ped_ped"] = fam.name
        out["episodes"] += 1
    out["cpu_seconds"] = time.process_time() - t0
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=100_000, help="hostile env steps (default 1e5)")
    ap.add_argument("--builtin-steps", type=int, default=None,
                    help="steps under the built-in policies, times 3 and as they are (default: --steps each)")
    ap.add_argument("--episode", type=int, default=200, help="steps per episode (default 200)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    other = a.steps if a.builtin_steps is None else a.builtin_steps
    res = {"hostile": soak(a.steps, a.episode, a.seed, "hostile"),
           "builtin_x3": soak(other, a.episode, a.seed + 1, "builtin_x3"),
           "builtin": soak(other, a.episode, a.seed + 2, "builtin")}
    print("\n| actions | env steps | episodes | NaN/inf states | wall crossings | outside (>5 cm) "
          "| max wall penetration | max overlap robot-ped | max overlap ped-ped | CPU s |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for k, r in res.items():
        print(f"| {k} | {r['steps']} | {r['episodes']} | {r['nonfinite']} | {r['wall_crossings']} | {r['outside']} "
              f"| {100 * r['max_wall_penetration_m']:.1f} cm | {100 * r['max_overlap_robot_ped_m']:.1f} cm "
              f"| {100 * r['max_overlap_ped_ped_m']:.1f} cm | {r['cpu_seconds']:.0f} |")
    print("\nworst families:", {k: r["worst"] for k, r in res.items()})
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
