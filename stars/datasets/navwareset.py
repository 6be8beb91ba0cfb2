"""NavWareSet importer: a real robot among people, each scene labelled by behaviour and scenario.

Source: Brayan et al., "NavWareSet: A Dataset of Socially Compliant and Non-Compliant Robot
Navigation" (IJRR 2025), tracks from the public repository ``anr-navware/NavWareSet-Quant``.

Input folder layout (``DIR`` is the folder holding ``scene_labels.csv``; tracks are found
under it recursively as ``track_scene<S>_<colK|all>_from_<t0>_to_<t1>.csv``):

- Format 1 (one participant per file): ``timestamp,x,y,column,robot_x,robot_y,robot_yaw_rad``;
  ``column`` is the participant id (1..5). Several participants may share a file (rows with
  the same timestamp), which the reader handles.
- Format 2 (``all``): ``timestamp,robot_x,robot_y,robot_yaw_rad,x1,y1,...,x5,y5``; an empty
  cell is a participant not seen at that time.

Timestamps are integer nanoseconds, positions metres, yaw radians. Each file is one trial
(a "track"). Per window: node 0 is the robot (pose as recorded, yaw interpolated along the
shortest arc), nodes 1.. are the participants by id, headings from motion. Graph labels
``behaviour`` (compliant=0, non_compliant=1: the positive class is the non-compliant robot),
``scenario`` (5 classes) and ``robot_model`` (hsr, jackal) come from ``scene_labels.csv``;
node label ``observed`` from the observed-action labeller toward the robot. Splits are
assigned by scene.

Duplicates: a participant recorded both in a Format-1 file and in an ``all`` file of the same
scene and overlapping time span (at least half of the Format-1 span) is kept once, from the
``all`` file (it also holds the other participants); two files of the same scene, format and
participants whose spans overlap by half or more are the same trial and the later path is
dropped. The shipped data has none of either; the rule is there for other copies.

The rows become one observation table (:func:`to_table`) cut by
:func:`stars.datasets.windows.cut_windows`. The published robot metrics are recomputed by
:mod:`stars.datasets.navwareset_metrics` (``--check``).
"""

from __future__ import annotations

import argparse
import csv
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stars.datasets import realdata
from stars.datasets.table import Observations, Recording
from stars.datasets.windows import WindowSpec, cut_windows
from stars.errors import UserError
from stars.record import HUMAN, ROBOT, DatasetInfo, Scenario
from stars.vocab import ACTIONS, NODE_LABEL_OBSERVED

SCENARIOS: tuple[str, ...] = (
    "frontal_approach", "pedestrian_obstruction", "blind_corner",
    "perpendicular_crossing", "circular_crossing",
)
"""Graph label ``scenario``: the dataset's five scenarios."""
BEHAVIOURS: tuple[str, ...] = ("compliant", "non_compliant")
"""Graph label ``behaviour``: the positive class (index 1) is the non-compliant robot."""
ROBOTS: tuple[str, ...] = ("hsr", "jackal")
"""Graph label ``robot_model``."""

FORMAT1 = ("timestamp", "x", "y", "column", "robot_x", "robot_y", "robot_yaw_rad")
FORMAT2 = ("timestamp", "robot_x", "robot_y", "robot_yaw_rad")
LABEL_COLUMNS = ("scene", "scenario", "robot", "behaviour")
TYPES = (ROBOT, HUMAN)
"""Agent types of the dataset."""
NAME = re.compile(r"track_scene(\d+)_(col(\d+)|all)_from_(\d+)_to_(\d+)\.csv$")

STRATIFY_DEFAULT = "scenario-behaviour"
STRATIFY_ALIASES = {"scenario-behaviour": "scenario,behaviour"}
"""``--stratify`` names of this importer: each (scenario, behaviour) pair is a class, so every
split holds every scenario and both behaviours (the default)."""


MAX_GAP = 0.5
"""Seconds: a longer dropout of a participant is not interpolated across (10 Hz recordings)."""

