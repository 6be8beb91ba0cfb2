"""ETH/UCY importer: real pedestrian crowds, one person put in the robot slot.

Sources: ETH (Pellegrini et al., ICCV 2009) and UCY (Lerner et al., 2007), in two copies:

- the 4-column files (``frame ped_id x y``, tab or space separated, metres; as redistributed by
  ``abduallahmohamed/Social-STGCNN``): ``biwi_eth, biwi_hotel, crowds_zara01..03,
  students001, students003, uni_examples``;
- OpenTraj's (``crowdbotp/OpenTraj``) ``<scene>/obsmat.txt`` (``frame ped_id pos_x pos_z pos_y
  v_x v_z v_y``) with ``groups.txt`` (one group of people walking together per line, ids as in
  that ``obsmat.txt``): ``seq_eth, seq_hotel, zara01, zara02, students03``.

Every annotation step is 0.4 s (2.5 Hz) except in the 4-column ``biwi_eth.txt``, whose step is
0.667 s (see :data:`FOUR_COLUMN_STEP_SECONDS`); the frame-id step (10, or 6 in OpenTraj's ETH)
is read from the file. Positions are linearly interpolated to ``--rate`` (gaps are never bridged) and
headings come from motion. OpenTraj's velocity columns are not used (they are differences of
the same positions); they serve as a check of the 0.4 s step.

Ego policy (``--ego``), among the people seen at every step of a window:
``each`` (default: one window per such person), ``central`` (the one closest on average to the
centroid of everyone seen at each step) or ``random`` (seeded per window: ``SeedSequence([seed,
scene, start])``). The ego is node 0 with the robot type; the ``--k`` people nearest to it
(mean distance over the steps both are seen; default 30, so at most 31 nodes, the paper's SNS
maximum) follow in order of that distance. Node label ``observed`` is the labeller's reading of
each person's action toward the ego. Pair label ``same_group`` (``stars.vocab.SAME_GROUP``:
"no"/"yes") is set for every ordered pair of distinct nodes from OpenTraj's ``groups.txt``;
it is -1 in the 4-column copy (no group annotation) and on the diagonal.

The two copies hold the same five scenes; ``--copy auto`` (default) takes each scene once,
from OpenTraj where it has it (for the group labels) and from the 4-column files otherwise.
The split unit is the scene (one name per scene across both copies, e.g. ``biwi_eth`` and
``seq_eth`` are both ``eth``), so no scene is in two splits even with ``--copy both``.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stars.datasets import realdata
from stars.datasets.pairs import unordered_pairs
from stars.datasets.table import NOT_ANNOTATED, Observations, Recording
from stars.datasets.windows import EGO_POLICIES, WindowSpec, cut_windows
from stars.errors import UserError
from stars.record import HUMAN, ROBOT, DatasetInfo, Scenario
from stars.vocab import ACTIONS, NODE_LABEL_OBSERVED, SAME_GROUP

STEP_SECONDS = 0.4
"""Time between annotation steps (2.5 Hz), except where :data:`FOUR_COLUMN_STEP_SECONDS` says."""

FOUR_COLUMN_STEP_SECONDS = {"biwi_eth": 0.4 * 10 / 6}
"""4-column files whose step is not 0.4 s. ``biwi_eth.txt`` (the Social-GAN copy) keeps the
video's frame ids but samples every 10 frames, where the original ETH annotations are every
6 frames = 0.4 s (agrimgupta92/sgan issue 84): its step is 10/6 * 0.4 s = 0.667 s (1.5 Hz).
The same person's positions match OpenTraj's ``seq_eth`` at equal frame ids, and with 0.4 s
its people would walk at 2.4 m/s instead of 1.5 m/s."""

FOUR_COLUMN_SCENES = {
    "biwi_eth": "eth", "biwi_hotel": "hotel", "crowds_zara01": "zara01", "crowds_zara02": "zara02",
    "crowds_zara03": "zara03", "students001": "students001", "students003": "students003",
    "uni_examples": "uni_examples",
}
"""4-column file stem -> scene (the split unit)."""
OPENTRAJ_SCENES = {"seq_eth": "eth", "seq_hotel": "hotel", "zara01": "zara01", "zara02": "zara02",
                   "students03": "students003"}
"""OpenTraj folder -> scene."""
GROUP_VOCAB = ("no", "yes")
TYPES = (ROBOT, HUMAN)
"""Agent types of the dataset (the ego pedestrian takes the robot type)."""
COPIES = ("auto", "4col", "opentraj", "both")

CITATION = ("ETH: Pellegrini, Ess, Schindler, van Gool, ICCV 2009; UCY: Lerner, Chrysanthou, "
            "Lischinski, Computer Graphics Forum 2007; copies: abduallahmohamed/Social-STGCNN "
            "(datasets/raw/all_data) and crowdbotp/OpenTraj (MIT)")


@dataclass
class SceneTracks:
    """One recording on its annotation grid: people x frames."""

    scene: str
    """Scene name (split unit)."""
    copy: str
    """``"4col"`` or ``"opentraj"``."""
    path: Path
    ids: np.ndarray
    """``[P]`` person ids as in the file."""
    xy: np.ndarray
    """``[P, F, 2]`` positions at the ``F`` distinct annotated frames (0 where unseen)."""
    valid: np.ndarray
    """``[P, F]`` bool."""
    frames: np.ndarray
    """``[F]`` the distinct annotated frame ids, increasing."""
    times: np.ndarray
    """``[F]`` seconds since the first annotated frame."""
    frame_step: float
    """Frame ids between annotation steps."""
    step_seconds: float = STEP_SECONDS
    """Seconds per annotation step."""
    velocity: np.ndarray | None = None
    """``[P, F, 2]`` OpenTraj's recorded velocities (m/s), ``None`` for the 4-column copy."""
    groups: list[list[int]] | None = None
    """OpenTraj's groups (person ids), ``None`` for the 4-column copy."""
    meta: dict = field(default_factory=dict)

    def people_per_frame(self) -> np.ndarray:
        """``[F]`` number of people annotated at each annotation step."""
        return self.valid.sum(axis=0)


