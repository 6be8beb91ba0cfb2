"""Built-in policies: a social-force walker, five robot-relative pedestrian modes, the robot's planner.

Everything is vectorised over agents (agent 0 is the robot). Each control step,
:meth:`CrowdBehaviour.act` maps the simulation state to one desired planar velocity per agent
(the environment's action). A pedestrian's *mode* is persistent for the episode and selects
one of five controllers, following SocialNav-SUB's definitions:

- ``not_consider`` -- "not taking the robot into consideration while navigating to the goal":
  the base walker with the robot removed from the neighbour set (contacts stay physical);
- ``avoid`` -- "moving away from the expected path of the robot": once the pedestrian is in the
  robot's look-ahead corridor it steps sideways, away from the robot's heading line, to a
  clearance, keeping its speed, and returns to its goal once the robot has passed;
- ``yield`` -- "reducing movement to let the robot pass": when the robot approaches within a
  trigger distance the pedestrian slows to a near stop until the robot has passed;
- ``follow`` -- "moving behind the robot": it tracks a point a gap behind the robot, matching
  the robot's velocity;
- ``overtake`` -- "temporarily altering path to get in front of the robot, often speeding up,
  then returning to the original direction": it speeds up on a passing lane beside the robot,
  cuts back to its original line once ahead, then walks on.

``engaged[i]`` records whether pedestrian ``i``'s mode showed: its controller was in charge for
at least ``min_expressed`` seconds (an overtaker: it was behind the robot and got ahead). A mode that never
engaged produced base-walker motion, which is what the generator's ``cause`` label then says
(``not_consider``). The robot's built-in policy is the same walker toward its goal with a clearance, plus
style: hesitation (short stops), jerkiness (correlated velocity noise) and, from a style profile
(``scenarios/robot_styles.py``), a weave around the goal bearing and one planned stop.

Random draws come only from the ``noise`` arrays the caller passes, one fixed-shape draw per
step whatever the modes, so a counterfactual that switches one mode keeps every other stream.
"""

from __future__ import annotations

import numbers
from dataclasses import fields
from types import SimpleNamespace

import numpy as np

from sim.context import BESIDE
from sim.geometry import StateGeometry, Walls, _c, state_geometry
from sim.params import BehaviourParams
from stars.vocab import ACTIONS

AVOID, FOLLOW, NOT_CONSIDER, OVERTAKE, YIELD = (ACTIONS.index(m) for m in
                                                ("avoid", "follow", "not_consider", "overtake", "yield"))
__all__ = ["BehaviourParams", "CrowdBehaviour"]
_LEFT = np.array([-1.0, 1.0])
"""``v[::-1] * _LEFT`` is ``v`` turned 90 degrees left (exactly: a swap and a sign)."""


_ZERO, _ONE, _TWO, _EPS = _c(0.0), _c(1.0), _c(2.0), _c(1e-9)


def _norm(v: np.ndarray) -> np.ndarray:
    """Length of ``v [..., 2]`` along the last axis."""
    return np.hypot(v[..., 0], v[..., 1])


