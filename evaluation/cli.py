"""``stars evaluate``: probe frozen latents against baselines and write a report.

Three ways in::

    stars evaluate --run runs/he --run runs/ho --data synthetic.h5 --tasks cause competence \\
        --fractions 0.01 0.05 0.1 0.25 0.5 1 --seeds 10 --out reports/synthetic
    stars evaluate --experiment experiments/transfer.toml --out reports/transfer
    stars evaluate --predictions vlm.csv [--macro-classes avoid follow not_consider] [--out DIR]
    stars evaluate --run runs/ho --data eth_ucy.h5 --tasks same_group --protocol leave-one-group-out \
        --pair-readouts zcat zsym pre-mp raw --baselines weighted-random --fractions 1 --out reports/groups

Command-line options override the experiment file's fields.
"""

from __future__ import annotations

import json
import shlex
import shutil
import tempfile
import time
from pathlib import Path

from stars.errors import UserError


def add_arguments(parser):
    from evaluation.subsets import DEFAULT_FRACTIONS

    fractions = " ".join(f"{f:g}" for f in DEFAULT_FRACTIONS)
    parser.add_argument("--run", action="append", default=None, metavar="RUN_DIR",
                        help="pretrained run folder, or a folder of `stars pretrain --seeds` runs (one method "
                             "over its pretraining seeds); repeat for several (default: none, baselines only)")
    parser.add_argument("--data", default=None, metavar="STORE.h5",
                        help="the store to probe (default: the experiment file's data)")
    parser.add_argument("--experiment", default=None, metavar="FILE.toml",
                        help="experiment file (TOML or JSON, see docs/evaluation.md; default: none)")
    parser.add_argument("--tasks", nargs="+", default=None, metavar="TASK",
                        help="label names, optionally NAME:CLASS,CLASS for the macro subset (default: every node and "
                             "graph label; pair labels such as same_group run only when named)")
    parser.add_argument("--fractions", nargs="+", default=None, metavar="F",
                        help=f"label fractions in (0, 1] (default: {fractions})")
    parser.add_argument("--seeds", type=int, default=None, help="number of label-subset seeds (default: 10)")
    parser.add_argument("--baseline-seeds", type=int, default=None,
                        help="seeds for the costly baselines (mlp, random-forest, supervised) (default: all seeds)")
    parser.add_argument("--baselines", nargs="*", default=None, metavar="NAME",
                        help="weighted-random mlp autoencoder random-forest random-encoder supervised "
                             "raw-attributes raw-linear (default: weighted-random mlp random-encoder)")
    parser.add_argument("--ablations", nargs="*", default=None, metavar="NAME",
                        help="robot bystander (default: none)")
    parser.add_argument("--no-edge-readout", action="store_true",
                        help="no edge-aware rows: on node tasks every run and random encoder otherwise also "
                             "gets a row '<name> (edge-aware)' reading [z_r || z_i || e_ri || e_ir], beyond "
                             "the paper (default: off, i.e. the edge-aware rows are shown)")
    parser.add_argument("--no-certificate", action="store_true",
                        help="no context certificate: for node tasks the report otherwise gives the macro F1 "
                             "of a local probe (own track, two robot edges) against a whole-graph probe on "
                             "the raw inputs (docs/labels.md) (default: off, i.e. the certificate is shown)")
    parser.add_argument("--protocol", default=None, choices=("split", "leave-one-group-out", "kfold"),
                        help="split: the store's train/val/test; leave-one-group-out: each "
                             "group (scene) is the test set in turn, the probe trained on the others; "
                             "kfold: repeated stratified group k-fold (--folds x --repeats), pooled "
                             "(default: split)")
    parser.add_argument("--folds", type=int, default=None, metavar="K", help="kfold: folds (default: 5)")
    parser.add_argument("--repeats", type=int, default=None, metavar="R",
                        help="kfold: repetitions, each a new seeded partition (default: 5)")
    parser.add_argument("--inner-val-fraction", type=float, default=None, metavar="F",
                        help="leave-one-group-out and kfold: share of the training groups' windows used "
                             "for early stopping (default: 0.15)")
    parser.add_argument("--bootstrap", type=int, default=None, metavar="B",
                        help="resamples of the 95%% bootstrap interval of each headline score; 0: none "
                             "(default: 1000)")
    parser.add_argument("--pair-readouts", nargs="+", default=None, metavar="NAME",
                        help="pair tasks: zcat ([z_i||z_j]) zsym ([z_i+z_j||abs(z_i-z_j)]) pre-mp "
                             "(edge encoder before message passing) raw (pooled edge features) "
                             "(default: all four)")
    parser.add_argument("--class-weight", action="store_true", default=None,
                        help="balanced class weights (default: off)")
    parser.add_argument("--no-plots", action="store_true",
                        help="write no plots: no plots/ folder and no latent projections (default: off)")
    parser.add_argument("--allow-transfer", action="store_true", default=None,
                        help="probe a store of another dataset than the run's, Ho only (default: off)")
    parser.add_argument("--out", default=None, help="report folder, e.g. reports/NAME (replaces an earlier "
                        "report there; a folder holding other files needs --force) (default: none, required)")
    parser.add_argument("--force", action="store_true",
                        help="write the report into a folder that holds other files, beside them "
                             "(nothing that stars did not write is deleted or overwritten) (default: off)")
    parser.add_argument("--threads", type=int, default=None, metavar="K",
                        help="torch CPU threads of the probes and encoders (default: $STARS_EVAL_THREADS, else 1)")
    parser.add_argument("--predictions", default=None, metavar="FILE.csv",
                        help="score external per-item predictions instead, see docs/evaluation.md (default: none)")
    parser.add_argument("--classes", nargs="+", default=None,
                        help="--predictions: class vocabulary (default: the classes in the file)")
    parser.add_argument("--macro-classes", nargs="+", default=None,
                        help="--predictions: macro-F1 subset (default: every class)")
    parser.add_argument("--positive", default=None,
                        help="--predictions: positive class of a binary task (default: none, multi-class)")
    parser.add_argument("--no-progress", action="store_true",
                        help="no progress output on stderr (default: a bar on a terminal, plain lines in a log)")


