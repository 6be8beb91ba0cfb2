"""Observed labels read from trajectories alone: pedestrian actions toward the robot, robot labels.

The simulator knows why a pedestrian moved (its behaviour mode, the *cause*); real recordings do
not. This module reads, from positions and the robot's heading only, what each pedestrian
*observably* did toward the robot, in the SocialNav-SUB vocabulary
(:data:`stars.vocab.ACTIONS`: avoid, follow, not_consider, overtake, yield), and the graph-level
robot labels of :data:`stars.vocab.ROBOT_LABELS` (competence, surprise, intention). The
simulator stores both cause and observed label; the real-data importers use the observed one.

Action rules (thresholds in :class:`LabelParams`; the full text with sources is docs/labels.md).
Everything is measured in the robot's frame at each step (x ahead along the robot's direction of
travel, y to its left) and in seconds and metres, so labels do not depend on the sampling rate.
Other agents' tracks only serve to rule the robot out as the cause (someone blocking the way,
a pedestrian in contact).

- **overtake**: the pedestrian is seen behind the robot and later ahead of it, heading the same
  way while it passes, alongside, and it truly advanced relative to the robot (integrated
  velocities, so a turn of the robot's frame is no pass).
- **follow** (TrajNet++ leader-follower test): the robot is ahead within ``follow_cone_deg`` of
  the pedestrian's heading, headings agree within ``follow_heading_deg``, distance below
  ``follow_max_dist_m``, both move, for at least ``follow_min_s``, keeping a distance band.
- **yield** (speed drop): the speed falls below ``yield_speed_ratio`` of the highest speed so
  far, while the robot is near, in front, approaching or straight ahead, was already near when
  the slowdown began, and nobody else blocks the way, for ``yield_min_s``.
- **avoid** (moving away from the robot's expected path, its forward ray): while near the robot
  and not behind it, the pedestrian's velocity deviates from its own earlier velocity toward
  the side away from the ray, adding up to ``avoid_min_shift_m``, and it was in or heading into
  the robot's path. A pedestrian who keeps a constant velocity never shifts, however close;
  steps with a neighbour on its path side (whose push points away from the path) do not count.
- **not_consider**: none of the above.

When several rules fire, the first in ``LabelParams.priority`` wins (default overtake, follow,
yield, avoid): the two sustained geometric signatures first, then the speed drop, which is more
specific than a lateral shift (stopping also bends the extrapolated path).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from stars.errors import RecordError
from stars.label_neighbours import neighbour_evidence
from stars.vocab import ACTIONS, ROBOT_LABELS

RULES: tuple[str, ...] = ("overtake", "follow", "yield", "avoid")
"""The action rules that can fire; ``not_consider`` is what remains."""

NOT_CONSIDER = ACTIONS.index("not_consider")


@dataclass(frozen=True)
class LabelParams:
    """Rules and thresholds of the observed-action labeller (metres, seconds, degrees)."""

    min_valid_s: float = 2.0
    """Seconds a pedestrian must be observed together with the robot to get a label."""
    vel_window_s: float = 0.4
    """Span of the finite differences that give velocities (smooths position noise)."""
    min_speed: float = 0.2
    """Speed (m/s) below which an agent counts as standing; its heading is then held."""
    robot_heading: str = "motion"
    """Robot's forward direction: ``"motion"`` (travel direction, held while standing) or ``"column"``."""
    robot_heading_window_s: float = 1.0
    """Span of the finite differences giving the robot's travel direction."""
    robot_hold_speed: float = 0.5
    """The robot's travel direction is also held while it moves slower than this (m/s)...: a
    robot that nearly stops and turns in a crowd does not swing its expected path (and
    everyone's left and right) round."""
    robot_hold_share: float = 0.75
    """...or than this share of its median moving speed, whichever is lower (a slow robot
    keeps a heading)."""
    overtake_behind_m: float = 0.5
    """How far behind the robot (along its heading) the pedestrian must have been."""
    overtake_ahead_m: float = 0.5
    """How far ahead of the robot the pedestrian must get afterwards."""
    overtake_heading_deg: float = 60.0
    """Largest mean heading difference to the robot while passing (same direction of travel)."""
    overtake_lateral_m: float = 3.0
    """Largest mean lateral offset while passing (passing alongside, not in another corridor)."""
    overtake_min_advance_m: float = 0.8
    """Forward advance relative to the robot, integrated from velocities over the pass."""
    follow_cone_deg: float = 15.0
    """Robot ahead within this angle of the pedestrian's heading (TrajNet++ pos_range)."""
    follow_heading_deg: float = 15.0
    """Headings agree within this angle (TrajNet++ vel_range)."""
    follow_max_dist_m: float = 5.0
    """Largest pedestrian-robot distance of a follow step (TrajNet++ dist_thresh)."""
    follow_min_s: float = 2.0
    """Shortest run of follow steps (TrajNet++: 5 steps at 2.5 Hz)."""
    follow_dist_std_m: float = 0.5
    """Largest standard deviation of the distance over follow steps (keeps a band)."""
    yield_speed_ratio: float = 0.3
    """A step is slow when the speed is below this share of the highest speed reached so far."""
    yield_min_ref_speed: float = 0.4
    """That highest speed must be at least this (the pedestrian was walking before)."""
    yield_radius_m: float = 5.0
    """The robot must be within this distance during slow steps."""
    yield_front_deg: float = 90.0
    """...and within this angle of the pedestrian's (held) heading: in its front half-plane."""
    yield_min_s: float = 1.5
    yield_onset_m: float = 6.0
    """The robot must be within this distance when the slowdown begins."""
    yield_approach_speed: float = 0.0
    """Slow steps count while the robot closes in faster than this (m/s)..."""
    yield_ahead_deg: float = 30.0
    """...or is within this angle of the pedestrian's heading (passing in front of it)."""
    """Total duration of slow steps near and in front of the robot."""
    yield_block_deg: float = 20.0
    """A slow step does not count if another agent closer than the robot is within this angle
    of the pedestrian's heading and within ``yield_block_m`` (it stopped for that agent)."""
    yield_block_m: float = 0.8
    """Centre distance within which another agent ahead blocks the pedestrian's way."""
    avoid_radius_m: float = 5.0
    """Steps count toward avoidance while the pedestrian is within this distance of the robot."""
    avoid_behind_m: float = 0.5
    """...and not more than this far behind it (the expected path lies ahead)."""
    avoid_contact_m: float = 0.8
    """Steps closer than this (centre distance) do not count: pushes in contact are no response."""
    avoid_crowd_m: float = 0.0
    """Steps with another agent (not the robot) closer than this do not count toward avoid."""
    avoid_crowd_side_m: float = 0.9
    """Steps with another agent closer than this on the path side of the pedestrian (between it
    and the robot's ray, so its push points away from the path) do not count toward avoid."""
    avoid_ref_s: float = 1.0
    """Span before the first near step whose latest cruising velocity is the reference."""
    avoid_min_shift_m: float = 0.3
    """Lateral shift away from the robot's forward ray, relative to the reference motion."""
    avoid_path_halfwidth_m: float = 1.75
    """The pedestrian must come (or be heading) within this lateral distance of the ray."""
    avoid_horizon_s: float = 2.0
    """Horizon of the reference motion's extrapolation for "heading into the path"."""
    avoid_path_view_m: float = 7.0
    """Before the near phase, positions ahead of the robot within this distance show the path."""
    attribution_slack_m: float = math.inf
    """A step counts toward avoid only if the robot is at most this much farther than the
    pedestrian's nearest other agent (the response is attributed to the nearest agent)."""
    priority: tuple[str, ...] = RULES
    """Order in which fired rules win; a permutation of ``RULES``."""

    def __post_init__(self):
        if sorted(self.priority) != sorted(RULES):
            raise ValueError(f"priority: must be a permutation of {list(RULES)}, got {list(self.priority)}")
        if self.robot_heading not in ("motion", "column"):
            raise ValueError(f"robot_heading: 'motion' or 'column', got {self.robot_heading!r}")
        for f in fields(self):
            k, v = f.name, getattr(self, f.name)
            if k not in ("priority", "robot_heading") and not (v >= 0):
                raise ValueError(f"LabelParams.{k}: must be a finite number >= 0, got {v}")


