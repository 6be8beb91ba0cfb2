"""Scene playback: windows -> flat per-step arrays -> one ``rr.send_columns`` call per entity.

A recording shows, on the timeline ``time`` (seconds, ``Scenario.t0 + step / rate``):

- ``scene/walls``: the static wall segments (union over the windows shown);
- ``scene/agents``: every valid agent as a disc, class id = agent-type code (robot red);
- ``scene/headings``: an arrow along each agent's heading;
- ``scene/trails``: each agent's path over the last :data:`~stars.viewer.style.TRAIL_SECONDS`;
- ``scene/labels/<name>``: one coloured halo per node label (class id = label index, ``-1``
  not drawn), the first label outermost;
- ``scene/graph``: the complete interaction graph, one segment per pair of agents valid at that
  step; with a run, a segment's width follows the attention the pair pays each other;
- ``plots/distance/min_robot_person``, ``plots/speed/robot``, ``plots/speed/pedestrians_mean``.

Every array here is computed for all agents and steps at once; the only Python loop is over
windows (each window may have its own ``N``).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from stars.record import DatasetInfo, Scenario
from stars.viewer import style


@dataclass
class Frames:
    """Flat arrays of consecutive steps; ``S`` steps, ``A`` agent-steps, ``E`` edge-steps."""

    times: np.ndarray
    """``[S]`` float64, seconds on the timeline."""
    n_agents: np.ndarray
    """``[S]`` int, agents shown at each step (partition lengths of the agent columns)."""
    pos: np.ndarray
    """``[A, 2]`` positions, step-major."""
    heading: np.ndarray
    """``[A]`` headings (radians)."""
    tau: np.ndarray
    """``[A]`` agent-type codes."""
    radius: np.ndarray
    """``[A]`` drawn radii (metres)."""
    agent: np.ndarray
    """``[A]`` agent index within its window."""
    trails: np.ndarray
    """``[A, K, 2]`` each agent's recent path, oldest first (padded by repeating its start)."""
    labels: dict[str, np.ndarray] = field(default_factory=dict)
    """``{name: [A]}`` node label per agent-step (``-1`` = none)."""
    n_edges: np.ndarray | None = None
    """``[S]`` int, graph edges at each step."""
    edges: np.ndarray | None = None
    """``[E, 2, 2]`` edge segments (from i to j, i < j)."""
    edge_radius: np.ndarray | None = None
    """``[E]`` line radii of the edges."""
    min_dist: np.ndarray | None = None
    """``[S]`` minimum robot-person distance (NaN where no robot-person pair is valid)."""
    speed_robot: np.ndarray | None = None
    """``[S]`` speed of the (first) robot in m/s (NaN where unknown)."""
    speed_people: np.ndarray | None = None
    """``[S]`` mean speed of the valid people in m/s (NaN where unknown)."""


def trails(xy: np.ndarray, valid: np.ndarray, k: int) -> np.ndarray:
    """``[N, T, k, 2]``: for each agent and step, its last ``k`` positions, oldest first.

    A trail never reaches back past the start of the agent's current valid run: those points
    repeat the run's first position, so the strip has a fixed length and no jump across gaps.
    ``xy [N, T, 2]``, ``valid [N, T]``.
    """
    n, t = valid.shape
    steps = np.arange(t)
    prev = np.zeros_like(valid)
    prev[:, 1:] = valid[:, :-1]
    run_start = np.maximum.accumulate(np.where(valid & ~prev, steps, 0), axis=1)  # [N, T]
    idx = steps[None, :, None] - np.arange(k - 1, -1, -1)[None, None, :]  # [1, T, k]
    idx = np.maximum(idx, run_start[:, :, None])
    return xy[np.arange(n)[:, None, None], idx]


def speeds(xy: np.ndarray, valid: np.ndarray, rate: float) -> np.ndarray:
    """``[N, T]`` speed in m/s by backward difference (forward at a run's first step); NaN if alone."""
    d = np.linalg.norm(np.diff(xy, axis=1), axis=-1) * rate  # [N, T-1]
    ok = valid[:, 1:] & valid[:, :-1]
    out = np.full(valid.shape, np.nan)
    back = np.where(ok, d, np.nan)
    out[:, 1:] = back
    fwd_only = np.isnan(out[:, :-1]) & ok
    out[:, :-1] = np.where(fwd_only, d, out[:, :-1])
    return out


def _nan_reduce(values: np.ndarray, mask: np.ndarray, how) -> np.ndarray:
    """Reduce ``values [M, T]`` over the rows where ``mask``; NaN where no row is kept."""
    v = np.where(mask, values, np.nan)
    out = np.full(values.shape[1:], np.nan)
    has = np.isfinite(v).any(axis=0)
    out[has] = how(v[:, has], axis=0)
    return out