def _command_line(args) -> str:
    """The command, rebuilt from the parsed options (so it is right however ``main`` was called)."""
    parts = ["stars", "evaluate"]
    for key, value in vars(args).items():
        if key in ("verb",) or value is None or value is False or value == []:
            continue
        flag = "--" + key.replace("_", "-")
        if value is True:
            parts.append(flag)
        elif isinstance(value, list):
            if key == "run":
                for v in value:
                    parts += [flag, str(v)]
            else:
                parts += [flag, *map(str, value)]
        else:
            parts += [flag, str(value)]
    return " ".join(shlex.quote(p) for p in parts)


def build_experiment(args):
    from evaluation.experiment import Experiment, load_experiment

    exp = load_experiment(args.experiment) if args.experiment else Experiment()
    if args.data is not None:
        exp.data = args.data
    if args.run:
        exp.runs = list(args.run)
    if args.tasks is not None:
        exp.tasks = list(args.tasks)
    if args.fractions is not None:
        exp.fractions = list(args.fractions)
    if args.seeds is not None:
        exp.seeds = args.seeds
    if args.baseline_seeds is not None:
        exp.baseline_seeds = args.baseline_seeds
    if args.baselines is not None:
        exp.baselines = list(args.baselines)
    if args.ablations is not None:
        exp.ablations = list(args.ablations)
    if args.no_edge_readout:
        exp.edge_readout = False
    if args.no_certificate:
        exp.certificate = False
    if args.protocol is not None:
        exp.protocol = args.protocol
    for name in ("inner_val_fraction", "folds", "repeats", "bootstrap"):
        if getattr(args, name) is not None:
            setattr(exp, name, getattr(args, name))
    if args.pair_readouts is not None:
        exp.pair_readouts = list(args.pair_readouts)
    if args.class_weight:
        exp.class_weight = True
    if args.no_plots:
        exp.latent_plots = False
        exp.plots = False
    if args.allow_transfer:
        exp.allow_transfer = True
    if not exp.data:
        raise UserError("--data (or an --experiment file with data = ...) is required")
    if not Path(exp.data).exists():
        raise UserError(f"{exp.data}: store not found")
    exp.validate("command line")
    return exp


