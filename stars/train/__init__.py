"""``stars pretrain``: pretrain a STARS graph VAE on one or more stores.

Programmatic use::

    from stars.train import pretrain, load_run
    run_dir = pretrain(["a.h5", "b.h5"], "cpu-he", "runs/demo", seed=0)
    run = load_run(run_dir)            # a Run: run.model, run.config, run.scaler, run.infos, ...

Training (Appendix C): AdamW with decoupled weight decay (none on biases, norms, embeddings),
gradient clipping, KL warmup, early stopping on the validation loss keeping the best checkpoint,
several datasets at once (He: each batch from one dataset), optional class-balanced adaptive
sampler (Appendix C.4), explicit seeds, CUDA mixed precision / optional CPU bf16. Data is read
through :mod:`stars.batch` (``WindowDataset``, ``EpochSampler``, ``Loader``, ``fit_scaler``).

The run folder (docs/architecture.md):

- ``config.json`` the :class:`stars.config.StarsConfig`; ``run.json`` datasets, seed, data paths;
- ``scaler.json`` the ``EdgeScaler`` fitted on the training edges (as the model sees them);
- ``checkpoints/last.pt`` full state (model, optimizer, epoch, early-stopping counters, RNG
  states as tensors) and ``checkpoints/best.pt`` (model of the best validation epoch), both
  loadable with ``torch.load(weights_only=True)``; their bytes depend on their content only;
- ``metrics.jsonl`` one JSON line per epoch: losses per term and relation type, beta, lr, time.

``--resume`` continues from ``last.pt``; because the batch order of an epoch is a function of
(seed, epoch) and every RNG state is restored, the result equals the uninterrupted run.

Under ``torchrun`` (``WORLD_SIZE`` > 1, see :mod:`stars.distributed`) the model is wrapped in
DistributedDataParallel: every rank draws the same epoch batch list and trains on its strided
shard (equal lengths, remainder dropped), losses are summed over ranks, rank 0 alone writes the
run folder and prints. With one process nothing of this runs and the bytes are as before.

The modules, one idea each: :mod:`~stars.train.data` (stores, specs, loaders, attribute
scalers), :mod:`~stars.train.loop` (the epoch loop), :mod:`~stars.train.state` (what
``last.pt`` holds and how ``--resume`` restores it), :mod:`~stars.train.ddp`,
:mod:`~stars.train.device` (device, autocast), :mod:`~stars.train.files` (run-folder files,
read safely), :mod:`~stars.train.runs` (:class:`Run`, :func:`load_run`),
:mod:`~stars.train.pretraining` (:func:`pretrain`), :mod:`~stars.train.seeds` (``--seeds``: one
run per pretraining seed, :func:`pretrain_seeds`; :func:`seed_runs` lists them),
:mod:`~stars.train.cli` (the verb).
Importing this package stays light (torch loads when a function needs it).
"""

from __future__ import annotations

import importlib

from stars.train.cli import add_arguments, run  # the verb (stars/cli.py imports this package)
from stars.train.files import CHECKPOINTS

_LAZY = {
    "pretrain": "pretraining", "as_config": "pretraining",
    "Run": "runs", "load_run": "runs", "build_model": "runs", "seed_runs": "runs", "is_seed_folder": "runs",
    "pretrain_seeds": "seeds", "parse_seeds": "seeds",
    "fit": "loop", "train_step": "loop", "evaluate_loss": "loop", "param_groups": "loop",
    "open_stores": "data", "dataset_specs": "data", "fit_attr_scalers": "data", "training_loaders": "data",
    "wrap_ddp": "ddp",
    "resolve_device": "device", "to_device": "device", "autocast": "device", "_autocast": "device",
    "save_checkpoint": "files", "load_checkpoint": "files",
}

__all__ = ["CHECKPOINTS", "add_arguments", "run", *_LAZY]


def __getattr__(name: str):
    if name in _LAZY:
        mod = importlib.import_module(f"stars.train.{_LAZY[name]}")
        return getattr(mod, "autocast" if name == "_autocast" else name)
    raise AttributeError(f"module 'stars.train' has no attribute {name!r}")
