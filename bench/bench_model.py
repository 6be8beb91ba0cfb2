"""Benchmark the STARS models against a straightforward reference, side by side in one run.

For each configuration and size (N agents x T steps) it measures, for our model and for the
reference:

- training throughput (graphs/s: forward + backward + AdamW step on batches of B graphs),
- peak memory of the timed training steps above the state after a warm-up step (parameters,
  gradients, AdamW state, the batch), i.e. what a step needs: CUDA ``max_memory_allocated`` minus
  ``memory_allocated`` at the reset (the absolute peak is printed too); CPU: peak RSS above the
  resident size, the kernel's high-water mark reset first, each case in a fresh subprocess, and
  torch's own allocation peak over one step from the profiler (RSS also holds what glibc keeps
  of freed blocks; ``MALLOC_MMAP_THRESHOLD_=65536`` makes the two agree, at a cost in speed),
  and the bytes autograd saves for
  backward in one training forward (exact on any device),
- inference time per window (eval, batches of B),

and checks that both give the same ``mu`` (same weights, batches where every pair is valid).
"Ours" runs as its configuration says: the paper presets recompute the edge Transformer's layers
in backward (``edge_checkpoint``; identical outputs and gradients, tests/test_model_layers.py);
``--stored`` also times ours with every activation stored, so the two savings (packing and
recomputation) can be told apart. With recomputation the "saved for backward" figure counts the
layers' inputs only; the transient peak of recomputing one layer shows in the peak figure.
Timed batches are realistic: N varies from N/4 to N within a batch (padded to N), half the
humans are seen over only part of the window (entering / leaving) and 5% of steps are unobserved.

The reference is what a direct implementation does: the edge Transformer over the padded
sequences of all ``B x N x N`` pairs, and message passing over all ``N (N - 1)`` ordered pairs
(Ho: ``torch_geometric.nn.TransformerConv`` with our weights copied in; He: our HEAT layers on the
full edge list). Ours packs only the valid pairs and runs them in buckets of similar observed
span, each trimmed to the steps its pairs observe.

    .venv/bin/python bench/bench_model.py --configs cpu-ho,cpu-he --sizes 16x40,31x20 --batches 3
    .venv/bin/python bench/bench_model.py --configs paper-ho,paper-he --device cuda --batches 20
"""

from __future__ import annotations

import argparse
import copy
import ctypes
import gc
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import torch
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stars.config import get_config  # noqa: E402
from stars.model import DatasetSpec, StarsVAE, count_parameters  # noqa: E402
from stars.model.testing import make_batch, random_scenarios, synthetic_info  # noqa: E402


class PygHoCore(nn.Module):
    """HoEncoder with PyG TransformerConv layers (weights copied from ours)."""

    def __init__(self, core):
        super().__init__()
        from torch_geometric.nn import TransformerConv

        self.core = core
        self.convs = nn.ModuleList()
        for conv in core.convs:
            ref = TransformerConv(conv.lin_query.in_features, conv.out_channels, heads=conv.heads,
                                  concat=conv.concat, beta=conv.beta, dropout=conv.dropout,
                                  edge_dim=conv.lin_edge.in_features, root_weight=conv.root_weight)
            ref.load_state_dict(conv.state_dict())
            self.convs.append(ref)

    def forward(self, node_attrs, is_robot, edge_emb, pair_index):
        h = self.core.input(node_attrs, is_robot)
        bsz, n, d = h.shape
        b, i, j = pair_index.unbind(-1)
        edge_index = torch.stack([b * n + j, b * n + i])
        attention = []
        for conv, norm in zip(self.convs, self.core.norms, strict=True):
            out, (_, alpha) = conv(h.reshape(bsz * n, d), edge_index, edge_emb, return_attention_weights=True)
            h = norm(h + self.core.drop(out.view(bsz, n, -1)))
            dense = alpha.new_zeros(bsz, n, n, alpha.shape[-1])
            dense[b, i, j] = alpha
            attention.append(dense.mean(-1))
        return h, attention


def without_checkpointing(model: StarsVAE) -> StarsVAE:
    """Ours with every edge-Transformer activation stored (``edge_checkpoint`` off)."""
    for enc in model.edge_encoders.values():
        enc.checkpoint = False
    return model


def reference_of(model: StarsVAE) -> StarsVAE:
    ref = without_checkpointing(copy.deepcopy(model))
    ref.packed = False
    for enc in ref.edge_encoders.values():
        enc.buckets = 1  # one pass over the full padded token axis
    if ref.variant == "ho":
        ref.core = PygHoCore(ref.core)
    return ref


