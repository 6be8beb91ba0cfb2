"""``stars diagnose RUN --data STORE``: what a pretrained run's latents hold, and where it is lost.

Written into the run folder as ``diagnose_<store>.md`` / ``.csv`` / ``.json`` and a plot
``diagnose_<store>.png`` (docs/evaluation.md, "Diagnostics"):

1. **Latent use** on the ``--split`` windows: KL per latent dimension (mean over valid nodes)
   and the active units, the dimensions whose posterior mean varies across nodes
   (``Var(mu_d) > 0.01``, Burda et al. 2016).
2. **Reconstruction** 1 - R^2 per channel group (edge pose ``dx, dy, cos, sin``, edge deltas,
   node attributes) with the true latents (``z = mu``), with ``mu`` shuffled across the valid
   nodes of each batch (seeded), and with ``z = 0``. A decoder that uses the latents does much
   worse without them; 1 - R^2 = 1 is predicting each channel's mean.
3. **Linear probes** on every node task of the store (train / val / test split): the paper's
   node readout ``[z_r || z_i]``, the pre-message-passing edge embedding ``[e_ri || e_ir]`` of
   the robot pairs, and the edge-aware readout ``[z_r || z_i || e_ri || e_ir]`` (He: states after
   message passing); each for the run and for the same architecture with random weights
   (``--no-random`` skips those). Scored on the test split at 100% of the labels: F1 of the
   positive class for a binary task, macro F1 over the classes the test split holds otherwise
   (a class missing from it is named in the table's heading).
"""

from __future__ import annotations

import csv
import io
import sys
from pathlib import Path

import numpy as np

from evaluation.runs import as_loaded, store_batches
from stars.errors import UserError

GROUPS = {"edge pose": (0, 1, 2, 3), "edge deltas": (4, 5, 6, 7)}
LATENTS = ("true", "shuffled", "zero")
ACTIVE_THRESHOLD = 0.01


def random_twin(model, seed: int):
    """The run's architecture with fresh (seeded) weights and the run's attribute scalers."""
    import torch

    from stars.model import StarsVAE

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(seed))
        twin = StarsVAE(model.config, list(model.datasets.values()))
    for name, buf in model.named_buffers():
        if name.startswith("attr_"):
            getattr(twin, name).copy_(buf)
    return twin.to(next(model.parameters()).device).eval()


def latent_use(loaded, store, split, batch_size, max_windows, seed) -> dict:
    """KL per dimension, active units and reconstruction 1 - R^2 (true / shuffled / zero z)."""
    import torch

    model = loaded.model.eval()
    gen = torch.Generator().manual_seed(int(seed))
    mus, kls = [], []
    # per channel: sum x, sum x^2, count; per latent mode: squared error per channel
    sx, sxx, cnt = np.zeros(8), np.zeros(8), np.zeros(8)
    sse = {k: np.zeros(8) for k in LATENTS}
    node_stats = {"sx": 0.0, "sxx": 0.0, "n": 0.0, **{k: 0.0 for k in LATENTS}}
    nx = None
    with torch.no_grad():
        for batch in store_batches(loaded, store, split, batch_size, max_windows):
            out = model(batch)
            mask = batch.node_mask.bool()
            mu, lv = out["mu"].float(), out["logvar"].float()
            mus.append(mu[mask].cpu().numpy())
            kls.append((0.5 * (mu.pow(2) + lv.exp() - 1.0 - lv))[mask].cpu().numpy())
            b, n = torch.nonzero(mask, as_tuple=True)
            perm = torch.randperm(len(b), generator=gen).to(b.device)
            shuffled = torch.zeros_like(mu)
            shuffled[b, n] = mu[b[perm], n[perm]]
            x, m = out["edge_seq"].float(), out["edge_seq_mask"]
            w = m.unsqueeze(-1).to(x.dtype)
            sx += (x * w).sum((0, 1)).cpu().numpy()
            sxx += (x * x * w).sum((0, 1)).cpu().numpy()
            cnt += w.sum((0, 1)).expand(8).cpu().numpy()
            sel = batch.has_attrs.bool() & mask
            for k, z in zip(LATENTS, (mu, shuffled, torch.zeros_like(mu)), strict=True):
                rec, nrec = model.decode(z, out["pair_index"], out["relation"], out["dataset"], x.shape[1])
                sse[k] += (((rec.float() - x) ** 2) * w).sum((0, 1)).cpu().numpy()
                if nrec is not None and bool(sel.any()):
                    tgt = out["node_target"].float()[sel]
                    node_stats[k] += float(((nrec.float()[sel] - tgt) ** 2).sum())
                    if k == "true":
                        node_stats["sx"] += tgt.sum(0).cpu().numpy()
                        node_stats["sxx"] += float((tgt * tgt).sum())
                        node_stats["n"] += float(tgt.shape[0])
                        nx = tgt.shape[1]
    if not mus:
        raise UserError(f"{store}: no windows" + (f" in split {split!r}" if split else ""))
    mu_all, kl_all = np.concatenate(mus), np.concatenate(kls)
    var = mu_all.var(0)
    sst = sxx - sx**2 / np.maximum(cnt, 1)
    recon = {}
    for group, ch in GROUPS.items():
        recon[group] = {k: float(sse[k][list(ch)].sum() / max(sst[list(ch)].sum(), 1e-12)) for k in LATENTS}
    if node_stats["n"] > 0:
        n_tot = node_stats["n"]
        node_sst = node_stats["sxx"] - float((np.asarray(node_stats["sx"]) ** 2).sum()) / n_tot
        recon["node attributes"] = {k: float(node_stats[k] / max(node_sst, 1e-12)) for k in LATENTS}
    return {
        "nodes": int(len(mu_all)),
        "kl_per_dim": kl_all.mean(0).tolist(),
        "mu_variance": var.tolist(),
        "active_units": int((var > ACTIVE_THRESHOLD).sum()),
        "d_latent": int(mu_all.shape[1]),
        "kl_per_node": float(kl_all.sum(1).mean()),
        "recon_1_minus_r2": recon,
        "node_attr_width": nx,
    }