def evaluate(exp, out: Path, command: str, progress: bool = True, title: str | None = None,
             extra_dirs: dict | None = None, force: bool = False, threads: int | None = None) -> Path:
    """Pretrain what the experiment asks, run it, write the report; returns the report folder.
    ``threads``: torch's CPU threads (:func:`evaluation.experiment.eval_threads`)."""
    import torch

    from evaluation.experiment import eval_threads, run_experiment
    from evaluation.report import write_report
    from stars.outdir import OutDir
    from stars.store import Store

    t0 = time.perf_counter()
    out = Path(out)
    n_threads = eval_threads(threads)
    OutDir(out, "evaluate", force=force).check()  # before the long work
    torch.set_num_threads(n_threads)  # the pretraining an experiment asks for, too
    scratch = Path(tempfile.mkdtemp(dir=out.parent if out.parent.exists() else None, prefix=".eval-scratch-"))
    try:
        if exp.pretrain:
            from evaluation.experiment import pretrain_seed_list
            from stars.train import pretrain
            from stars.train.files import SEEDS
            from stars.train.seeds import pretrain_seeds

            for p in exp.pretrain:
                rd = out.parent / f"{out.name}-runs" / p.get("name", "run")
                data, config = p.get("data") or [exp.data], p.get("config", "cpu-he")
                seeds = pretrain_seed_list(p)
                if seeds is not None:
                    # a seed folder from an earlier (or interrupted) call continues: finished seed
                    # runs stay as they are, the others resume from their last epoch
                    pretrain_seeds(data, config, rd, seeds, epochs=p.get("epochs"), progress=progress,
                                   overrides=p.get("overrides"), resume=(rd / SEEDS).exists())
                else:  # a run with a finished epoch continues (a finished run trains no more)
                    pretrain(data, config, rd, seed=int(p.get("seed", 0)), epochs=p.get("epochs"),
                             progress=progress, overrides=p.get("overrides"),
                             resume=(rd / "checkpoints" / "last.pt").exists())
                if str(rd) not in exp.runs:
                    exp.runs.append(str(rd))
        res = run_experiment(exp, out_dir=scratch, progress=progress, threads=n_threads)
        if exp.certificate:
            add_certificate(res, exp.data)
        with Store(exp.data) as s:
            desc = f"`{exp.data}` (dataset {s.info.name!r}, {len(s)} windows)"
        dirs = {"latents": scratch / "latents"}
        dirs.update(extra_dirs or {})
        write_report(res, out, title or exp.name, command, exp.to_dict(), desc,
                     elapsed=time.perf_counter() - t0, extra_dirs=dirs, force=force, plots=exp.plots)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    return out


CERTIFICATE_WINDOWS = 3000
"""Windows (a seeded subset) the report's context certificate reads."""


def add_certificate(res, store: str) -> None:
    """The context certificate of the experiment's node tasks into ``res.extra["certificate"]``."""
    import dataclasses

    from evaluation.certificate import certificate
    from stars.store import Store

    with Store(store) as s:
        names = [t.name for t in res.tasks if t.level == "node" and t.name in s.info.node_label_vocabs]
    if names:
        rows = certificate(store, tasks=names, max_windows=CERTIFICATE_WINDOWS, seed=0)
        res.extra["certificate"] = [dataclasses.asdict(r) for r in rows]


def run_predictions(args) -> int:
    from evaluation.methods import REGISTRY

    rows = REGISTRY["predictions"].score(args.predictions, args.classes, args.macro_classes, args.positive)
    lines = ["| method | task | metric | value | n |", "|---|---|---|---|---|"]
    lines += [f"| {r['method']} | {r['task']} | {r['metric']} | {r['value']:.4f} | {r['n']} |" for r in rows]
    table = "\n".join(lines)
    print(table)
    if args.out:
        import csv
        import io

        from stars.outdir import OutDir

        out = OutDir(Path(args.out), "evaluate-predictions", force=args.force)
        out.check()
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=["method", "task", "metric", "value", "n"], lineterminator="\n")
        w.writeheader()
        for r in rows:
            w.writerow({**r, "value": repr(r["value"])})
        staged = out.staging()
        try:
            for name, text in (("predictions_scores.csv", buf.getvalue()),
                               ("predictions_scores.json", json.dumps(rows, indent=1)),
                               ("predictions_report.md", f"# Scores of `{args.predictions}`\n\n{table}\n\n"
                                                         f"```\n{_command_line(args)}\n```\n")):
                (staged / name).write_text(text)
            out.publish(staged)
        except BaseException:
            shutil.rmtree(staged, ignore_errors=True)
            raise
        print(f"wrote {out.path}/predictions_scores.csv, predictions_scores.json, predictions_report.md")
    return 0


def run(args) -> int:
    if args.predictions:
        return run_predictions(args)
    from evaluation.experiment import eval_threads

    eval_threads(args.threads)  # a bad --threads before anything else
    exp = build_experiment(args)
    if not args.out:
        raise UserError("--out is required (the report folder)")
    out = evaluate(exp, Path(args.out), _command_line(args), progress=not args.no_progress, force=args.force,
                   threads=args.threads)
    print(f"wrote {out}/report.md, results.csv, results.json"
          + (", plots/" if (out / "plots").exists() else "")
          + (", latents/" if (out / "latents").exists() else ""))
    return 0
