"""Probe sweep and latent extraction timings (issue 5's speed target).

Prints, side by side in one run:

- the batched sweep (:func:`evaluation.probe.fit_probes`): 6 fractions x 10 seeds for one
  node-level task (~3,000 windows -> ``--items`` labelled pedestrians, 2 d_z features) and three
  binary graph-level tasks (``--windows`` items), on cached latents (random Gaussian clusters of
  the right shape: the timing depends on shapes and epochs, not on the values);
- a naive reference: the same probes one at a time (a plain torch loop with explicit
  standardisation and autograd), timed on a few probes and extrapolated to the sweep;
- latent extraction per window (``stars.encode.encode_store``) for a run folder and a store,
  when ``--run`` and ``--data`` are given.

Target: the full sweep in under 60 s on 2 cores.

    .venv/bin/python bench/bench_probe.py [--threads 2] [--run runs/he --data synthetic.h5]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch


def clusters(n, d, c, seed, p=None):
    rng = np.random.default_rng(seed)
    y = rng.choice(c, size=n, p=p)
    x = rng.normal(size=(c, d))[y] * 0.3 + rng.normal(size=(n, d))
    return x.astype(np.float32), y


def naive_probe(x, y, idx, xv, yv, c, binary, lr, wd, max_epochs, patience):
    xs = torch.from_numpy(x[idx])
    m, s = xs.mean(0), xs.std(0).clamp(min=1e-6)
    xs = (xs - m) / s
    xvs = (torch.from_numpy(xv) - m) / s
    lin = torch.nn.Linear(x.shape[1], 1 if binary else c)
    opt = torch.optim.AdamW(lin.parameters(), lr=lr, weight_decay=wd)
    yt, yvt = torch.from_numpy(y[idx]), torch.from_numpy(yv)
    lossf = (lambda z, t: torch.nn.functional.binary_cross_entropy_with_logits(z[:, 0], t.float())) if binary \
        else torch.nn.functional.cross_entropy
    best, wait, epochs = float("inf"), 0, 0
    for _ in range(max_epochs):
        epochs += 1
        opt.zero_grad()
        lossf(lin(xs), yt).backward()
        opt.step()
        with torch.no_grad():
            v = float(lossf(lin(xvs), yvt))
        if v < best:
            best, wait = v, 0
        else:
            wait += 1
            if wait >= patience:
                break
    return epochs


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", type=int, default=3000)
    ap.add_argument("--items", type=int, default=20000, help="labelled pedestrians of the node task")
    ap.add_argument("--dz", type=int, default=128, help="latent width (readout is 2 d_z)")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--naive-probes", type=int, default=1, help="naive probes timed for the extrapolation")
    ap.add_argument("--run", default=None)
    ap.add_argument("--data", default=None)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    from evaluation.probe import ProbeConfig, fit_probes
    from evaluation.subsets import DEFAULT_FRACTIONS, entry_levels

    fr = DEFAULT_FRACTIONS
    seeds = list(range(args.seeds))
    d = 2 * args.dz
    cfg = ProbeConfig()
    print(f"cores {os.cpu_count()}, torch threads {torch.get_num_threads()}, torch {torch.__version__}")
    print(f"sweep: {len(fr)} fractions x {len(seeds)} seeds; node task {args.items} items x {d} features "
          f"(5 classes), 3 graph tasks {args.windows} items x {d} (binary); 80/10/10 splits")

    tasks = [("node", *clusters(args.items, d, 5, 0, [0.15, 0.1, 0.5, 0.1, 0.15]), 5, False)]
    tasks += [(f"graph{k}", *clusters(args.windows, d, 2, k + 1, [0.3, 0.7]), 2, True) for k in range(3)]
    total, naive_total, per_epoch = 0.0, 0.0, []
    for name, x, y, c, binary in tasks:
        n = len(y)
        tr, va = np.arange(int(0.8 * n)), np.arange(int(0.8 * n), int(0.9 * n))
        levels = entry_levels(y[tr], fr, seeds)
        epochs = [0]
        t = time.perf_counter()
        fit_probes(x[tr], y[tr], levels, len(fr), x[va], y[va], c, binary, cfg,
                   progress=lambda e, a, ep=epochs: ep.__setitem__(0, e))
        dt = time.perf_counter() - t
        total += dt
        print(f"  {name:7s} batched {dt:6.1f} s ({epochs[0]} epochs of the stack)", flush=True)
        # naive: a few probes at the largest fractions (the costly ones), extrapolated per fraction
        t = time.perf_counter()
        naive_epochs = []
        timed = 0.0
        per_fraction = []
        for f in range(len(fr)):
            idx = np.flatnonzero(levels[0] <= f)
            t1 = time.perf_counter()
            k = 0
            for s in range(min(args.naive_probes, len(seeds))):
                idx = np.flatnonzero(levels[s] <= f)
                naive_epochs.append(naive_probe(x[tr], y[tr], idx, x[va], y[va], c, binary,
                                                cfg.lr, cfg.weight_decay, cfg.max_epochs, cfg.patience))
                k += 1
            per_fraction.append((time.perf_counter() - t1) / k)
        timed = time.perf_counter() - t
        naive = sum(per_fraction) * len(seeds)
        naive_total += naive
        print(f"  {name:7s} naive loop ~{naive:6.1f} s (extrapolated from {timed:.1f} s, "
              f"{len(naive_epochs)} probes)", flush=True)
        per_epoch.append(dt / max(epochs[0], 1))
    print(f"full sweep: batched {total:.1f} s vs naive ~{naive_total:.1f} s  (ratio {naive_total / total:.1f}x); "
          f"target < 60 s: {'met' if total < 60 else 'NOT met'}")

    if args.run and args.data:
        from stars.encode import encode_store
        from stars.store import Store
        from stars.train import load_run

        loaded = load_run(args.run)
        with Store(args.data) as s:
            w = len(s)
        encode_store(loaded, args.data, batch_size=64, split="val")  # warm-up
        t = time.perf_counter()
        lat = encode_store(loaded, args.data, batch_size=64)
        dt = time.perf_counter() - t
        print(f"latent extraction ({loaded.config.name}, {args.data}): {w} windows, {len(lat.mu)} nodes in "
              f"{dt:.1f} s = {1000 * dt / w:.2f} ms/window (batch 64, {torch.get_num_threads()} threads)")
    else:
        print("latent extraction: pass --run RUN_DIR --data STORE.h5 to time it")


if __name__ == "__main__":
    main()