def _grid(path: Path, frames: np.ndarray, ids: np.ndarray, lines: np.ndarray, step_seconds: float):
    """Place rows on the (person, annotated frame) grid; errors name the file and line.

    The frame-id step between annotations is the most common difference of consecutive
    annotated frames. OpenTraj's ETH restarts its 6-frame grid at another phase after a gap, so
    the columns are the distinct annotated frames (not a regular grid) and times are
    ``(frame - frame0) / step * step_seconds``.
    """
    uf, col = np.unique(frames, return_inverse=True)
    if uf.size < 2:
        raise UserError(f"{path}: fewer than two frames")
    d = np.diff(uf)
    vals, cnt = np.unique(d, return_counts=True)
    step = float(vals[np.argmax(cnt)])
    pid, row = np.unique(ids, return_inverse=True)
    key = row * uf.size + col
    _, first, cnt = np.unique(key, return_index=True, return_counts=True)
    if (cnt > 1).any():
        k = key[first[cnt > 1][0]]
        dup = np.flatnonzero(key == k)[1]
        raise UserError(f"{path}:{lines[dup]}: person {ids[dup]:g} appears twice in frame {frames[dup]:g}")
    times = (uf - uf[0]) / step * step_seconds
    return pid, row, col, uf, step, times


def read_four_column(path: Path, scene: str | None = None) -> SceneTracks:
    """Read a ``frame ped_id x y`` file."""
    path = Path(path)
    table, lines = realdata.read_whitespace_table(path, 4)
    dt = FOUR_COLUMN_STEP_SECONDS.get(path.stem, STEP_SECONDS)
    pid, row, col, frames, step, times = _grid(path, table[:, 0], table[:, 1], lines, dt)
    xy = np.zeros((len(pid), frames.size, 2))
    valid = np.zeros((len(pid), frames.size), bool)
    xy[row, col] = table[:, 2:4]
    valid[row, col] = True
    name = scene or FOUR_COLUMN_SCENES.get(path.stem, path.stem)
    return SceneTracks(scene=name, copy="4col", path=path, ids=pid, xy=xy, valid=valid,
                       frames=frames, times=times, frame_step=step, step_seconds=dt)


def read_groups(path: Path, known: np.ndarray) -> list[list[int]]:
    """``groups.txt``: one group per line (person ids); lines with fewer than two ids say nothing.

    An id absent from ``obsmat.txt`` is an error naming the file and line.
    """
    path = Path(path)
    groups = []
    known_set = set(int(k) for k in known)
    for ln, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        parts = line.split()
        try:
            ids = [int(float(p)) for p in parts]
        except ValueError:
            raise UserError(f"{path}:{ln}: group members must be person ids, got {line.strip()!r}") from None
        unknown = [i for i in ids if i not in known_set]
        if unknown:
            raise UserError(f"{path}:{ln}: person id(s) {unknown} not in {path.parent / 'obsmat.txt'}")
        if len(ids) >= 2:
            groups.append(ids)
    return groups