def window_frames(
    sc: Scenario,
    info: DatasetInfo,
    keep: np.ndarray | None = None,
    attention: np.ndarray | None = None,
    trail_seconds: float = style.TRAIL_SECONDS,
) -> Frames:
    """Frames of one window's steps where ``keep [T]`` (all steps by default).

    ``attention [N, N]`` (destination, source), rows summing to one over the sources, sets the
    edge widths: a pair's mean mutual attention relative to uniform attention, times
    :data:`~stars.viewer.style.GRAPH_RADIUS`.
    """
    n, t = sc.num_agents, sc.num_steps
    keep = np.ones(t, bool) if keep is None else np.asarray(keep, bool)
    xy = sc.tracks[..., :2].astype(np.float32)
    heading = sc.tracks[..., 2]
    valid = sc.valid
    shown = valid & keep[None, :]  # [N, T]
    shown_t = shown.T  # step-major flattening: [T, N]
    times = sc.t0 + np.arange(t, dtype=np.float64) / sc.rate

    is_robot = sc.tau == info.robot_code
    radii = np.asarray(sc.meta.get("radii", []), dtype=np.float32)
    if radii.shape != (n,):
        radii = np.where(is_robot, style.ROBOT_RADIUS, style.AGENT_RADIUS).astype(np.float32)
    grid_agent = np.broadcast_to(np.arange(n)[None, :], (t, n))

    k = max(1, int(round(trail_seconds * sc.rate)))
    tr = trails(xy, valid, k).transpose(1, 0, 2, 3)[shown_t]  # [A, k, 2]

    f = Frames(
        times=times[keep],
        n_agents=shown.sum(axis=0)[keep],
        pos=xy.transpose(1, 0, 2)[shown_t],
        heading=heading.T[shown_t],
        tau=np.broadcast_to(sc.tau[None, :], (t, n))[shown_t],
        radius=np.broadcast_to(radii[None, :], (t, n))[shown_t],
        agent=grid_agent[shown_t],
        trails=tr,
        labels={name: np.broadcast_to(lab[None, :], (t, n))[shown_t] for name, lab in sc.node_labels.items()},
    )

    iu, ju = np.triu_indices(n, 1)
    co = (shown[iu] & shown[ju]).T  # [T, P]
    segs = np.stack([xy[iu], xy[ju]], axis=2).transpose(1, 0, 2, 3)  # [T, P, 2, 2]
    if attention is not None:
        a = np.asarray(attention, dtype=np.float64)[:n, :n]
        mutual = 0.5 * (a[iu, ju] + a[ju, iu])
        support = max(int(valid.any(axis=1).sum()) - 1, 1)
        rel = np.clip(mutual * support, 0.1, 6.0)
    else:
        rel = np.ones(iu.shape[0])
    f.n_edges = co.sum(axis=1)[keep]
    f.edges = segs[co]
    f.edge_radius = (np.broadcast_to(rel[None, :], co.shape)[co] * style.GRAPH_RADIUS).astype(np.float32)

    people = ~is_robot
    if is_robot.any() and people.any():
        ri, hj = np.flatnonzero(is_robot), np.flatnonzero(people)
        d = np.linalg.norm(xy[ri][:, None] - xy[hj][None, :], axis=-1)  # [R, H, T]
        both = valid[ri][:, None] & valid[hj][None, :]
        f.min_dist = _nan_reduce(d.reshape(-1, t), both.reshape(-1, t), np.nanmin)[keep]
    else:
        f.min_dist = np.full(int(keep.sum()), np.nan)
    v = speeds(xy, valid, sc.rate)
    if is_robot.any():
        f.speed_robot = v[np.flatnonzero(is_robot)[0]][keep]
    else:
        f.speed_robot = np.full(int(keep.sum()), np.nan)
    f.speed_people = _nan_reduce(v[people], valid[people], np.nanmean)[keep] if people.any() else np.full(int(keep.sum()), np.nan)
    return f


def concat(frames: list[Frames]) -> Frames:
    """One :class:`Frames` from consecutive ones (trails padded to the longest by their start)."""
    k = max(f.trails.shape[1] for f in frames)

    def pad(tr):
        return tr if tr.shape[1] == k else np.pad(tr, ((0, 0), (k - tr.shape[1], 0), (0, 0)), mode="edge")

    names = sorted(set().union(*(f.labels for f in frames)))
    cat = np.concatenate
    return Frames(
        times=cat([f.times for f in frames]),
        n_agents=cat([f.n_agents for f in frames]),
        pos=cat([f.pos for f in frames]),
        heading=cat([f.heading for f in frames]),
        tau=cat([f.tau for f in frames]),
        radius=cat([f.radius for f in frames]),
        agent=cat([f.agent for f in frames]),
        trails=cat([pad(f.trails) for f in frames]),
        labels={m: cat([f.labels.get(m, np.full(len(f.tau), -1, np.int64)) for f in frames]) for m in names},
        n_edges=cat([f.n_edges for f in frames]),
        edges=cat([f.edges for f in frames]),
        edge_radius=cat([f.edge_radius for f in frames]),
        min_dist=cat([f.min_dist for f in frames]),
        speed_robot=cat([f.speed_robot for f in frames]),
        speed_people=cat([f.speed_people for f in frames]),
    )