def setup_store(config_name: str, store_path: str, batch_size: int | None, device, seed: int = 0):
    """A batch of ``B`` windows drawn (seeded) from a store's training split, as the trainer builds it."""
    from stars.batch import Loader, WindowDataset, fit_scaler
    from stars.store import Store
    from stars.train import dataset_specs, to_device

    store = Store(store_path)
    cfg = get_config(config_name)
    bsz = batch_size or cfg.batch_size
    specs = dataset_specs([store], cfg)
    train = WindowDataset.for_config(store, cfg, "train", cache=True)
    train = train.subset(range(min(len(train), 2000)))
    train.scaler = fit_scaler(train)
    torch.manual_seed(seed)
    model = StarsVAE(cfg, specs).to(device)
    first = Loader.for_config(train, cfg, seed=seed, rank=0, world_size=1).draw(0)[0][:bsz]
    return cfg, model, to_device(train.batch(first), device), len(first)


def setup(config_name: str, n: int, t: int, batch_size: int | None, device, seed: int = 0,
          realistic: bool = False):
    over = {"num_steps": t} if config_name.endswith("ho") else {}
    cfg = get_config(config_name, over)
    bsz = batch_size or cfg.batch_size
    info = synthetic_info("bench", d_v=592, robot_attrs=True, window_steps=t)
    torch.manual_seed(seed)
    model = StarsVAE(cfg, [DatasetSpec.from_info(info, t)]).to(device)
    if realistic:
        # timing batches: N varies from N/4 to N (padded to N), half the humans enter or leave
        # during the window, 5% of steps unobserved
        windows = random_scenarios(bsz, info, t, n_range=(max(2, n // 4), n), seed=seed,
                                   dropout_steps=0.05, partial=0.5)
    else:
        # equality batches: every agent valid at every step, so all N (N - 1) pairs are real
        # and the reference's extra pairs are none
        windows = random_scenarios(bsz, info, t, n_range=(n, n), seed=seed, dropout_steps=0.0)
    batch = make_batch(windows, info, pad_to=n)
    from stars.train import to_device

    return cfg, model, to_device(batch, device), bsz


def measure(model, cfg, batch, bsz, batches: int, device) -> dict:
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr)
    gen = torch.Generator(device=device).manual_seed(0)
    amp = torch.autocast("cuda", dtype=torch.float16) if device.type == "cuda" else torch.autocast("cpu", enabled=False)
    scaler = torch.amp.GradScaler("cuda", enabled=device.type == "cuda")

    def step():
        model.train()
        with amp:
            out = model(batch, gen)
            loss = model.loss(out, batch, 0.1)["total"]
        opt.zero_grad(set_to_none=True)
        scaler.scale(loss).backward()
        scaler.step(opt)
        scaler.update()

    def sync():
        if device.type == "cuda":
            torch.cuda.synchronize()

    saved = saved_bytes(model, cfg, batch, gen, amp)
    step()  # warm-up: optimizer state, lazily loaded kernels, allocator pools
    sync()
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats()
        base = torch.cuda.memory_allocated()  # parameters, gradients, AdamW state, the batch
    else:
        base = rss_reset()
    t0 = time.perf_counter()
    for _ in range(batches):
        step()
    sync()
    train_s = time.perf_counter() - t0
    # both devices: the growth above the state after a warm-up step, i.e. what the step itself
    # needs (activations and temporaries); CUDA also reports the absolute peak
    abs_peak = torch.cuda.max_memory_allocated() if device.type == "cuda" else None
    peak = (abs_peak if device.type == "cuda" else rss_peak()) - base
    # after the RSS peak is read: the profiler's own event buffers must not count
    alloc = allocated_peak(step) if device.type == "cpu" else int(peak)
    model.eval()
    with torch.no_grad(), amp:
        model(batch)
        sync()
        t0 = time.perf_counter()
        for _ in range(batches):
            mu = model(batch)["mu"]
        sync()
        infer_s = time.perf_counter() - t0
    return {"graphs_per_s": bsz * batches / train_s, "peak_bytes": int(peak), "saved_bytes": saved,
            "alloc_peak_bytes": alloc, "abs_peak_bytes": abs_peak,
            "infer_ms_per_window": 1e3 * infer_s / (bsz * batches), "mu": mu.float().cpu()}


def _proc_status(field: str) -> int | None:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def rss_reset() -> int:
    """Start a CPU peak-memory measurement; returns the resident bytes it counts from.

    Setup (building batches, models) may have peaked higher than training will, and the
    process's peak RSS only grows, so: free what can be freed, hand glibc's free pages back to
    the OS (``malloc_trim``), and reset the kernel's high-water mark (``/proc/self/clear_refs``,
    Linux). Where that is not possible the lifetime peak is used, which can only undercount.
    """
    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return _proc_status("VmRSS")
    except OSError:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def allocated_peak(step) -> int | None:
    """Peak of the bytes torch holds allocated during one training step, above its start (the
    CPU counterpart of CUDA's ``max_memory_allocated``), from the profiler's memory events."""
    from torch.profiler import ProfilerActivity, profile

    try:
        with profile(activities=[ProfilerActivity.CPU], profile_memory=True) as prof:
            step()
        events = sorted((e.start_ns(), e.nbytes()) for e in prof.profiler.kineto_results.events()
                        if e.name() == "[memory]")
    except (AttributeError, RuntimeError):  # a private profiler API: absent in some versions
        return None
    cur = peak = 0
    for _, nbytes in events:
        cur += nbytes
        peak = max(peak, cur)
    return int(peak)


def rss_peak() -> int:
    """Peak resident bytes since :func:`rss_reset`."""
    hwm = _proc_status("VmHWM")
    return hwm if hwm is not None else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def saved_bytes(model, cfg, batch, gen, amp) -> int:
    """Bytes of the distinct tensors autograd keeps for backward in one training forward:
    an exact, allocator-independent measure of the activation memory."""
    seen: dict[tuple, int] = {}

    def pack(t):
        try:
            key = (t.untyped_storage().data_ptr(), t.device.type)
            seen[key] = t.untyped_storage().nbytes()
        except RuntimeError:  # tensors without storage (e.g. wrappers)
            pass
        return t

    model.train()
    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t), amp:
        out = model(batch, gen)
        model.loss(out, batch, 0.1)["total"]
    params = {p.untyped_storage().data_ptr() for p in model.parameters()}
    return int(sum(v for (ptr, _), v in seen.items() if ptr not in params))


