"""``stars tune``: the paper's hyper-parameter search (Appendix C.3), an optional extra.

Optuna with a TPE sampler and median pruning; each trial pretrains a model with sampled
hyper-parameters (a short budget), freezes it and trains the node-level linear probe; the
objective is that probe's validation cross-entropy. Needs ``pip install stars-socialnav[tune]``.
"""

from __future__ import annotations

import sys
from pathlib import Path

from stars.errors import UserError
from stars.io import write_json_atomic

SPACE = {
    "lr": ("log", 1e-4, 3e-3),
    "dropout": ("float", 0.0, 0.3),
    "beta_max": ("categorical", [0.1, 0.5, 0.9]),
    "d_latent": ("categorical", [16, 32, 64]),
    "mp_layers": ("int", 1, 3),
}
"""Searched fields of :class:`stars.config.StarsConfig` (kind, bounds/choices)."""


def add_arguments(parser):
    parser.add_argument("--data", nargs="+", required=True, metavar="STORE.h5",
                        help="stores to pretrain on; the first is probed")
    parser.add_argument("--task", default="cause", help="node-level label whose probe loss is the objective")
    parser.add_argument("--config", default="cpu-he", help="preset the search starts from")
    parser.add_argument("--trials", type=int, default=20, help="trial budget")
    parser.add_argument("--epochs", type=int, default=None, help="pretraining epochs per trial")
    parser.add_argument("--seed", type=int, default=0, help="seed of the search and of its pretraining runs")
    parser.add_argument("--out", required=True, help="folder for the trials' runs and best.json")
    parser.add_argument("--force", action="store_true",
                        help="search in a folder that holds other files (beside them, never over them)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _require_optuna():
    try:
        import optuna
    except ImportError:
        raise UserError("optuna is not installed; the search is an optional extra: "
                        "pip install 'stars-socialnav[tune]'") from None
    return optuna


def probe_val_loss(run_dir, store_path, task_name: str, seed: int = 0) -> float:
    """Validation cross-entropy of the node probe at 100% of the labels (the objective)."""
    import numpy as np

    from evaluation.experiment import load_run_checked
    from evaluation.probe import ProbeConfig, fit_probes
    from evaluation.readout import node_readout
    from evaluation.subsets import entry_levels
    from evaluation.tasks import LabelTable, parse_task, task_items
    from stars.encode import encode_store
    from stars.store import Store

    run = load_run_checked(run_dir)
    with Store(store_path) as s:
        task = parse_task(task_name, s.info, where=str(store_path))
        if task.level != "node":
            raise UserError(f"--task {task_name!r}: the objective needs a node-level label")
        items = task_items(LabelTable.from_store(s), task, where=str(store_path))
        robot = s.info.robot_code
    lat = encode_store(run.loaded, store_path)
    x = node_readout(lat.mu, lat.window, lat.node, lat.tau, robot, items.window, items.node)
    tr, va = items.index("train"), items.index("val")
    levels = entry_levels(items.y[tr], (1.0,), [seed])
    fit = fit_probes(x[tr], items.y[tr], levels, 1, x[va], items.y[va], len(task.classes), task.binary,
                     ProbeConfig())
    return float(np.asarray(fit.best_val_loss)[0, 0])


def run(args) -> int:
    optuna = _require_optuna()
    from stars.outdir import OutDir
    from stars.train import pretrain

    folder = OutDir(Path(args.out), "tune", force=args.force)
    folder.check()
    folder.claim("best.json")
    out = folder.path

    def objective(trial):
        over = {}
        for k, (kind, *b) in SPACE.items():
            if kind == "log":
                over[k] = trial.suggest_float(k, b[0], b[1], log=True)
            elif kind == "float":
                over[k] = trial.suggest_float(k, b[0], b[1])
            elif kind == "int":
                over[k] = trial.suggest_int(k, b[0], b[1])
            else:
                over[k] = trial.suggest_categorical(k, b[0])
        rd = out / f"trial-{trial.number:03d}"
        folder.claim(rd.name)
        pretrain(args.data, args.config, rd, seed=args.seed, epochs=args.epochs,
                 progress=not args.no_progress, overrides=over)
        loss = probe_val_loss(rd, args.data[0], args.task, args.seed)
        trial.report(loss, step=0)
        if trial.should_prune():
            raise optuna.TrialPruned()
        return loss

    study = optuna.create_study(direction="minimize",
                                sampler=optuna.samplers.TPESampler(seed=args.seed),
                                pruner=optuna.pruners.MedianPruner())
    study.optimize(objective, n_trials=args.trials)
    best = {"value": study.best_value, "params": study.best_params, "trial": study.best_trial.number,
            "config": args.config, "data": args.data, "task": args.task}
    write_json_atomic(out / "best.json", best, indent=2)
    print(f"wrote {out}/best.json (best probe val loss {study.best_value:.4f}, trial {study.best_trial.number})",
          file=sys.stdout)
    return 0