EPISODE_KEY = "viewer_episode"
"""Meta key the viewer adds to arranged windows: the episode a window belongs to."""
EPISODE_GAP = 1.0
"""Seconds of timeline left empty between two episodes of one group."""


def episode_of(sc: Scenario) -> str:
    """The episode (one continuous recording or rollout) a window was cut from.

    ``meta["episode"]`` when the producer wrote one, else ``meta["source"]`` (the importers'
    source file or track) and, where windows are cut around an ego person (ETH/UCY),
    ``meta["ego_id"]``; else the empty string (the whole group is one episode).
    """
    meta = sc.meta
    if EPISODE_KEY in meta:
        return str(meta[EPISODE_KEY])
    if "episode" in meta:
        return str(meta["episode"])
    key = str(meta.get("source", ""))
    if "ego_id" in meta:
        key += f"/ego{meta['ego_id']}"
    return key


def arrange(windows: list[Scenario]) -> list[Scenario]:
    """Put the windows of one group on one timeline: by episode, then by ``t0``.

    Windows of one episode keep their ``t0``. A group holding several episodes (e.g. several
    trials of one scene, each with its own clock) plays them one after another: each later
    episode is shifted to start :data:`EPISODE_GAP` seconds after the previous one ends. The
    returned copies carry their episode in ``meta[EPISODE_KEY]``.

    Windows without episode metadata that share a ``t0`` (the simulator writes one rollout per
    window, each at ``t0 = 0``) become one episode each, played one after another.
    """
    episodes: dict[str, list[Scenario]] = {}
    for sc in windows:
        episodes.setdefault(episode_of(sc), []).append(sc)
    # Windows that share a start time cannot be cuts of one clock (e.g. one rollout per
    # window, all at t0 = 0): each is then an episode of its own.
    for key in [k for k, ws in episodes.items() if len({w.t0 for w in ws}) < len(ws)]:
        for k, w in enumerate(episodes.pop(key)):
            episodes[f"{key}#{k}"] = [w]
    ordered = sorted(episodes, key=lambda k: (min(w.t0 for w in episodes[k]), k))
    out, end = [], None
    for key in ordered:
        ws = episodes[key]
        ws = sorted(ws, key=lambda w: w.t0)
        start = ws[0].t0
        shift = 0.0 if end is None else max(0.0, end + EPISODE_GAP - start)
        for w in ws:
            out.append(replace(w, t0=w.t0 + shift, meta={**w.meta, EPISODE_KEY: key}))
        end = max(w.t0 + w.duration for w in out[-len(ws):])
    return out


def playback_keep(windows: list[Scenario]) -> list[np.ndarray]:
    """Which steps of each window to play so that consecutive windows tile the timeline.

    ``windows`` are arranged (:func:`arrange`). The first window of an episode plays whole;
    each later one plays only its steps after the end of the one before, so sliding windows
    hand over at the previous window's end and every step shown has its full trail behind it
    in the window it comes from.
    """
    out, episode, shown_until = [], None, -np.inf
    for sc in windows:
        times = sc.t0 + np.arange(sc.num_steps) / sc.rate
        if episode_of(sc) != episode:
            episode, shown_until = episode_of(sc), -np.inf
        out.append(times > shown_until)
        shown_until = max(shown_until, sc.t0 + (sc.num_steps - 0.5) / sc.rate)
    return out


def log_static(rec, info: DatasetInfo, windows: list[Scenario]) -> None:
    """Walls, annotation contexts and series styles: logged once, static."""
    import rerun as rr

    walls = np.concatenate([sc.walls for sc in windows]) if windows else np.zeros((0, 4), np.float32)
    if len(walls):
        walls = np.unique(walls, axis=0)
        rec.log(style.WALLS, rr.LineStrips2D(style.to_view(walls.reshape(-1, 2, 2)), colors=style.WALL_COLOR,
                                             radii=0.05, draw_order=style.DRAW_ORDER["walls"]), static=True)
    rec.log(style.AGENTS, style.annotation_context(style.agent_type_classes(info.agent_types)), static=True)
    for name, vocab in info.node_label_vocabs.items():
        rec.log(style.label_path(name), style.annotation_context(style.label_classes(vocab)), static=True)
    style.log_draw_orders(rec, list(info.node_label_vocabs))
    log_series_styles(rec)