def encode_all(model, loaded, store, batch_size, max_windows):
    """Per node ``mu`` (window, node, tau) and the robot pairs' encoder and readout edge states."""
    import torch

    from stars.encode import PairLatents

    rows = {k: [] for k in ("mu", "window", "node", "tau", "pw", "pi", "pj", "enc", "state")}
    with torch.no_grad():
        for batch in store_batches(loaded, store, None, batch_size, max_windows):
            out = model(batch)
            b, n = torch.nonzero(batch.node_mask.bool(), as_tuple=True)
            win = batch.window_index.cpu().numpy()
            rows["mu"].append(out["mu"][b, n].float().cpu().numpy())
            rows["window"].append(win[b.cpu().numpy()])
            rows["node"].append(n.cpu().numpy())
            rows["tau"].append(batch.tau[b, n].cpu().numpy())
            p = out["pair_index"]
            robot = batch.is_robot.bool()
            keep = robot[p[:, 0], p[:, 1]] | robot[p[:, 0], p[:, 2]]
            pk = p[keep].cpu().numpy()
            rows["pw"].append(win[pk[:, 0]])
            rows["pi"].append(pk[:, 1])
            rows["pj"].append(pk[:, 2])
            rows["enc"].append(out["edge_embedding"][keep].float().cpu().numpy())
            rows["state"].append(out["edge_state"][keep].float().cpu().numpy())
    cat = {k: np.concatenate(v) for k, v in rows.items()}
    pairs = lambda key: PairLatents(cat[key], cat["pw"], cat["pi"], cat["pj"])  # noqa: E731
    return cat, pairs("enc"), pairs("state")


def probes(loaded, store, batch_size, max_windows, seed, with_random: bool) -> dict:
    """Macro F1 (test split, 100% of the labels) of the three readouts on every node task."""
    from evaluation.probe import ProbeConfig, fit_probes
    from evaluation.readout import edge_node_readout
    from evaluation.tasks import LabelTable, Task, task_items
    from stars.store import Store

    with Store(store) as s:
        table = LabelTable.from_store(s)
        n_windows = len(s)
    limit = n_windows if max_windows <= 0 else min(n_windows, max_windows)
    tasks = [Task(k, "node", tuple(v)) for k, v in sorted(table.info.node_label_vocabs.items())]
    models = {"pretrained": loaded.model.eval()}
    if with_random:
        models["random weights"] = random_twin(loaded.model, seed + 1)
    encoded = {k: encode_all(m, loaded, store, batch_size, max_windows) for k, m in models.items()}
    robot = table.info.robot_code
    dz = loaded.config.d_latent
    out: dict = {}
    for task in tasks:
        items = task_items(table, task, where=str(store), check_splits=False)
        keep = items.window < limit
        split = items.split[keep]
        if not all((split == s).any() for s in ("train", "val", "test")):
            out[task.name] = {"skipped": "needs labelled items in train, val and test"}
            continue
        iw, inode, y = items.window[keep], items.node[keep], items.y[keep]
        score, metric = _scorer(task, y[split == "test"])
        res = {}
        for mname, (cat, enc, state) in encoded.items():
            args = (cat["mu"], cat["window"], cat["node"], cat["tau"], robot, iw, inode)
            pre = edge_node_readout(*args, enc)
            feats = {"node [z_r || z_i]": pre[:, :2 * dz], "edge pre-MP [e_ri || e_ir]": pre[:, 2 * dz:],
                     "edge-aware [z_r || z_i || e_ri || e_ir]": edge_node_readout(*args, state)}
            for fname, x in feats.items():
                tr, va, te = (split == "train"), (split == "val"), (split == "test")
                fit = fit_probes(x[tr], y[tr], np.zeros((1, int(tr.sum())), np.int64), 1, x[va], y[va],
                                 len(task.classes), task.binary, ProbeConfig(class_weight=True))
                pred = fit.predict(x[te])[0, 0]
                res[f"{fname} | {mname}"] = float(score(y[te], pred))
        out[task.name] = {"items": {s: int((split == s).sum()) for s in ("train", "val", "test")},
                          "metric": metric, "macro_f1": res}
    return out


