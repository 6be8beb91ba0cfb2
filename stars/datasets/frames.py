"""Recordings made in a moving robot's frame, moved to one world frame on import.

Many robot datasets record people as detections relative to the robot (x ahead, y to its
left, metres; heading relative to the robot's) plus the robot's odometry (its pose in a fixed
odometry frame). :func:`robot_to_world` takes such a table, where the robot-type agent's rows
are its odometry poses and every other row is relative to the robot at that row's time, and
returns the same table in the odometry (world) frame::

    p_world = p_robot(t) + R(theta_robot(t)) p_rel,   heading_world = heading_rel + theta_robot(t)

The robot's pose at a detection's time is interpolated between its odometry rows by the one
resampler (:func:`stars.graph.interpolate`: linear position, shortest-arc heading, never
across a gap longer than the gap tolerance); a detection without a pose is an error naming
its line.
"""

from __future__ import annotations

import numpy as np

from stars.datasets.table import EPS_GRID, EPS_T, Observations
from stars.errors import UserError


def robot_to_world(table: Observations, max_gap: float | None = None) -> Observations:
    """``table`` with every non-robot row moved from the robot's frame to the world frame.

    Each recording needs exactly one robot-type agent with a heading on every row.
    ``max_gap``: longest odometry interval interpolated across (``None``: 1.5 times the
    recording's median odometry interval).
    """
    from stars.graph import interpolate, wrap_angle

    is_robot = table.tau == table.robot_code
    for r, rec in enumerate(table.recordings):
        ids = np.unique(table.agent[is_robot & (table.recording == r)])
        if ids.size != 1:
            raise UserError(f"{rec.source}: group {rec.group!r}: --frame robot needs exactly one robot-type agent "
                            f"(its odometry) per group, found {ids.size}" + (f" ({', '.join(ids)})" if ids.size else ""))
    bad = np.flatnonzero(is_robot & ~np.isfinite(table.heading))
    if bad.size:
        raise UserError(f"{table.where(bad[0])}: --frame robot: the robot's rows are its odometry and need a heading")
    odo = np.flatnonzero(is_robot)
    odo = odo[np.lexsort((table.time[odo], table.recording[odo]))]
    t, seg = table.time[odo], table.recording[odo]
    dup = np.flatnonzero((seg[1:] == seg[:-1]) & (np.diff(t) <= EPS_T))
    if dup.size:
        raise UserError(f"{table.where(odo[dup[0] + 1])}: robot {str(table.agent[odo[dup[0] + 1]])!r} has two "
                        f"observations at time {t[dup[0] + 1]:g}")
    if max_gap is None:
        bounds = np.searchsorted(seg, np.arange(len(table.recordings) + 1))
        gaps = np.diff(t)
        med = np.array([np.median(gaps[a:b - 1]) if b - a > 1 else 0.0 for a, b in zip(bounds[:-1], bounds[1:], strict=True)])
        gap_q = 1.5 * med[table.recording[~is_robot]]
    else:
        gap_q = float(max_gap)
    det = np.flatnonzero(~is_robot)
    pose, ok, _ = interpolate(t, np.stack([table.x[odo], table.y[odo], table.heading[odo]], 1), table.time[det],
                              segment=seg, q_segment=table.recording[det], max_gap=gap_q, angles=(2,), eps=EPS_GRID)
    if not ok.all():
        k = det[np.flatnonzero(~ok)[0]]
        rec = table.recordings[int(table.recording[k])]
        span = t[seg == table.recording[k]]
        raise UserError(f"{table.where(k)}: --frame robot: no robot pose at time {table.time[k]:g} (the odometry of "
                        f"group {rec.group!r} covers {span.min():g} .. {span.max():g} s and is not bridged across "
                        f"gaps over the gap tolerance)")
    c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    x, y, h = table.x.copy(), table.y.copy(), table.heading.copy()
    rx, ry = table.x[det], table.y[det]
    x[det] = pose[:, 0] + c * rx - s * ry
    y[det] = pose[:, 1] + s * rx + c * ry
    h[det] = np.where(np.isfinite(h[det]), wrap_angle(h[det] + pose[:, 2]), np.nan)
    return table.replace(x=x, y=y, heading=h)