def read_obsmat(path: Path, scene: str | None = None) -> SceneTracks:
    """Read OpenTraj's ``obsmat.txt`` (and ``groups.txt`` beside it, if present)."""
    path = Path(path)
    table, lines = realdata.read_whitespace_table(path, 8)
    pid, row, col, frames, step, times = _grid(path, table[:, 0], table[:, 1], lines, STEP_SECONDS)
    xy = np.zeros((len(pid), frames.size, 2))
    vel = np.zeros((len(pid), frames.size, 2))
    valid = np.zeros((len(pid), frames.size), bool)
    xy[row, col] = table[:, [2, 4]]
    vel[row, col] = table[:, [5, 7]]
    valid[row, col] = True
    gp = path.parent / "groups.txt"
    groups = read_groups(gp, pid) if gp.is_file() else []
    name = scene or OPENTRAJ_SCENES.get(path.parent.name, path.parent.name)
    return SceneTracks(scene=name, copy="opentraj", path=path, ids=pid, xy=xy, valid=valid,
                       frames=frames, times=times, frame_step=step, velocity=vel, groups=groups)


def find_recordings(root: Path, copy: str = "auto") -> list[tuple[str, Path]]:
    """``[(copy, path)]`` of the recordings under ``root`` that ``copy`` selects, sorted."""
    root = Path(root)
    if copy not in COPIES:
        raise UserError(f"--copy: expected one of {list(COPIES)}, got {copy!r}")
    if root.is_file():
        return [("opentraj" if root.name == "obsmat.txt" else "4col", root)]
    if not root.is_dir():
        raise UserError(f"{root}: not a folder")
    obsmat = sorted(root.rglob("obsmat.txt"))
    ot_dirs = {p.parent for p in obsmat}
    four = sorted(p for p in root.rglob("*.txt")
                  if p.parent not in ot_dirs and p.name not in ("groups.txt", "H.txt")
                  and "licen" not in p.name.lower() and "readme" not in p.name.lower())
    found = [("opentraj", p) for p in obsmat] + [("4col", p) for p in four]
    if copy == "4col":
        found = [f for f in found if f[0] == "4col"]
    elif copy == "opentraj":
        found = [f for f in found if f[0] == "opentraj"]
    elif copy == "auto":
        ot_scenes = {OPENTRAJ_SCENES.get(p.parent.name, p.parent.name) for p in obsmat}
        found = [f for f in found if f[0] == "opentraj"
                 or FOUR_COLUMN_SCENES.get(f[1].stem, f[1].stem) not in ot_scenes]
    if not found:
        raise UserError(f"{root}: no ETH/UCY recordings found (4-column *.txt files or obsmat.txt)")
    return sorted(found, key=lambda f: (f[0], str(f[1])))


def read_recording(copy: str, path: Path) -> SceneTracks:
    return read_obsmat(path) if copy == "opentraj" else read_four_column(path)


# --------------------------------------------------------------------------- windows


def _id(v: float) -> str:
    """A person id as an agent id: ``"12"`` for 12.0 (integers order numerically)."""
    return str(int(v)) if float(v).is_integer() else repr(float(v))


def to_table(scenes: list[SceneTracks]) -> Observations:
    """The recordings as one observation table: one recording per file (its annotation grid;
    a missing annotation, a gap over 1.5 steps, is never bridged), everyone human, headings
    from motion, and ``same_group`` memberships from OpenTraj's groups (4-column copy: not
    annotated)."""
    recs, parts = [], []
    for r, sc in enumerate(scenes):
        p, f = np.nonzero(sc.valid)
        gid = np.full(sc.ids.size, -1 if sc.groups is not None else NOT_ANNOTATED, dtype=np.int64)
        if sc.groups:
            index = {int(i): k for k, i in enumerate(sc.ids)}
            for g, members in enumerate(sc.groups):
                for m in members:
                    gid[index[m]] = g
        parts.append((np.full(p.size, r), np.array([_id(v) for v in sc.ids], dtype=str)[p], sc.times[f],
                      sc.xy[p, f, 0], sc.xy[p, f, 1], gid[p]))
        recs.append(Recording(group=sc.scene, source=str(sc.path), max_gap=1.5 * sc.step_seconds))
    rec, agent, t, x, y, gid = (np.concatenate(c) for c in zip(*parts, strict=True)) if parts else [np.zeros(0)] * 6
    return Observations(recordings=recs, recording=rec, agent=agent, time=t, x=x, y=y,
                        tau=np.full(len(t), TYPES.index(HUMAN)), robot_code=TYPES.index(ROBOT),
                        pair_groups={SAME_GROUP: gid})


