"""Shared pieces of the real-recording importers (NavWareSet, ETH/UCY).

- locating the real data beside the project (``$STARS_DATA_DIR`` or ``../shared/data``), so
  tests and commands find it without it ever being copied into the repository;
- reading numeric text tables with errors that name the file and the line;
- resampling irregularly timestamped tracks onto a uniform grid;
- cutting long tracks into fixed-length windows that cover the whole track;
- the observed-action labeller and the store writer, imported only when used.

Everything here is numpy and vectorised over agents and steps.
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from stars.errors import UserError

ENV_VAR = "STARS_DATA_DIR"
"""Environment variable naming the data folder (the one holding ``real/``) or ``real/`` itself."""


# --------------------------------------------------------------------------- locating data


def repo_root() -> Path:
    """The project checkout (two levels above ``stars/datasets``)."""
    return Path(__file__).resolve().parents[2]


def data_dir() -> Path | None:
    """The shared data folder: ``$STARS_DATA_DIR`` if set, else ``<repo>/../shared/data``.

    Returns ``None`` when neither exists (a fresh clone without the data).
    """
    env = os.environ.get(ENV_VAR)
    candidates = [Path(env).expanduser()] if env else []
    candidates.append(repo_root().parent / "shared" / "data")
    for c in candidates:
        if c.is_dir():
            return c
    return None


def real_dir(*parts: str) -> Path | None:
    """``<data>/real/<parts...>`` if it exists, else ``None``.

    ``$STARS_DATA_DIR`` may point either at the folder that holds ``real/`` or at ``real/``.
    """
    base = data_dir()
    if base is None:
        return None
    real = base / "real" if (base / "real").is_dir() else base
    p = real.joinpath(*parts)
    return p if p.exists() else None


def missing_data_message(*parts: str) -> str:
    """The skip/error message when a real-data folder is absent."""
    where = "/".join(("real",) + parts)
    return (f"real data {where} not found: set ${ENV_VAR} to the folder holding real/ "
            f"or place it at {repo_root().parent / 'shared' / 'data'}")


# --------------------------------------------------------------------------- reading tables


def read_csv_columns(
    path: Path,
    required: Sequence[str],
    integer: Sequence[str] = (),
    optional_prefixes: Sequence[str] = (),
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Read a comma-separated file with a header into float64 (or int64) columns.

    Only the ``required`` columns, the ``integer`` ones and those whose name starts with one of
    ``optional_prefixes`` are read. An empty cell is NaN (a participant not seen at that time).

    Returns:
        ``(columns, lines)``: ``{name: [R]}`` and ``lines [R]`` (1-based line number in the file).

    Raises:
        UserError: missing column (names the file and the header line), a cell that is not a
            number or a timestamp that is not an integer (names the file, line and column).
    """
    path = Path(path)
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(csv.reader(f))
    except (OSError, UnicodeDecodeError) as e:
        raise UserError(f"{path}: cannot read ({e})") from None
    if not rows:
        raise UserError(f"{path}:1: empty file, expected a header line")
    header = [h.strip() for h in rows[0]]
    missing = [c for c in list(required) + list(integer) if c not in header]
    if missing:
        raise UserError(f"{path}:1: missing column(s) {missing} (header has {header})")
    wanted = [c for c in header if c in required or c in integer
              or any(c.startswith(p) for p in optional_prefixes)]
    body = [(i + 1, r) for i, r in enumerate(rows) if i > 0 and any(x.strip() for x in r)]
    lines = np.array([ln for ln, _ in body], dtype=np.int64)
    out: dict[str, np.ndarray] = {}
    for name in wanted:
        k = header.index(name)
        is_int = name in integer
        vals = np.empty(len(body), dtype=np.int64 if is_int else np.float64)
        for n, (ln, r) in enumerate(body):
            cell = r[k].strip() if k < len(r) else None
            if cell is None:
                raise UserError(f"{path}:{ln}: row has {len(r)} fields, no value for column {name!r}")
            try:
                if is_int:
                    vals[n] = int(cell)
                else:
                    vals[n] = float(cell) if cell else np.nan
            except ValueError:
                what = "timestamp" if is_int else "number"
                raise UserError(f"{path}:{ln}: column {name!r}: cannot read {cell!r} as a {what}") from None
        out[name] = vals
    return out, lines


