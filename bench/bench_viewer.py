"""Time to write the rerun recording of 100 windows of 8 s (5 Hz) with 16 agents, with and without latents.

    .venv/bin/python bench/bench_viewer.py [--windows 100] [--agents 16] [--repeats 3] [--json out.json]

The process is pinned to one CPU core (and torch to one thread), as the target asks. Measured
side by side in one run:

- ``scene``: ``stars view STORE --group G --out a.rrd`` (read the store, build the frames, send
  every entity with ``send_columns``, write the file); target under 5 s;
- ``scene+latents``: the same with ``--run`` (load the model, encode the episode's windows and
  the PCA sample, attention widths, latent view); the run is a ``cpu-he`` model pretrained on
  one batch (its weights do not change the cost);
- ``log only``: the scene's frames and ``send_columns`` calls alone, without the store or CLI;
- ``encode``: the part of ``--run`` spent loading the model, encoding and fitting the PCA.

Prints a Markdown table of median seconds over ``--repeats``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

TARGET_S = 5.0


def pin_one_core() -> str:
    try:
        cpu = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpu})
        return f"pinned to CPU {cpu}"
    except (AttributeError, OSError):
        return "not pinned (no sched_setaffinity)"


def make_windows(num_windows: int, num_agents: int, seed: int = 0):
    """One episode cut into consecutive 8 s windows: a robot and people walking, with labels."""
    from stars.record import DatasetInfo, Scenario
    from stars.vocab import ACTIONS

    rate, steps = 5.0, 40
    info = DatasetInfo(name="bench", node_label_vocabs={"cause": ACTIONS, "observed": ACTIONS},
                       rate=rate, window_steps=steps)
    rng = np.random.default_rng(seed)
    total = num_windows * steps
    vel = rng.normal(0, 0.8, (num_agents, 1, 2)) + rng.normal(0, 0.1, (num_agents, total, 2))
    xy = rng.uniform(-8, 8, (num_agents, 1, 2)) + np.cumsum(vel, axis=1) / rate
    heading = np.arctan2(vel[..., 1], vel[..., 0])
    tracks = np.concatenate([xy, heading[..., None]], axis=-1)
    valid = rng.random((num_agents, total)) > 0.02
    tau = np.ones(num_agents, np.int64)
    tau[0] = info.robot_code
    walls = np.array([[-20, -20, 20, -20], [20, -20, 20, 20], [20, 20, -20, 20], [-20, 20, -20, -20]], float)
    out = []
    for w in range(num_windows):
        s = slice(w * steps, (w + 1) * steps)
        v = valid[:, s].copy()
        v[:2] = True
        cause = rng.integers(-1, len(ACTIONS), num_agents)
        cause[0] = -1
        out.append(Scenario(tau=tau, tracks=tracks[:, s], valid=v, walls=walls,
                            node_labels={"cause": cause, "observed": np.roll(cause, 1) * (cause >= 0)},
                            group="episode", rate=rate, t0=w * steps / rate,
                            meta={"agents": [f"a{i}" for i in range(num_agents)]}).validate(info))
    return info, out


def timed(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", type=int, default=100)
    ap.add_argument("--agents", type=int, default=16)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = ap.parse_args(argv)

    pinned = pin_one_core()
    import torch

    torch.set_num_threads(1)
    from stars import cli
    from stars.store import write_store
    from stars.train import pretrain
    from stars.viewer.recording import open_recording
    from stars.viewer.scene import log_scene

    info, windows = make_windows(args.windows, args.agents)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        store = tmp / "bench.h5"
        write_store(store, info, windows, splits=["train"] * len(windows))
        print(f"building a cpu-he run on one batch ({pinned}) ...", file=sys.stderr)
        run = pretrain([str(store)], "cpu-he", tmp / "run", seed=0, epochs=1, progress=False,
                       overrides={"max_batches_per_epoch": 1})

        def scene_cli():
            assert cli.main(["view", str(store), "--group", "episode", "--out", str(tmp / "a.rrd")]) == 0

        def latent_cli():
            assert cli.main(["view", str(store), "--group", "episode", "--run", str(run),
                             "--out", str(tmp / "b.rrd")]) == 0

        def log_only():
            with open_recording(tmp / "c.rrd", "bench") as rec:
                log_scene(rec, info, windows)

        def encode_only():
            from stars.store import Store
            from stars.viewer.cli import encode_for_view

            with Store(store) as st:
                encode_for_view(run, st, list(range(len(st))), pca_windows=1000, seed=0, batch_size=32)

        import contextlib
        import io

        with contextlib.redirect_stdout(io.StringIO()):
            t_log = timed(log_only, args.repeats)
            t_scene = timed(scene_cli, args.repeats)
            t_latent = timed(latent_cli, args.repeats)
            t_encode = timed(encode_only, args.repeats)
        size_a = (tmp / "a.rrd").stat().st_size
        size_b = (tmp / "b.rrd").stat().st_size

    steps = args.windows * 40
    rows = [
        ("log only (frames + send_columns)", t_log, None),
        ("stars view (scene)", t_scene, size_a),
        ("stars view --run (scene + latents)", t_latent, size_b),
        ("  of which: load run, encode 100 windows, PCA", t_encode, None),
    ]
    print(f"\n{args.windows} windows x 8 s at 5 Hz ({steps} steps), {args.agents} agents; one core "
          f"({pinned}); median of {args.repeats}\n")
    print("| what | seconds | x target (5 s) | recording MiB |")
    print("|---|---:|---:|---:|")
    for name, t, size in rows:
        mib = f"{size / 2**20:.1f}" if size else ""
        print(f"| {name} | {t:.2f} | {t / TARGET_S:.2f} | {mib} |")
    print(f"\nscene target (< {TARGET_S:g} s without latents): {'met' if t_scene < TARGET_S else 'NOT met'}; "
          f"latents cost {t_latent / t_scene:.1f}x the scene alone")
    if args.json:
        args.json.write_text(json.dumps({"windows": args.windows, "agents": args.agents, "pinned": pinned,
                                         "log_only_s": t_log, "scene_s": t_scene, "scene_latents_s": t_latent, "encode_s": t_encode,
                                         "scene_bytes": size_a, "scene_latents_bytes": size_b}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
