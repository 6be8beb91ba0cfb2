"""Training-step speed of the edge-cost options, side by side with the baseline in one run.

For each configuration and crowd size it builds one batch of ``B`` windows of ``N`` agents over
``T`` steps (half the humans seen over only part of the window, 5% of steps unobserved: a
recorded crowd), one model per option from the same seed, and times full training steps
(forward, loss, backward, gradient clipping, AdamW) round-robin over the options, so that
every option sees the same machine load. It prints graphs/s (``B`` / median step time), the
ratio to the baseline, and for each option the largest ``|mu|`` difference from the baseline
in eval mode (same weights, no dropout), which is float rounding for the exact options (n/a
for ``patch4``, whose token embedding has another shape). The load average at the start and
the end is printed: on a shared machine compare ratios, not absolute rates, across runs.

Options (``stars.config`` fields; docs/model.md, "Training speed"):

- ``pack``: ``edge_pack`` (valid tokens packed, pairs bucketed by count; exact);
- ``fast-dropout``: ``fast_dropout`` (same dropout distribution, another random stream);
- ``bf16``: bfloat16 autocast on CPU (``cpu_bf16``; not exact);
- ``compile``: ``edge_compile`` (``torch.compile`` of the edge Transformer; with ``--compile``,
  its compilation time is printed apart);
- ``patch4``: four steps per token (``patch=4``; a different model);
- ``knn8``: the 8 nearest sources per observer plus every robot pair (``edge_knn=8``; a
  different graph);
- ``exact``: pack + fast-dropout; ``exact+bf16``: and bf16 (the paper's model and graph);
  ``exact+knn8``: pack + fast-dropout + knn8 (float32: the fastest on a CPU without AMX);
  ``all``: pack + fast-dropout + bf16 + knn8.

    .venv/bin/python bench/bench_train_speed.py --configs cpu-ho,cpu-he --sizes 16x40,31x40 --rounds 5
"""

from __future__ import annotations

import argparse
import contextlib
import os
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stars.batch import collate  # noqa: E402
from stars.config import get_config  # noqa: E402
from stars.model import DatasetSpec, StarsVAE  # noqa: E402
from stars.model.testing import random_scenarios, synthetic_info  # noqa: E402

# name -> (config overrides, bf16 autocast, k nearest, exact)
OPTIONS = {
    "baseline": ({}, False, 0, "paper"),
    "pack": ({"edge_pack": True}, False, 0, "exact"),
    "fast-dropout": ({"fast_dropout": True}, False, 0, "same distribution"),
    "bf16": ({}, True, 0, "no"),
    "compile": ({"edge_compile": True}, False, 0, "exact"),
    "patch4": ({"patch": 4}, False, 0, "other model"),
    "knn8": ({"edge_knn": 8}, False, 8, "other graph"),
    "exact": ({"edge_pack": True, "fast_dropout": True}, False, 0, "same distribution"),
    "exact+bf16": ({"edge_pack": True, "fast_dropout": True}, True, 0, "no"),
    "exact+knn8": ({"edge_pack": True, "fast_dropout": True, "edge_knn": 8}, False, 8, "other graph"),
    "all": ({"edge_pack": True, "fast_dropout": True, "edge_knn": 8}, True, 8, "no"),
}


def build(name: str, n: int, t: int, bsz: int, option: str, seed: int = 0):
    overrides, bf16, k, _ = OPTIONS[option]
    info = synthetic_info("syn", d_v=0, window_steps=t)
    cfg = get_config(name, {"num_steps": t, **overrides})
    torch.manual_seed(seed)  # every option starts from the same weights
    model = StarsVAE(cfg, [DatasetSpec.from_info(info, t)])
    # the training pipeline's own collation (raw features; k nearest picked there, as in a run)
    batch = collate(random_scenarios(bsz, info, t, n_range=(n, n), seed=seed + 1, dropout_steps=0.05,
                                     partial=0.5), info=info, scale=False, edge_knn=k)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    return model, batch, opt, bf16


