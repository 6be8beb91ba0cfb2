"""Egocentric observations of every agent of a :class:`sim.world.World`'s ``B`` episodes,
formed at once from the state's shared geometry (:mod:`sim.geometry`).

One agent's observation (float32, its body frame, x along its heading)::

    [goal dx, goal dy, own vx, own vy, preferred speed, radius,          6
     k nearest agents x (dx, dy, dvx, dvy, is_robot, present),           6k
     m nearest walls x (closest-point dx, dy, present)]                  3m

Neighbours are the ``k`` nearest other agents in the scene closer than :data:`OBS_RANGE`
(ties by index), walls the ``m`` nearest segments within it; empty slots are all zero. Values
are clipped to :func:`obs_bounds`. :class:`sim.env.CrowdEnv` (one episode) and
:class:`sim.vector.CrowdVectorEnv` (many) both observe through :class:`Observer`.
"""

from __future__ import annotations

import numpy as np

from sim.geometry import _c, k_nearest

OBS_RANGE = 10.0
"""Observed relative positions are clipped to +- this (m); farther agents are absent."""
_RANGE, _INF = _c(OBS_RANGE), _c(np.inf)  # 0-d arrays: cheaper operands than Python floats
VEL_BOUND = 5.0


def obs_dim(k: int, m: int) -> int:
    """Length of one observation with ``k`` neighbour and ``m`` wall slots."""
    return 6 + 6 * k + 3 * m


