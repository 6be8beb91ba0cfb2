"""Bring-your-own trajectories: the STARS CSV format and ``stars import csv``.

One row per agent and time (a header row names the columns; order is free)::

    group,time,agent,x,y[,heading][,type][,split][,label_<name>...][,graph_<name>...]

- ``group`` (or ``scene``): the unit of splitting (scene, recording, participant);
- ``time``: seconds (any origin, irregular sampling allowed); ``agent``: an id, unique
  within a group; ``x``, ``y``: metres in one world frame per group;
- ``heading`` (optional): radians; an empty cell (or no column) derives the agent's heading
  from its motion;
- ``type`` (optional, default ``human``): an agent type of the dataset's vocabulary
  (``robot``, ``human`` unless ``--agent-types`` says otherwise);
- ``split`` (optional): ``train``/``val``/``test`` per group, used instead of a seeded split;
- ``label_<name>``: a node label ``<name>`` (string classes, empty = none);
- ``graph_<name>``: a graph label ``<name>`` (string classes, empty = none).

Class vocabularies are the sorted distinct non-empty values of each label column. The file is
cut into windows by :mod:`stars.datasets.windows` and written to a store.
"""

from __future__ import annotations

import argparse
import csv
import math
from pathlib import Path

import numpy as np

from stars.datasets.windows import WindowSpec, cut_windows
from stars.errors import UserError
from stars.record import HUMAN, ROBOT, DatasetInfo

REQUIRED = ("time", "agent", "x", "y")


def read_table(path: Path) -> tuple[list[str], dict[str, list[str]]]:
    """Header and columns (lists of strings) of a CSV file; errors name the file."""
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            reader = csv.reader(f)
            try:
                header = [h.strip() for h in next(reader)]
            except StopIteration:
                raise UserError(f"{path}: empty file (expected a header row)") from None
            rows = [row for row in reader if row and any(c.strip() for c in row)]
    except FileNotFoundError:
        raise UserError(f"{path}: file not found") from None
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise UserError(f"{path}: cannot read ({e})") from None
    if len(set(header)) != len(header):
        raise UserError(f"{path}: duplicate column names in the header {header}")
    width = len(header)
    for k, row in enumerate(rows):
        if len(row) != width:
            raise UserError(f"{path}: line {_line(k)}: {len(row)} fields, the header has {width}")
    cols = {h: [row[c].strip() for row in rows] for c, h in enumerate(header)} if rows else {h: [] for h in header}
    return header, cols


def _line(k: int) -> int:
    # Data row k (0-based) is on line k + 2 when no row is blank; blank rows are rare enough
    # that this stays a good pointer.
    return k + 2


def _numbers(path: Path, name: str, values: list[str], allow_empty: bool = False) -> np.ndarray:
    try:
        out = np.array([math.nan if (allow_empty and v == "") else float(v) for v in values], np.float64)
    except ValueError:
        out = None
    if out is None or (not allow_empty and not np.isfinite(out).all()) or np.isinf(out).any():
        for k, v in enumerate(values):
            try:
                f = float(v) if not (allow_empty and v == "") else 0.0
            except ValueError:
                raise UserError(f"{path}: line {_line(k)}: column {name!r}: {v!r} is not a number") from None
            if not math.isfinite(f):
                raise UserError(f"{path}: line {_line(k)}: column {name!r}: {v!r} is not a finite number")
    return out


def _codes(values: list[str]) -> tuple[tuple[str, ...], np.ndarray]:
    classes = tuple(sorted({v for v in values if v != ""}))
    index = {c: i for i, c in enumerate(classes)}
    return classes, np.array([index.get(v, -1) for v in values], np.int64)


