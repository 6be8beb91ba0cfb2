"""Shared pieces of the real-recording importers (NavWareSet, ETH/UCY).

- reading numeric text tables with errors that name the file and the line;
- the observed-action labeller and the store writer, imported only when used;
- the options every real-data importer shares.

Resampling and window cutting are :mod:`stars.datasets.windows` (the one path of every
importer); where the data lives is for the command line to say (``stars.commands.datadir``).
"""

from __future__ import annotations

import argparse
import csv
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from stars.errors import UserError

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
          stratify: Sequence = (), why_empty: str = "") -> np.ndarray:
    """Write ``scenarios`` to the store ``out`` with splits assigned by ``Scenario.group``.

    ``stratify``: the labels (:func:`stars.splits.resolve_labels`) whose classes are
    stratified (:func:`stars.splits.stratified_group_splits`, seeded); empty: one
    ``stars.store.assign_splits`` over all groups.

    Returns the split of every window (``"train"``/``"val"``/``"test"``). ``why_empty``: the
    reason given when there is no window.
    """
    from stars.store import assign_splits, write_store

    if not scenarios:
        raise UserError(f"{out}: no window to write ({why_empty or 'check the input folder and the window length'})")
    if stratify:
        from stars.splits import Stratifier

        splits = Stratifier(info, stratify, fractions, seed).splits_of(scenarios)
    else:
        splits = np.asarray(assign_splits([s.group for s in scenarios], fractions=tuple(fractions), seed=seed))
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


def add_common_arguments(parser, rate: float, window: float, stride: float, data: str,
                         stratify: str = "none", stratify_help: str = "") -> None:
    """Options every real-data importer shares; ``data`` names the default folder under the
    shared data's ``real/`` (resolved by the command line, ``stars.commands.datadir``);
    ``stratify`` the default of ``--stratify`` (``stratify_help`` names its choices)."""
    where = f"real/{data}" if data else "real/"
    parser.add_argument("dir", type=Path, nargs="?", default=None,
                        help=f"folder of the recordings (default: {where} of the shared data: $STARS_DATA_DIR "
                             f"or ../shared/data beside the project)")
    parser.set_defaults(_default_data=data)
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
    parser.add_argument("--stratify", default=stratify, metavar="LABEL",
                        help=f"split the scenes of each class of LABEL separately, so that val and test hold "
                             f"every class with at least 3 scenes ({stratify_help}several graph labels "
                             f"joined by commas; 'none': one split of all scenes; default {stratify})")
    parser.add_argument("--no-labels", action="store_true",
                        help="skip the observed-action labeller (node label 'observed' = -1)")
