"""``pretrain``: stores in, run folder out (fresh, or continued with ``resume``).

Every check that can fail (options, device, stores, the run to resume and each of its files)
runs before the first file is written, so a refused call leaves the folder as it was.
"""

from __future__ import annotations

import numbers
import sys
from pathlib import Path

from stars.config import StarsConfig, check_values, get_config
from stars.errors import UserError
from stars.io import write_text_atomic
from stars.outdir import OutDir
from stars.train.files import (
    CHECKPOINTS,
    CONFIG,
    METRICS,
    RUN,
    SCALER,
    SEEDS,
    checkpoint_path,
    load_checkpoint,
    read_config,
    read_run_info,
    read_scaler,
)


def as_config(config, overrides) -> StarsConfig:
    """A preset name or a :class:`StarsConfig`, with ``overrides`` (field changes) applied."""
    if overrides:
        check_values(overrides, "overrides")
    if isinstance(config, StarsConfig):
        return config.replace(**overrides) if overrides else config
    return get_config(str(config), overrides)


def _check_epochs(epochs):
    if epochs is None:
        return None
    if isinstance(epochs, bool) or not isinstance(epochs, numbers.Integral) or epochs < 1:
        raise UserError(f"--epochs {epochs}: expected a whole number of epochs, at least 1")
    return epochs


def _resumed(out: Path, stores, overrides):
    """``(config, seed, specs, scaler)`` of the run in ``out``, checked against the stores and
    overrides; every file is read (and so checked) here, before anything is written."""
    from stars.train.state import read_resume_state

    last = checkpoint_path(out, "last")
    if not last.exists():
        raise UserError(f"--resume: {out} holds no run to continue (no {last}); "
                        "drop --resume to start one")
    cfg = read_config(out)
    meta, specs, _ = read_run_info(out)
    trained = [s.name for s in specs]
    if trained != [s.info.name for s in stores]:
        raise UserError(f"--resume: {out} was trained on {trained}, got {[s.info.name for s in stores]}")
    for k, v in (overrides or {}).items():
        was = getattr(cfg, k, None)
        if k not in cfg.to_dict() or getattr(cfg.replace(**{k: v}), k) != was:
            raise UserError(f"--resume: {k}={v!r} differs from the run's {out / CONFIG} ({k}={was!r}); "
                            "a resumed run keeps its configuration (use --epochs to train longer)")
    # a corrupt or partial checkpoint is refused now, not after setup (and not overwritten later)
    state = read_resume_state(last)
    best = checkpoint_path(out, "best")
    if best.exists():
        shapes = {k: tuple(v.shape) for k, v in load_checkpoint(best)["model"].items()}
        if shapes != {k: tuple(v.shape) for k, v in state["model"].items()}:
            raise UserError(f"{best}: not a checkpoint of the model in {last} (other tensors)")
    return cfg, int(meta["seed"]), specs, read_scaler(out)


def pretrain(data_paths, config, out_dir, seed: int = 0, epochs: int | None = None,
             progress: bool = True, overrides: dict | None = None, resume: bool = False,
             device: str = "auto") -> Path:
    """Pretrain on the stores ``data_paths`` into the run folder ``out_dir``; returns it.

    ``config``: a preset name or a :class:`StarsConfig`; ``overrides``: field changes.
    With ``resume``, the run continues from ``checkpoints/last.pt`` (its saved configuration
    is used; ``epochs`` may extend it; overrides that differ from it are refused).

    Under ``torchrun`` (``WORLD_SIZE`` > 1 in the environment) every rank calls this: the
    process group is initialised here unless the caller already did (it then lives until the
    process exits, see :func:`stars.distributed.setup`); each rank fits the scalers on the same
    data (identical results), rank 0 alone writes files.
    """
    from stars import distributed
    from stars.train.device import resolve_device

    epochs = _check_epochs(epochs)
    ctx, rank_dev, _ = distributed.setup(device)
    device_t = resolve_device(device) if rank_dev is None else rank_dev
    # every rank sees the folder as it was before this call wrote anything
    distributed.barrier()
    return _pretrain(data_paths, config, Path(out_dir), seed, epochs, progress and ctx.is_main, overrides,
                     resume, device_t, ctx)


def _pretrain(data_paths, config, out: Path, seed, epochs, progress, overrides, resume, device, ctx) -> Path:
    import torch

    from stars import distributed
    from stars.model import count_parameters
    from stars.train.data import dataset_specs, fit_attr_scalers, open_stores, training_loaders
    from stars.train.files import write_run_info
    from stars.train.loop import fit
    from stars.train.runs import build_model

    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: exists and is not a folder")
    if (out / SEEDS).exists():
        raise UserError(f"{out}: holds the seed runs of stars pretrain --seeds ({SEEDS}); continue them with "
                        "--resume, or choose another --out")
    data_paths = [str(p) for p in (data_paths if isinstance(data_paths, (list, tuple)) else [data_paths])]
    stores = open_stores(data_paths)
    try:
        if resume:
            cfg, seed, specs, scaler = _resumed(out, stores, overrides)
        else:
            if checkpoint_path(out, "last").exists():
                raise UserError(f"{out}: already holds a run; pass --resume to continue it or choose another --out")
            if ctx.is_main:  # never write beside (or over) files stars did not write there
                OutDir(out, "pretrain").check()
            cfg = as_config(config, overrides)
            specs = dataset_specs(stores, cfg)
            scaler = None
        fresh = scaler is None
        train_data, val_data, scaler = training_loaders(stores, cfg, seed, scaler, progress)
        if fresh and ctx.is_main:
            OutDir(out, "pretrain").claim(CONFIG, RUN, SCALER, METRICS, CHECKPOINTS)
            scaler.save(out / SCALER)
            write_text_atomic(out / CONFIG, cfg.to_json())
            write_run_info(out, seed, data_paths, specs, [s.info for s in stores])
        with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
            # the model's initialisation uses `seed` on every rank; dropout noise is per rank
            torch.manual_seed(distributed.rank_seed(seed, ctx.rank))
            model = build_model(cfg, specs, seed)
            fit_attr_scalers(train_data.dataset, model)
            if progress:
                per = f" x {ctx.world_size} processes (effective batch {cfg.batch_size * ctx.world_size})" \
                    if ctx.enabled else ""
                print(f"{cfg.name}: {count_parameters(model):,} parameters on {device}{per}; "
                      f"{len(train_data)} train / {len(val_data)} val windows", file=sys.stderr)
            fit(model, cfg, train_data, val_data, out, seed=seed, epochs=epochs, progress=progress,
                resume=resume, device=device)
    finally:
        for s in stores:
            s.close()
    return out