CITATION = ("Brayan, Deng, Alves Neto, Okunevich, Krajnik, Bremond, Yan: NavWareSet: A Dataset of "
            "Socially Compliant and Non-Compliant Robot Navigation, IJRR 2025; "
            "github.com/anr-navware/NavWareSet-Quant")


@dataclass
class Track:
    """One NavWareSet file: the robot and its participants at the recorded timestamps."""

    path: Path
    scene: int
    kind: str
    """``"col"`` (Format 1) or ``"all"`` (Format 2)."""
    t_ns: np.ndarray
    """``[S]`` int64 timestamps (ns), increasing."""
    robot: np.ndarray
    """``[S, 3]`` robot x, y, yaw."""
    people: np.ndarray
    """``[P, S, 2]`` participant positions (0 where unseen)."""
    seen: np.ndarray
    """``[P, S]`` bool."""
    participants: list[int] = field(default_factory=list)
    """Participant ids (1..5) of the rows of ``people``."""

    @property
    def span(self) -> tuple[int, int]:
        return int(self.t_ns[0]), int(self.t_ns[-1])


def read_scene_labels(path: Path) -> dict[int, tuple[int, int, int]]:
    """``scene_labels.csv`` -> ``{scene: (scenario, robot_model, behaviour)}`` class indices."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: label table not found (expected scene_labels.csv in the input folder)")
    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    header = [h.strip() for h in rows[0]] if rows else []
    missing = [c for c in LABEL_COLUMNS if c not in header]
    if missing:
        raise UserError(f"{path}:1: missing column(s) {missing} (header has {header})")
    col = {c: header.index(c) for c in LABEL_COLUMNS}
    out = {}
    for ln, r in enumerate(rows[1:], start=2):
        if not any(x.strip() for x in r):
            continue
        try:
            scene = int(r[col["scene"]])
        except (ValueError, IndexError):
            raise UserError(f"{path}:{ln}: column 'scene': not an integer") from None
        vals = []
        for name, vocab in (("scenario", SCENARIOS), ("robot", ROBOTS), ("behaviour", BEHAVIOURS)):
            v = r[col[name]].strip() if col[name] < len(r) else ""
            if v not in vocab:
                raise UserError(f"{path}:{ln}: column {name!r}: unknown value {v!r} (one of {list(vocab)})")
            vals.append(vocab.index(v))
        out[scene] = tuple(vals)
    return out


def read_track(path: Path) -> Track:
    """Read one track file of either format (the header decides which)."""
    path = Path(path)
    m = NAME.search(path.name)
    try:
        with open(path, encoding="utf-8") as f:
            header = [h.strip() for h in f.readline().strip().split(",")]
    except (OSError, UnicodeDecodeError) as e:
        raise UserError(f"{path}: cannot read ({e})") from None
    if "column" in header or "x" in header:
        cols, lines = realdata.read_csv_columns(path, FORMAT1[1:3] + FORMAT1[4:], integer=("timestamp", "column"))
        ts, pid = cols["timestamp"], cols["column"]
        times, first, inv = np.unique(ts, return_index=True, return_inverse=True)
        robot = np.stack([cols["robot_x"][first], cols["robot_y"][first], cols["robot_yaw_rad"][first]], 1)
        ids, pinv = np.unique(pid, return_inverse=True)
        if (ids < 1).any():
            bad = np.flatnonzero(pid < 1)[0]
            raise UserError(f"{path}:{lines[bad]}: column 'column': participant id {pid[bad]} < 1")
        # Each participant's rows must go forward in time (the file order is the record).
        order = np.lexsort((np.arange(len(ts)), pinv))
        same = pinv[order][1:] == pinv[order][:-1]
        back = np.flatnonzero(same & (np.diff(ts[order]) <= 0))
        if back.size:
            r = order[back[0] + 1]
            raise UserError(f"{path}:{lines[r]}: timestamp {ts[r]} of participant {pid[r]} does not "
                            f"increase (previous {ts[order[back[0]]]})")
        people = np.zeros((len(ids), len(times), 2))
        seen = np.zeros((len(ids), len(times)), dtype=bool)
        people[pinv, inv] = np.stack([cols["x"], cols["y"]], 1)
        seen[pinv, inv] = np.isfinite(cols["x"]) & np.isfinite(cols["y"])
        participants = [int(i) for i in ids]
        kind = "col"
        t_ns = times
        order_lines = lines[first]
    else:
        cols, lines = realdata.read_csv_columns(path, FORMAT2[1:], integer=("timestamp",),
                                                optional_prefixes=("x", "y"))
        nums = sorted(int(c[1:]) for c in cols if re.fullmatch(r"x\d+", c))
        missing = [f"y{k}" for k in nums if f"y{k}" not in cols]
        if not nums or missing:
            raise UserError(f"{path}:1: missing column(s) {missing or ['x1', 'y1']} (Format 2 needs x<k>,y<k> pairs)")
        t_ns = cols["timestamp"]
        robot = np.stack([cols["robot_x"], cols["robot_y"], cols["robot_yaw_rad"]], 1)
        people = np.stack([np.stack([cols[f"x{k}"], cols[f"y{k}"]], 1) for k in nums], 0)
        seen = np.isfinite(people).all(axis=2)
        people = np.where(seen[..., None], people, 0.0)
        participants = nums
        kind = "all"
        order_lines = lines
    if len(t_ns) < 2:
        raise UserError(f"{path}: fewer than two timestamps")
    back = np.flatnonzero(np.diff(t_ns) <= 0)
    if back.size:
        raise UserError(f"{path}:{order_lines[back[0] + 1]}: timestamp {t_ns[back[0] + 1]} does not "
                        f"increase (previous {t_ns[back[0]]})")
    bad = np.flatnonzero(~np.isfinite(robot).all(axis=1))
    if bad.size:
        raise UserError(f"{path}:{order_lines[bad[0]]}: robot pose is not a finite number")
    scene = int(m.group(1)) if m else -1
    return Track(path=path, scene=scene, kind=kind, t_ns=np.asarray(t_ns, np.int64), robot=robot,
                 people=people, seen=seen, participants=participants)


def find_tracks(root: Path) -> list[Path]:
    """All track files under ``root``, sorted by path."""
    return sorted(p for p in Path(root).rglob("track_scene*_*.csv") if NAME.search(p.name))


def _overlap(a: Track, b: Track) -> float:
    """Fraction of ``a``'s time span that ``b`` also covers."""
    (a0, a1), (b0, b1) = a.span, b.span
    return max(0, min(a1, b1) - max(a0, b0)) / max(1, a1 - a0)


