"""Simulator speed: env steps/s (1 robot + 30 pedestrians, walls, labelling) vs PySocialForce.

Both engines start from the same state (positions, velocities toward the goals, goals, walls of
the ``crowd_navigation`` layout plus two interior walls) and advance the same simulated time
per step (0.1 s). Ours: one ``CrowdEnv`` step = built-in policies for every agent + 2 pymunk
steps of 0.05 s + observations + reward; every 78 steps (one 8 s window at 5 Hz) the window is
labelled (``stars.labels.label_actions`` and ``robot_labels``). PySocialForce (optional, the
``bench`` extra: ``pip install pysocialforce``) runs its default extended social force with the
same walls as obstacle lines (its default 10 points per metre), ``step_width = 0.1``.
Also reports windows/s of ``generate_store`` (the whole catalogue, balanced mix, one worker).
Each engine runs ``--repeat`` times, interleaved; the best run of each is reported.

Run on one core::

    OMP_NUM_THREADS=1 NUMBA_NUM_THREADS=1 python bench/bench_sim.py [--steps 400] [--json out.json]
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

DT = 0.1
N_PEDS = 30


def start_state(seed: int = 0):
    from scenarios.catalogue import load_catalogue

    fam = load_catalogue()["crowd_navigation"]
    spec = fam.sample(np.random.default_rng(seed), num_pedestrians=N_PEDS)
    extra = np.array([[-3.0, 3.5, -3.0, 5.5], [3.0, -5.5, 3.0, -3.5]])  # two interior walls
    spec.walls = np.concatenate([spec.walls, extra])
    return spec


def bench_ours(spec, steps: int) -> dict:
    from sim.env import CrowdEnv
    from stars.labels import label_actions, robot_labels

    # everyone stays for the whole run, as in PySocialForce (no one leaves at a goal)
    env = CrowdEnv(spec=spec, control_rate=1 / DT, max_cycles=10**9, leave_at_goal=False)
    env.reset(seed=0)
    window = 78
    buf = np.zeros((spec.num_agents, window // 2 + 1, 3))
    valid = np.ones(buf.shape[:2], bool)
    t0 = time.perf_counter()
    for k in range(steps):
        env.step_array(env.builtin_actions())
        if k % 2 == 0:
            j = (k // 2) % buf.shape[1]
            buf[:, j, :2] = env.pos
            buf[:, j, 2] = env.heading
        if (k + 1) % window == 0:
            label_actions(buf, valid, 0, 5.0)
            robot_labels(buf, valid, 0, 5.0, goal=spec.goal[0])
    dt = time.perf_counter() - t0
    return {"engine": "stars CrowdEnv (pymunk, labelling)", "steps": steps, "seconds": dt}


def bench_psf(spec, steps: int) -> dict | None:
    try:
        logging.disable(logging.CRITICAL)
        import pysocialforce as psf
    except ImportError:
        return None
    e = spec.waypoints[:, 0] - spec.pos
    e /= np.linalg.norm(e, axis=1, keepdims=True)
    state = np.concatenate([spec.pos, e * spec.speed[:, None], spec.goal], axis=1)
    obstacles = [(w[0], w[2], w[1], w[3]) for w in spec.walls]  # (x0, x1, y0, y1)
    cfg = Path(tempfile.mkdtemp()) / "psf.toml"
    cfg.write_text(f"[scene]\nstep_width = {DT}\nenable_group = false\n")
    sim = psf.Simulator(state.copy(), obstacles=obstacles, config_file=str(cfg))
    sim.step(2)  # numba compilation outside the timing
    sim = psf.Simulator(state.copy(), obstacles=obstacles, config_file=str(cfg))
    t0 = time.perf_counter()
    sim.step(steps)
    dt = time.perf_counter() - t0
    return {"engine": f"PySocialForce {getattr(psf, '__version__', '')} (walls)".replace("  ", " "),
            "steps": steps, "seconds": dt}


def bench_generate(count: int) -> dict:
    from sim.generate import generate_store

    with tempfile.TemporaryDirectory() as d:
        generate_store(Path(d) / "g.h5", count=3, seed=99, progress=False)  # warm imports
        t0 = time.perf_counter()
        generate_store(Path(d) / "g.h5", count=count, seed=0, progress=False)
        return {"windows": count, "seconds": time.perf_counter() - t0}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--windows", type=int, default=60)
    ap.add_argument("--repeat", type=int, default=3, help="interleaved runs per engine; the best counts")
    ap.add_argument("--json", default=None, help="also write the results here")
    a = ap.parse_args(argv)
    spec = start_state()
    # interleave the engines and keep each one's best run: on a shared machine the load
    # changes from second to second, and the best run is the least disturbed
    ours, theirs = [], []
    for _ in range(a.repeat):
        ours.append(bench_ours(spec, a.steps))
        theirs.append(bench_psf(spec, a.steps))
    rows = [min(ours, key=lambda r: r["seconds"])]
    psf_row = None if theirs[0] is None else min(theirs, key=lambda r: r["seconds"])
    if psf_row is None:
        print("PySocialForce is not installed (pip install 'stars-socialnav[bench]'); comparison skipped")
    else:
        rows.append(psf_row)
    print(f"\n1 robot + {N_PEDS} pedestrians, {len(spec.walls)} wall segments, {DT} s per step, one core\n")
    print("| engine | steps | steps/s | simulated s per wall s |")
    print("|---|---:|---:|---:|")
    for r in rows:
        r["steps_per_s"] = r["steps"] / r["seconds"]
        print(f"| {r['engine']} | {r['steps']} | {r['steps_per_s']:.0f} | {r['steps_per_s'] * DT:.1f} |")
    out = {"env": rows}
    if psf_row is not None:
        ratio = rows[0]["steps_per_s"] / psf_row["steps_per_s"]
        out["ratio_vs_pysocialforce"] = ratio
        print(f"\nratio stars / PySocialForce: {ratio:.2f}x (target >= 3x)")
    g = bench_generate(a.windows)
    g["windows_per_s"] = g["windows"] / g["seconds"]
    out["generate"] = g
    print(f"generate_store: {g['windows']} windows (8 s at 5 Hz, whole catalogue) in {g['seconds']:.1f} s "
          f"= {g['windows_per_s']:.1f} windows/s on one worker")
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
