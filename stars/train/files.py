"""The files of a run folder: checkpoints (deterministic bytes, safe loading), JSON files, metrics.

Every reader here turns a missing, empty, truncated or foreign file into one
:class:`stars.errors.UserError` naming the file; checkpoints are read with
``torch.load(weights_only=True)`` only (a pickle with code in it is refused, never run).
"""

from __future__ import annotations

import io
import json
import warnings
from pathlib import Path

from stars.errors import UserError
from stars.io import atomic_path, write_text_atomic

CHECKPOINTS = "checkpoints"
CONFIG, RUN, SCALER, METRICS = "config.json", "run.json", "scaler.json", "metrics.jsonl"
SEEDS = "seeds.json"
"""The index of a folder of seed runs (``stars pretrain --seeds``)."""
SEEDS_FORMAT = "stars-seed-runs/1"
RESUME_KEYS = ("model", "optimizer", "grad_scaler", "epoch", "best_val", "bad_epochs", "stopped", "rng_cpu", "gen")
"""What ``checkpoints/last.pt`` holds for ``--resume``."""


def checkpoint_path(run_dir, name: str) -> Path:
    return Path(run_dir) / CHECKPOINTS / f"{name}.pt"


# --------------------------------------------------------------------------- checkpoints

def save_checkpoint(obj, path) -> Path:
    """``torch.save`` into memory, then an atomic write: the bytes depend on ``obj`` only.

    (Saving to a file names the archive inside the zip after the file, here a temporary
    name, so two identical runs would differ.)
    """
    import torch

    buf = io.BytesIO()
    torch.save(obj, buf)
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(buf.getvalue())
    return Path(path)


def _why(e: BaseException) -> str:
    import pickle

    if isinstance(e, EOFError):
        return "empty or truncated"
    if isinstance(e, pickle.UnpicklingError):
        return "holds objects other than tensors and plain values (refused: it is never unpickled)"
    text = str(e).strip().splitlines()
    if isinstance(e, RuntimeError) and text and "zip archive" in text[0]:
        return "not a complete torch archive (truncated or corrupt)"
    return (text[0][:160] if text else type(e).__name__)


def load_checkpoint(path, need: tuple[str, ...] = ("model",), what: str = "checkpoint") -> dict:
    """The dict in checkpoint ``path`` (on the CPU), holding at least the keys ``need``."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: {what} not found")
    if path.stat().st_size == 0:
        raise UserError(f"{path}: cannot read {what} (empty file)")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # torch warns about foreign pickles: one line is enough
            state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001  (any failure to read a user file is the file's fault)
        raise UserError(f"{path}: cannot read {what} ({_why(e)})") from None
    if not isinstance(state, dict):
        raise UserError(f"{path}: not a STARS {what} (holds a {type(state).__name__}, not a dict of states)")
    missing = [k for k in need if k not in state]
    if missing:
        raise UserError(f"{path}: not a STARS {what} (no {', '.join(repr(k) for k in missing)})")
    if "model" in need and not (isinstance(state["model"], dict)
                                and all(isinstance(v, torch.Tensor) for v in state["model"].values())):
        raise UserError(f"{path}: not a STARS {what} ('model' is not a state dict of tensors)")
    return state


def load_weights(model, state: dict, path) -> None:
    """``model.load_state_dict(state["model"])``; a mismatch names the checkpoint."""
    try:
        model.load_state_dict(state["model"])
    except (RuntimeError, KeyError, TypeError, ValueError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise UserError(f"{path}: does not fit the run's model ({first[:200]})") from None


# --------------------------------------------------------------------------- JSON files

def read_json(path, what: str) -> dict:
    """The JSON object in ``path``; a missing or corrupt file is one UserError naming it."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: {what} not found (not a complete STARS run folder)")
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as e:
        raise UserError(f"{path}: cannot read {what} ({str(e).splitlines()[0] if str(e) else type(e).__name__})") from None
    if not isinstance(d, dict):
        raise UserError(f"{path}: {what} is not a JSON object")
    return d