_DEFAULT_PARAMS = LabelParams()
"""Shared default thresholds (frozen; building one runs the field checks, a third of a millisecond)."""


@dataclass
class ActionEvidence:
    """Per-pedestrian evidence of every rule, for debugging and calibration (arrays of ``[N]``)."""

    label: np.ndarray
    """Final class index into ``ACTIONS``; -1 for the robot and under-observed pedestrians."""
    fired: dict[str, np.ndarray]
    """Per rule, whether it fired (before priorities)."""
    observed_s: np.ndarray
    """Seconds observed together with the robot."""
    min_dist_m: np.ndarray
    """Closest approach to the robot (centre to centre); inf when never observed together."""
    overtake_gain_m: np.ndarray
    """Largest forward gain: ``x`` ahead minus the lowest ``x`` before (m, robot frame)."""
    overtake_advance_m: np.ndarray
    """Forward advance relative to the robot integrated from velocities while passing (m)."""
    overtake_heading_deg: np.ndarray
    """Mean heading difference while passing (nan when the pedestrian never passed)."""
    overtake_lateral_m: np.ndarray
    """Mean ``|y|`` while passing (nan when it never passed)."""
    follow_run_s: np.ndarray
    """Longest run of follow steps (TrajNet++ leader-follower with our thresholds)."""
    follow_dist_std_m: np.ndarray
    """Standard deviation of the distance over follow steps (nan without follow steps)."""
    yield_slow_s: np.ndarray
    """Seconds slow while the robot is near and in front."""
    avoid_shift_m: np.ndarray
    """Largest lateral shift away from the robot's forward ray, relative to the reference motion."""
    avoid_path_offset_m: np.ndarray
    """Closest (or extrapolated) lateral distance to the robot's forward ray while near."""
    trajnet_leader_follower_s: np.ndarray
    """Longest run of TrajNet++'s leader-follower test toward the robot (15 deg, 15 deg, 5 m)."""
    trajnet_collision_avoidance_s: np.ndarray
    """Longest run of TrajNet++'s collision-avoidance test (robot ahead, opposite heading)."""

    def as_dict(self) -> dict[str, np.ndarray]:
        out = {k: v for k, v in self.__dict__.items() if k != "fired"}
        out.update({f"fired_{k}": v for k, v in self.fired.items()})
        return out


