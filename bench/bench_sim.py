"""Simulator and generation speed, side by side in one run: env vs PySocialForce vs pymunk alone.

1. **Env step at 3 and 30 pedestrians**, with walls and without. All engines start from the
   same state (positions, velocities toward the goals, goals; walls of the ``crowd_navigation``
   layout plus two interior walls, 60 m in all) and advance 0.1 s per step:
   - *stars*: one ``CrowdEnv.step_array(builtin_actions())`` (built-in policies for every
     agent, 2 pymunk steps of 0.05 s, observations, reward), the state recorded every other
     step, and every 78 steps (one 8 s window at 5 Hz) the window labelled
     (``stars.labels.label_actions`` and ``robot_labels``);
   - *PySocialForce* (optional, the ``bench`` extra: ``pip install pysocialforce``): its default
     extended social force, walls as obstacle lines at its default 10 points per metre,
     ``step_width = 0.1``;
   - *pymunk alone* (the floor): the same bodies and walls, velocities set in bulk
     (``pymunk.batch``), 2 steps of 0.05 s, positions read back in bulk.
2. **The vector env** (``sim.vector.CrowdVectorEnv``): ``--envs`` starts of table 1's kind
   (seeds 0, 1, ...) stepped in lockstep by one ``step(None)`` (built-in policies, physics,
   observations, reward), recorded and labelled as above; CPU ms per *episode*-step beside a
   lone ``CrowdEnv``, PySocialForce and pymunk alone on the seed-0 start, interleaved in one run.
   pymunk alone is still one space per episode (every episode is its own space either way).
3. **Scaling over 3-300 pedestrians** at a constant density (0.15 per m^2: an open square room
   that grows with the crowd, its 4 walls, and the same start without walls), the same three
   engines; the log-log slope between neighbouring sizes (1 = linear) and our labelling's share.
4. **Generation**: ``stars generate`` (``sim.generate.generate_store``) windows per CPU-second
   (this process and its workers) with 1 and 2 workers, on the crowded stand-in mix
   (crowd_navigation, robot_crowding, perpendicular_traffic, parallel_traffic) with the balanced
   and the natural label mix, on crowd_navigation alone and on the default (whole catalogue,
   balanced), and the 2-worker speed-up in wall time (which needs two idle CPUs) beside the
   speed-up the runs' CPU seconds allow: one worker's CPU time over the parent's plus half the
   two workers' (what two idle CPUs would give with the windows split evenly, counting none of
   the parent's writing as overlapped with the workers).

Times are CPU seconds of the engine's process (every engine here is single-threaded), so other
load on a shared machine disturbs them less than wall time; each engine runs ``--repeat``
times, interleaved, and the best run counts. Each table prints the load average before and
after it (``load`` in the JSON).

    OMP_NUM_THREADS=1 NUMBA_NUM_THREADS=1 python bench/bench_sim.py [--quick] [--json out.json]
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import math  # noqa: E402
import resource  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

DT = 0.1
WINDOW_STEPS = 78
"""Env steps per labelled window (8 s at 5 Hz recorded from a 10 Hz env)."""
N_PEDS = 30
DENSITY = 30 / 14.0**2
"""Pedestrians per m^2 of the scaling runs (crowd_navigation's 14 m room with 30 people)."""
CROWDED = "crowd_navigation,robot_crowding,perpendicular_traffic,parallel_traffic"


def start_state(n_peds: int = N_PEDS, seed: int = 0, walls: bool = True):
    """The ``crowd_navigation`` family with ``n_peds`` pedestrians and two interior walls."""
    from scenarios.catalogue import load_catalogue

    fam = load_catalogue()["crowd_navigation"]
    spec = fam.sample(np.random.default_rng(seed), num_pedestrians=n_peds)
    extra = np.array([[-3.0, 3.5, -3.0, 5.5], [3.0, -5.5, 3.0, -3.5]])  # two interior walls
    spec.walls = np.concatenate([spec.walls, extra]) if walls else np.zeros((0, 4))
    return spec


def crowd_state(n_peds: int, seed: int = 0, walls: bool = True):
    """``n_peds`` pedestrians crossing an open square room sized for :data:`DENSITY` (without
    its 4 walls: the same start in open space)."""
    from dataclasses import replace

    from scenarios.catalogue import PED_RADIUS
    from scenarios.layouts import open_room
    from stars.vocab import ACTIONS

    rng = np.random.default_rng(seed)
    side = max(8.0, math.sqrt((n_peds + 1) / DENSITY))
    h = side / 2 - 0.6
    lay = open_room(side)
    pos, rad = [np.array([-h, 0.0])], [0.3]
    while len(pos) < n_peds + 1:
        p = rng.uniform(-h, h, 2)
        r = rng.uniform(*PED_RADIUS)
        if (np.linalg.norm(np.array(pos) - p, axis=1) - np.array(rad) - r).min() > 0.15:
            pos.append(p)
            rad.append(r)
    pos = np.array(pos)
    goal = np.clip(-pos + rng.normal(0, 1.0, pos.shape), -h, h)
    goal[0] = (h, 0.0)
    modes = rng.choice([ACTIONS.index(m) for m in ("avoid", "yield", "not_consider")], n_peds + 1)
    modes[0] = -1
    template = start_state(1, seed)
    speed = rng.uniform(1.1, 1.4, n_peds + 1)
    speed[0] = 1.0
    is_robot = np.arange(n_peds + 1) == 0
    return replace(
        template, walls=lay.walls.copy() if walls else np.zeros((0, 4)), pos=pos, waypoints=goal[:, None, :], speed=speed,
        radius=np.array(rad), mass=np.where(is_robot, 30.0, 70.0),
        max_speed=np.where(is_robot, 1.2 * speed, np.maximum(1.9, 1.4 * speed)),
        max_accel=np.where(is_robot, 1.5, 2.5), delay=np.zeros(n_peds + 1), modes=modes,
        group=np.zeros(n_peds + 1, np.int64))


class _Windows:
    """The state recorded every other step and, every :data:`WINDOW_STEPS`, each episode's
    window labelled (``stars.labels``), timed apart: what the env tables add to a step."""

    def __init__(self, specs):
        self.goals = [s.goal[0] for s in specs]
        self.buf = np.zeros((len(specs), specs[0].num_agents, WINDOW_STEPS // 2 + 1, 3))
        self.valid = np.ones(self.buf.shape[1:3], bool)
        self.label_seconds = 0.0

    def after_step(self, k: int, pos, heading, label: bool):
        """After step ``k``, with ``pos [B, N, 2]`` and ``heading [B, N]``."""
        from stars.labels import label_actions, robot_labels

        if k % 2 == 0:
            j = (k // 2) % self.buf.shape[2]
            self.buf[:, :, j, :2] = pos
            self.buf[:, :, j, 2] = heading
        if label and (k + 1) % WINDOW_STEPS == 0:
            tl = time.process_time()
            for win, goal in zip(self.buf, self.goals, strict=True):
                label_actions(win, self.valid, 0, 5.0)
                robot_labels(win, self.valid, 0, 5.0, goal=goal)
            self.label_seconds += time.process_time() - tl


def bench_ours(spec, steps: int, label: bool = True) -> dict:
    """One :class:`sim.env.CrowdEnv` stepping ``steps`` times (built-in actions), recorded and labelled."""
    from sim.env import CrowdEnv

    # everyone stays for the whole run, as in PySocialForce (no one leaves at a goal)
    env = CrowdEnv(spec=spec, control_rate=1 / DT, max_cycles=10**9, leave_at_goal=False)
    env.reset(seed=0)
    rec = _Windows([spec])
    t0 = time.process_time()
    for k in range(steps):
        env.step_array(env.builtin_actions())
        rec.after_step(k, env.pos[None], env.heading[None], label)
    return {"steps": steps, "seconds": time.process_time() - t0, "label_seconds": rec.label_seconds}


def bench_vector(specs, steps: int, label: bool = True) -> dict:
    """``len(specs)`` episodes in one :class:`sim.vector.CrowdVectorEnv`, recorded and labelled
    as :func:`bench_ours` does; the result's ``steps`` counts episode-steps."""
    from sim.vector import CrowdVectorEnv

    venv = CrowdVectorEnv(specs=specs, control_rate=1 / DT, max_cycles=10**9, leave_at_goal=False)
    venv.reset()
    rec = _Windows(specs)
    t0 = time.process_time()
    for k in range(steps):
        venv.step(None)
        rec.after_step(k, venv.pos, venv.heading, label)
    return {"steps": steps * len(specs), "seconds": time.process_time() - t0, "label_seconds": rec.label_seconds}


def _psf():
    try:
        logging.disable(logging.CRITICAL)
        import pysocialforce as psf
    except ImportError:
        return None
    return psf


def bench_psf(spec, steps: int) -> dict | None:
    psf = _psf()
    if psf is None:
        return None
    e = spec.waypoints[:, 0] - spec.pos
    e /= np.linalg.norm(e, axis=1, keepdims=True)
    state = np.concatenate([spec.pos, e * spec.speed[:, None], spec.goal], axis=1)
    obstacles = [(w[0], w[2], w[1], w[3]) for w in spec.walls] or None  # (x0, x1, y0, y1)
    cfg = Path(tempfile.mkdtemp()) / "psf.toml"
    cfg.write_text(f"[scene]\nstep_width = {DT}\nenable_group = false\n")
    sim = psf.Simulator(state.copy(), obstacles=obstacles, config_file=str(cfg))
    sim.step(2)  # numba compilation outside the timing
    sim = psf.Simulator(state.copy(), obstacles=obstacles, config_file=str(cfg))
    t0 = time.process_time()
    sim.step(steps)
    return {"steps": steps, "seconds": time.process_time() - t0}


def bench_floor(spec, steps: int) -> dict:
    """pymunk alone: the same bodies and walls, velocities in and positions out in bulk."""
    import pymunk
    import pymunk.batch

    space = pymunk.Space()
    space.collision_slop, space.iterations, space.collision_bias = 0.005, 20, 1e-5
    for i in range(spec.num_agents):
        body = pymunk.Body(float(spec.mass[i]), math.inf)
        body.position = tuple(spec.pos[i])
        space.add(body, pymunk.Circle(body, float(spec.radius[i])))
    for w in spec.walls:
        space.add(pymunk.Segment(space.static_body, tuple(w[:2]), tuple(w[2:]), 0.02))
    e = spec.waypoints[:, 0] - spec.pos
    e /= np.linalg.norm(e, axis=1, keepdims=True)
    vel = np.zeros((spec.num_agents + (len(spec.walls) > 0), 2))
    vel[: spec.num_agents] = e * spec.speed[:, None]
    put, get = pymunk.batch.Buffer(), pymunk.batch.Buffer()
    put.set_float_buf(vel)
    fv, fp = pymunk.batch.BodyFields.VELOCITY, pymunk.batch.BodyFields.POSITION
    t0 = time.process_time()
    for _ in range(steps):
        pymunk.batch.set_space_bodies(space, fv, put)
        space.step(DT / 2)
        space.step(DT / 2)
        get.clear()
        pymunk.batch.get_space_bodies(space, fp, get)
        np.frombuffer(get.float_buf(), np.float64)
    return {"steps": steps, "seconds": time.process_time() - t0}


def _best(runs):
    runs = [r for r in runs if r is not None]
    if not runs:
        return None
    r = min(runs, key=lambda r: r["seconds"])
    return dict(r, ms_per_step=1e3 * r["seconds"] / r["steps"])


def compare(spec, steps: int, repeat: int) -> dict:
    """Interleaved runs of the three engines on one start state; the best run of each."""
    ours, theirs, floor = [], [], []
    for _ in range(repeat):
        ours.append(bench_ours(spec, steps))
        theirs.append(bench_psf(spec, steps if spec.num_agents < 150 else max(20, steps // 4)))
        floor.append(bench_floor(spec, steps))
    return {"stars": _best(ours), "pysocialforce": _best(theirs), "pymunk": _best(floor)}


def _fmt(x, spec=".3f"):
    return "-" if x is None else format(x, spec)


def bench_generate(scenarios: str | None, count: int, workers: int, mix: str = "balanced") -> dict:
    from sim.generate import GenerateConfig, generate_store

    with tempfile.TemporaryDirectory() as d:
        generate_store(GenerateConfig(out=Path(d) / "w.h5", scenarios=scenarios, count=2 * workers, seed=99,
                                      workers=workers, label_mix=mix, progress=False, summary_file=False))  # warm
        c0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0, p0 = time.perf_counter(), time.process_time()
        res = generate_store(GenerateConfig(out=Path(d) / "g.h5", scenarios=scenarios, count=count, seed=0,
                                            workers=workers, label_mix=mix, progress=False, summary_file=False))
        wall, cpu_parent = time.perf_counter() - t0, time.process_time() - p0
        c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu_workers = (c1.ru_utime - c0.ru_utime) + (c1.ru_stime - c0.ru_stime)
        cpu = cpu_parent + cpu_workers
    return {"windows": count, "workers": workers, "seconds": wall, "cpu_seconds": cpu,
            "cpu_parent_seconds": cpu_parent, "cpu_worker_seconds": cpu_workers,
            "windows_per_s": count / wall, "windows_per_cpu_s": count / cpu,
            "families": res.summary.families,
            "median_agents": res.summary.to_dict()["agents_per_window"]["median"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=4 * WINDOW_STEPS, help="env steps per run (default 312)")
    ap.add_argument("--windows", type=int, default=2048,
                    help="windows per generation run (default 2048: two full batches of "
                         "sim.generate.BATCH_WINDOWS, so that 2 workers each get a whole one)")
    ap.add_argument("--repeat", type=int, default=3, help="interleaved runs per engine; the best counts")
    ap.add_argument("--envs", type=int, default=16, help="episodes of the vector env table (default 16)")
    ap.add_argument("--sizes", default="3,10,30,100,300", help="pedestrian counts of the scaling table")
    ap.add_argument("--quick", action="store_true", help="fewer steps, windows and repeats (a smoke run)")
    ap.add_argument("--only", default="env,vector,scaling,generate", help="parts to run (default all four)")
    ap.add_argument("--json", default=None, help="also write the results here")
    a = ap.parse_args(argv)
    if a.quick:
        a.steps, a.windows, a.repeat = 2 * WINDOW_STEPS, 24, 1
    out: dict = {"machine": f"{os.cpu_count()} CPUs, numpy {np.__version__}"}
    if _psf() is None:
        print("PySocialForce is not installed (pip install 'stars-socialnav[bench]'); its columns are '-'")

    parts = set(a.only.split(","))
    out["load"] = {}
    for name, table in (("env", _env_table), ("vector", _vector_table), ("scaling", _scaling_table),
                        ("generate", _generate_table)):
        if name in parts:
            before = os.getloadavg()[0]
            table(a, out)
            out["load"][name] = [before, os.getloadavg()[0]]
            print(f"\n(load average {before:.1f} before, {os.getloadavg()[0]:.1f} after, on {os.cpu_count()} CPUs)")
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))
    return 0


def _env_table(a, out):
    print(f"\n## Env step ({DT} s simulated, best of {a.repeat}, CPU ms per step)\n")
    print("| pedestrians | walls | stars | PySocialForce | pymunk alone | stars vs PySocialForce | stars / floor |")
    print("|---:|---|---:|---:|---:|---:|---:|")
    rows = []
    for n in (3, N_PEDS):
        for walls in (True, False):
            res = compare(start_state(n, walls=walls), a.steps, a.repeat)
            s, p, f = res["stars"], res["pysocialforce"], res["pymunk"]
            ratio = None if p is None else p["ms_per_step"] / s["ms_per_step"]
            floor = s["ms_per_step"] / f["ms_per_step"]
            rows.append({"pedestrians": n, "walls": walls, **{k: v["ms_per_step"] if v else None for k, v in res.items()},
                         "ratio_vs_pysocialforce": ratio, "ratio_vs_floor": floor})
            print(f"| {n} | {'60 m' if walls else 'none'} | {s['ms_per_step']:.3f} | {_fmt(p and p['ms_per_step'])} "
                  f"| {f['ms_per_step']:.4f} | {_fmt(ratio, '.2f')}x | {floor:.1f}x |")
    out["env"] = rows
    main_row = next(r for r in rows if r["pedestrians"] == N_PEDS and r["walls"])
    if main_row["ratio_vs_pysocialforce"] is not None:
        out["ratio_vs_pysocialforce"] = main_row["ratio_vs_pysocialforce"]
    print("\ntargets at 30: >= 10x PySocialForce with walls, >= 2x without, <= 10x the floor; at 3: >= 1x")


def _vector_table(a, out):
    b = a.envs
    print(f"\n## Vector env step ({b} episodes in lockstep, {DT} s simulated per step, best of {a.repeat}, "
          "CPU ms per episode-step)\n")
    print("| pedestrians | walls | stars, vector env | of which labelling | stars, lone env | PySocialForce "
          "| pymunk alone | vector vs lone | vector vs PySocialForce (higher is better) | vector / floor (lower) |")
    print("|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    rows = []
    for n in (3, N_PEDS):
        for walls in (True, False):
            specs = [start_state(n, seed=s, walls=walls) for s in range(b)]
            vec, lone, theirs, floor = [], [], [], []
            for _ in range(a.repeat):  # interleaved; the best run of each counts
                vec.append(bench_vector(specs, a.steps))
                lone.append(bench_ours(specs[0], a.steps))
                theirs.append(bench_psf(specs[0], a.steps))
                floor.append(bench_floor(specs[0], a.steps))
            v, s1, p, f = (_best(r) for r in (vec, lone, theirs, floor))
            row = {"pedestrians": n, "walls": walls, "envs": b, "vector": v["ms_per_step"],
                   "vector_labelling": 1e3 * v["label_seconds"] / v["steps"], "lone": s1["ms_per_step"],
                   "pysocialforce": p and p["ms_per_step"], "pymunk": f["ms_per_step"],
                   "ratio_vs_lone": s1["ms_per_step"] / v["ms_per_step"],
                   "ratio_vs_pysocialforce": p and p["ms_per_step"] / v["ms_per_step"],
                   "ratio_vs_floor": v["ms_per_step"] / f["ms_per_step"]}
            rows.append(row)
            print(f"| {n} | {'60 m' if walls else 'none'} | {row['vector']:.3f} | {row['vector_labelling']:.3f} "
                  f"| {row['lone']:.3f} "
                  f"| {_fmt(row['pysocialforce'])} | {row['pymunk']:.4f} | {row['ratio_vs_lone']:.2f}x "
                  f"| {_fmt(row['ratio_vs_pysocialforce'], '.2f')}x | {row['ratio_vs_floor']:.1f}x |")
    out["vector"] = rows
    print("\ntargets at 30 (per episode-step): >= 10x PySocialForce with walls, >= 2x without, "
          "<= 10x the floor; at 3: >= 1x")


def _scaling_table(a, out):
    sizes = [int(x) for x in a.sizes.split(",")]
    print(f"\n## Scaling at {DENSITY:.3f} pedestrians per m^2 (open room, 4 walls; CPU ms per step)\n")
    print("| pedestrians | stars | of which labelling | PySocialForce | pymunk alone | stars slope | PySocialForce slope "
          "| stars, no walls | PySocialForce, no walls | pymunk, no walls | stars vs PySocialForce, no walls |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    scal, prev = [], None
    for n in sizes:
        steps = a.steps if n <= 100 else max(WINDOW_STEPS, a.steps // 2)
        reps = max(1, a.repeat - (n > 100))
        res = compare(crowd_state(n), steps, reps)
        nw = compare(crowd_state(n, walls=False), steps, reps)
        s, p, f = res["stars"], res["pysocialforce"], res["pymunk"]
        row = {"pedestrians": n, "stars": s["ms_per_step"], "labelling": 1e3 * s["label_seconds"] / s["steps"],
               "pysocialforce": p and p["ms_per_step"], "pymunk": f["ms_per_step"],
               "stars_no_walls": nw["stars"]["ms_per_step"],
               "pysocialforce_no_walls": nw["pysocialforce"] and nw["pysocialforce"]["ms_per_step"],
               "pymunk_no_walls": nw["pymunk"]["ms_per_step"]}
        slope = psl = None
        if prev is not None:
            k = math.log(n / prev["pedestrians"])
            slope = math.log(row["stars"] / prev["stars"]) / k
            if row["pysocialforce"] and prev["pysocialforce"]:
                psl = math.log(row["pysocialforce"] / prev["pysocialforce"]) / k
        ratio_nw = row["pysocialforce_no_walls"] and row["pysocialforce_no_walls"] / row["stars_no_walls"]
        row.update(slope=slope, pysocialforce_slope=psl, ratio_vs_pysocialforce_no_walls=ratio_nw)
        scal.append(row)
        prev = row
        print(f"| {n} | {row['stars']:.3f} | {row['labelling']:.3f} | {_fmt(row['pysocialforce'])} | {row['pymunk']:.4f} "
              f"| {_fmt(slope, '.2f')} | {_fmt(psl, '.2f')} | {row['stars_no_walls']:.3f} "
              f"| {_fmt(row['pysocialforce_no_walls'])} | {row['pymunk_no_walls']:.4f} | {_fmt(ratio_nw, '.2f')}x |")
    out["scaling"] = scal


def _generate_table(a, out):
    print(f"\n## stars generate ({a.windows} windows of 8 s at 5 Hz, labels included, best of "
          f"{max(1, a.repeat - 1)})\n")
    print("| scenarios | label mix | median agents | workers | wall s | CPU s (parent + workers) | windows/s "
          "| windows per CPU-second | speed-up (wall) | speed-up (CPU-bound) |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    gen = {}
    reps = max(1, a.repeat - 1)
    for name, sc, mix in (("crowded", CROWDED, "balanced"), ("crowded_natural", CROWDED, "natural"),
                          ("crowd_navigation", "crowd_navigation", "natural"), ("default", None, "balanced")):
        runs1, runs2 = [], []
        for _ in range(reps):  # interleaved; the run with the least CPU time counts
            runs1.append(bench_generate(sc, a.windows, 1, mix))
            runs2.append(bench_generate(sc, a.windows, 2, mix))
        one = min(runs1, key=lambda g: g["cpu_seconds"])
        two = min(runs2, key=lambda g: g["cpu_seconds"])
        two["speedup"] = min(g["seconds"] for g in runs1) / min(g["seconds"] for g in runs2)
        two["cpu_speedup"] = one["cpu_seconds"] / (two["cpu_parent_seconds"] + two["cpu_worker_seconds"] / 2)
        gen[name] = {"1": one, "2": two}
        label = "the default mix" if sc is None else ("the crowded 4" if sc == CROWDED else sc)
        for g in (one, two):
            print(f"| {label} | {mix} | {g['median_agents']:g} | {g['workers']} | {g['seconds']:.1f} | "
                  f"{g['cpu_parent_seconds']:.1f} + {g['cpu_worker_seconds']:.1f} | {g['windows_per_s']:.1f} | "
                  f"{g['windows_per_cpu_s']:.1f} | {_fmt(g.get('speedup'), '.2f')} "
                  f"| {_fmt(g.get('cpu_speedup'), '.2f')} |")
    print("\ntargets: >= 100 windows per CPU-second on the crowded mix, >= 1.8x with 2 workers "
          f"(wall time; needs 2 idle CPUs: load average now {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs)")
    out["generate"] = dict(gen["default"]["1"], **gen)  # windows_per_s: the default mix, one worker


if __name__ == "__main__":
    raise SystemExit(main())