def step(model, batch, opt, bf16: bool, gen) -> None:
    model.train()
    ctx = torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else contextlib.nullcontext()
    with ctx:
        loss = model.loss(model(batch, generator=gen), batch, 0.1)["total"]
    opt.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), 20.0)
    opt.step()


def eval_mu(model, batch, bf16: bool) -> torch.Tensor:
    model.eval()
    ctx = torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else contextlib.nullcontext()
    with torch.no_grad(), ctx:
        return model(batch)["mu"].float()


def bench(name: str, n: int, t: int, bsz: int, options: list[str], rounds: int, warmup: int) -> list[dict]:
    cases = {o: build(name, n, t, bsz, o) for o in options}
    base_mu = eval_mu(cases["baseline"][0], cases["baseline"][1], False)
    # same weights where the parameters have the same shapes (patch changes the token embedding)
    mu_diff = {o: float((eval_mu(m, b, bf) - base_mu).abs().max()) if "patch" not in OPTIONS[o][0] else None
               for o, (m, b, _, bf) in cases.items()}
    gens = {o: torch.Generator().manual_seed(0) for o in options}
    first = {}
    for o, (m, b, opt, bf) in cases.items():  # warm-up (compilation, allocator), timed apart
        t0 = time.perf_counter()
        for _ in range(warmup):
            step(m, b, opt, bf, gens[o])
        first[o] = time.perf_counter() - t0
    times = {o: [] for o in options}
    for _ in range(rounds):
        for o, (m, b, opt, bf) in cases.items():
            t0 = time.perf_counter()
            step(m, b, opt, bf, gens[o])
            times[o].append(time.perf_counter() - t0)
    rows = []
    base = bsz / statistics.median(times["baseline"])
    for o in options:
        gps = bsz / statistics.median(times[o])
        rows.append(dict(config=name, size=f"{n}x{t}", pairs=int(cases[o][1].pair_index.shape[0]),
                         padded=bsz * n * n, option=o, exact=OPTIONS[o][3], graphs_per_s=gps, ratio=gps / base,
                         mu_diff=mu_diff[o], warmup_s=first[o]))
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configs", default="cpu-ho,cpu-he")
    ap.add_argument("--sizes", default="16x40,31x40", help="N x T, comma separated")
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--options", default="baseline,pack,fast-dropout,bf16,patch4,knn8,exact,exact+bf16,all",
                    help=f"from {', '.join(OPTIONS)} (baseline is always run)")
    ap.add_argument("--compile", action="store_true", help="add the torch.compile option")
    ap.add_argument("--rounds", type=int, default=5, help="timed steps per option (round-robin)")
    ap.add_argument("--warmup", type=int, default=1, help="untimed steps per option first")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    options = ["baseline"] + [o for o in args.options.split(",") if o and o != "baseline"]
    if args.compile and "compile" not in options:
        options.append("compile")
    unknown = [o for o in options if o not in OPTIONS]
    if unknown:
        ap.error(f"unknown options {unknown}; known: {', '.join(OPTIONS)}")
    print(f"torch {torch.__version__}, {args.threads} thread(s), batch {args.batch_size}, "
          f"{args.rounds} timed steps per option, round-robin; load average {os.getloadavg()[0]:.2f}")
    print("| config | N x T | option | maths | pairs / padded | graphs/s | x baseline | max abs d mu (eval) | warm-up s |")
    print("|---|---|---|---|---|---:|---:|---:|---:|")
    for name in args.configs.split(","):
        for size in args.sizes.split(","):
            n, t = (int(v) for v in size.split("x"))
            for r in bench(name, n, t, args.batch_size, options, args.rounds, max(args.warmup, 1)):
                print(f"| {r['config']} | {r['size']} | {r['option']} | {r['exact']} | {r['pairs']}/{r['padded']} | "
                      f"{r['graphs_per_s']:.1f} | {r['ratio']:.2f} | "
                      f"{'n/a' if r['mu_diff'] is None else format(r['mu_diff'], '.1e')} | {r['warmup_s']:.1f} |",
                      flush=True)
    print(f"load average at the end {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