# ----------------------------------------------------------------------------- helpers


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def _check(tracks, valid, robot_index, rate) -> tuple[np.ndarray, np.ndarray]:
    tracks = np.asarray(tracks, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    if tracks.ndim != 3 or tracks.shape[2] != 3:
        raise RecordError(f"tracks: expected shape [N, T, 3], got {tracks.shape}")
    if valid.shape != tracks.shape[:2]:
        raise RecordError(f"valid: expected shape {tracks.shape[:2]}, got {valid.shape}")
    n = tracks.shape[0]
    if not (isinstance(robot_index, int | np.integer) and 0 <= robot_index < n):
        raise RecordError(f"robot_index: must be an agent index in 0..{n - 1}, got {robot_index!r}")
    if not (math.isfinite(rate) and rate > 0):
        raise RecordError(f"rate: must be a positive number of Hz, got {rate}")
    bad = valid & ~np.isfinite(tracks).all(axis=-1)
    if bad.any():
        i, t = np.argwhere(bad)[0]
        raise RecordError(f"tracks[{i}, {t}]: non-finite value at a valid step")
    return np.where(valid[..., None], tracks, 0.0), valid


def _steps(seconds: float, rate: float) -> int:
    return max(1, int(round(seconds * rate)))


def _velocity(xy: np.ndarray, valid: np.ndarray, h: int, rate: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean of the forward and backward ``h``-step differences available at each step.

    Returns ``vel [N, T, 2]`` (m/s) and ``ok [N, T]`` (a difference existed). Never across gaps
    longer than ``h`` steps' endpoints: both endpoints of a difference must be valid.
    """
    n, t = valid.shape
    acc = np.zeros_like(xy)
    cnt = np.zeros((n, t))
    if t > h:
        d = (xy[:, h:] - xy[:, :-h]) * (rate / h)
        ok = valid[:, h:] & valid[:, :-h]
        acc[:, :-h] += np.where(ok[..., None], d, 0.0)  # forward difference at t
        cnt[:, :-h] += ok
        acc[:, h:] += np.where(ok[..., None], d, 0.0)  # backward difference at t + h
        cnt[:, h:] += ok
    ok = cnt > 0
    return acc / np.maximum(cnt, 1)[..., None], ok & valid


def _held_heading(vel: np.ndarray, moving: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Direction of motion where moving; elsewhere the last (else the next) moving heading."""
    t = moving.shape[1]
    raw = np.arctan2(vel[..., 1], vel[..., 0])
    idx = np.arange(t)
    last = np.maximum.accumulate(np.where(moving, idx, -1), axis=1)
    nxt = np.flip(np.minimum.accumulate(np.flip(np.where(moving, idx, t), 1), axis=1), 1)
    src = np.where(last >= 0, last, np.minimum(nxt, t - 1))
    held = np.take_along_axis(raw, src, axis=1)
    return np.where(moving.any(axis=1, keepdims=True), held, fallback)


def speed_drop(speed: np.ndarray, ok: np.ndarray, ratio: float, min_ref: float) -> tuple[np.ndarray, np.ndarray]:
    """``(slow [N, T], peak [N, T])``: the speed is below ``ratio`` of the highest speed reached so
    far (``peak``), which is at least ``min_ref`` (it was walking): the yield rules' slowdown."""
    peak = np.maximum.accumulate(np.where(ok, speed, 0.0), axis=1)
    return ok & (peak >= min_ref) & (speed < ratio * peak), peak


def _longest_run(c: np.ndarray) -> np.ndarray:
    """Length of the longest run of True along the last axis."""
    t = c.shape[-1]
    idx = np.arange(1, t + 1)
    last_false = np.maximum.accumulate(np.where(c, 0, idx), axis=-1)
    return (idx - last_false).max(axis=-1) if t else np.zeros(c.shape[:-1], int)


def _masked_mean(x: np.ndarray, m: np.ndarray) -> np.ndarray:
    k = m.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(k > 0, np.where(m, x, 0.0).sum(axis=1) / k, np.nan)


def _circ_smooth(theta: np.ndarray, valid: np.ndarray, h: int) -> np.ndarray:
    """Circular mean of a heading series over ``[t - h, t + h]`` (valid steps only)."""
    c = np.where(valid, np.cos(theta), 0.0)
    s = np.where(valid, np.sin(theta), 0.0)
    pad = lambda a: np.pad(np.cumsum(a, axis=-1), [(0, 0)] * (a.ndim - 1) + [(1, 0)])  # noqa: E731
    cc, cs = pad(c), pad(s)
    t = theta.shape[-1]
    lo = np.clip(np.arange(t) - h, 0, t)
    hi = np.clip(np.arange(t) + h + 1, 0, t)
    sm_c, sm_s = cc[..., hi] - cc[..., lo], cs[..., hi] - cs[..., lo]
    return np.where(np.hypot(sm_c, sm_s) > 1e-9, np.arctan2(sm_s, sm_c), theta)


# ----------------------------------------------------------------------------- actions


def explain_actions(
    tracks: np.ndarray,
    valid: np.ndarray,
    robot_index: int,
    rate: float,
    params: LabelParams | None = None,
) -> ActionEvidence:
    """Label every pedestrian's action toward the robot and return each rule's evidence.

    Args:
        tracks: ``[N, T, 3]`` x, y (m), heading (rad) in one world frame. Headings come from
            motion (the robot's forward direction is its direction of travel); the heading
            column serves agents that never move and ``robot_heading="column"``.
        valid: ``[N, T]`` valid mask.
        robot_index: which agent is the robot.
        rate: sampling rate in Hz.
        params: thresholds (defaults: :class:`LabelParams`).

    Returns:
        :class:`ActionEvidence`; ``.label`` is what :func:`label_actions` returns.
    """
    p = params or _DEFAULT_PARAMS
    tracks, valid = _check(tracks, valid, robot_index, rate)
    n, t = valid.shape
    dt = 1.0 / rate
    xy = tracks[..., :2]
    h = max(1, int(round(p.vel_window_s * rate / 2)))
    vel, vok = _velocity(xy, valid, h, rate)
    speed = np.hypot(vel[..., 0], vel[..., 1])
    moving = vok & (speed > p.min_speed)
    theta = _held_heading(vel, moving, tracks[..., 2])  # pedestrians: from motion

    r = robot_index
    if p.robot_heading == "column":
        th_r = _circ_smooth(tracks[r, :, 2], valid[r], h)
    else:  # the direction the robot travels, over a longer span, held while it stands
        hr = max(1, int(round(p.robot_heading_window_s * rate / 2)))
        rv, rok = _velocity(xy[r : r + 1], valid[r : r + 1], hr, rate)
        r_speed = np.hypot(rv[..., 0], rv[..., 1])
        cruise = r_speed[rok & (r_speed > p.min_speed)]
        typical = float(np.median(cruise)) if cruise.size else 0.0
        hold = max(p.min_speed, min(p.robot_hold_speed, p.robot_hold_share * typical))
        r_moving = rok & (r_speed > hold)
        th_r = _held_heading(rv, r_moving, tracks[r : r + 1, :, 2])[0]
    e_r = np.stack([np.cos(th_r), np.sin(th_r)], -1)  # [T, 2] forward
    n_r = np.stack([-np.sin(th_r), np.cos(th_r)], -1)  # [T, 2] left
    joint = valid & valid[r]
    rel = xy - xy[r]  # robot -> pedestrian, world frame
    x = np.einsum("ntc,tc->nt", rel, e_r)
    y = np.einsum("ntc,tc->nt", rel, n_r)
    dist = np.hypot(x, y)
    dtheta = np.abs(_wrap(theta - th_r))  # heading difference to the robot
    # bearing of the robot seen from the pedestrian, relative to the pedestrian's heading
    bearing = np.abs(_wrap(np.arctan2(-rel[..., 1], -rel[..., 0]) - theta))
    idx = np.arange(t)
    deg = np.deg2rad

    # --- overtake: behind, then ahead, same direction of travel, alongside
    behind = joint & (x < -p.overtake_behind_m)
    ahead = joint & (x > p.overtake_ahead_m)
    seen_behind = np.zeros_like(behind)
    seen_behind[:, 1:] = np.logical_or.accumulate(behind, axis=1)[:, :-1]
    passed = ahead & seen_behind
    has_pass = passed.any(axis=1)
    t_ahead = np.where(has_pass, np.argmax(passed, axis=1), t)  # first ahead after behind
    t_behind = np.where(behind & (idx < t_ahead[:, None]), idx, -1).max(axis=1)  # last behind before
    passing = joint & (idx >= t_behind[:, None]) & (idx <= t_ahead[:, None]) & has_pass[:, None]
    pass_heading = np.rad2deg(
        np.abs(np.arctan2(_masked_mean(np.sin(dtheta), passing & moving), _masked_mean(np.cos(dtheta), passing & moving)))
    )
    pass_lateral = _masked_mean(np.abs(y), passing)
    xmin_before = np.minimum.accumulate(np.where(joint, x, np.inf), axis=1)
    gain = np.where(joint, x - xmin_before, -np.inf).max(axis=1)
    # the pass must be relative motion along the robot's heading, not a turn of the robot's frame
    v_rel_fwd = np.einsum("ntc,tc->nt", vel - vel[r], e_r)
    advance = np.where(passing & vok & vok[r], v_rel_fwd * dt, 0.0).sum(axis=1)
    fired_overtake = (
        has_pass
        & (advance >= p.overtake_min_advance_m)
        & (np.nan_to_num(pass_heading, nan=180.0) <= p.overtake_heading_deg)
        & (np.nan_to_num(pass_lateral, nan=np.inf) <= p.overtake_lateral_m)
    )

    # --- follow: TrajNet++ leader-follower toward the robot, sustained, in a distance band
    robot_moving = moving[r]
    both_moving = joint & moving & robot_moving
    follow_step = (
        both_moving
        & (bearing <= deg(p.follow_cone_deg))
        & (dtheta <= deg(p.follow_heading_deg))
        & (dist < p.follow_max_dist_m)
    )
    follow_run = _longest_run(follow_step) * dt
    fd_mean = _masked_mean(dist, follow_step)
    fd_std = np.sqrt(_masked_mean((dist - fd_mean[:, None]) ** 2, follow_step))
    fired_follow = (follow_run >= _steps(p.follow_min_s, rate) * dt - 1e-9) & (
        np.nan_to_num(fd_std, nan=np.inf) <= p.follow_dist_std_m
    )
    tj_near = both_moving & (bearing <= deg(15.0)) & (dist < 5.0)
    tj_lf = _longest_run(tj_near & (dtheta <= deg(15.0))) * dt
    tj_ca = _longest_run(tj_near & (dtheta >= deg(165.0))) * dt

    # --- yield: speed drop below a share of the speed reached so far, robot near and in front
    slow, peak = speed_drop(speed, vok, p.yield_speed_ratio, p.yield_min_ref_speed)
    slow &= joint
    # who else is near the pedestrian (closer than the robot, ahead, on its path side)?
    side = np.where(y >= 0, 1.0, -1.0)
    blocked, nearest_other, inward = neighbour_evidence(xy, valid, theta, dist, side, n_r, r, p)
    attributable = dist <= nearest_other + p.attribution_slack_m
    # the robot approaches, or passes straight ahead (someone standing at its goal stays put
    # while the robot walks away: that is no yielding)
    range_rate = np.einsum("ntc,ntc->nt", rel, vel - vel[r]) / np.maximum(dist, 1e-6)
    engaging = (range_rate < -p.yield_approach_speed) | (bearing <= deg(p.yield_ahead_deg))
    yield_steps = slow & (dist < p.yield_radius_m) & (bearing <= deg(p.yield_front_deg)) & ~blocked
    yield_steps &= engaging
    # ...and the slowdown began with the robot near: someone who stopped while it was far away
    # (stuck, at its goal) did not stop for it
    slow_any = vok & (speed < p.yield_speed_ratio * np.maximum(peak, 1e-9))
    run_start = np.minimum(np.maximum.accumulate(np.where(slow_any, -1, idx), axis=1) + 1, t - 1)
    d_start = np.take_along_axis(np.where(joint, dist, np.inf), run_start, axis=1)
    yield_steps &= d_start < p.yield_onset_m
    yield_s = yield_steps.sum(axis=1) * dt
    fired_yield = yield_s >= _steps(p.yield_min_s, rate) * dt - 1e-9

    # --- avoid: lateral shift away from the robot's forward ray, relative to earlier motion
    near = joint & (dist < p.avoid_radius_m) & (x > -p.avoid_behind_m)
    has_near = near.any(axis=1)
    t0 = np.where(has_near, np.argmax(near, axis=1), 0)
    k = _steps(p.avoid_ref_s, rate)
    ref_win = vok & (idx <= t0[:, None]) & (idx >= (t0 - k)[:, None])
    ref_win |= vok & ~ref_win.any(axis=1, keepdims=True) & (idx >= t0[:, None])  # no earlier velocity
    # the latest step of the span at cruising speed (>= 80% of its fastest): skips a start from
    # standing (spawn, queue) but not a turn just before the robot came near
    top = np.where(ref_win, speed, -1.0).max(axis=1, keepdims=True)
    cruise = ref_win & (speed >= 0.8 * top)
    t_ref = np.where(cruise, idx, -1).max(axis=1)
    v_ref = np.take_along_axis(vel, t_ref[:, None, None], 1)[:, 0]
    v_ref = np.where(ref_win.any(axis=1)[:, None], v_ref, 0.0)
    away = side[..., None] * n_r[None]  # unit vector away from the ray
    dev = np.einsum("ntc,ntc->nt", vel - v_ref[:, None], away)
    use = near & vok & (idx >= t0[:, None]) & attributable & (dist > p.avoid_contact_m)
    use &= nearest_other >= p.avoid_crowd_m  # a close pedestrian, not the robot, may be the cause
    if inward is not None:
        # a neighbour on the path side pushes the pedestrian away from the path whatever the
        # robot does: such steps are no evidence of a response to the robot
        use &= ~inward
    # largest rise of the accumulated shift (a first approach toward the ray does not offset it)
    cum = np.cumsum(np.where(use, dev * dt, 0.0), axis=1)
    shift = np.maximum((cum - np.minimum.accumulate(np.minimum(cum, 0.0), axis=1)).max(axis=1), 0.0)
    y0 = np.take_along_axis(np.abs(y), t0[:, None], 1)[:, 0]
    a0 = np.take_along_axis(away, t0[:, None, None], 1)[:, 0]
    y_pred = y0 + np.einsum("nc,nc->n", v_ref, a0) * p.avoid_horizon_s
    # in the path while near, or ahead in it before (it may have stepped aside early)
    t_last = np.where(near, idx, -1).max(axis=1)
    in_view = (near | (joint & (x > 0) & (idx <= t_last[:, None]))) & (dist < p.avoid_path_view_m)
    offset = np.minimum(np.where(in_view, np.abs(y), np.inf).min(axis=1), np.maximum(y_pred, 0.0))
    offset = np.where(has_near, offset, np.inf)
    fired_avoid = has_near & (shift >= p.avoid_min_shift_m) & (offset <= p.avoid_path_halfwidth_m)

    fired = {"overtake": fired_overtake, "follow": fired_follow, "yield": fired_yield, "avoid": fired_avoid}
    observed = joint.sum(axis=1)
    labelled = observed >= _steps(p.min_valid_s, rate)
    labelled[r] = False
    label = np.full(n, NOT_CONSIDER, dtype=np.int64)
    for rule in reversed(p.priority):  # the earliest rule in the priority is written last
        label = np.where(fired[rule], ACTIONS.index(rule), label)
    label = np.where(labelled, label, -1).astype(np.int64)
    for rule in fired:
        fired[rule] = fired[rule] & labelled
    return ActionEvidence(
        label=label,
        fired=fired,
        observed_s=observed * dt,
        min_dist_m=np.where(joint, dist, np.inf).min(axis=1),
        overtake_gain_m=np.maximum(gain, 0.0),
        overtake_advance_m=np.where(has_pass, advance, np.nan),
        overtake_heading_deg=np.where(has_pass, pass_heading, np.nan),
        overtake_lateral_m=np.where(has_pass, pass_lateral, np.nan),
        follow_run_s=follow_run,
        follow_dist_std_m=fd_std,
        yield_slow_s=yield_s,
        avoid_shift_m=np.where(has_near, shift, 0.0),
        avoid_path_offset_m=offset,
        trajnet_leader_follower_s=tj_lf,
        trajnet_collision_avoidance_s=tj_ca,
    )


def label_actions(
    tracks: np.ndarray,
    valid: np.ndarray,
    robot_index: int,
    rate: float,
    params: LabelParams | None = None,
) -> np.ndarray:
    """``[N] int64`` observed action of each pedestrian toward the robot (indices into ``ACTIONS``).

    ``-1`` for the robot and for pedestrians observed together with it for less than
    ``params.min_valid_s``. See the module docstring and docs/labels.md for the rules.
    """
    return explain_actions(tracks, valid, robot_index, rate, params).label


# ----------------------------------------------------------------------------- robot


@dataclass(frozen=True)
class RobotLabelParams:
    """Rules and thresholds of the graph-level robot labels (metres, seconds, radians)."""

    body_margin_m: float = 0.4
    """Subtracted from centre distances to approximate surface distances (NavWareSet: 0.4 m)."""
    personal_space_m: float = 0.5
    """Personal-space radius on surface distances (NavWareSet PSC threshold)."""
    vel_window_s: float = 0.4
    """Span of the finite differences for velocities and accelerations used by the rules."""
    stop_speed: float = 0.1
    """Speed (m/s) below which the robot counts as stopped."""
    move_speed: float = 0.3
    """Speed (m/s) above which the robot counts as moving (hysteresis against stop_speed)."""
    competence_min_clearance_m: float = 0.5
    """Competence needs every person at least this far (surface distance): no contact, no intrusion."""
    competence_min_progress_speed: float = 0.3
    """...progress toward the goal (or net displacement without one) per second of window..."""
    competence_min_efficiency: float = 0.8
    """...and progress (net displacement without a goal) over path length at least this."""
    competence_reached_share: float = 0.9
    """A window that closes this share of the initial goal distance counts as full progress."""
    surprise_max_accel: float = 1.5
    """Surprise when the smoothed acceleration magnitude exceeds this (m/s^2)..."""
    surprise_max_yaw_rate: float = 1.2
    """...or the heading rate while moving exceeds this (rad/s)..."""
    surprise_min_stops: int = 1
    """...or the robot stops and moves on again at least this many times (hesitation)."""
    stop_min_s: float = 0.4
    """Shortest stop that counts as a hesitation."""
    intention_min_directness: float = 0.8
    """Intention when progress toward the goal over path length is at least this..."""
    intention_min_alignment: float = 0.7
    """...and the mean cosine between heading and goal bearing while moving is at least this."""
    intention_min_path_m: float = 0.5
    """A robot that travels less than this shows no intention."""

    def __post_init__(self):
        check_thresholds(self)


def check_thresholds(params, skip=()) -> None:
    """Every field of a thresholds dataclass (but ``skip``) is a finite number >= 0 (ValueError)."""
    for f in fields(params):  # flat dataclasses: no asdict (it deep-copies every field)
        k, v = f.name, getattr(params, f.name)
        if k not in skip and not (math.isfinite(v) and v >= 0):
            raise ValueError(f"{type(params).__name__}.{k}: must be a finite number >= 0, got {v}")


_DEFAULT_ROBOT_PARAMS = RobotLabelParams()
"""Shared default robot-label thresholds (frozen; built once, as :data:`_DEFAULT_PARAMS`)."""


def _check_goal(goal) -> np.ndarray:
    w = np.asarray(goal, dtype=np.float64)
    if w.ndim == 1:
        w = w[None]
    if w.ndim != 2 or w.shape[1] != 2 or len(w) == 0 or not np.isfinite(w).all():
        raise RecordError(f"goal: expected finite [2] or [K, 2] (via points, then goal), got shape {w.shape}")
    return w


def _route_remaining(xy: np.ndarray, start: np.ndarray, waypoints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Remaining route length ``[T]`` and the next route vertex ``[T, 2]`` at each position.

    The route is the polyline start -> via points -> goal; each position is projected onto its
    nearest segment, and the remaining length is the distance to that segment's end vertex plus
    the route beyond it. With a single goal this is the straight distance to the goal.
    """
    verts = np.vstack([start[None], waypoints])
    a, b = verts[:-1], verts[1:]  # [S, 2]
    ab = b - a
    seg_len = np.hypot(ab[:, 0], ab[:, 1])
    beyond = np.concatenate([np.cumsum(seg_len[::-1])[::-1][1:], [0.0]])  # route after vertex b
    u = np.clip(((xy[:, None] - a) * ab).sum(-1) / np.maximum(seg_len**2, 1e-12), 0.0, 1.0)
    foot = a + u[..., None] * ab  # [T, S, 2]
    k = np.argmin(np.hypot(*(xy[:, None] - foot).transpose(2, 0, 1)), axis=1)  # nearest segment
    target = b[k]
    return np.hypot(*(target - xy).T) + beyond[k], target


def robot_metrics(
    tracks: np.ndarray,
    valid: np.ndarray,
    robot_index: int,
    rate: float,
    goal: np.ndarray | None = None,
    params: RobotLabelParams | None = None,
    people: np.ndarray | None = None,
) -> dict[str, float]:
    """Continuous quantities of the robot's motion and its proximity to people in one window.

    The first group follows NavWareSet-Quant's definitions (raw finite differences, no smoothing,
    only across consecutive valid steps), so that the real-data importer can compare with
    ``NavWareSet_Quantitative_Analysis_Results.csv``:

    - ``path_length`` (PLavg): sum of step displacements (m);
    - ``duration``: time from the first to the last valid robot step (s);
    - ``avg_speed`` (Vavg): path_length / duration (m/s);
    - ``avg_accel`` (Aavg), ``avg_jerk`` (Javg): mean ``|d speed / dt|`` and mean
      ``|d accel / dt|`` of the *scalar* step speed (m/s^2, m/s^3); ``max_accel``, ``max_jerk``;
    - ``min_dist``: closest centre distance to any person; ``min_clearance`` (DHmin) =
      ``max(min_dist - body_margin, 0)``;
    - ``psc_violation_pct`` (the published "PSC"): percentage of robot steps with a person
      observed whose nearest clearance is below ``personal_space_m``; ``ps_compliance`` = the
      complementary share in [0, 1].

    The second group is what :func:`robot_labels` reads (smoothed over ``vel_window_s``):
    ``net_displacement``, ``path_efficiency`` (net / path), ``max_accel_smooth`` (vector
    acceleration), ``max_yaw_rate`` (heading column, while moving), ``stops`` (stop-and-go
    events of at least ``stop_min_s``), ``stopped_share``; with a goal: ``goal_dist_start``,
    ``goal_dist_end`` (remaining route length), ``goal_progress`` (m), ``goal_directness``
    (progress / path length) and ``goal_alignment`` (mean cosine of the heading to the bearing of
    the next route vertex while moving); nan without a goal. ``goal`` is the goal ``[2]`` or the
    route ``[K, 2]`` (via points, then the goal): the remaining length is measured along it, so a
    robot that turns a corner toward its via point progresses. Values are nan where undefined
    (e.g. no person observed).
    """
    p = params or _DEFAULT_ROBOT_PARAMS
    tracks, valid = _check(tracks, valid, robot_index, rate)
    r = robot_index
    dt = 1.0 / rate
    xy = tracks[r, :, :2]
    ok = valid[r]
    nan = float("nan")
    m: dict[str, float] = {}
    vi = np.flatnonzero(ok)
    step_ok = ok[1:] & ok[:-1]
    ds = np.where(step_ok, np.hypot(*(xy[1:] - xy[:-1]).T), 0.0)
    m["path_length"] = float(ds.sum())
    m["duration"] = float((vi[-1] - vi[0]) * dt) if vi.size else 0.0
    m["avg_speed"] = m["path_length"] / m["duration"] if m["duration"] > 0 else nan
    v = ds * rate  # scalar speed per step interval
    acc_ok = step_ok[1:] & step_ok[:-1]
    a = (v[1:] - v[:-1]) * rate
    jerk_ok = acc_ok[1:] & acc_ok[:-1]
    j = (a[1:] - a[:-1]) * rate
    m["avg_accel"] = float(np.abs(a[acc_ok]).mean()) if acc_ok.any() else nan
    m["max_accel"] = float(np.abs(a[acc_ok]).max()) if acc_ok.any() else nan
    m["avg_jerk"] = float(np.abs(j[jerk_ok]).mean()) if jerk_ok.any() else nan
    m["max_jerk"] = float(np.abs(j[jerk_ok]).max()) if jerk_ok.any() else nan

    if people is None:
        people = np.ones(valid.shape[0], dtype=bool)
    people = np.asarray(people, dtype=bool).copy()
    people[r] = False
    pv = valid & people[:, None] & ok[None]
    d = np.where(pv, np.hypot(*(tracks[:, :, :2] - xy[None]).transpose(2, 0, 1)), np.inf)
    dmin_t = d.min(axis=0)  # [T] nearest person per step
    seen = np.isfinite(dmin_t)
    m["min_dist"] = float(dmin_t[seen].min()) if seen.any() else nan
    m["min_clearance"] = max(m["min_dist"] - p.body_margin_m, 0.0) if seen.any() else nan
    if seen.any():
        viol = (dmin_t[seen] - p.body_margin_m) < p.personal_space_m
        m["psc_violation_pct"] = float(100.0 * viol.mean())
        m["ps_compliance"] = float(1.0 - viol.mean())
    else:
        m["psc_violation_pct"] = m["ps_compliance"] = nan

    h = max(1, int(round(p.vel_window_s * rate / 2)))
    vel, vok = _velocity(tracks[r : r + 1, :, :2], valid[r : r + 1], h, rate)
    vel, vok = vel[0], vok[0]
    spd = np.hypot(vel[:, 0], vel[:, 1])
    m["net_displacement"] = float(np.hypot(*(xy[vi[-1]] - xy[vi[0]]))) if vi.size else 0.0
    m["path_efficiency"] = m["net_displacement"] / m["path_length"] if m["path_length"] > 1e-9 else nan
    acc_vec, aok = _velocity(vel[None], vok[None], h, rate)
    m["max_accel_smooth"] = float(np.hypot(*acc_vec[0][aok[0]].T).max()) if aok.any() else nan
    yaw = tracks[r, :, 2]
    yaw_rate = np.abs(_wrap(yaw[1:] - yaw[:-1])) * rate
    mov = vok & (spd > p.move_speed)
    yaw_ok = step_ok & mov[1:] & mov[:-1]
    m["max_yaw_rate"] = float(yaw_rate[yaw_ok].max()) if yaw_ok.any() else 0.0
    # stop-and-go: a stop of >= stop_min_s between two moving phases (hysteresis on speed)
    state = np.where(spd > p.move_speed, 1, np.where(spd < p.stop_speed, -1, 0))
    state = np.where(vok, state, 0)
    known = np.flatnonzero(state != 0)
    seq = state[known]
    stops = 0
    if seq.size:
        change = np.flatnonzero(np.diff(seq) != 0) + 1
        starts = np.concatenate([[0], change])
        ends = np.concatenate([change, [seq.size]])
        run_val = seq[starts]
        run_len = (known[np.minimum(ends, seq.size) - 1] - known[starts] + 1) * dt
        inner = (run_val[1:-1] == -1) & (run_val[:-2] == 1) & (run_val[2:] == 1)
        stops = int((inner & (run_len[1:-1] >= p.stop_min_s - 1e-9)).sum())
    m["stops"] = float(stops)
    m["stopped_share"] = float((vok & (spd < p.stop_speed)).sum() / max(vok.sum(), 1))

    if goal is not None and vi.size:
        waypoints = _check_goal(goal)
        remaining, target = _route_remaining(xy, xy[vi[0]], waypoints)
        d0, d1 = float(remaining[vi[0]]), float(remaining[vi[-1]])
        m["goal_dist_start"], m["goal_dist_end"] = d0, d1
        m["goal_progress"] = d0 - d1
        m["goal_directness"] = (d0 - d1) / m["path_length"] if m["path_length"] > 1e-9 else nan
        bearing = np.arctan2(target[:, 1] - xy[:, 1], target[:, 0] - xy[:, 0])
        far = remaining > 0.3  # the bearing is meaningless at the goal
        al = mov & far
        m["goal_alignment"] = float(np.cos(_wrap(yaw - bearing))[al].mean()) if al.any() else nan
    else:
        for k in ("goal_dist_start", "goal_dist_end", "goal_progress", "goal_directness", "goal_alignment"):
            m[k] = nan
    return m


def robot_labels(
    tracks: np.ndarray,
    valid: np.ndarray,
    robot_index: int,
    rate: float,
    goal: np.ndarray | None = None,
    params: RobotLabelParams | None = None,
    noise: float = 0.0,
    rng: np.random.Generator | None = None,
    people: np.ndarray | None = None,
) -> dict[str, int]:
    """Binary robot labels ``{competence, surprise, intention}`` (1 = "high") by documented rules.

    - competence = 1 when the nearest clearance to people is at least
      ``competence_min_clearance_m`` (no contact, no personal-space intrusion), the robot
      progresses (along its route to ``goal`` if given, else net displacement) at least
      ``competence_min_progress_speed`` per second of window or closes
      ``competence_reached_share`` of its route, and its efficiency (that progress over path
      length) is at least ``competence_min_efficiency``;
    - surprise = 1 when the smoothed acceleration exceeds ``surprise_max_accel``, the heading
      rate while moving exceeds ``surprise_max_yaw_rate``, or the robot stops and moves on at
      least ``surprise_min_stops`` times (jerky or hesitant motion);
    - intention = 1 when the robot travels at least ``intention_min_path_m`` and its directness
      (progress toward ``goal`` over path length; without a goal, net displacement over path
      length) is at least ``intention_min_directness`` and, with a goal, its heading points at
      the next vertex of its route (mean cosine >= ``intention_min_alignment``).

    ``goal``: ``[2]`` or the route ``[K, 2]`` (via points, then the goal).

    ``noise`` flips each label independently with that probability, drawn from ``rng`` (which is
    then required), to mimic the disagreement of subjective ratings.
    """
    p = params or _DEFAULT_ROBOT_PARAMS
    if not 0.0 <= noise <= 1.0:
        raise ValueError(f"noise: must be a probability in [0, 1], got {noise}")
    if noise > 0 and rng is None:
        raise ValueError("noise > 0 needs an explicit rng (np.random.default_rng(seed))")
    m = robot_metrics(tracks, valid, robot_index, rate, goal, p, people)
    dur = max(m["duration"], 1e-9)
    has_goal = goal is not None and math.isfinite(m["goal_progress"])
    progress = m["goal_progress"] if has_goal else m["net_displacement"]
    reached = has_goal and m["goal_dist_start"] > 1e-9 and (
        m["goal_progress"] >= p.competence_reached_share * m["goal_dist_start"]
    )
    clear = not (m["min_clearance"] < p.competence_min_clearance_m)  # nan (nobody seen) is clear
    efficient = (m["goal_directness"] if has_goal else m["path_efficiency"]) >= p.competence_min_efficiency
    competence = clear and efficient and (reached or progress / dur >= p.competence_min_progress_speed)
    surprise = (
        m["max_accel_smooth"] > p.surprise_max_accel
        or m["max_yaw_rate"] > p.surprise_max_yaw_rate
        or m["stops"] >= p.surprise_min_stops
    )
    moved = m["path_length"] >= p.intention_min_path_m
    if has_goal:
        directness = m["goal_directness"]
        aligned = m["goal_alignment"] >= p.intention_min_alignment
    else:
        directness, aligned = m["path_efficiency"], True
    intention = moved and directness >= p.intention_min_directness and aligned
    labels = {"competence": int(competence), "surprise": int(surprise), "intention": int(intention)}
    assert tuple(labels) == ROBOT_LABELS
    if noise > 0:
        flips = rng.random(len(ROBOT_LABELS)) < noise
        labels = {k: int(v ^ int(f)) for (k, v), f in zip(labels.items(), flips, strict=True)}
    return labels


__all__ = [
    "RULES",
    "LabelParams",
    "ActionEvidence",
    "explain_actions",
    "label_actions",
    "RobotLabelParams",
    "robot_metrics",
    "robot_labels",
]
