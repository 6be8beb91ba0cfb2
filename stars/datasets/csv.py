"""Bring-your-own trajectories: the STARS CSV format and ``stars import csv``.

One row per agent and time (a header row names the columns; order is free)::

    group,time,agent,x,y[,heading][,type][,split][,label_<name>...][,graph_<name>...]

- ``group`` (or ``scene``): the unit of splitting (scene, recording, participant);
- ``time``: seconds (any origin, irregular sampling allowed); ``agent``: an id, unique
  within a group; ``x``, ``y``: metres in one world frame per group (or, with
  ``--frame robot``, relative to the robot; see :mod:`stars.datasets.frames`);
- ``heading`` (optional): radians; an empty cell (or no column) derives the agent's heading
  from its motion;
- ``type`` (optional, default ``human``): an agent type of the dataset's vocabulary
  (``robot``, ``human`` unless ``--agent-types`` says otherwise);
- ``split`` (optional): ``train``/``val``/``test`` per group, used instead of a seeded split;
- ``label_<name>``: a node label ``<name>`` (string classes, empty = none);
- ``graph_<name>``: a graph label ``<name>`` (string classes, empty = none).

Class vocabularies are the sorted distinct non-empty values of each label column. Other
columns are ignored, with a warning naming them. The file becomes one observation table
(:mod:`stars.datasets.table`, one recording per group), cut into windows by
:func:`stars.datasets.windows.cut_windows` and written to a store.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

import numpy as np

from stars.datasets.table import Observations, Recording
from stars.datasets.windows import WindowSpec, cut_windows
from stars.errors import UserError
from stars.record import HUMAN, ROBOT, DatasetInfo

REQUIRED = ("time", "agent", "x", "y")
OPTIONAL = ("heading", "type", "split")
FRAMES = ("world", "robot")


def read_table(path: Path) -> tuple[list[str], dict[str, list[str]], np.ndarray]:
    """Header, columns (lists of strings) and the line of every data row of a CSV file.

    Errors name the file (and the line): unreadable, empty, duplicate column names, a row of
    the wrong width, a NUL byte in a cell.
    """
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            reader = csv.reader(f)
            try:
                header = [h.strip() for h in next(reader)]
            except StopIteration:
                raise UserError(f"{path}: empty file (expected a header row)") from None
            rows, lines = [], []
            for row in reader:
                if row and any(c.strip() for c in row):
                    rows.append(row)
                    lines.append(reader.line_num)
    except FileNotFoundError:
        raise UserError(f"{path}: file not found") from None
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise UserError(f"{path}: cannot read ({e})") from None
    if len(set(header)) != len(header):
        raise UserError(f"{path}: duplicate column names in the header {header}")
    width = len(header)
    for k, row in enumerate(rows):
        if len(row) != width:
            raise UserError(f"{path}: line {lines[k]}: {len(row)} fields, the header has {width}")
    if any("\x00" in h for h in header):
        raise UserError(f"{path}: line 1: a NUL byte in the header")
    cols = {h: [row[c].strip() for row in rows] for c, h in enumerate(header)}
    for h, values in cols.items():  # a NUL would make a class of its own: refuse it
        if "\x00" in "".join(values):
            k = next(k for k, v in enumerate(values) if "\x00" in v)
            raise UserError(f"{path}: line {lines[k]}: column {h!r}: a NUL byte in the cell")
    return header, cols, np.asarray(lines, np.int64)


def _numbers(path: Path, name: str, values: list[str], lines: np.ndarray, allow_empty: bool = False) -> np.ndarray:
    try:
        out = np.array([math.nan if (allow_empty and v == "") else float(v) for v in values], np.float64)
    except ValueError:
        out = None
    if out is None or (not allow_empty and not np.isfinite(out).all()) or np.isinf(out).any():
        for k, v in enumerate(values):
            try:
                f = float(v) if not (allow_empty and v == "") else 0.0
            except ValueError:
                raise UserError(f"{path}: line {lines[k]}: column {name!r}: {v!r} is not a number") from None
            if not math.isfinite(f):
                raise UserError(f"{path}: line {lines[k]}: column {name!r}: {v!r} is not a finite number")
    return out


def _codes(values: list[str]) -> tuple[tuple[str, ...], np.ndarray]:
    classes = tuple(sorted({v for v in values if v != ""}))
    index = {c: i for i, c in enumerate(classes)}
    return classes, np.array([index.get(v, -1) for v in values], np.int64)


def ignored_columns(header: list[str]) -> list[str]:
    """Columns ``load_csv`` does not read (``scene`` beside ``group`` included)."""
    group = "group" if "group" in header else "scene"
    known = set(REQUIRED) | set(OPTIONAL) | {group}
    return [h for h in header if h not in known and not (h[:6] in ("label_", "graph_") and len(h) > 6)]


def read_observations(path, agent_types: tuple[str, ...] = (ROBOT, HUMAN)):
    """Parse a STARS CSV into ``(table, node vocabs, graph vocabs, splits-by-group or None,
    ignored columns)``; one recording per group, in order of first appearance."""
    path = Path(path)
    header, cols, lines = read_table(path)
    group_col = "group" if "group" in cols else ("scene" if "scene" in cols else None)
    missing = [c for c in REQUIRED if c not in cols] + ([] if group_col else ["group (or scene)"])
    if missing:
        raise UserError(f"{path}: missing column(s) {', '.join(missing)} (header: {', '.join(header)})")
    n = len(cols["time"])
    if n == 0:
        raise UserError(f"{path}: no data rows")
    t = _numbers(path, "time", cols["time"], lines)
    x = _numbers(path, "x", cols["x"], lines)
    y = _numbers(path, "y", cols["y"], lines)
    heading = _numbers(path, "heading", cols["heading"], lines, allow_empty=True) if "heading" in cols else None
    for name in ("agent", group_col):
        for k, v in enumerate(cols[name]):
            if v == "":
                raise UserError(f"{path}: line {lines[k]}: empty {'agent id' if name == 'agent' else name}")
    groups = cols[group_col]
    type_index = {name: i for i, name in enumerate(agent_types)}
    types = cols.get("type") or [HUMAN] * n
    tau = np.empty(n, np.int64)
    for k, v in enumerate(types):
        code = type_index.get(v if v != "" else HUMAN)
        if code is None:
            raise UserError(f"{path}: line {lines[k]}: unknown agent type {v!r} (known: {', '.join(agent_types)}; "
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
                raise UserError(f"{path}: line {lines[k]}: split {s!r} is not train, val or test")
            if split_by_group.setdefault(g, s) != s:
                raise UserError(f"{path}: line {lines[k]}: group {g!r} has two splits ({split_by_group[g]}, {s})")
    g_names, g_first, g_inv = np.unique(np.asarray(groups, dtype=str), return_index=True, return_inverse=True)
    order = np.argsort(g_first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    table = Observations(
        recordings=[Recording(group=str(g_names[i]), source=str(path)) for i in order],
        recording=rank[g_inv], agent=np.asarray(cols["agent"], dtype=str), time=t, x=x, y=y, tau=tau,
        heading=heading, line=lines, node_labels=node_codes, graph_labels=graph_codes,
        robot_code=agent_types.index(ROBOT))
    return table, node_vocabs, graph_vocabs, split_by_group, ignored_columns(header)


def _warner(notes: list | None):
    """Where warnings go: appended to ``notes`` (the command prints them after the progress
    bar), or stderr."""
    def warn(msg: str) -> None:
        if notes is None:
            print(f"warning: {msg}", file=sys.stderr)
        else:
            notes.append(f"warning: {msg}")
    return warn


def _names(items, most: int = 10) -> str:
    items = list(items)
    return ", ".join(map(str, items[:most])) + (f", ... ({len(items)} in all)" if len(items) > most else "")


def load_csv(path, spec: WindowSpec, dataset: str | None = None,
             agent_types: tuple[str, ...] = (ROBOT, HUMAN), skip_empty_groups: bool = False,
             frame: str = "world", notes: list | None = None):
    """Parse a STARS CSV: returns ``(info, windows iterator, splits-by-group or None)``.

    ``frame="robot"``: positions are relative to the group's robot (see
    :mod:`stars.datasets.frames`) and are moved to its odometry frame first. Warnings (ignored
    columns, skipped groups, classes in no window) go to ``notes`` if given, else stderr.
    """
    warn = _warner(notes)
    path = Path(path)
    if frame not in FRAMES:
        raise UserError(f"--frame: expected one of {list(FRAMES)}, got {frame!r}")
    table, node_vocabs, graph_vocabs, split_by_group, ignored = read_observations(path, agent_types)
    if ignored:
        warn(f"{path}: ignored column(s) {', '.join(map(repr, ignored))}: only label_<name> (node labels) and "
              f"graph_<name> (graph labels) columns are read as labels, e.g. rename {ignored[0]!r} to "
              f"'label_{ignored[0]}' or 'graph_{ignored[0]}'")
    if spec.ego is not None and not (table.agent == str(spec.ego)).any():
        raise UserError(f"{path}: --ego {spec.ego!r}: no such agent (agents: {_names(np.unique(table.agent))})")
    if frame == "robot":
        from stars.datasets.frames import robot_to_world

        table = robot_to_world(table, spec.max_gap)
    info = DatasetInfo(
        name=dataset or path.stem, agent_types=agent_types, node_label_vocabs=node_vocabs,
        graph_label_vocabs=graph_vocabs, rate=float(spec.rate), window_steps=spec.num_steps,
        attrs={"source": "csv", "file": path.name, "window_s": spec.duration, "stride_s": spec.stride,
               "ego": spec.ego, "k": spec.k, "ego_as_robot": spec.ego_as_robot,
               **({"frame": frame} if frame != "world" else {})},
    )
    return info, _windows(path, table, spec, info, skip_empty_groups, warn), split_by_group


def _group_steps(table: Observations, rate: float) -> np.ndarray:
    """``[G]`` grid steps of every group (``floor(span * rate) + 1``)."""
    g = len(table.recordings)
    lo, hi = np.full(g, np.inf), np.full(g, -np.inf)
    np.minimum.at(lo, table.recording, table.time)
    np.maximum.at(hi, table.recording, table.time)
    return np.floor((hi - lo) * rate + 1e-6).astype(np.int64) + 1


def _why_empty(table: Observations, spec: WindowSpec, r: int, steps: np.ndarray) -> str:
    """Why group ``r`` gives no window."""
    rows = table.recording == r
    if spec.ego is not None and not (table.agent[rows] == str(spec.ego)).any():
        return f"ego agent {spec.ego!r} is not in this group"
    if steps[r] < spec.num_steps:
        t = table.time[rows]
        fits = "" if steps.min() == steps[r] else f"; --window {steps.min() / spec.rate:g} fits every group"
        return (f"the group lasts {t.max() - t.min():g} s, {steps[r]} steps at {spec.rate:g} Hz, fewer than the "
                f"window's {spec.num_steps}: --window {steps[r] / spec.rate:g} fits it{fits}")
    if spec.ego is not None:
        return f"ego agent {spec.ego!r} is never observed with another agent"
    return "fewer than two agents observed together"


def _windows(path: Path, table: Observations, spec: WindowSpec, info: DatasetInfo, skip: bool, warn):
    steps = _group_steps(table, spec.rate)
    n_groups = len(table.recordings)
    skipped: list[int] = []
    seen = {("node", k): np.zeros(len(v), bool) for k, v in info.node_label_vocabs.items()}
    seen.update({("graph", k): np.zeros(len(v), bool) for k, v in info.graph_label_vocabs.items()})

    def empty(r: int) -> None:
        if not skip:
            raise UserError(f"{path}: group {table.recordings[r].group!r}: no window of {spec.duration:g} s has two "
                            f"agents ({_why_empty(table, spec, r, steps)}); pass --skip-empty-groups to leave such "
                            f"groups out")
        skipped.append(r)

    last = -1
    for w in cut_windows(table, spec):
        for r in range(last + 1, w.recording):
            empty(r)
        last = w.recording
        sc = w.scenario
        sc.meta = {"source": path.name, "agents": w.agents}
        for k, v in sc.node_labels.items():
            seen["node", k][v[v >= 0]] = True
        for k, v in sc.graph_labels.items():
            if v >= 0:
                seen["graph", k][v] = True
        yield sc.validate(info, where=f"{path}: group {sc.group!r}, window at t={sc.t0:g} s")
    for r in range(last + 1, n_groups):
        empty(r)
    if skipped:
        names = [table.recordings[r].group for r in skipped]
        if len(skipped) == n_groups:
            raise UserError(f"{path}: no window to write: none of the {n_groups} group(s) gives a window of "
                            f"{spec.duration:g} s with two agents seen together (group {names[0]!r}: "
                            f"{_why_empty(table, spec, skipped[0], steps)})")
        warn(f"{path}: skipped {len(skipped)} group(s) that give no window: {_names(names)}")
    vocabs = {("node", k): v for k, v in info.node_label_vocabs.items()}
    vocabs.update({("graph", k): v for k, v in info.graph_label_vocabs.items()})
    for (level, k), hit in seen.items():
        if not hit.all():
            gone = [c for c, h in zip(vocabs[level, k], hit, strict=True) if not h]
            warn(f"{path}: {level} label {k!r}: class(es) {_names(map(repr, gone))} in no window"
                  + (" (rows only in skipped groups or outweighed in every window)" if skipped else
                     " (outweighed in every window)"))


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
    parser.add_argument("--frame", choices=FRAMES, default="world",
                        help="world: x, y in one world frame per group (default); robot: the robot's rows are "
                             "its odometry and everyone else is relative to it (docs/data-format.md)")
    parser.add_argument("--dataset", default=None, help="dataset name (default: the file's stem)")
    parser.add_argument("--agent-types", default="robot,human", help="agent type vocabulary (default robot,human)")
    parser.add_argument("--split", default="0.8,0.1,0.1", help="train,val,test fractions of groups")
    parser.add_argument("--split-seed", type=int, default=0, help="seed of the split by group")
    parser.add_argument("--split-method", choices=("exact", "hash"), default="exact",
                        help="exact: seeded permutation of groups; hash: per-group hash")
    parser.add_argument("--stratify", default=None, metavar="LABEL",
                        help="split the groups of each class of LABEL separately (graph_<name> or label_<name>, "
                             "or the bare name; several graph labels joined by commas), so that val and test "
                             "hold every class with at least 3 groups (default: no stratification)")
    parser.add_argument("--skip-empty-groups", action="store_true",
                        help="leave out groups that give no window instead of failing (they are named)")


def run(args) -> int:
    from stars.splits import Stratifier, resolve_labels, warn_split_gaps
    from stars.store import Store, parse_fractions, write_store

    types = tuple(s.strip() for s in args.agent_types.split(",") if s.strip())
    if ROBOT not in types:
        raise UserError(f"--agent-types: must include {ROBOT!r}, got {args.agent_types!r}")
    spec = WindowSpec(duration=args.window, rate=args.rate,
                      stride=args.stride if args.stride is not None else args.window,
                      max_gap=args.max_gap, ego=args.ego, k=args.k, ego_as_robot=args.ego_as_robot)
    notes: list[str] = []
    info, windows, split_by_group = load_csv(args.file, spec, dataset=args.dataset, agent_types=types,
                                             skip_empty_groups=args.skip_empty_groups, frame=args.frame, notes=notes)
    for note in notes[:]:  # what is known before writing
        print(note, file=sys.stderr)
    del notes[:]
    fractions = parse_fractions(args.split, "--split")
    stratify = resolve_labels(info, args.stratify, csv=True)
    if stratify and split_by_group is not None:
        raise UserError(f"--stratify: {args.file} gives its own splits (column 'split'); drop one of the two")
    if stratify and args.split_method != "exact":
        raise UserError(f"--stratify: needs --split-method exact (got {args.split_method!r}: a per-group hash "
                        f"cannot balance classes)")
    if split_by_group is not None:
        out = write_store(args.out, info, windows, splits=lambda groups: [split_by_group[g] for g in groups],
                          progress=True)
    elif stratify:
        strat = Stratifier(info, stratify, fractions, args.split_seed)
        out = write_store(args.out, info, strat.watch(windows), splits=strat.splits, progress=True)
    else:
        out = write_store(args.out, info, windows, split_fractions=fractions,
                          seed=args.split_seed, split_method=args.split_method, progress=True)
    for note in notes:
        print(note, file=sys.stderr)
    with Store(out) as st:
        counts = {s: int((st.splits == s).sum()) for s in ("train", "val", "test")}
        print(f"wrote {len(st)} windows ({len(st.group_names)} groups; train {counts['train']}, "
              f"val {counts['val']}, test {counts['test']}{'; stratified by ' + args.stratify if stratify else ''}) "
              f"of {info.name!r} to {out}")
    warn_split_gaps(out, stratify, fractions, csv=True, hints=split_by_group is None)
    return 0