def worker(args) -> dict:
    """One (config, size, implementation) case; prints a JSON line."""
    device = torch.device(args.device)
    if args.size.startswith("store:"):
        cfg, model, batch, bsz = setup_store(args.config, args.size[6:], args.batch_size, device)
    else:
        n, t = map(int, args.size.split("x"))
        cfg, model, batch, bsz = setup(args.config, n, t, args.batch_size, device, realistic=True)
    if args.impl == "reference":
        model = reference_of(model)
    elif args.impl == "ours-stored":
        model = without_checkpointing(model)
    res = measure(model, cfg, batch, bsz, args.batches, device)
    res.pop("mu")
    res.update(config=args.config, size=args.size, impl=args.impl, batch_size=bsz,
               edge_checkpoint=bool(cfg.edge_checkpoint) and args.impl == "ours",
               params=count_parameters(model), pairs=int(len(batch.pair_index)),
               padded_pairs=int(batch.tau.shape[0] * batch.tau.shape[1] ** 2))
    return res


def equal_outputs(config: str, size: str, batch_size, device) -> float:
    n, t = map(int, size.split("x"))
    _, model, batch, _ = setup(config, n, t, min(batch_size or 4, 4), device)
    ref = reference_of(model)
    model.eval()
    ref.eval()
    with torch.no_grad():
        a, b = model(batch)["mu"], ref(batch)["mu"]
    return float((a - b).abs().max())


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--configs", default="cpu-ho,cpu-he")
    ap.add_argument("--sizes", default="16x40,31x20",
                    help="NxT pairs, comma separated; 'store:PATH' times a batch drawn from a store")
    ap.add_argument("--batches", type=int, default=3, help="timed batches per measurement")
    ap.add_argument("--batch-size", type=int, default=None, help="default: the config's")
    ap.add_argument("--device", default="auto")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--no-reference", action="store_true")
    ap.add_argument("--stored", action="store_true",
                    help="also time ours with edge_checkpoint off (every activation stored); "
                         "only for presets that set it (the paper ones)")
    ap.add_argument("--json", default=None, help="also write the results here")
    # internal: one case in a subprocess
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--config", help=argparse.SUPPRESS)
    ap.add_argument("--size", help=argparse.SUPPRESS)
    ap.add_argument("--impl", help=argparse.SUPPRESS)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    if args.device == "auto":
        args.device = "cuda" if torch.cuda.is_available() else "cpu"
    if args.worker:
        print(json.dumps(worker(args)))
        return
    name = torch.cuda.get_device_name() if args.device == "cuda" else f"CPU ({args.threads} thread(s))"
    print(f"device: {name}; torch {torch.__version__}; timed batches: {args.batches}")
    rows = []
    for config in args.configs.split(","):
        # "ours, stored" differs from "ours" only where the preset recomputes (edge_checkpoint)
        stored = args.stored and get_config(config).edge_checkpoint
        impls = (["ours"] + (["ours-stored"] if stored else [])
                 + ([] if args.no_reference else ["reference"]))
        for size in args.sizes.split(","):
            row = {"config": config, "size": size}
            for impl in impls:
                cmd = [sys.executable, __file__, "--worker", "--config", config, "--size", size,
                       "--impl", impl, "--batches", str(args.batches), "--device", args.device,
                       "--threads", str(args.threads)]
                if args.batch_size:
                    cmd += ["--batch-size", str(args.batch_size)]
                out = subprocess.run(cmd, capture_output=True, text=True)
                if out.returncode:
                    print(out.stderr, file=sys.stderr)
                    row[impl] = None
                    continue
                row[impl] = json.loads(out.stdout.strip().splitlines()[-1])
            if not args.no_reference and not size.startswith("store:"):
                row["max_abs_mu_diff"] = equal_outputs(config, size, args.batch_size, torch.device(args.device))
            rows.append(row)
            print_row(row)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))