def info_for(rate: float, window_steps: int, attrs: dict) -> DatasetInfo:
    return DatasetInfo(
        name="eth_ucy",
        agent_types=TYPES,
        node_attr_dim=0,
        node_label_vocabs={NODE_LABEL_OBSERVED: ACTIONS},
        pair_label_vocabs={SAME_GROUP: GROUP_VOCAB},
        rate=rate,
        window_steps=window_steps,
        attrs={"source": "ETH/UCY", "citation": CITATION, "robot_index": 0,
               "robot": "ego pedestrian (see attrs.ego)", **attrs},
    )


def _source(sc: SceneTracks) -> str:
    return sc.path.name if sc.copy == "4col" else f"{sc.path.parent.name}/{sc.path.name}"


def load(root: Path, rate: float = 5.0, window: float = 8.0, stride: float = 4.0, ego: str = "each",
         k: int = 30, seed: int = 0, max_windows: int | None = 5000, copy: str = "auto",
         labels: bool = True, scenes: list[str] | None = None, progress: bool = False
         ) -> tuple[DatasetInfo, list[Scenario], dict]:
    """Read ETH/UCY recordings into windows (see the module docstring for the rules).

    ``max_windows`` caps the windows written: when the policy yields more, a seeded uniform
    subset (``default_rng(seed)``) is kept, in the original order. ``scenes`` restricts to
    those scene names. Returns ``(info, scenarios, report)``.
    """
    if ego not in EGO_POLICIES:
        raise UserError(f"--ego: expected one of {list(EGO_POLICIES)}, got {ego!r}")
    if k < 1:
        raise UserError(f"--k: must be at least 1, got {k}")
    spec = WindowSpec(duration=window, rate=rate, stride=stride, ego_policy=ego, k=k, ego_as_robot=True,
                      align_end=True, pad=True, max_windows=max_windows, seed=seed)
    recs = find_recordings(root, copy)
    loaded, seen = [], set()
    for c, p in recs:
        sc = read_recording(c, p)
        seen.add(sc.scene)
        if scenes is None or sc.scene in scenes:
            loaded.append(sc)
    unknown = sorted(set(scenes or ()) - seen)
    if unknown:
        raise UserError(f"--scenes: {unknown} not among the scenes found in {root}: {sorted(seen)}")
    info = info_for(rate, spec.num_steps, {"ego": ego, "k": k, "copy": copy, "stride_s": stride,
                                           "max_windows": max_windows, "seed": seed,
                                           "recordings": [_source(sc) for sc in loaded]})
    stats: dict = {}
    it = cut_windows(to_table(loaded), spec, stats)
    if progress:
        from stars.progress import progress as progress_bar

        it = progress_bar(it, desc="eth-ucy", unit="window")
    out = []
    for w in it:
        sc, s = loaded[w.recording], w.scenario
        ids = [int(float(a)) for a in w.agents]
        s.node_labels = {NODE_LABEL_OBSERVED: realdata.observed_labels(s.tracks, s.valid, 0, rate) if labels
                         else np.full(s.num_agents, -1, np.int64)}
        s.meta = {"source": _source(sc), "copy": sc.copy, "scene": sc.scene, "start_step": w.start,
                  "ids": ids, "ego_id": ids[0]}
        out.append(s.validate(info, where=f"{sc.path} window at {w.start / rate:.1f} s, ego {w.agents[0]}"))
    report = {"recordings": [(sc.copy, str(sc.path)) for sc in loaded],
              "candidates": stats.get("candidates", len(out)), "windows": len(out)}
    return info, out, report


def pair_items(scenarios, name: str = SAME_GROUP) -> dict[str, np.ndarray]:
    """The labelled unordered pairs of a pair label, for a pair probe
    (:func:`stars.datasets.pairs.unordered_pairs` over ``scenarios``).

    Returns:
        ``{"window": [E], "i": [E], "j": [E], "label": [E]}`` with ``i < j`` and ``label >= 0``
        (the label is symmetric, so each pair is counted once).
    """
    n = np.array([s.num_agents for s in scenarios], dtype=np.int64)
    flat = [np.asarray(s.pair_labels.get(name, np.full((s.num_agents,) * 2, -1))).ravel() for s in scenarios]
    w, i, j, y = unordered_pairs(n, np.concatenate(flat) if flat else np.zeros(0, np.int64), "scenarios", name)
    return {"window": w, "i": i, "j": j, "label": y}