def deduplicate(tracks: list[Track]) -> tuple[list[Track], list[tuple[Path, str]]]:
    """Drop tracks recorded twice (see the module docstring); returns ``(kept, dropped)``."""
    dropped: list[tuple[Path, str]] = []
    kept: list[Track] = []
    by_scene: dict[int, list[Track]] = {}
    for t in tracks:
        by_scene.setdefault(t.scene, []).append(t)
    for scene in sorted(by_scene):
        group = sorted(by_scene[scene], key=lambda t: (t.kind != "all", str(t.path)))
        keep: list[Track] = []
        for t in group:
            dup = None
            for k in keep:
                if _overlap(t, k) < 0.5:
                    continue
                if k.kind == "all" and t.kind == "col" and set(t.participants) <= set(k.participants):
                    dup = f"participant(s) {t.participants} already in {k.path.name}"
                elif k.kind == t.kind and k.participants == t.participants:
                    dup = f"same trial as {k.path.name}"
                if dup:
                    break
            if dup:
                dropped.append((t.path, dup))
            else:
                keep.append(t)
        kept.extend(keep)
    kept.sort(key=lambda t: str(t.path))
    return kept, dropped


def info_for(rate: float, window_steps: int) -> DatasetInfo:
    return DatasetInfo(
        name="navwareset",
        agent_types=TYPES,
        node_attr_dim=0,
        node_label_vocabs={NODE_LABEL_OBSERVED: ACTIONS},
        graph_label_vocabs={"behaviour": BEHAVIOURS, "scenario": SCENARIOS, "robot_model": ROBOTS},
        rate=rate,
        window_steps=window_steps,
        attrs={"source": "NavWareSet (anr-navware/NavWareSet-Quant selected_tracks)",
               "citation": CITATION, "licence": "MIT (sister repository); cite the paper",
               "robot_index": 0, "people_headings": "from motion"},
    )


