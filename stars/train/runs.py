"""A run folder, loaded: :class:`Run` and :func:`load_run`; :func:`build_model` (seeded init);
:func:`seed_runs`, the runs of a folder of pretraining seeds (``stars pretrain --seeds``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from stars.config import StarsConfig
from stars.errors import UserError
from stars.train.device import resolve_device
from stars.train.files import (
    CHECKPOINTS,
    CONFIG,
    SEEDS,
    checkpoint_path,
    load_checkpoint,
    load_weights,
    read_seed_index,
)


@dataclass
class Run:
    """A pretrained run, as :func:`load_run` reads it from its folder."""

    model: Any
    """The :class:`stars.model.StarsVAE` with the checkpoint's weights, in eval mode."""
    config: StarsConfig
    """``config.json``."""
    scaler: Any
    """``scaler.json``: the :class:`stars.graph.EdgeScaler` fitted on the training edges."""
    infos: list
    """The :class:`stars.record.DatasetInfo` of every training dataset (``run.json``)."""
    specs: list
    """The :class:`stars.model.DatasetSpec` of every training dataset (``run.json``)."""
    path: Path
    """The run folder."""
    meta: dict = field(default_factory=dict)
    """``run.json`` as parsed (``seed``, ``data``: the training stores, ``datasets``, ``infos``)."""
    checkpoint: Path | None = None
    """The checkpoint file the weights come from (``best.pt``, or ``last.pt``)."""
    epoch: int | None = None
    """The (0-based) epoch of that checkpoint, when it records one."""

    @property
    def seed(self) -> int:
        """The pretraining seed."""
        return int(self.meta["seed"])

    @property
    def data(self) -> list[str]:
        """The stores the run was pretrained on (absolute paths as written then)."""
        return [str(p) for p in self.meta.get("data", [])]

    @property
    def dataset_names(self) -> list[str]:
        return [i.name for i in self.infos]

    # The 4-tuple load_run returned before: ``model, config, scaler, infos = load_run(d)`` and
    # ``loaded[1]`` keep working for code written against it.
    def __iter__(self):
        return iter((self.model, self.config, self.scaler, self.infos))

    def __getitem__(self, k):
        return (self.model, self.config, self.scaler, self.infos)[k]


def build_model(config: StarsConfig, specs, seed: int = 0):
    """The model with seeded initialisation (the caller's global RNG is left untouched)."""
    import torch

    from stars.model import StarsVAE

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(seed))
        return StarsVAE(config, specs)


def load_run(run_dir, checkpoint: str = "best", device: str = "cpu") -> Run:
    """The :class:`Run` in ``run_dir``, its model in eval mode on ``device``.

    ``checkpoint``: ``"best"`` (falls back to ``"last"``) or ``"last"``. A missing or corrupt
    file of the folder is one :class:`UserError` naming it.
    """
    from stars.model import StarsVAE
    from stars.train.files import read_config, read_run_info, read_scaler

    if checkpoint not in ("best", "last"):
        raise ValueError(f"checkpoint: 'best' or 'last', got {checkpoint!r}")
    run = Path(run_dir)
    if not run.is_dir():
        raise UserError(f"{run}: run folder not found")
    if not (run / CONFIG).exists():
        if (run / SEEDS).exists():
            names = read_seed_index(run)["runs"]
            raise UserError(f"{run}: a folder of {len(names)} pretraining seed runs ({SEEDS}), not one run; "
                            f"give one of them (e.g. {run / names[0]})")
        raise UserError(f"{run}: not a STARS run folder (no {CONFIG})")
    path = checkpoint_path(run, checkpoint)
    if not path.exists() and checkpoint == "best":
        path = checkpoint_path(run, "last")
    if not path.exists():
        raise UserError(f"{run}: no checkpoint in {run / CHECKPOINTS}")
    dev = resolve_device(device)
    cfg = read_config(run)
    meta, specs, infos = read_run_info(run)
    scaler = read_scaler(run)
    state = load_checkpoint(path)
    try:
        model = StarsVAE(cfg, specs)
    except UserError:
        raise
    except (KeyError, TypeError, ValueError) as e:
        raise UserError(f"{run}: config.json and run.json do not describe a model ({e})") from None
    load_weights(model, state, path)
    epoch = state.get("epoch")
    try:
        epoch = None if epoch is None else int(epoch)
    except (TypeError, ValueError, RuntimeError):
        epoch = None
    model.to(dev).eval()
    return Run(model=model, config=cfg, scaler=scaler, infos=infos, specs=specs, path=run, meta=meta,
               checkpoint=path, epoch=epoch)


def is_seed_folder(path) -> bool:
    """Whether ``path`` holds the seed runs of ``stars pretrain --seeds`` (a ``seeds.json``)."""
    return (Path(path) / SEEDS).is_file()


def seed_runs(path) -> list[Path]:
    """The run folders behind ``path``, in seed order: the seed runs listed in its ``seeds.json``
    (``stars pretrain --seeds``), or ``[path]`` for a single run folder.

    Each returned folder holds ``config.json`` and a checkpoint; a seed run that never finished
    an epoch is one :class:`UserError` naming it and how to finish it (``--resume``), so an
    aggregate over seeds never silently drops one.
    """
    path = Path(path)
    if not path.is_dir():
        raise UserError(f"{path}: run folder not found")
    if not is_seed_folder(path):
        if not (path / CONFIG).exists():
            raise UserError(f"{path}: not a STARS run folder (no {CONFIG}) nor a folder of seed runs (no {SEEDS})")
        return [path]
    index = read_seed_index(path)
    out = []
    for seed, name in zip(index["seeds"], index["runs"], strict=True):
        run = path / name
        if not (run / CONFIG).exists() or not any(checkpoint_path(run, c).exists() for c in ("best", "last")):
            raise UserError(f"{run}: seed run {seed} of {path / SEEDS} has not finished an epoch; complete it "
                            f"with stars pretrain --out {path} --resume (and the same --data)")
        out.append(run)
    return out