def _scorer(task, y_test: np.ndarray):
    """The score and its description: positive-class F1 for a binary task, otherwise macro F1 over
    the classes the test split holds.

    Averaging over every class would count a class absent from the test split as F1 0 for the
    readouts that ever predict it, which on a few hundred windows (the first windows of a store
    often lack a rare class) drags every readout far below what `stars evaluate` reports.
    """
    from evaluation.metrics import binary_f1, macro_f1

    if task.binary:
        return binary_f1, f"F1 of {task.classes[1]!r}"
    present = np.unique(y_test)
    missing = [task.classes[c] for c in range(len(task.classes)) if c not in set(present.tolist())]
    text = "macro F1" + (f" over the {len(present)} classes in the test split (none of "
                         f"{', '.join(map(repr, missing))})" if missing else "")
    return (lambda yt, yp: macro_f1(yt, yp, len(task.classes), present)), text


def _markdown(report: dict) -> str:
    lu = report["latent_use"]
    lines = [f"# Diagnostics: {report['run']} on {report['store']}", "",
             f"Split `{report['split']}`, {lu['nodes']} nodes. Active units "
             f"(Var(mu_d) > {ACTIVE_THRESHOLD}): **{lu['active_units']} / {lu['d_latent']}**; "
             f"KL per node {lu['kl_per_node']:.3f} (sum over dimensions).", "",
             "## Reconstruction 1 - R^2", "", "| channels | " + " | ".join(f"z {k}" for k in LATENTS) + " |",
             "|---|" + "---:|" * len(LATENTS)]
    for group, v in lu["recon_1_minus_r2"].items():
        lines.append(f"| {group} | " + " | ".join(f"{v[k]:.3f}" for k in LATENTS) + " |")
    lines += ["", "## KL per latent dimension", "", "| dim | KL | Var(mu) | active |", "|---:|---:|---:|---|"]
    for d, (kl, var) in enumerate(zip(lu["kl_per_dim"], lu["mu_variance"], strict=True)):
        lines.append(f"| {d} | {kl:.4f} | {var:.4f} | {'yes' if var > ACTIVE_THRESHOLD else 'no'} |")
    lines += ["", "## Linear probes (test split, 100% of the labels)", ""]
    if not report["probes"]:
        lines.append("The store has no node tasks.")
    for task, r in report["probes"].items():
        if "skipped" in r:
            lines.append(f"- `{task}`: skipped ({r['skipped']})")
            continue
        lines += [f"### `{task}` ({r['items']['train']} / {r['items']['val']} / {r['items']['test']} "
                  f"train / val / test items; {r['metric']})", "", "| readout | weights | score |",
                  "|---|---|---:|"]
        for key, f1 in r["macro_f1"].items():
            readout, weights = key.split(" | ")
            readout = readout.replace("|", "\\|")  # a pipe would end the table cell
            lines.append(f"| {readout} | {weights} | {f1:.3f} |")
        lines.append("")
    return "\n".join(lines) + "\n"


def _csv(report: dict) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["section", "item", "measure", "value"])
    lu = report["latent_use"]
    w.writerow(["latent", "all", "active_units", lu["active_units"]])
    w.writerow(["latent", "all", "kl_per_node", lu["kl_per_node"]])
    for d, (kl, var) in enumerate(zip(lu["kl_per_dim"], lu["mu_variance"], strict=True)):
        w.writerow(["latent", f"dim {d}", "kl", kl])
        w.writerow(["latent", f"dim {d}", "mu_variance", var])
    for group, v in lu["recon_1_minus_r2"].items():
        for k in LATENTS:
            w.writerow(["reconstruction", group, f"1-R2 z {k}", v[k]])
    for task, r in report["probes"].items():
        for key, f1 in r.get("macro_f1", {}).items():
            w.writerow(["probe", task, key, f1])
    return buf.getvalue()