def read_whitespace_table(path: Path, min_columns: int) -> tuple[np.ndarray, np.ndarray]:
    """Read a whitespace-separated numeric table (no header) as float64 ``[R, C]``.

    Returns ``(table, lines)`` with 1-based line numbers; raises :class:`UserError` naming the
    file and line of the first row that is short or not numeric.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise UserError(f"{path}: cannot read ({e})") from None
    lines, rows = [], []
    width = None
    for ln, line in enumerate(text.splitlines(), start=1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) < min_columns:
            raise UserError(f"{path}:{ln}: expected at least {min_columns} columns, got {len(parts)}")
        width = len(parts) if width is None else width
        try:
            rows.append([float(p) for p in parts[:max(min_columns, width)]])
        except ValueError:
            bad = next(p for p in parts if not _is_float(p))
            raise UserError(f"{path}:{ln}: cannot read {bad!r} as a number") from None
        lines.append(ln)
    if not rows:
        raise UserError(f"{path}: no data rows")
    ncol = min(len(r) for r in rows)
    table = np.array([r[:ncol] for r in rows], dtype=np.float64)
    bad = np.flatnonzero(~np.isfinite(table).all(axis=1))
    if bad.size:
        raise UserError(f"{path}:{lines[bad[0]]}: non-finite value")
    return table, np.asarray(lines, dtype=np.int64)


def _is_float(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


# --------------------------------------------------------------------------- resampling


def resample_timestamps(
    t: np.ndarray,
    values: np.ndarray,
    valid: np.ndarray,
    rate: float,
    max_gap: float = 0.5,
    angle_channels: Sequence[int] = (),
) -> tuple[np.ndarray, np.ndarray]:
    """Linear interpolation of irregularly timestamped samples onto ``k / rate`` (k = 0, 1, ...).

    Args:
        t: ``[S]`` increasing sample times in seconds (the grid starts at ``t[0]``).
        values: ``[N, S, C]`` per-agent samples.
        valid: ``[N, S]`` which samples exist.
        rate: output rate (Hz).
        max_gap: a grid point between two valid samples further apart than this (s) is invalid,
            so long dropouts are never bridged.
        angle_channels: channels interpolated along the shortest arc (headings).

    Returns:
        ``values [N, K, C]`` float64 and ``valid [N, K]`` with ``K = floor((t[-1] - t[0]) * rate) + 1``.
    """
    t = np.asarray(t, dtype=np.float64) - float(t[0])
    values = np.asarray(values, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    n, s, c = values.shape
    k = int(np.floor(t[-1] * rate + 1e-6)) + 1
    grid = np.arange(k) / rate
    # Per agent, the valid samples bracketing each grid point: index of the last valid sample at
    # or before the grid time, and of the first valid sample at or after it.
    idx = np.arange(s)
    last = np.maximum.accumulate(np.where(valid, idx, -1), axis=1)            # [N, S]
    nxt = np.minimum.accumulate(np.where(valid, idx, s)[:, ::-1], axis=1)[:, ::-1]
    pos = np.searchsorted(t, grid, side="right") - 1                          # sample at/before
    pos = np.clip(pos, 0, s - 1)
    lo = last[:, pos]                                                         # [N, K]
    after = np.clip(pos + 1, 0, s - 1)
    exact = np.isclose(t[pos], grid, atol=1e-9, rtol=0)[None, :] & valid[:, pos]
    hi = np.where(exact, pos[None, :], nxt[:, after])
    ok = (lo >= 0) & (hi < s)
    lo_c, hi_c = np.clip(lo, 0, s - 1), np.clip(hi, 0, s - 1)
    t_lo, t_hi = t[lo_c], t[hi_c]
    span = t_hi - t_lo
    ok &= span <= max_gap + 1e-9
    frac = np.where(span > 0, (grid[None, :] - t_lo) / np.where(span > 0, span, 1.0), 0.0)
    frac = np.clip(frac, 0.0, 1.0)[..., None]
    a = np.take_along_axis(values, lo_c[..., None], axis=1)
    b = np.take_along_axis(values, hi_c[..., None], axis=1)
    diff = b - a
    for ch in angle_channels:
        diff[..., ch] = np.arctan2(np.sin(diff[..., ch]), np.cos(diff[..., ch]))
    out = a + frac * diff
    for ch in angle_channels:
        out[..., ch] = np.arctan2(np.sin(out[..., ch]), np.cos(out[..., ch]))
    out = np.where(ok[..., None], out, 0.0)
    return out, ok


def headings(xy: np.ndarray, valid: np.ndarray, rate: float, min_speed: float = 0.15) -> np.ndarray:
    """Headings from motion (``stars.graph.headings_from_motion``), with the step threshold
    scaled to the rate: moving means at least ``min_speed`` m/s."""
    from stars.graph import headings_from_motion

    return headings_from_motion(xy, valid, min_step=min_speed / rate)


# --------------------------------------------------------------------------- windows


def window_starts(num_steps: int, window: int, stride: int) -> np.ndarray:
    """Start steps of windows of ``window`` steps every ``stride`` steps over ``num_steps``.

    Windows cover the whole track: if the strided windows stop short of the end, one more window
    is aligned to the track's end; a track shorter than one window gives one window at 0 (the
    caller pads it with invalid steps).
    """
    if window < 1 or stride < 1:
        raise UserError(f"window and stride must be at least one step, got {window} and {stride}")
    if num_steps <= window:
        return np.zeros(1, dtype=np.int64)
    starts = np.arange(0, num_steps - window + 1, stride, dtype=np.int64)
    if starts[-1] + window < num_steps:
        starts = np.append(starts, num_steps - window)
    return starts


def cut(tracks: np.ndarray, valid: np.ndarray, start: int, window: int) -> tuple[np.ndarray, np.ndarray]:
    """``tracks[:, start:start+window]`` padded with invalid steps where the track ends."""
    n, t = valid.shape
    out = np.zeros((n, window, tracks.shape[2]), dtype=np.float32)
    ok = np.zeros((n, window), dtype=bool)
    end = min(t, start + window)
    out[:, : end - start] = tracks[:, start:end]
    ok[:, : end - start] = valid[:, start:end]
    return out, ok


def steps_of(seconds: float, rate: float, what: str) -> int:
    """Whole number of steps in ``seconds`` at ``rate``; a UserError if not positive."""
    if not (rate > 0):
        raise UserError(f"--rate must be positive, got {rate}")
    n = int(round(seconds * rate))
    if n < 1:
        raise UserError(f"{what} of {seconds} s at {rate} Hz is less than one step")
    return n


# --------------------------------------------------------------------------- labels and store


_warned_labeller = False


def observed_labels(tracks: np.ndarray, valid: np.ndarray, robot_index: int, rate: float) -> np.ndarray:
    """The observed-action labeller (``stars.labels.label_actions``) toward ``robot_index``.

    Returns ``[N]`` class indices into ``stars.vocab.ACTIONS`` (``-1`` for the robot and for
    agents the labeller leaves unlabelled).
    """
    global _warned_labeller
    try:
        from stars.labels import label_actions
    except ImportError:
        if not _warned_labeller:
            print("warning: stars.labels is not available; node label 'observed' left at -1",
                  file=sys.stderr)
            _warned_labeller = True
        return np.full(valid.shape[0], -1, dtype=np.int64)
    lab = np.asarray(label_actions(tracks, valid, robot_index, rate), dtype=np.int64)
    lab = lab.copy()
    lab[robot_index] = -1
    return lab


def write(out: Path, info, scenarios: list, seed: int, fractions=(0.8, 0.1, 0.1),
          strata: list | None = None) -> np.ndarray:
    """Write ``scenarios`` to the store ``out`` with splits assigned by ``Scenario.group``.

    With ``strata`` (one key per window, constant within a group), the groups of each stratum
    are split separately (``stars.store.assign_splits`` per stratum, seeded), so every split
    holds groups of every stratum that has at least three groups.

    Returns the split of every window (``"train"``/``"val"``/``"test"``).
    """
    from stars.store import assign_splits, write_store

    if not scenarios:
        raise UserError("no windows to write (check the input folder and the window length)")
    groups = np.array([s.group for s in scenarios])
    if strata is None:
        splits = np.asarray(assign_splits(groups, fractions=tuple(fractions), seed=seed))
    else:
        keys = np.array([str(k) for k in strata])
        splits = np.empty(len(groups), dtype="<U5")
        for k in sorted(set(keys.tolist())):
            m = keys == k
            splits[m] = assign_splits(groups[m], fractions=tuple(fractions), seed=seed)
    write_store(out, info, scenarios, splits=splits)
    return splits


def split_fractions(text: str) -> tuple[float, float, float]:
    """``"0.8,0.1,0.1"`` -> ``(0.8, 0.1, 0.1)`` (argparse type)."""
    try:
        f = tuple(float(x) for x in text.split(","))
    except ValueError:
        f = ()
    if len(f) != 3 or min(f) < 0 or sum(f) <= 0:
        raise argparse.ArgumentTypeError(f"expected three non-negative numbers like 0.8,0.1,0.1, got {text!r}")
    return f


def add_common_arguments(parser, rate: float, window: float, stride: float) -> None:
    """Options every real-data importer shares."""
    parser.add_argument("dir", type=Path, help="folder of the recordings")
    parser.add_argument("--out", type=Path, required=True, help="store to write (.h5)")
    parser.add_argument("--rate", type=float, default=rate, help=f"output rate in Hz (default {rate})")
    parser.add_argument("--window", type=float, default=window,
                        help=f"window duration in seconds (default {window})")
    parser.add_argument("--stride", type=float, default=stride,
                        help=f"seconds between window starts (default {stride})")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of the split by scene (and of any other draw; default 0)")
    parser.add_argument("--split", type=split_fractions, default=(0.8, 0.1, 0.1),
                        metavar="TRAIN,VAL,TEST",
                        help="train,val,test fractions of the scenes (default 0.8,0.1,0.1)")
    parser.add_argument("--no-labels", action="store_true",
                        help="skip the observed-action labeller (node label 'observed' = -1)")