# --------------------------------------------------------------------------- CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    realdata.add_common_arguments(parser, rate=5.0, window=8.0, stride=4.0, data="",
                                  stratify_help="observed, same_group; ")
    parser.add_argument("--ego", choices=EGO_POLICIES, default="each",
                        help="who takes the robot slot: each person seen throughout the window in "
                             "turn (default), the most central, or a seeded random one per window")
    parser.add_argument("--k", type=int, default=30,
                        help="keep the K people nearest to the ego (default 30: at most 31 nodes)")
    parser.add_argument("--max-windows", type=int, default=5000,
                        help="keep at most this many windows, a seeded uniform subset (default 5000; 0 = all)")
    parser.add_argument("--copy", choices=COPIES, default="auto",
                        help="which copy of the overlapping scenes: auto (OpenTraj where it has the "
                             "scene, else the 4-column file), 4col, opentraj, or both")
    parser.add_argument("--scenes", type=str, default=None,
                        help="comma-separated scene names (e.g. eth,zara01; default: all)")


def run(args) -> int:
    from stars.splits import resolve_labels, warn_split_gaps

    stratify = resolve_labels(info_for(5.0, 2, {}), args.stratify)
    scenes = [s.strip() for s in args.scenes.split(",")] if args.scenes else None
    info, scenarios, report = load(
        args.dir, rate=args.rate, window=args.window, stride=args.stride, ego=args.ego, k=args.k,
        seed=args.seed, max_windows=args.max_windows or None, copy=args.copy,
        labels=not args.no_labels, scenes=scenes, progress=True)
    splits = realdata.write(args.out, info, scenarios, seed=args.seed, fractions=args.split, stratify=stratify,
                            why_empty=f"no window of {args.window:g} s has an ego seen at every step with "
                                      f"another person; try a shorter --window")
    counts = {s: int((splits == s).sum()) for s in ("train", "val", "test")}
    for c, p in report["recordings"]:
        print(f"read {c} {p}")
    print(f"wrote {len(scenarios)} of {report['candidates']} candidate windows "
          f"({info.window_steps} steps at {info.rate:g} Hz, ego={args.ego}, k={args.k}) to {args.out} "
          f"(splits by scene{', stratify=' + args.stratify if stratify else ''}: {counts})")
    warn_split_gaps(args.out, stratify, args.split)
    return 0


# --------------------------------------------------------------------------- facts table


def summary(root: Path, copy: str = "both") -> list[dict]:
    """Per recording: frame step, seconds per step, people, most people in one frame, groups,
    median walking pace (m/s, over one-step displacements) and, for OpenTraj, the median ratio
    of the recorded speed to that displacement pace (1 when the step is right)."""
    rows = []
    for c, p in find_recordings(root, copy):
        sc = read_recording(c, p)
        one = sc.valid[:, 1:] & sc.valid[:, :-1] & (np.diff(sc.frames) == sc.frame_step)[None]
        disp = np.linalg.norm((sc.xy[:, 1:] - sc.xy[:, :-1])[one], axis=1) / sc.step_seconds
        ratio = float("nan")
        if sc.velocity is not None:
            rec = np.linalg.norm(sc.velocity[:, :-1][one], axis=1)
            m = disp > 0.2
            ratio = float(np.median(rec[m] / disp[m]))
        rows.append({"copy": c, "recording": _source(sc), "scene": sc.scene, "frame_step": sc.frame_step,
                     "step_s": sc.step_seconds, "people": int(sc.ids.size),
                     "max_per_frame": int(sc.people_per_frame().max()),
                     "duration_s": float(sc.times[-1]),
                     "groups": len(sc.groups) if sc.groups is not None else -1,
                     "pace_m_s": float(np.median(disp)), "velocity_ratio": ratio})
    return rows


def format_summary(rows: list[dict]) -> str:
    lines = ["| copy | recording | scene | frame step | s/step | people | max/frame | duration (s) | groups "
             "| median pace (m/s) | recorded v / pace |", "|" + "---|" * 11]
    for r in rows:
        g = r["groups"] if r["groups"] >= 0 else "-"
        v = f"{r['velocity_ratio']:.3f}" if np.isfinite(r["velocity_ratio"]) else "-"
        lines.append(f"| {r['copy']} | {r['recording']} | {r['scene']} | {r['frame_step']:g} | {r['step_s']:.3f} "
                     f"| {r['people']} | {r['max_per_frame']} | {r['duration_s']:.0f} | {g} | {r['pace_m_s']:.2f} | {v} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Print the facts table of the recordings under a folder."""
    p = argparse.ArgumentParser(prog="python -m stars.datasets.eth_ucy",
                                description="frame steps, people per frame and walking pace of ETH/UCY recordings")
    p.add_argument("dir", type=Path, help="folder of the recordings (e.g. the shared data's real/)")
    a = p.parse_args(argv)
    try:
        print(format_summary(summary(a.dir)))
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