def _plot(report: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from stars.io import atomic_path

    lu = report["latent_use"]
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 3.8))
    kl = np.asarray(lu["kl_per_dim"])
    order = np.argsort(-kl)
    active = np.asarray(lu["mu_variance"])[order] > ACTIVE_THRESHOLD
    a.bar(np.arange(len(kl)), kl[order], color=np.where(active, "tab:blue", "tab:gray"))
    a.set_xlabel("latent dimension (sorted by KL)")
    a.set_ylabel("KL per node")
    a.set_title(f"KL per dimension; active {lu['active_units']}/{lu['d_latent']} (blue)")
    groups = list(lu["recon_1_minus_r2"])
    width = 0.8 / len(LATENTS)
    for k, name in enumerate(LATENTS):
        b.bar(np.arange(len(groups)) + k * width, [lu["recon_1_minus_r2"][g][name] for g in groups],
              width, label=f"z {name}")
    b.axhline(1.0, color="k", lw=0.8, ls=":")
    b.set_xticks(np.arange(len(groups)) + width)
    b.set_xticklabels(groups)
    b.set_ylabel("1 - R^2")
    b.set_title("reconstruction")
    b.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def diagnose(run_dir, store, split: str | None = "test", batch_size: int = 64, max_windows: int = 0,
             seed: int = 0, with_random: bool = True) -> dict:
    """Run the diagnostics and write them into the run folder; returns the report and paths."""
    from stars.io import write_json_atomic, write_text_atomic
    from stars.store import Store

    run_dir = Path(run_dir)
    loaded = as_loaded(run_dir)
    with Store(store) as s:
        if split is not None and not len(s.indices(split)):
            raise UserError(f"{store}: no windows in split {split!r} (use --split all)")
    report = {"run": str(run_dir), "store": str(store), "split": split or "all",
              "latent_use": latent_use(loaded, store, split, batch_size, max_windows, seed),
              "probes": probes(loaded, store, batch_size, max_windows, seed, with_random)}
    stem = run_dir / f"diagnose_{Path(store).stem}"
    paths = {"json": write_json_atomic(stem.with_suffix(".json"), report),
             "csv": write_text_atomic(stem.with_suffix(".csv"), _csv(report)),
             "md": write_text_atomic(stem.with_suffix(".md"), _markdown(report))}
    paths["png"] = stem.with_suffix(".png")
    _plot(report, paths["png"])
    report["paths"] = {k: str(v) for k, v in paths.items()}
    return report


def add_arguments(parser):
    parser.add_argument("run", help="run folder written by stars pretrain")
    parser.add_argument("--data", required=True, metavar="STORE.h5", help="store to diagnose on")
    parser.add_argument("--split", default="test", help="split for latent use and reconstruction "
                        "(train, val, test or all; probes always use train / val / test)")
    parser.add_argument("--max-windows", type=int, default=0, help="only the first N windows (0 = all)")
    parser.add_argument("--batch-size", type=int, default=64, help="windows per batch")
    parser.add_argument("--seed", type=int, default=0, help="seed of the shuffle and the random weights")
    parser.add_argument("--no-random", action="store_true", help="skip the random-weights probes")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch CPU threads (default: torch's; use 1 on a shared machine)")


def run(args) -> int:
    if args.split not in ("train", "val", "test", "all"):
        raise UserError(f"--split {args.split!r}: expected train, val, test or all")
    if args.batch_size < 1:
        raise UserError(f"--batch-size {args.batch_size}: must be at least 1")
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    rep = diagnose(args.run, args.data, None if args.split == "all" else args.split, args.batch_size,
                   args.max_windows, args.seed, not args.no_random)
    lu = rep["latent_use"]
    print(f"active units {lu['active_units']}/{lu['d_latent']}; "
          + "; ".join(f"{g} 1-R2 " + "/".join(f"{v[k]:.2f}" for k in LATENTS)
                      for g, v in lu["recon_1_minus_r2"].items()) + " (true/shuffled/zero z)")
    print(f"wrote {rep['paths']['md']}, {Path(rep['paths']['csv']).name}, {Path(rep['paths']['json']).name}, "
          f"{Path(rep['paths']['png']).name}", file=sys.stdout)
    return 0


if __name__ == "__main__":  # until the verb is registered in stars/cli.py
    import argparse

    p = argparse.ArgumentParser(prog="stars diagnose", description=__doc__.splitlines()[0])
    add_arguments(p)
    try:
        raise SystemExit(run(p.parse_args()))
    except UserError as e:
        print(f"stars diagnose: error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