def log_series_styles(rec) -> None:
    """Names and colours of the plotted series (static)."""
    import rerun as rr

    rec.log(style.PLOT_DISTANCE, rr.SeriesLines(names="min robot-person distance (m)", colors=style.ROBOT_COLOR), static=True)
    rec.log(style.PLOT_SPEED_ROBOT, rr.SeriesLines(names="robot speed (m/s)", colors=style.ROBOT_COLOR), static=True)
    rec.log(style.PLOT_SPEED_PEOPLE, rr.SeriesLines(names="mean pedestrian speed (m/s)",
                                                    colors=style.class_color(0)), static=True)


def _send_scalar(rec, path: str, times: np.ndarray, values: np.ndarray) -> None:
    import rerun as rr

    ok = np.isfinite(values)
    if ok.any():
        rec.send_columns(path, indexes=[rr.TimeColumn(style.TIMELINE, duration=times[ok])],
                         columns=rr.Scalars.columns(scalars=values[ok]))


def log_frames(rec, info: DatasetInfo, f: Frames) -> None:
    """Send every scene entity of ``f`` with one ``send_columns`` call each."""
    import rerun as rr

    index = [rr.TimeColumn(style.TIMELINE, duration=f.times)]
    text = np.char.mod("%d", f.agent)
    pos = style.to_view(f.pos)
    rec.send_columns(style.AGENTS, indexes=index, columns=rr.Points2D.columns(
        positions=pos, radii=f.radius, class_ids=f.tau.astype(np.uint16), labels=text,
    ).partition(f.n_agents))
    vec = style.to_view(style.HEADING_LENGTH * np.stack([np.cos(f.heading), np.sin(f.heading)], axis=-1))
    rec.send_columns(style.HEADINGS, indexes=index, columns=rr.Arrows2D.columns(
        origins=pos, vectors=vec, colors=np.tile(np.array([[40, 40, 40, 255]], np.uint8), (len(vec), 1)),
        radii=np.full(len(vec), 0.04, np.float32),
    ).partition(f.n_agents))
    trail_colors = np.array(
        [style.ROBOT_COLOR + (style.TRAIL_ALPHA,) if name == "robot" else (120, 120, 120, style.TRAIL_ALPHA)
         for name in info.agent_types], np.uint8)
    rec.send_columns(style.TRAILS, indexes=index, columns=rr.LineStrips2D.columns(
        strips=style.to_view(f.trails), colors=trail_colors[f.tau], radii=np.full(len(f.trails), 0.03, np.float32),
    ).partition(f.n_agents))
    rec.send_columns(style.GRAPH, indexes=index, columns=rr.LineStrips2D.columns(
        strips=style.to_view(f.edges), radii=f.edge_radius,
        colors=np.tile(np.array([style.GRAPH_COLOR], np.uint8), (len(f.edges), 1)),
    ).partition(f.n_edges))

    names = list(info.node_label_vocabs)
    step_of = np.repeat(np.arange(len(f.times)), f.n_agents)
    for depth, name in enumerate(names):
        lab = f.labels.get(name)
        if lab is None:
            continue
        has = lab >= 0
        lengths = np.bincount(step_of[has], minlength=len(f.times))
        halo = f.radius[has] + style.HALO_STEP * (len(names) - depth)
        rec.send_columns(style.label_path(name), indexes=index, columns=rr.Points2D.columns(
            positions=pos[has], radii=halo, class_ids=lab[has].astype(np.uint16),
        ).partition(lengths))

    _send_scalar(rec, style.PLOT_DISTANCE, f.times, f.min_dist)
    _send_scalar(rec, style.PLOT_SPEED_ROBOT, f.times, f.speed_robot)
    _send_scalar(rec, style.PLOT_SPEED_PEOPLE, f.times, f.speed_people)


def log_scene(rec, info: DatasetInfo, windows: list[Scenario], attention: list[np.ndarray] | None = None,
              play_all: bool = False) -> Frames:
    """Log ``windows`` (in time order) as one scene; returns the frames that were sent.

    With ``play_all`` every step of every window is sent; otherwise consecutive windows hand
    over at the previous window's end (see :func:`playback_keep`).
    """
    keeps = [np.ones(sc.num_steps, bool) for sc in windows] if play_all else playback_keep(windows)
    att = attention if attention is not None else [None] * len(windows)
    frames = [window_frames(sc, info, keep, a) for sc, keep, a in zip(windows, keeps, att, strict=True)
              if keep.any()]
    f = concat(frames)
    log_static(rec, info, windows)
    log_frames(rec, info, f)
    return f