def load_csv(path, spec: WindowSpec, dataset: str | None = None,
             agent_types: tuple[str, ...] = (ROBOT, HUMAN), skip_empty_groups: bool = False):
    """Parse a STARS CSV: returns ``(info, windows iterator, splits-by-group or None)``."""
    path = Path(path)
    header, cols = read_table(path)
    group_col = "group" if "group" in cols else ("scene" if "scene" in cols else None)
    missing = [c for c in REQUIRED if c not in cols] + ([] if group_col else ["group (or scene)"])
    if missing:
        raise UserError(f"{path}: missing column(s) {', '.join(missing)} (header: {', '.join(header)})")
    n = len(cols["time"])
    if n == 0:
        raise UserError(f"{path}: no data rows")
    t = _numbers(path, "time", cols["time"])
    x = _numbers(path, "x", cols["x"])
    y = _numbers(path, "y", cols["y"])
    heading = _numbers(path, "heading", cols["heading"], allow_empty=True) if "heading" in cols else None
    for k, a in enumerate(cols["agent"]):
        if a == "":
            raise UserError(f"{path}: line {_line(k)}: empty agent id")
    groups = cols[group_col]
    for k, g in enumerate(groups):
        if g == "":
            raise UserError(f"{path}: line {_line(k)}: empty {group_col}")
    type_index = {name: i for i, name in enumerate(agent_types)}
    types = cols.get("type") or [HUMAN] * n
    tau = np.empty(n, np.int64)
    for k, v in enumerate(types):
        code = type_index.get(v if v != "" else HUMAN)
        if code is None:
            raise UserError(f"{path}: line {_line(k)}: unknown agent type {v!r} (known: {', '.join(agent_types)}; "
                            f"add types with --agent-types)")
        tau[k] = code

    node_vocabs, node_codes, graph_vocabs, graph_codes = {}, {}, {}, {}
    for h in header:
        if h.startswith("label_") and len(h) > 6:
            node_vocabs[h[6:]], node_codes[h[6:]] = _codes(cols[h])
        elif h.startswith("graph_") and len(h) > 6:
            graph_vocabs[h[6:]], graph_codes[h[6:]] = _codes(cols[h])

    split_by_group = None
    if "split" in cols:
        split_by_group = {}
        for k, (g, s) in enumerate(zip(groups, cols["split"], strict=True)):
            if s not in ("train", "val", "test"):
                raise UserError(f"{path}: line {_line(k)}: split {s!r} is not train, val or test")
            if split_by_group.setdefault(g, s) != s:
                raise UserError(f"{path}: line {_line(k)}: group {g!r} has two splits ({split_by_group[g]}, {s})")

    info = DatasetInfo(
        name=dataset or path.stem, agent_types=agent_types, node_label_vocabs=node_vocabs,
        graph_label_vocabs=graph_vocabs, rate=float(spec.rate), window_steps=spec.num_steps,
        attrs={"source": "csv", "file": path.name, "window_s": spec.duration, "stride_s": spec.stride,
               "ego": spec.ego, "k": spec.k, "ego_as_robot": spec.ego_as_robot},
    )
    # Groups in order of first appearance; rows of each group by index.
    g_names, g_first, g_inv = np.unique(np.asarray(groups, dtype=str), return_index=True, return_inverse=True)
    order = np.argsort(g_first, kind="stable")
    rows_by_group = np.argsort(g_inv, kind="stable")
    bounds = np.searchsorted(g_inv[rows_by_group], np.arange(len(g_names) + 1))
    agents = np.asarray(cols["agent"], dtype=str)

    def windows():
        for gi in order:
            rows = rows_by_group[bounds[gi]:bounds[gi + 1]]
            count = 0
            for sc in cut_windows(
                info, spec, str(g_names[gi]), agents[rows], t[rows], x[rows], y[rows], tau[rows],
                heading=None if heading is None else heading[rows],
                node_labels={k: v[rows] for k, v in node_codes.items()},
                graph_labels={k: v[rows] for k, v in graph_codes.items()},
                meta={"source": path.name}, where=str(path),
            ):
                count += 1
                yield sc
            if count == 0 and not skip_empty_groups:
                why = (f"ego agent {spec.ego!r} is never observed with another agent" if spec.ego is not None
                       else "fewer than two agents observed together")
                raise UserError(f"{path}: group {str(g_names[gi])!r}: no window of {spec.duration:g} s has "
                                f"two agents ({why}, or the group is shorter than a window); "
                                f"pass --skip-empty-groups to leave such groups out")

    return info, windows(), split_by_group


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", help="CSV file (see docs/data-format.md)")
    parser.add_argument("--out", required=True, help="output store (.h5)")
    parser.add_argument("--window", type=float, default=8.0, help="window duration in seconds (default 8)")
    parser.add_argument("--rate", type=float, default=5.0, help="output rate in Hz (default 5)")
    parser.add_argument("--stride", type=float, default=None, help="seconds between window starts (default: the window)")
    parser.add_argument("--max-gap", type=float, default=None,
                        help="longest time gap (s) interpolated across (default 1.5 x the median interval)")
    parser.add_argument("--ego", default=None, help="agent id of the ego agent (node 0 of every window)")
    parser.add_argument("--k", type=int, default=None, help="keep only the K agents nearest the ego")
    parser.add_argument("--ego-as-robot", action="store_true", help="give the ego agent the robot type")
    parser.add_argument("--dataset", default=None, help="dataset name (default: the file's stem)")
    parser.add_argument("--agent-types", default="robot,human", help="agent type vocabulary (default robot,human)")
    parser.add_argument("--split", default="0.8,0.1,0.1", help="train,val,test fractions of groups")
    parser.add_argument("--split-seed", type=int, default=0, help="seed of the split by group")
    parser.add_argument("--split-method", choices=("exact", "hash"), default="exact",
                        help="exact: seeded permutation of groups; hash: per-group hash")
    parser.add_argument("--skip-empty-groups", action="store_true",
                        help="leave out groups that give no window instead of failing")


def run(args) -> int:
    from stars.store import parse_fractions, write_store

    types = tuple(s.strip() for s in args.agent_types.split(",") if s.strip())
    if ROBOT not in types:
        raise UserError(f"--agent-types: must include {ROBOT!r}, got {args.agent_types!r}")
    spec = WindowSpec(duration=args.window, rate=args.rate,
                      stride=args.stride if args.stride is not None else args.window,
                      max_gap=args.max_gap, ego=args.ego, k=args.k, ego_as_robot=args.ego_as_robot)
    info, windows, split_by_group = load_csv(args.file, spec, dataset=args.dataset, agent_types=types,
                                             skip_empty_groups=args.skip_empty_groups)
    if split_by_group is not None:
        out = write_store(args.out, info, windows, splits=lambda groups: [split_by_group[g] for g in groups],
                          progress=True)
    else:
        out = write_store(args.out, info, windows, split_fractions=parse_fractions(args.split, "--split"),
                          seed=args.split_seed, split_method=args.split_method, progress=True)
    from stars.store import Store

    with Store(out) as st:
        counts = {s: int((st.splits == s).sum()) for s in ("train", "val", "test")}
        print(f"wrote {len(st)} windows ({len(st.group_names)} groups; train {counts['train']}, "
              f"val {counts['val']}, test {counts['test']}) of {info.name!r} to {out}")
    return 0
