"""``stars pretrain``: the command line of :func:`stars.train.pretrain`.

Every option is checked before anything is written: ``--set`` values against the types and
ranges of :class:`stars.config.StarsConfig` (one line naming the field), ``--epochs`` and
``--threads`` at least 1, ``--device`` present on this machine, ``--resume`` only on a run.

Exit codes: 0 done; 2 a user error (one line, no traceback), a non-finite loss included
(the run stops before writing that epoch; ``checkpoints/last.pt`` keeps the last finite one);
130 / 143 interrupted / terminated (the message says what the run folder keeps).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from stars.config import StarsConfig, check_values, config_names
from stars.errors import UserError
from stars.train.files import CONFIG, METRICS, SEEDS, checkpoint_path, read_metrics
from stars.train.seeds import parse_seeds


def parse_set(items) -> dict:
    """``--set KEY=VALUE`` pairs: JSON values (numbers, true/false, lists), else strings; each
    checked against the configuration field it names."""
    fields = StarsConfig.__dataclass_fields__
    out = {}
    for it in items or []:
        if "=" not in it:
            raise UserError(f"--set {it!r}: expected KEY=VALUE")
        k, v = it.split("=", 1)
        if k not in fields:
            raise UserError(f"--set {k}: not a configuration field (the fields are listed in docs/model.md)")
        try:
            value = json.loads(v)
        except (json.JSONDecodeError, RecursionError):
            value = v
        check_values({k: value}, "--set")
        out[k] = value
    return out


def _positive(name: str, value):
    if value is not None and value < 1:
        raise UserError(f"{name} {value}: expected at least 1")


def add_arguments(parser):
    parser.add_argument("--data", nargs="+", required=True, metavar="STORE.h5", help="training stores")
    parser.add_argument("--config", default="cpu-he", help=f"preset: {', '.join(config_names())} (default: %(default)s)")
    parser.add_argument("--out", required=True,
                        help="run folder, e.g. runs/NAME (with --seeds: the folder of the seed runs)")
    parser.add_argument("--epochs", type=int, default=None, help="maximum epochs (default: the config's)")
    parser.add_argument("--seed", type=int, default=None,
                        help="seed of initialisation and batch order (default: 0); with a --seeds count, the first seed")
    parser.add_argument("--seeds", default=None, metavar="K|S,S,...",
                        help="train one run per seed into OUT/seed-<s>/ (listed in OUT/seeds.json): a count K "
                             "(seeds --seed .. --seed+K-1) or a list 0,1,2 (default: one run, no subfolders)")
    parser.add_argument("--resume", action="store_true",
                        help="continue the run in --out (needs its checkpoints/last.pt), or every seed run of a "
                             "--seeds folder (default: off)")
    parser.add_argument("--device", default="auto", help="auto, cpu or cuda (default: %(default)s)")
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                        help="override config fields (default: none)")
    parser.add_argument("--print-params", action="store_true", help="print the parameter count and exit (default: off)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar or lines (default: shown)")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch CPU threads (default: torch's; use 1 on a shared machine)")


def _interrupted(out: Path, terminated: bool) -> str:
    """What an interrupted run leaves, truthfully."""
    word = "terminated" if terminated else "interrupted"
    if checkpoint_path(out, "last").exists():
        return (f"stars pretrain: {word}; the run folder {out} is kept (checkpoints/last.pt holds its last "
                "finished epoch): continue it with --resume and the same --data and --out")
    if (out / CONFIG).exists():
        return (f"stars pretrain: {word} before the first epoch finished; {out} keeps config.json, run.json and "
                "scaler.json only: rerun the same command without --resume to start over")
    return f"stars pretrain: {word}; nothing was written"


def _interrupted_seeds(out: Path, current: dict, terminated: bool) -> str:
    word = "terminated" if terminated else "interrupted"
    if not (out / SEEDS).exists():
        return f"stars pretrain: {word}; nothing was written"
    where = f" in seed run {current['seed']} ({current['folder']})" if current else ""
    return (f"stars pretrain: {word}{where}; the seed runs in {out} are kept ({SEEDS} lists them): continue them "
            f"all with --resume and the same --data and --out (finished epochs are kept; a seed run that had "
            "not finished one starts again)")


def _report(out: Path, before: list[dict], after: list[dict], resume: bool) -> str:
    new = after[len(before):]
    last = after[-1] if after else {}
    loss = last.get("train", {}).get("total", float("nan"))
    if not new:
        return (f"nothing to train: {out} already holds {len(after)} epochs (its epoch limit or early "
                "stopping ended it); pass a larger --epochs to train further")
    if not resume:
        return (f"wrote {out}: config.json, run.json, scaler.json, checkpoints/best.pt, checkpoints/last.pt, "
                f"metrics.jsonl ({len(after)} epochs; last train loss {loss:.4f})")
    files = ["checkpoints/last.pt", "metrics.jsonl"] + (["checkpoints/best.pt"] if any(m.get("best") for m in new) else [])
    return (f"wrote {out}: {', '.join(files)} (epochs {new[0]['epoch'] + 1}-{new[-1]['epoch'] + 1}; "
            f"{len(after)} in all; last train loss {loss:.4f})")


def run(args) -> int:
    from stars.distributed import env_dist

    overrides = parse_set(args.set)
    _positive("--threads", args.threads)
    _positive("--epochs", args.epochs)
    seeds = parse_seeds(args.seeds, args.seed) if args.seeds is not None else None
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    main_rank = env_dist().is_main
    from stars.train.pretraining import as_config, pretrain

    if args.print_params:
        if not main_rank:
            return 0
        from stars.model import count_parameters
        from stars.train.data import dataset_specs, open_stores
        from stars.train.runs import build_model

        cfg = as_config(args.config, overrides)
        stores = open_stores(args.data)
        model = build_model(cfg, dataset_specs(stores, cfg), seeds[0] if seeds else args.seed or 0)
        print(f"{cfg.name}: {count_parameters(model):,} trainable parameters")
        for name, child in model.named_children():
            print(f"  {name}: {count_parameters(child):,}")
        return 0
    out = Path(args.out)
    from stars.train.runs import is_seed_folder

    if seeds is not None or (args.resume and is_seed_folder(out)):
        return _run_seeds(args, out, seeds, overrides, main_rank)
    if not args.resume:
        as_config(args.config, overrides)  # an unknown preset is refused before any work
    before = read_metrics(out / METRICS) if args.resume else []
    try:
        pretrain(args.data, args.config, out, seed=args.seed or 0, epochs=args.epochs,
                 progress=not args.no_progress, overrides=overrides, resume=args.resume, device=args.device)
    except KeyboardInterrupt as e:
        from stars.errors import Terminated

        if main_rank:
            print(_interrupted(out, isinstance(e, Terminated)), file=sys.stderr)
        return 143 if isinstance(e, Terminated) else 130
    if not main_rank:
        return 0
    print(_report(out, before, read_metrics(out / METRICS), args.resume))
    return 0


def _run_seeds(args, out: Path, seeds, overrides, main_rank: bool) -> int:
    """``--seeds`` (or ``--resume`` on a folder of seed runs): one run per seed."""
    from stars.train.seeds import pretrain_seeds

    before: dict = {}
    current: dict = {}

    def on_run(seed, folder, again):
        current.update(seed=seed, folder=folder)
        before[folder] = (read_metrics(folder / METRICS) if again else [], again)
        if main_rank and not args.no_progress:
            print(f"seed {seed}: {'continuing' if again else 'training'} {folder}", file=sys.stderr)

    try:
        folders = pretrain_seeds(args.data, args.config, out, seeds, epochs=args.epochs,
                                 progress=not args.no_progress, overrides=overrides, resume=args.resume,
                                 device=args.device, on_run=on_run)
    except KeyboardInterrupt as e:
        from stars.errors import Terminated

        if main_rank:
            print(_interrupted_seeds(out, current, isinstance(e, Terminated)), file=sys.stderr)
        return 143 if isinstance(e, Terminated) else 130
    if not main_rank:
        return 0
    for folder in folders:
        print(_report(folder, before[folder][0], read_metrics(folder / METRICS), before[folder][1]))
    print(f"{out / SEEDS}: {len(folders)} seed runs ({', '.join(f.name for f in folders)})")
    return 0
