"""Data-path throughput: edge-feature construction, collate, and reading batches from a store.

Single thread (OMP/MKL/OpenBLAS and torch at 1 thread). Prints a Markdown table of windows/s
with the machine's core count; the issue's target is edge features at N=16, T=40 of at least
5,000 windows/s on one core.

    .venv/bin/python bench/bench_data.py [--seconds 2] [--windows 2048] [--json out.json]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)

from stars.batch import Window, WindowDataset, collate, make_loader  # noqa: E402
from stars.graph import edge_features  # noqa: E402
from stars.record import DatasetInfo, Scenario  # noqa: E402
from stars.store import write_store  # noqa: E402

INFO = DatasetInfo(name="bench", node_label_vocabs={"cause": ("a", "b", "c")},
                   graph_label_vocabs={"competence": ("low", "high")})


def random_window(rng, n: int, t: int, group: str) -> Scenario:
    """A crowd of random walkers; ~10% of agent-steps missing (agents entering and leaving)."""
    start = rng.normal(scale=4.0, size=(n, 1, 2))
    steps = rng.normal(scale=0.1, size=(n, t, 2)).cumsum(axis=1)
    xy = start + steps
    heading = rng.uniform(-np.pi, np.pi, size=(n, t, 1))
    valid = rng.random((n, t)) > 0.1
    valid[:2] = True
    return Scenario(tau=np.r_[0, np.ones(n - 1, int)], tracks=np.concatenate([xy, heading], -1), valid=valid,
                    node_labels={"cause": rng.integers(-1, 3, n)}, graph_labels={"competence": int(rng.integers(2))},
                    group=group, rate=5.0)


def rate(fn, seconds: float, per_call: int) -> tuple[float, float]:
    """Windows per wall second and per CPU second of this process, best of 3 rounds.

    On a shared machine the CPU-second figure is what one free core would give (the wall
    figure also counts time the scheduler gave to other processes).
    """
    fn()
    best_wall = best_cpu = 0.0
    for _ in range(3):
        calls, t0, c0 = 0, time.perf_counter(), time.process_time()
        while (dt := time.perf_counter() - t0) < seconds / 3:
            fn()
            calls += 1
        dc = max(time.process_time() - c0, 1e-9)
        best_wall = max(best_wall, calls * per_call / dt)
        best_cpu = max(best_cpu, calls * per_call / dc)
    return best_wall, best_cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=2.0, help="time per measurement")
    ap.add_argument("--windows", type=int, default=2048, help="windows in the on-disk store")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures as JSON here")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    rows = []

    for n, t in ((16, 40), (31, 20)):
        pool = [random_window(rng, n, t, "g") for _ in range(64)]  # distinct windows, not one cache-hot
        cycle = iter(range(10**12))

        def one(pool=pool, cycle=cycle):
            w = pool[next(cycle) % len(pool)]
            edge_features(w.tracks, w.valid)

        rows.append((f"edge features, one window per call, N={n} T={t}", rate(one, args.seconds, 1)))
        tracks = np.stack([random_window(rng, n, t, "g").tracks for _ in range(32)])
        valid = np.ones((32, n, t), bool)
        batch = lambda tr=tracks, va=valid: edge_features(tr, va)  # noqa: E731
        rows.append((f"edge features, batch of 32, N={n} T={t}", rate(batch, args.seconds, 32)))
        items = [Window(random_window(rng, n, t, "g"), k, 0, INFO) for k in range(32)]
        rows.append((f"collate (padding + edge features + tensors), B=32, N={n} T={t}",
                     rate(lambda it=items: collate(it), args.seconds, 32)))

    with tempfile.TemporaryDirectory(dir=".") as tmp:
        for n_max, t in ((16, 40), (31, 20)):
            path = Path(tmp) / f"bench_{n_max}_{t}.h5"
            gen = (random_window(rng, int(rng.integers(2, n_max + 1)), t, f"g{k % 64}") for k in range(args.windows))
            t0 = time.perf_counter()
            c0 = time.process_time()
            write_store(path, INFO, gen)
            rows.append((f"write store (validate + compress), N<={n_max} T={t}",
                         (args.windows / (time.perf_counter() - t0), args.windows / (time.process_time() - c0))))
            ds = WindowDataset(path)
            order = np.random.default_rng(1).permutation(len(ds))
            pos = iter(range(10**12))

            def read_one(ds=ds, order=order, pos=pos):
                ds[int(order[next(pos) % len(order)])]

            rows.append((f"read one window at random, N<={n_max} T={t}", rate(read_one, args.seconds, 1)))
            loader = make_loader(ds, batch_size=32, shuffle=True, seed=0)
            limit = max(1, args.windows // 32)

            def epoch(loader=loader, limit=limit):
                for k, _ in enumerate(loader):
                    if k + 1 >= limit:
                        break

            per_epoch = 32 * limit
            rows.append((f"read + collate batches of 32 from disk (shuffled), N<={n_max} T={t} "
                         f"({path.stat().st_size / 1e6:.1f} MB store)", rate(epoch, args.seconds, per_epoch)))

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"# bench_data: os.cpu_count() = {os.cpu_count()}, load average {load:.2f}, "
          f"torch threads = {torch.get_num_threads()}, "
          f"numpy {np.__version__}, torch {torch.__version__}, {platform.processor() or platform.machine()}")
    print()
    print("| measurement | windows/s (wall) | windows per CPU-second |")
    print("|---|---:|---:|")
    for name, (wall, cpu) in rows:
        print(f"| {name} | {wall:,.0f} | {cpu:,.0f} |")
    wall, cpu = rows[0][1]
    print()
    print(f"target: edge features at N=16, T=40 >= 5,000 windows/s on one core: "
          f"{'met' if cpu >= 5000 else 'NOT met'} ({cpu:,.0f} per CPU-second, {wall:,.0f}/s wall, "
          f"one window per call)")
    if args.json:
        args.json.write_text(json.dumps({"cpu_count": os.cpu_count(), "load_average": load,
                                         "rows": {k: {"wall": w, "cpu": c} for k, (w, c) in rows}}, indent=1))


if __name__ == "__main__":
    main()