def obs_bounds(k: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    """``(low, high)`` float32 ``[obs_dim(k, m)]``: the observation space's bounds."""
    own_lo = [-OBS_RANGE, -OBS_RANGE, -VEL_BOUND, -VEL_BOUND, 0.0, 0.0]
    own_hi = [OBS_RANGE, OBS_RANGE, VEL_BOUND, VEL_BOUND, 3.0, 1.0]
    nb_lo = [-OBS_RANGE, -OBS_RANGE, -2 * VEL_BOUND, -2 * VEL_BOUND, 0.0, 0.0]
    nb_hi = [OBS_RANGE, OBS_RANGE, 2 * VEL_BOUND, 2 * VEL_BOUND, 1.0, 1.0]
    wl_lo, wl_hi = [-OBS_RANGE, -OBS_RANGE, 0.0], [OBS_RANGE, OBS_RANGE, 1.0]
    lo = np.array(own_lo + nb_lo * k + wl_lo * m, np.float32)
    hi = np.array(own_hi + nb_hi * k + wl_hi * m, np.float32)
    return lo, hi


class Observer:
    """The observations of one world's episodes (built with the world, called every step).

    Args:
        world: a :class:`sim.world.World` (``B`` episodes of ``N`` agents, ``W`` walls).
        k, m: neighbour and wall slots of an observation (fewer are filled when the scene
            has fewer other agents or walls).
    """

    def __init__(self, world, k: int = 6, m: int = 4):
        self.world = world
        b, n = world.b, world.n
        self.k, self.m = int(k), int(m)
        self.dim = obs_dim(self.k, self.m)
        lo, hi = obs_bounds(self.k, self.m)
        self._lo, self._hi = lo.astype(np.float64), hi.astype(np.float64)
        self._not_self = ~np.eye(n, dtype=bool)
        self._rows = np.arange(n)
        const = np.zeros((b, n, self.dim))
        const[..., 4] = np.stack([np.asarray(s.speed, float) for s in world.specs])
        const[..., 5] = world.radius
        kk = self._kk = min(self.k, n - 1)
        const[..., 11:6 + 6 * kk:6] = 1.0  # a neighbour slot's "present" (cleared when empty)
        mm = self._mm = min(self.m, world.walls.shape[1])
        const[..., 6 + 6 * self.k + 2:6 + 6 * self.k + 3 * mm:3] = 1.0  # a wall slot's
        self._const = const
        # flat offsets of each episode's rows: index e's agent j is row e * N + j of [B * N]
        self._agent_off = (np.arange(b) * n)[:, None, None] if b > 1 else None
        self._pair_off = (np.arange(b) * n * n)[:, None, None] + (self._rows * n)[:, None]
        self._wall_off = (np.arange(b) * world.walls.shape[1] * n)[:, None, None] + self._rows

    def __call__(self) -> np.ndarray:
        """``[B, N, dim]`` float32: every agent's observation of the world's current state."""
        world = self.world
        b, n = world.b, world.n
        kk, mm = self._kk, self._mm
        pos, vel = world.pos, world.vel
        geom = world.geometry()
        pairs = geom.pairs
        # every vector an agent sees, in the world frame: goal, own velocity, neighbours'
        # offsets and relative velocities, closest wall points; then one rotation into its frame
        vec = np.empty((b, n, 2 + 2 * kk + mm, 2))
        np.subtract(world.target, pos, out=vec[:, :, 0])
        vec[:, :, 1] = vel
        if kk > 0:
            if pairs.dense:
                nd = pairs.nd  # [B, N, N], symmetric: row = the observer, column = a candidate
                ok = nd < _RANGE
                ok &= self._not_self
                if not world._all_active:
                    ok &= world.active[:, None, :]
                idx = np.argsort(np.where(ok, nd, _INF), axis=2, kind="stable")[..., :kk]
                present = ok.reshape(-1).take(idx + self._pair_off)  # ok[e, i, idx[e, i, :]]
            else:  # one episode, sparse pairs
                idx, present = k_nearest(pos[0], world.active[0], kk, OBS_RANGE)
                idx, present = idx[None], present[None]
            # take: the neighbours' rows without fancy indexing's overhead
            flat = idx if self._agent_off is None else idx + self._agent_off
            np.subtract(pos.reshape(b * n, 2).take(flat, 0), pos[:, :, None, :], out=vec[:, :, 2:2 + kk])
            np.subtract(vel.reshape(b * n, 2).take(flat, 0), vel[:, :, None, :], out=vec[:, :, 2 + kk:2 + 2 * kk])
        if mm > 0:
            wn = geom.wn  # [B, W, N], C-contiguous like wx and wy
            widx = np.argsort(wn, axis=1, kind="stable")[:, :mm]  # [B, mm, N] nearest walls
            widx *= n  # flat indices into [B, W, N]: e * W * N + w * N + i
            widx += self._wall_off
            widx = widx.transpose(0, 2, 1)  # [B, N, mm]: takes then come out agent-major
            near = wn.reshape(-1).take(widx) < _RANGE
            # closest point minus agent
            np.negative(geom.wx.reshape(-1).take(widx), out=vec[:, :, 2 + 2 * kk:, 0])
            np.negative(geom.wy.reshape(-1).take(widx), out=vec[:, :, 2 + 2 * kk:, 1])
        heading = world.heading
        rot_t = np.empty((b, n, 2, 2))  # transposed rotation by -heading: v_body = v @ rot_t
        c, s = np.cos(heading, out=rot_t[..., 0, 0]), np.sin(heading, out=rot_t[..., 1, 0])
        rot_t[..., 1, 1] = c
        np.negative(s, out=rot_t[..., 0, 1])
        body = vec @ rot_t
        # written in place into a copy of the constant part (speed, radius, slot flags)
        out = self._const.copy()
        out[..., 0:4] = body[:, :, :2].reshape(b, n, 4)
        if kk > 0:
            block = out[..., 6:6 + 6 * kk].reshape(b, n, kk, 6)  # a view
            block[..., 0:2] = body[:, :, 2:2 + kk]
            block[..., 2:4] = body[:, :, 2 + kk:2 + 2 * kk]
            block[..., 4] = idx == 0
            block *= present[..., None]
        if mm > 0:
            off = 6 + 6 * self.k
            wb = out[..., off:off + 3 * mm].reshape(b, n, mm, 3)
            wb[..., 0:2] = body[:, :, 2 + 2 * kk:]
            wb *= near[..., None]
        np.minimum(np.maximum(out, self._lo, out=out), self._hi, out=out)
        return out.astype(np.float32)