def read_config(run_dir):
    from stars.config import StarsConfig

    path = Path(run_dir) / CONFIG
    return StarsConfig.from_dict(read_json(path, "run configuration"), where=str(path))


def read_run_info(run_dir) -> tuple[dict, list, list]:
    """``(run.json as parsed, dataset specs, dataset infos)``."""
    from stars.model import DatasetSpec
    from stars.record import DatasetInfo

    path = Path(run_dir) / RUN
    meta = read_json(path, "run file")
    try:
        int(meta["seed"])
        specs = [DatasetSpec.from_dict(d) for d in meta["datasets"]]
        infos = [DatasetInfo.from_json(json.dumps(d)) for d in meta["infos"]]
        if not specs or len(specs) != len(infos):
            raise ValueError("datasets and infos do not match")
    except UserError as e:
        raise UserError(f"{path}: {e}") from None
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise UserError(f"{path}: not a STARS run file (bad or missing field {e})") from None
    return meta, specs, infos


def write_run_info(run_dir, seed: int, data_paths, specs, infos) -> None:
    import os

    write_text_atomic(Path(run_dir) / RUN, json.dumps({
        "seed": int(seed), "data": [os.path.abspath(p) for p in data_paths],
        "datasets": [s.to_dict() for s in specs],
        "infos": [json.loads(i.to_json()) for i in infos]}, indent=2))


def read_scaler(run_dir):
    """The run's edge scaler: one :class:`EdgeScaler` or per-dataset :class:`DatasetScalers`."""
    from stars.graph import load_scaler

    return load_scaler(Path(run_dir) / SCALER)


# --------------------------------------------------------------------------- seed runs

def seed_run_name(seed: int) -> str:
    """The subfolder of pretraining seed ``seed`` in a folder of seed runs."""
    return f"seed-{int(seed)}"


def write_seed_index(folder, seeds, config, data_paths, datasets) -> Path:
    """``seeds.json``: the seed runs of ``folder`` (relative names), their common configuration
    (a ``StarsConfig`` as a dict), the stores and their dataset names; written atomically."""
    import os

    path = Path(folder) / SEEDS
    write_text_atomic(path, json.dumps({
        "format": SEEDS_FORMAT, "seeds": [int(s) for s in seeds],
        "runs": [seed_run_name(s) for s in seeds], "config": config.to_dict(),
        "data": [os.path.abspath(p) for p in data_paths], "datasets": list(datasets)}, indent=2) + "\n")
    return path


def read_seed_index(folder) -> dict:
    """``seeds.json`` of ``folder``, checked (one UserError naming the file otherwise)."""
    path = Path(folder) / SEEDS
    d = read_json(path, "seed-run index")
    seeds, runs = d.get("seeds"), d.get("runs")
    ok = (d.get("format") == SEEDS_FORMAT and isinstance(seeds, list) and isinstance(runs, list)
          and seeds and len(seeds) == len(runs) and isinstance(d.get("config"), dict)
          and all(isinstance(s, int) and not isinstance(s, bool) for s in seeds)
          and all(isinstance(r, str) and r and Path(r).name == r and r not in (".", "..") for r in runs)
          and len(set(seeds)) == len(seeds))
    if not ok:
        raise UserError(f"{path}: not a STARS seed-run index (expected format {SEEDS_FORMAT!r}, equal-length "
                        "'seeds' and 'runs' lists of distinct integers and subfolder names, and a 'config')")
    return d


# --------------------------------------------------------------------------- metrics

def read_metrics(path) -> list[dict]:
    """The epochs of ``metrics.jsonl`` (none when absent); a corrupt line names the file."""
    path = Path(path)
    if not path.exists():
        return []
    try:
        rows = [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise UserError(f"{path}: cannot read the metrics log ({e})") from None
    if not all(isinstance(r, dict) and isinstance(r.get("epoch"), int) for r in rows):
        raise UserError(f"{path}: not a STARS metrics log (a line without an integer 'epoch')")
    return rows


def write_metrics(path, rows: list[dict]) -> None:
    write_text_atomic(path, "".join(json.dumps(m) + "\n" for m in rows))