def to_table(tracks: list[Track], table: dict, root: Path) -> Observations:
    """The tracks as one observation table: one recording per file (grid from its first
    timestamp; gaps up to :data:`MAX_GAP` s bridged); agent ``0`` is the robot (its recorded
    yaw), agents ``1..`` the participants (headings from motion)."""
    recs, parts = [], []
    robot, human = TYPES.index(ROBOT), TYPES.index(HUMAN)
    for r, tr in enumerate(tracks):
        t = (tr.t_ns - tr.t_ns[0]) * 1e-9
        p, k = np.nonzero(tr.seen)
        n = t.size + p.size
        scenario, robot_model, behaviour = table[tr.scene]
        cat = np.concatenate
        parts.append({
            "recording": np.full(n, r), "time": cat([t, t[k]]),
            "agent": cat([np.full(t.size, "0"), np.asarray(tr.participants).astype(str)[p]]),
            "x": cat([tr.robot[:, 0], tr.people[p, k, 0]]), "y": cat([tr.robot[:, 1], tr.people[p, k, 1]]),
            "heading": cat([tr.robot[:, 2], np.full(p.size, np.nan)]),
            "tau": cat([np.full(t.size, robot), np.full(p.size, human)]),
            "behaviour": np.full(n, behaviour), "scenario": np.full(n, scenario), "robot_model": np.full(n, robot_model)})
        recs.append(Recording(group=f"scene{tr.scene:02d}", source=str(tr.path), max_gap=MAX_GAP,
                              declared={str(i): human for i in tr.participants}))
    col = {k: np.concatenate([q[k] for q in parts]) if parts else np.zeros(0) for k in
           ("recording", "time", "agent", "x", "y", "heading", "tau", "behaviour", "scenario", "robot_model")}
    return Observations(recordings=recs, recording=col["recording"], agent=col["agent"], time=col["time"],
                        x=col["x"], y=col["y"], tau=col["tau"], heading=col["heading"], robot_code=robot,
                        graph_labels={k: col[k] for k in ("behaviour", "scenario", "robot_model")})


def load(root: Path, rate: float = 5.0, window: float = 8.0, stride: float = 4.0,
         labels: bool = True, scenes: list[int] | None = None, progress: bool = False
         ) -> tuple[DatasetInfo, list[Scenario], dict]:
    """Read a NavWareSet folder into windows.

    Args:
        root: folder with ``scene_labels.csv`` and the track files (any depth below).
        rate, window, stride: output rate (Hz), window and stride (s).
        labels: run the observed-action labeller.
        scenes: only these scene numbers (``None``: all).

    Returns:
        ``(info, scenarios, report)``; ``report`` counts files, formats and dropped duplicates.

    Windows (:func:`stars.datasets.windows.cut_windows`) cover each track: one more window is
    aligned to its end, a track shorter than a window gives one padded window, and every
    window holds the robot and all the file's participants (seen or not).
    """
    root = Path(root)
    if not root.is_dir():
        raise UserError(f"{root}: not a folder")
    table = read_scene_labels(root / "scene_labels.csv")
    paths = find_tracks(root)
    if not paths:
        raise UserError(f"{root}: no track_scene<S>_<colK|all>_from_<t0>_to_<t1>.csv files found")
    tracks = []
    for p in paths:
        m = NAME.search(p.name)
        scene = int(m.group(1))
        if scenes is not None and scene not in scenes:
            continue
        if scene not in table:
            raise UserError(f"{p}:1: scene {scene} is not in {root / 'scene_labels.csv'}")
        tracks.append(read_track(p))
    if scenes is not None:
        found = {int(NAME.search(p.name).group(1)) for p in paths}
        unknown = sorted(set(scenes) - found)
        if unknown:
            raise UserError(f"--scenes: no track files for scene(s) {unknown} in {root}")
    kept, dropped = deduplicate(tracks)
    spec = WindowSpec(duration=window, rate=rate, stride=stride, align_end=True, pad=True, keep_absent=True)
    info = info_for(rate, spec.num_steps)
    out: list[Scenario] = []
    it = cut_windows(to_table(kept, table, root), spec)
    if progress:
        from stars.progress import progress as progress_bar

        it = progress_bar(it, desc="navwareset", unit="window")
    for w in it:
        tr, sc = kept[w.recording], w.scenario
        sc.node_labels = {NODE_LABEL_OBSERVED: realdata.observed_labels(sc.tracks, sc.valid, 0, rate) if labels
                          else np.full(sc.num_agents, -1, dtype=np.int64)}
        sc.meta = {"source": str(tr.path.relative_to(root)), "scene": tr.scene, "format": 1 if tr.kind == "col" else 2,
                   "participants": tr.participants, "start_step": w.start, "track_steps": w.grid_steps,
                   "track_start_ns": int(tr.t_ns[0])}
        out.append(sc.validate(info, where=f"{tr.path} window at {w.start / rate:.1f} s"))
    report = {"files": len(tracks), "format1": sum(t.kind == "col" for t in tracks),
              "format2": sum(t.kind == "all" for t in tracks),
              "dropped": [(str(p), why) for p, why in dropped], "windows": len(out)}
    return info, out, report