def _unit(v: np.ndarray, eps: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    n = _norm(v)
    return v / np.maximum(n, eps)[..., None], n


def _clip_norm(v: np.ndarray, vmax: np.ndarray) -> np.ndarray:
    n = _norm(v)
    s = np.minimum(1.0, vmax / np.maximum(n, 1e-9))
    return v * s[..., None]


def _bdot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``[B]`` dot products of ``[B, 2]`` vectors, with BLAS's own arithmetic (``x @ y`` each)."""
    return (x[:, None, :] @ y[:, :, None])[:, 0, 0]


def _bmv(a: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``[B, N]`` products of ``[B, N, 2]`` matrices with ``[B, 2]`` vectors (``a @ x`` each)."""
    return (a @ x[:, :, None])[..., 0]


class CrowdBehaviour:
    """The built-in policies of ``B`` episodes of one shape (all agents, vectorised).

    Args:
        specs: :class:`scenarios.catalogue.EpisodeSpec` (or a list of them with the same number
            of agents and walls): modes, speeds, the robot's style.
        dt: control period in seconds.
        params: :class:`BehaviourParams`.

    Arrays are ``[B, N, ...]`` (episode, agent). Every operation is elementwise or a
    per-episode sum or product, so an episode's commands do not depend on the others in the
    batch (tests/test_sim_batch.py checks batched and single rollouts are equal bit for bit).
    """

    def __init__(self, specs, dt: float, params: BehaviourParams | None = None):
        specs = list(specs) if isinstance(specs, list | tuple) else [specs]
        p = self.p = params or BehaviourParams()
        self.dt = float(dt)
        self.modes = np.stack([np.asarray(s.modes, np.int64) for s in specs])
        b, n = self.b, self.n = self.modes.shape
        self.speed = np.stack([np.asarray(s.speed, float) for s in specs])
        self.max_speed = np.stack([np.asarray(s.max_speed, float) for s in specs])
        self.radius = np.stack([np.asarray(s.radius, float) for s in specs])
        self.walls = np.stack([np.asarray(s.walls, float).reshape(-1, 4) for s in specs])
        self.style = [dict(s.style) for s in specs]
        self.clearance = np.array([st.get("clearance", 0.5) for st in self.style], float)
        self.hesitation = np.array([st.get("hesitation", 0.0) for st in self.style], float)
        self.jerkiness = np.array([st.get("jerkiness", 0.0) for st in self.style], float)
        # robot style profiles (scenarios/robot_styles.py): a weave around the goal bearing and
        # one planned stop; absent keys leave the robot as the families built it
        self.weave = np.radians([st.get("weave", 0.0) for st in self.style])
        period = np.array([st.get("weave_period", 0.0) for st in self.style], float)
        self.weave_omega = np.where(self.weave > 0, 2 * np.pi / np.maximum(period, 1e-9), 0.0)
        self.weave_at = np.array([st.get("weave_at", 0.0) for st in self.style], float)
        self.pause = np.array([st.get("pause", 0.0) for st in self.style], float)
        self.pause_at = np.array([st.get("pause_at", 0.0) for st in self.style], float)
        self._weaving, self._pausing = self.weave > 0, self.pause > 0
        self._any_weave, self._any_pause = bool(self._weaving.any()), bool(self._pausing.any())
        self._all_on = False
        self.triggered = np.zeros((b, n), bool)  # avoid: the robot entered the trigger region
        self.acted = np.zeros((b, n))  # seconds the mode-specific controller was in charge
        self.side = np.zeros((b, n))  # avoid / overtake side (+1 left of the robot's heading)
        self.crossing = np.zeros((b, n), bool)  # avoid: the route crosses the robot's path
        self.lat_engage = np.zeros((b, n))  # avoid: lateral offset when the robot was noticed
        self.lat0 = np.full((b, n), np.nan)  # lateral offset at the first step (overtake return line)
        self._lat0_missing = True
        self.phase = np.zeros((b, n), np.int64)  # overtake: 0 passing, 1 cutting back, 2 done
        self.was_behind = np.zeros((b, n), bool)
        self.passed = np.zeros((b, n), bool)
        self.yield_time = np.zeros((b, n))
        self.yield_done = np.zeros((b, n), bool)
        self.hesitate_left = np.zeros(b)
        self.t = 0.0  # seconds since the episode began
        self.robot_dir = None
        self.jerk = np.zeros((b, n, 2))
        # per-episode constants (modes, radii and speeds do not change within an episode)
        m = self.modes
        is_ped = np.arange(n)[None, :] > 0
        self._mode = {k: is_ped & (m == k) for k in (AVOID, FOLLOW, OVERTAKE, YIELD)}
        self._has = {k: bool(v.any()) for k, v in self._mode.items()}
        # not_consider ignores the robot; follow and overtake handle it with their own controllers
        self._ignore = is_ped & ((m == NOT_CONSIDER) | (m == FOLLOW) | (m == OVERTAKE))
        gain = np.where(m == AVOID, p.robot_repulsion_avoid, 1.0)
        gain[:, 0] = 1.0
        self._gain = gain
        self._walls = Walls(self.walls)
        self._r_row, self._r_col = self.radius[:, None, :], self.radius[:, :, None]
        # [b, j, i]: may i be pushed by j (not itself; not the robot when i ignores it)
        pair_ok_t = np.broadcast_to(~np.eye(n, dtype=bool), (b, n, n)).copy()
        pair_ok_t[:, 0, :] &= ~self._ignore
        self._pair_ok_t = pair_ok_t
        self._a_dir = min(1.0, self.dt / p.robot_heading_tau)
        self._tan_turn = np.tan(p.robot_max_turn)
        # the float parameters as 0-d arrays (:func:`_c`) for the per-step arithmetic, and a few
        # expressions of them, evaluated as the code did (1 - a, -range: exact sign moves)
        # (a whole number or a NumPy float given for a float field counts too: the bool
        # avoid_pass_behind is the one non-numeric field)
        q = self._q = SimpleNamespace(**{f.name: _c(float(getattr(p, f.name))) for f in fields(p)
                                         if isinstance(getattr(p, f.name), numbers.Real)
                                         and not isinstance(getattr(p, f.name), bool | np.bool_)})
        q.one_minus_aniso = _c(1 - p.anisotropy)
        q.neg_agent_range, q.neg_robot_range, q.neg_wall_range = (
            _c(-p.agent_range), _c(-p.robot_range), _c(-p.wall_range))
        q.a_dir, q.one_minus_a_dir = _c(self._a_dir), _c(1 - self._a_dir)
        q.tan_turn, q.dt = _c(self._tan_turn), _c(self.dt)
        q.moving_robot, q.moving_agent, q.wall_reach, q.robot_reach = _c(0.15), _c(0.2), _c(1.5), _c(4.0)
        q.in_path_back, q.avoid_back = _c(-0.5), _c(-1.0)
        self._jerk_gain = np.sqrt(1 - p.jerk_memory**2)
        self._ped_jerk = self._jerk_gain * p.ped_noise
        q.ped_jerk = _c(self._ped_jerk)
        self._robot_jerk = (self._jerk_gain * self.jerkiness * self.speed[:, 0])[:, None]
        self._hesitate_p = self.hesitation * self.dt  # a hesitation's start chance per step
        self._any_hesitation = bool((self._hesitate_p > 0).any())
        self._hesitating = False  # some hesitate_left may be > 0
        self._any_triggered = False  # some avoid pedestrian's triggered is set
        # views of per-episode constants the robot's planner reads every step
        self._speed0, self._r0, self._r1 = self.speed[:, :1], self.radius[:, :1], self.radius[:, 1:]
        self._clear_col = self.clearance[:, None]
        r0 = self.radius[:, :1]
        self._follow_gap = p.follow_gap + self.radius + r0
        self._over_ahead = p.overtake_ahead + self.radius + r0
        self._over_lane = p.overtake_lane + self.radius + r0
        self._avoid_behind = p.avoid_behind + self.radius + r0
        # context (docs/simulator.md, "Context families"): leaders, links, pauses, yield targets
        ctx = [s.context() for s in specs]
        self.leader = np.stack([c["leader"] for c in ctx])
        self.link = np.stack([c["link"] for c in ctx])
        self.yield_target = np.stack([c["yield_target"] for c in ctx])
        self.ped_pause_at = np.stack([c["pause"][:, 0] for c in ctx])
        self.ped_pause_len = np.stack([c["pause"][:, 1] for c in ctx])
        # pedestrians the robot's planner does not see (unseen_by_robot): [b, n - 1]
        self._unseen = np.stack([c["unseen"][1:] for c in ctx])
        self._has_unseen = bool(self._unseen.any())
        lane = np.stack([c["lane"] for c in ctx])  # overtake_lane: a family's own passing lane
        self._over_lane = np.where(np.isnan(lane), self._over_lane, lane)
        scale = np.stack([c["noise"] for c in ctx])[:, 1:]  # noise: a group's own velocity noise
        if (scale != 1.0).any():  # the step reads q.ped_jerk: per pedestrian now, [b, n - 1, 1]
            self._ped_jerk = q.ped_jerk = (self._ped_jerk * scale)[..., None]
        self.ped_pause_left = np.zeros((b, n))
        self.ped_paused = np.zeros((b, n), bool)  # the pause began
        self.offset = None  # beside links: the offset from the leader, fixed at the first step
        self._has_link = bool((self.link > 0).any())
        # only a not_consider pedestrian who walks by itself pauses (the sampler gives pauses to
        # no one else; a hand-made episode might)
        self._pausable = np.isfinite(self.ped_pause_at) & (self.modes == NOT_CONSIDER) & (self.leader < 0)
        self._has_pause = bool(self._pausable.any())
        self._has_ped_yield = bool((self.yield_target > 0).any())
        self._lead = np.maximum(self.leader, 0)
        self._rows = np.arange(b)[:, None]
        self.goals = np.stack([np.asarray(s.goal, float) for s in specs]) if self._has_ped_yield else None

    @property
    def engaged(self) -> np.ndarray:
        """``[B, N]`` did the pedestrian's mode show: its controller was in charge for at least
        ``min_expressed`` seconds (an overtaker: it was behind the robot and got ahead)."""
        out = self.acted >= self.p.min_expressed - 1e-9
        return np.where(self.modes == OVERTAKE, self.passed, out) & (np.arange(self.n)[None, :] > 0)

    # -- the base walker -------------------------------------------------------------------
    def geometry(self, pos: np.ndarray) -> StateGeometry:
        """The pair and wall geometry of ``pos [B, N, 2]`` (:func:`sim.geometry.state_geometry`)."""
        return state_geometry(pos, self._walls, self.p.agent_cutoff)

    def walker(self, pos, vel, target, active, ignore_robot: np.ndarray | None = None,
               robot_gain: np.ndarray | None = None, final: np.ndarray | None = None,
               geom: StateGeometry | None = None) -> np.ndarray:
        """Social-force velocity command ``[B, N, 2]`` toward ``target`` avoiding agents and walls.

        ``ignore_robot [B, N]``: agents whose neighbour set excludes the robot (default: the
        modes'); ``robot_gain [B, N]`` scales the robot's repulsion per agent; ``final
        [B, N]``: the target is the goal (slow down on arrival), not a via point; ``geom``:
        the state's geometry (:meth:`geometry`), formed here if not given.
        """
        if geom is None:
            geom = self.geometry(pos)
        self._all_on = bool(active.all())
        return self._walker(pos, vel, target, active, ignore_robot, robot_gain, final, geom)[0]

    def _walker(self, pos, vel, target, active, ignore_robot, robot_gain, final, geom):
        """``(v, v0, f_wall, (e, dist, slow))``: the command, its goal term, its wall term and
        the goal direction, distance and arrival slow-down it was built from."""
        q = self._q
        tg = target - pos
        dist = _norm(tg)
        e = tg / np.maximum(dist, _EPS)[..., None]
        slow = dist / q.arrive
        np.minimum(slow, _ONE, out=slow)
        if final is not None:  # None: every agent is on its last leg
            slow = np.where(final, slow, _ONE)
        v0 = e * (self.speed * slow)[..., None]
        sp = _norm(vel)
        moving = sp > q.moving_agent
        heading = vel / np.maximum(sp, _EPS)[..., None]
        if np.count_nonzero(moving) != moving.size:  # standing agents: their goal direction
            heading = np.where(moving[..., None], heading, e)
        pairs = geom.pairs
        if ignore_robot is None:
            pair_ok_t, ignore_robot = self._pair_ok_t, self._ignore
        else:
            pair_ok_t = np.broadcast_to(~np.eye(self.n, dtype=bool), (self.b, self.n, self.n)).copy()
            pair_ok_t[:, 0, :] &= ~ignore_robot
        if pairs.dense:
            f = self._social_dense(pairs, heading, active, pair_ok_t, robot_gain)
        else:
            f = self._social_sparse(pairs, heading, active, ignore_robot, robot_gain)
        f_wall = None
        if geom.wn is not None:
            wn = geom.wn
            wm = wn - self._r_row  # in place below: wall_strength * exp(-max(., 0) / range)
            np.maximum(wm, _ZERO, out=wm)
            wm /= q.neg_wall_range
            np.exp(wm, out=wm)
            wm *= q.wall_strength
            wm *= wn < q.wall_reach
            inv = np.maximum(wn, _EPS)
            f_wall = np.empty((self.b, self.n, 2))
            fx = wm * geom.wx
            fx /= inv
            np.add.reduce(fx, 1, out=f_wall[..., 0])  # wall rows in order
            np.multiply(wm, geom.wy, out=fx)
            fx /= inv
            np.add.reduce(fx, 1, out=f_wall[..., 1])
            f += f_wall
        return v0 + f, v0, f_wall, (e, dist, slow)

    def _social_dense(self, pairs, heading, active, pair_ok_t, robot_gain):
        """Agent repulsion over all pairs, laid out ``[b, j, i]`` (neighbour rows, agent columns)."""
        q = self._q
        nd = pairs.nd
        mask = nd < q.agent_cutoff
        mask &= pair_ok_t
        if not self._all_on:
            mask &= active[:, :, None] & active[:, None, :]
        inv = np.maximum(nd, _EPS)
        n0, n1 = pairs.ox / inv, pairs.oy / inv
        # in place, the same operations in the same order (a sign moved onto a divisor or
        # into a subtraction is exact): strength * exp(-max(gap, 0) / range)
        mag = nd - self._r_row
        mag -= self._r_col
        np.maximum(mag, _ZERO, out=mag)
        mag /= q.neg_agent_range
        np.exp(mag, out=mag)
        mag *= q.agent_strength
        h0, h1 = heading[:, None, :, 0], heading[:, None, :, 1]
        cos_phi = n0 * h0
        cos_phi += n1 * h1
        np.negative(cos_phi, out=cos_phi)
        w = _ONE + cos_phi  # anisotropy + (1 - anisotropy) * (1 + cos_phi) / 2
        w *= q.one_minus_aniso
        w /= _TWO
        w += q.anisotropy
        if robot_gain is not None:
            mag[:, 0, :] *= robot_gain
        mag *= w
        mag = np.where(mask, mag, _ZERO)
        f = np.empty((self.b, self.n, 2))
        n0 *= mag
        np.add.reduce(n0, 1, out=f[..., 0])  # neighbour rows in order
        n1 *= mag
        np.add.reduce(n1, 1, out=f[..., 1])
        # this sum runs along contiguous [i, j] rows: numpy's pairwise sum, as it always did
        np.maximum(cos_phi, _ZERO, out=cos_phi)
        side = np.add.reduce(np.multiply(mag.transpose(0, 2, 1), cos_phi.transpose(0, 2, 1), order="C"), -1)
        side *= q.pass_right
        f[..., 0] += side * heading[..., 1]
        f[..., 1] -= side * heading[..., 0]
        return f

    def _social_sparse(self, pairs, heading, active, ignore_robot, robot_gain):
        """The same forces over the close pairs only (one episode; pairs sorted by ``(i, j)``)."""
        p = self.p
        n = self.n
        act, hd, rad = active[0], heading[0], self.radius[0]
        i, j = pairs.i, pairs.j
        keep = pairs.nd < p.agent_cutoff
        if not self._all_on:
            keep &= act[i]
            keep &= act[j]
        to_robot = np.flatnonzero(j == 0)  # at most one pair per agent: the robot's few rows
        keep[to_robot] &= ~ignore_robot[0][i[to_robot]]
        if not keep.all():
            i, j, d, nd = i[keep], j[keep], pairs.d[keep], pairs.nd[keep]
            to_robot = np.flatnonzero(j == 0)
        else:
            d, nd = pairs.d, pairs.nd
        inv = np.maximum(nd, 1e-9)
        n0, n1 = d[:, 0] / inv, d[:, 1] / inv
        gap = nd - rad[i] - rad[j]
        mag = p.agent_strength * np.exp(-np.maximum(gap, 0.0) / p.agent_range)
        hi = hd[i]
        cos_phi = -(n0 * hi[:, 0] + n1 * hi[:, 1])
        w = p.anisotropy + (1 - p.anisotropy) * (1 + cos_phi) / 2
        if robot_gain is not None:
            mag[to_robot] *= robot_gain[0][i[to_robot]]
        mag *= w
        f = np.empty((1, n, 2))
        f[0, :, 0] = np.bincount(i, mag * n0, minlength=n)  # each agent's pairs in order
        f[0, :, 1] = np.bincount(i, mag * n1, minlength=n)
        side = p.pass_right * np.bincount(i, mag * np.maximum(cos_phi, 0), minlength=n)
        f[0, :, 0] += side * hd[:, 1]
        f[0, :, 1] += side * -hd[:, 0]
        return f

    # -- the policy --------------------------------------------------------------------------
    def act(self, pos, vel, heading, target, active, noise: np.ndarray, uniform: np.ndarray,
            final: np.ndarray | None = None, geom: StateGeometry | None = None) -> np.ndarray:
        """Desired velocities ``[B, N, 2]`` of every agent.

        Args:
            pos, vel: ``[B, N, 2]``; heading ``[B, N]``; target ``[B, N, 2]`` (current
            waypoint); active ``[B, N]`` bool; noise ``[B, N, 2]`` standard normal; uniform
            ``[B, N]`` in [0, 1); final ``[B, N]`` bool: the target is the goal, not a via
            point; geom: the state's pair and wall geometry (:meth:`geometry`), if the caller
            has it.

        Each mode's controller runs only when some pedestrian has that mode (the others'
        commands and state are untouched by it either way).
        """
        q = self._q
        self._all_on = np.count_nonzero(active) == active.size  # most steps: every agent is in the scene
        rp, rv = pos[:, 0], vel[:, 0]
        r_speed = np.sqrt(_bdot(rv, rv))
        # pedestrians read the robot's heading as a smoothed direction of travel, so a brief
        # swerve does not redefine "behind" and "ahead"
        moving = r_speed > q.moving_robot
        if np.count_nonzero(moving) == moving.size:
            now = rv / r_speed[:, None]
        else:  # a standing robot: its heading; the division only where it moves
            now = np.empty_like(rv)
            np.cos(heading[:, 0], out=now[:, 0])
            np.sin(heading[:, 0], out=now[:, 1])
            np.divide(rv, r_speed[:, None], out=now, where=moving[:, None])
        if self.robot_dir is None:
            self.robot_dir = now
        else:
            d = q.one_minus_a_dir * self.robot_dir  # (1 - a) * robot_dir + a * now
            d += q.a_dir * now
            self.robot_dir = d / np.maximum(np.sqrt(_bdot(d, d)), _EPS)[:, None]
        rh = self.robot_dir
        rn = rh[:, ::-1] * _LEFT  # (-y, x): the left normal
        rel = pos - rp[:, None, :]
        along = _bmv(rel, rh)
        lat = _bmv(rel, rn)
        if geom is None:
            geom = self.geometry(pos)
        pairs = geom.pairs
        dist = pairs.nd[:, 0, :] if pairs.dense else _norm(rel)
        if self._lat0_missing:
            self.lat0 = np.where(np.isnan(self.lat0), lat, self.lat0)
            self._lat0_missing = bool(np.isnan(self.lat0).any())
        robot_on = active[:, :1]
        # the agents in the scene with the robot (all of them on most steps)
        on_r = active if self._all_on else active & robot_on

        v, v0, f_wall, goal = self._walker(pos, vel, target, active, None, self._gain, final, geom)
        v_link_social = v - v0 if self._has_link else None  # linked pedestrians' social terms
        v[:, 0] = self._robot(pos, vel, active, noise, uniform, goal, f_wall,
                              pairs.nd[:, 0, 1:] if pairs.dense else None)
        if self._has[AVOID]:
            v = self._avoid(v, pos, target, on_r, rp, rh, rn, along, lat, dist)
        if self._has[YIELD]:
            if self._has_ped_yield:  # some give way to a pedestrian: its position and heading
                along_y, dist_y, on_y = self._yield_geometry(pos, vel, active, along, dist, robot_on)
                v = self._yield(v, active & on_y, along_y, dist_y)
            else:
                v = self._yield(v, on_r, along, dist)
        if self._has[FOLLOW] or self._has[OVERTAKE]:
            # the social terms from other pedestrians and walls (the walker minus its goal term)
            v_social = v - v0
            if self._has[FOLLOW]:
                v = self._follow(v, v_social, pos, on_r, rp, rv, rh, dist)
            if self._has[OVERTAKE]:
                v = self._overtake(v, v_social, on_r, rh, rn, r_speed, along, lat)

        if self._has_pause:
            v = self._pause(v, active, dist, along)
        if self._has_link:
            v = self._links(v, v_link_social, pos, vel, active)

        self.t += self.dt
        # pedestrians' own small correlated noise
        jerk = self.jerk[:, 1:]  # in place: jerk_memory * jerk + ped_jerk * noise
        jerk *= q.jerk_memory
        jerk += q.ped_jerk * noise[:, 1:]
        v[:, 1:] += jerk
        s = _norm(v)  # _clip_norm(v, max_speed), in place
        np.maximum(s, _EPS, out=s)
        np.divide(self.max_speed, s, out=s)
        v *= np.minimum(s, _ONE, out=s)[..., None]
        return v if self._all_on else np.where(active[..., None], v, _ZERO)

    def _avoid(self, v, pos, target, active, rp, rh, rn, along, lat, dist):
        """avoid: step out of the robot's look-ahead corridor."""
        p, q = self.p, self._q
        sel = self._mode[AVOID] & active
        near = dist < q.avoid_trigger
        if not np.count_nonzero(sel & (near | self.triggered) if self._any_triggered else sel & near):
            return v  # no one can trigger now, no one has: nothing below would change
        in_path = along > q.in_path_back
        in_path &= along < q.avoid_lookahead
        in_path &= np.abs(lat) < q.avoid_corridor
        trig = sel & in_path
        trig &= near
        if self.t < p.reaction_time:
            trig[:] = False
        if not self._any_triggered:
            if not np.count_nonzero(trig):
                return v  # no one triggers now, no one has: below, nothing changes (acted += 0)
            self._any_triggered = True
        new = trig & (self.side == _ZERO)
        any_new = bool(np.count_nonzero(new))
        if any_new:
            self.side = np.where(new, np.where(lat >= 0, 1.0, -1.0), self.side)
        self.triggered |= trig
        act_av = sel & self.triggered & (along > q.avoid_back)
        self.acted += act_av * q.dt
        any_act = bool(np.count_nonzero(act_av))
        if not (any_new or any_act):
            return v
        rn_, rh_ = rn[:, None, :], rh[:, None, :]
        # a pedestrian whose route crosses the robot's path passes behind the robot; others
        # step sideways out of the path
        e_goal, _ = _unit(target - pos)
        if any_new:
            crossing = (_bmv(e_goal, rn) * self.side < -p.avoid_cross_cos) & p.avoid_pass_behind
            self.crossing = np.where(new, crossing, self.crossing)
            self.lat_engage = np.where(new, lat, self.lat_engage)
        if not any_act:
            return v
        # step at least avoid_min_step further out than where the robot was first noticed
        clear = np.maximum(p.avoid_clearance, self.side * self.lat_engage + p.avoid_min_step)
        push = p.avoid_gain * np.maximum(clear - self.side * lat, 0.0)
        push = np.minimum(push, p.avoid_max_lateral)
        v_side = v + (self.side * push)[..., None] * rn_
        out = np.where((act_av & ~self.crossing)[..., None], v_side, v)
        behind_on = act_av & self.crossing & (along > -0.3)
        if not np.count_nonzero(behind_on):
            return out
        # a crosser does not cut in front of the robot to get behind it: it steps off the path
        # to its own side at its own speed, walks back along the path's edge and crosses
        # behind the robot once it has passed (a speed drop would read as yielding)
        lat_sp = np.minimum(np.maximum(push, p.avoid_cross_lateral * self.speed), self.speed)
        back = np.sqrt(np.maximum(self.speed**2 - lat_sp**2, 0.0))
        beside = np.abs(lat) > clear - 0.3  # on the path's edge already: head for behind the robot
        aim = rp[:, None, :] - self._avoid_behind[..., None] * rh_ + (self.side * clear)[..., None] * rn_
        v_edge = (self.side * lat_sp)[..., None] * rn_ - back[..., None] * rh_
        v_aim = _unit(aim - pos)[0] * self.speed[..., None]
        v_behind = np.where(beside[..., None], v_aim, v_edge) + (v - e_goal * self.speed[..., None])
        return np.where(behind_on[..., None], v_behind, out)

    def _yield_geometry(self, pos, vel, active, along, dist, robot_on):
        """``(along, dist, on)`` of each pedestrian toward whom it gives way: the robot's
        (given), or, where ``yield_target`` names a pedestrian ``j``, ``j``'s: along ``j``'s
        direction of travel (its goal direction while it stands), ``j`` in the scene."""
        j = np.maximum(self.yield_target, 0)
        pj, vj = pos[self._rows, j], vel[self._rows, j]
        d, sp = _unit(vj)
        d = np.where((sp > 0.15)[..., None], d, _unit(self.goals[self._rows, j] - pj)[0])
        rel = pos - pj
        along_j = (rel * d).sum(-1)
        dist_j = _norm(rel)
        ped = self.yield_target > 0
        return (np.where(ped, along_j, along), np.where(ped, dist_j, dist),
                np.where(ped, active[self._rows, j], robot_on))

    def _pause(self, v, active, dist, along):
        """A stop for a reason other than the robot: once, from ``pause_at`` on (postponed while
        the robot is within ``pause_clear`` and has not passed), for ``pause_len`` seconds."""
        p = self.p
        clear = (dist > p.pause_clear) | (along < -p.yield_release)
        start = self._pausable & ~self.ped_paused & active & (self.t >= self.ped_pause_at) & clear
        if np.count_nonzero(start):
            self.ped_paused |= start
            self.ped_pause_left = np.where(start, self.ped_pause_len, self.ped_pause_left)
        on = self.ped_pause_left > 0
        if not np.count_nonzero(on):
            return v
        self.ped_pause_left = np.where(on, self.ped_pause_left - self.dt, self.ped_pause_left)
        return np.where(on[..., None], v * p.yield_speed, v)

    def _links(self, v, v_social, pos, vel, active):
        """Linked pedestrians move with their leader: ``beside`` keeps the start offset (its
        length capped at ``link_max_offset``), ``behind`` a gap behind it; at the leader's velocity
        plus a pull to that place, plus their own social terms. A pedestrian whose leader is
        not in the scene walks on by itself."""
        p = self.p
        lead = self._lead
        lp, lv = pos[self._rows, lead], vel[self._rows, lead]
        on = (self.link > 0) & active & active[self._rows, lead]
        if self.offset is None:
            off = pos - lp
            n = _norm(off)
            self.offset = off * np.minimum(1.0, p.link_max_offset / np.maximum(n, 1e-9))[..., None]
        u = _unit(lp - pos)[0]
        gap = p.link_gap + self.radius + self.radius[self._rows, lead]
        behind = lp - gap[..., None] * u
        anchor = np.where((self.link == BESIDE)[..., None], lp + self.offset, behind)
        v_l = lv + p.link_gain * (anchor - pos) + v_social
        return np.where(on[..., None], v_l, v)

    def _yield(self, v, active, along, dist):
        """yield: slow to a near stop while the robot approaches and passes."""
        p = self.p
        sel = self._mode[YIELD] & active & ~self.yield_done
        if not np.count_nonzero(sel):
            return v
        trig = sel & (dist < p.yield_trigger) & (along > -p.yield_release) & (self.t >= p.reaction_time)
        holding = sel & (self.yield_time > 0) & (along > -p.yield_release)
        on = trig | holding
        self.yield_time = np.where(on, self.yield_time + self.dt, self.yield_time)
        done = sel & (self.yield_time > 0) & ((along <= -p.yield_release) | (self.yield_time > p.yield_timeout))
        self.yield_done |= done
        on &= ~done
        self.acted += on * self.dt
        return np.where(on[..., None], v * p.yield_speed, v)

    def _follow(self, v, v_social, pos, active, rp, rv, rh, dist):
        """follow: hold a point a gap behind the robot, at the robot's velocity."""
        p = self.p
        sel = self._mode[FOLLOW] & active
        self.acted += (sel & (dist < p.follow_engage)) * self.dt
        goal_pt = rp[:, None, :] - self._follow_gap[..., None] * rh[:, None, :]
        v_f = rv[:, None, :] + p.follow_gain * (goal_pt - pos)
        return np.where(sel[..., None], v_f + v_social, v)

    def _overtake(self, v, v_social, active, rh, rn, r_speed, along, lat):
        """overtake: passing lane beside the robot, faster, then back to the original line."""
        p = self.p
        sel = self._mode[OVERTAKE] & active
        new = sel & (self.side == 0)
        self.side = np.where(new, np.where(self.lat0 > 0.05, 1.0, np.where(self.lat0 < -0.05, -1.0, 1.0)), self.side)
        self.was_behind |= sel & (along < -0.5)
        self.passed |= sel & self.was_behind & (along > 0.5)
        ahead = self._over_ahead
        self.phase = np.where(sel & (self.phase == 0) & (along > ahead), 1, self.phase)
        self.phase = np.where(sel & (self.phase == 1) & (along > ahead + p.overtake_done), 2, self.phase)
        lane = self.side * self._over_lane
        lat_target = np.where(self.phase == 0, lane, self.lat0)
        fwd = np.maximum(self.speed, (r_speed + p.overtake_margin)[:, None])
        lat_v = np.minimum(np.maximum(p.overtake_lateral_gain * (lat_target - lat), -p.overtake_max_lateral),
                           p.overtake_max_lateral)
        v_o = fwd[..., None] * rh[:, None, :] + lat_v[..., None] * rn[:, None, :] + v_social
        return np.where((sel & (self.phase < 2))[..., None], v_o, v)

    def _robot(self, pos, vel, active, noise, uniform, goal, f_wall: np.ndarray | None = None,
               nd_now: np.ndarray | None = None) -> np.ndarray:
        """The robot's goal-seeking command ``[B, 2]`` with clearance, hesitation, jerkiness and,
        from a style profile, a weave (detour) and a planned stop.

        ``goal``: the walker's ``(e, dist, slow)`` (goal direction, distance, arrival slow-down;
        the robot's are its row 0); ``f_wall``: the walker's wall term ``[B, N, 2]`` (``None``
        without walls); ``nd_now [B, N - 1]``: the robot's current distances to the
        pedestrians, if the caller has them.
        """
        p = self.p
        e = goal[0][:, 0]
        if self._any_weave:
            # detour: from weave_at on, the planned heading swings +-weave around the goal
            # bearing (from 0, so it turns smoothly); the local planner below (avoidance,
            # heading limit) works around that planned heading
            since = self.t - self.weave_at
            phi = np.where(since >= 0, self.weave * np.sin(self.weave_omega * since), 0.0)
            e_w = np.cos(phi)[:, None] * e + np.sin(phi)[:, None] * (e[:, ::-1] * _LEFT)
            e = np.where(self._weaving[:, None], e_w, e)
        q = self._q
        v = e * self._speed0 * goal[2][:, :1]
        # anticipate: each pedestrian repels from where it is or from where it will be in
        # robot_horizon seconds, whichever is closer to the robot then
        ahead = vel * q.robot_horizon
        ahead += pos
        d_now = pos[:, :1] - pos[:, 1:]
        d_pred = ahead[:, :1] - ahead[:, 1:]
        if nd_now is None:
            nd_now = _norm(d_now)
        d = np.where((_norm(d_pred) < nd_now)[..., None], d_pred, d_now)
        nd = _norm(d)
        n_ij = d / np.maximum(nd, _EPS)[..., None]
        cos_phi = _bmv(n_ij, e)
        np.negative(cos_phi, out=cos_phi)
        w = _ONE + cos_phi  # anisotropy + (1 - anisotropy) * (1 + cos_phi) / 2
        w *= q.one_minus_aniso
        w /= _TWO
        w += q.anisotropy
        # in place, the same operations in the same order (a sign moved onto a divisor is
        # exact): strength * exp(-max(gap, 0) / range) * w
        mag = nd - self._r1
        mag -= self._r0
        mag -= self._clear_col
        np.maximum(mag, _ZERO, out=mag)
        mag /= q.neg_robot_range
        np.exp(mag, out=mag)
        mag *= q.robot_strength
        mag *= w
        if not self._all_on:
            mag *= active[:, 1:]
        mag *= nd < q.robot_reach
        if self._has_unseen:
            mag *= ~self._unseen
        v += np.add.reduce(mag[..., None] * n_ij, 1)
        left = e[:, ::-1] * _LEFT
        np.maximum(cos_phi, _ZERO, out=cos_phi)
        cos_phi *= mag
        # x * -left added is x * left subtracted (exactly): a push to the right
        v -= (q.pass_right * np.add.reduce(cos_phi, -1))[:, None] * left
        if f_wall is not None:  # the walker's wall term: its row 0 is the robot's
            v += f_wall[:, 0]
        # the robot slows or side-steps but never backs away from its goal, and never steers
        # more than robot_max_turn off the goal bearing (a planner's heading limit)
        fwd = _bdot(v, e)
        side = _bdot(v, left)
        ahead_fwd = np.maximum(fwd, _ZERO)
        lim = q.tan_turn * ahead_fwd
        side = np.minimum(np.maximum(side, -lim), lim)
        v = ahead_fwd[:, None] * e + side[:, None] * left
        jerk = self.jerk[:, 0]  # in place: jerk_memory * jerk + robot_jerk * noise
        jerk *= q.jerk_memory
        jerk += self._robot_jerk * noise[:, 0]
        v += jerk
        # hesitation: a short stop now and then (no one stopped: nothing to count down; no
        # hesitation chance: uniform < 0 never starts one)
        start = None
        if self._hesitating:
            stopped = self.hesitate_left > 0
            if np.count_nonzero(stopped):
                self.hesitate_left = np.where(stopped, self.hesitate_left - self.dt, self.hesitate_left)
                v = np.where(stopped[:, None], v * 0.0, v)
                start = ~stopped & (uniform[:, 0] < self._hesitate_p)
            else:
                self._hesitating = False
        if start is None and self._any_hesitation:
            start = uniform[:, 0] < self._hesitate_p
        if start is not None and np.count_nonzero(start):
            self.hesitate_left = np.where(start, p.hesitation_time, self.hesitate_left)
            self._hesitating = True
        if self._any_pause:  # the planned stop: stand still, then move on
            paused = self._pausing & (self.t >= self.pause_at - 1e-9) & (self.t < self.pause_at + self.pause - 1e-9)
            v = np.where(paused[:, None], 0.0, v)
        return v