def _alloc(res) -> str:
    a = res.get("alloc_peak_bytes")
    text = f", allocated peak {a / 2**20:.1f} MiB" if a and a != res.get("peak_bytes") else ""
    if res.get("abs_peak_bytes"):
        text += f", absolute peak {res['abs_peak_bytes'] / 2**20:.1f} MiB"
    return text


def print_row(row):
    o, r = row.get("ours"), row.get("reference")
    if o is None:
        print(f"{row['config']:9s} N x T={row['size']:6s} failed")
        return
    size = row["size"] if not row["size"].startswith("store:") else Path(row["size"][6:]).name
    line = (f"{row['config']:9s} N x T={size:6s} B={o['batch_size']:3d} params={o['params']:>10,} "
            f"pairs {o.get('pairs', 0)}/{o.get('padded_pairs', 0)} | ours"
            f"{' (edge_checkpoint)' if o.get('edge_checkpoint') else ''}: "
            f"{o['graphs_per_s']:8.3g} graphs/s, peak {o['peak_bytes'] / 2**20:8.1f} MiB "
            f"(saved for backward {o['saved_bytes'] / 2**20:7.1f} MiB{_alloc(o)}), "
            f"{o['infer_ms_per_window']:7.2f} ms/window")
    st = row.get("ours-stored")
    if st:
        line += (f" | ours, activations stored: {st['graphs_per_s']:8.3g} graphs/s, "
                 f"peak {st['peak_bytes'] / 2**20:8.1f} MiB (saved {st['saved_bytes'] / 2**20:7.1f} MiB"
                 f"{_alloc(st)}) | recomputing: speed x{o['graphs_per_s'] / st['graphs_per_s']:.2f}, "
                 f"peak x{max(st['peak_bytes'], 1) / max(o['peak_bytes'], 1):.2f} less")
        if st.get("alloc_peak_bytes") and o.get("alloc_peak_bytes"):
            line += f", allocated x{st['alloc_peak_bytes'] / o['alloc_peak_bytes']:.2f} less"
        if r:
            line += f"; stored vs the reference: peak x{max(r['peak_bytes'], 1) / max(st['peak_bytes'], 1):.2f} less"
    if r:
        line += (f" | reference: {r['graphs_per_s']:8.3g} graphs/s, peak {r['peak_bytes'] / 2**20:8.1f} MiB "
                 f"(saved {r['saved_bytes'] / 2**20:7.1f} MiB{_alloc(r)}), "
                 f"{r['infer_ms_per_window']:7.2f} ms/window | speed x{o['graphs_per_s'] / r['graphs_per_s']:.2f}, "
                 f"memory x{max(r['peak_bytes'], 1) / max(o['peak_bytes'], 1):.2f} less "
                 f"(saved x{max(r['saved_bytes'], 1) / max(o['saved_bytes'], 1):.2f}"
                 + (f", allocated x{r['alloc_peak_bytes'] / max(o['alloc_peak_bytes'], 1):.2f}"
                    if o.get("alloc_peak_bytes") and r.get("alloc_peak_bytes") else "") + "), "
                 + (f"max |mu diff| {row['max_abs_mu_diff']:.2e}" if "max_abs_mu_diff" in row else ""))
    print(line, flush=True)


if __name__ == "__main__":
    main()