# --------------------------------------------------------------------------- CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    realdata.add_common_arguments(parser, rate=5.0, window=8.0, stride=4.0, data="navwareset",
                                  stratify=STRATIFY_DEFAULT,
                                  stratify_help="behaviour, scenario, robot_model, observed; "
                                                "scenario-behaviour = scenario,behaviour; ")
    parser.add_argument("--scenes", type=str, default=None,
                        help="comma-separated scene numbers to import (default: all)")
    parser.add_argument("--check", action="store_true",
                        help="also compare the robot metrics with the published table "
                             "(NavWareSet_Quantitative_Analysis_Results.csv in DIR)")


def _parse_scenes(text: str | None) -> list[int] | None:
    if not text:
        return None
    try:
        return [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise UserError(f"--scenes: expected comma-separated integers, got {text!r}") from None


def run(args) -> int:
    from stars.splits import resolve_labels, warn_split_gaps

    stratify = resolve_labels(info_for(5.0, 2), args.stratify, STRATIFY_ALIASES)
    info, scenarios, report = load(args.dir, rate=args.rate, window=args.window, stride=args.stride,
                                   labels=not args.no_labels, scenes=_parse_scenes(args.scenes),
                                   progress=True)
    splits = realdata.write(args.out, info, scenarios, seed=args.seed, fractions=args.split, stratify=stratify,
                            why_empty=f"no track of {args.dir} has two agents seen together")
    counts = {s: int((splits == s).sum()) for s in ("train", "val", "test")}
    print(f"read {report['files']} files ({report['format1']} per participant, {report['format2']} 'all'); "
          f"dropped {len(report['dropped'])} duplicates")
    for p, why in report["dropped"]:
        print(f"  dropped {p}: {why}")
    scenes = {sp: len({s.group for s, x in zip(scenarios, splits, strict=True) if x == sp})
              for sp in ("train", "val", "test")}
    print(f"wrote {len(scenarios)} windows ({info.window_steps} steps at {info.rate:g} Hz) to {args.out} "
          f"(splits by scene, stratify={args.stratify}: windows {counts}, scenes {scenes})")
    warn_split_gaps(args.out, stratify, args.split)
    if args.check:
        published = Path(args.dir) / "NavWareSet_Quantitative_Analysis_Results.csv"
        if not published.is_file():
            raise UserError(f"{published}: not found (needed by --check)")
        from stars.datasets.navwareset_metrics import compare, format_table

        print(format_table(compare(scenarios, published)))
    return 0
