"""Observed-action labeller and robot labels on hand-built trajectories (no simulator)."""

from __future__ import annotations

import csv
import os
from pathlib import Path

import numpy as np
import pytest

from stars.errors import RecordError
from stars.labels import (
    LabelParams,
    RobotLabelParams,
    explain_actions,
    label_actions,
    robot_labels,
    robot_metrics,
)
from stars.vocab import ACTIONS, ROBOT_LABELS

A = {name: i for i, name in enumerate(ACTIONS)}
DURATION = 8.0  # s, the SEAN Together window


def _times(rate: float) -> np.ndarray:
    return np.arange(int(round(DURATION * rate))) / rate


def _track_from_velocity(p0, vel_fn, t: np.ndarray) -> np.ndarray:
    """Integrate a piecewise velocity (exactly, on a fine grid) into a [T, 3] track."""
    fine = np.linspace(0.0, t[-1], 4001)
    v = np.array([vel_fn(s) for s in fine])
    pos = np.concatenate([[np.zeros(2)], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(fine)[:, None], 0)])
    xy = np.stack([np.interp(t, fine, pos[:, c]) for c in range(2)], -1) + np.asarray(p0, float)
    vt = np.array([vel_fn(s) for s in t])
    heading = np.arctan2(vt[:, 1], vt[:, 0])
    # a standing agent keeps its last heading (what a recorded body yaw would show)
    moving = np.hypot(vt[:, 0], vt[:, 1]) > 1e-9
    last = np.maximum.accumulate(np.where(moving, np.arange(len(t)), -1))
    heading = np.where(last >= 0, heading[np.maximum(last, 0)], 0.0)
    return np.concatenate([xy, heading[:, None]], -1)


def _robot(t):
    return _track_from_velocity((-4.0, 0.0), lambda s: (1.0, 0.0), t)


def _scene(rate: float = 5.0, only: tuple[str, ...] | None = None):
    """Robot along +x at 1 m/s from (-4, 0) and one pedestrian per behaviour, or ``only`` those.

    Together the pedestrians come close to one another (which the rules take into account),
    so each behaviour's label is checked in a scene of its own; the full scene serves the
    invariance tests.
    """
    t = _times(rate)
    agents = {"robot": _robot(t)}
    # follow: 1.5 m straight behind, same heading and speed
    agents["follow"] = _track_from_velocity((-5.5, 0.0), lambda s: (1.0, 0.0), t)
    # overtake: 2 m behind, 0.8 m aside, ends 2 m ahead
    agents["overtake"] = _track_from_velocity((-6.0, 0.8), lambda s: (1.0 + 4.0 / t[-1], 0.0), t)
    # yield: walks toward the robot's path, stops 1.5 m short until the robot has passed
    agents["yield"] = _track_from_velocity(
        (0.0, -3.5), lambda s: (0.0, 1.2) if s < 2.0 / 1.2 or s > 5.5 else (0.0, 0.0), t
    )
    # avoid: walks toward the robot on its path, steps aside while it approaches, walks on
    agents["avoid"] = _track_from_velocity(
        (6.0, 0.0), lambda s: (-0.8, 0.8) if 3.0 <= s < 4.5 else (-1.0, 0.0), t
    )
    # avoid: standing in the path, steps sideways out of it, stands again
    agents["avoid_standing"] = _track_from_velocity(
        (3.0, 0.0), lambda s: (0.0, -0.8) if 2.5 <= s < 4.0 else (0.0, 0.0), t
    )
    # not_consider: crosses far ahead, unaffected
    agents["far_crosser"] = _track_from_velocity((12.0, -5.0), lambda s: (0.0, 1.2), t)
    # not_consider: crosses the robot's path ahead of it at constant velocity
    agents["near_crosser"] = _track_from_velocity((2.0, -3.5), lambda s: (0.0, 1.2), t)
    # not_consider: walks the other way in a parallel lane 3 m aside
    agents["parallel"] = _track_from_velocity((5.0, 3.0), lambda s: (-1.2, 0.0), t)
    names = list(agents) if only is None else ["robot", *only]
    tracks = np.stack([agents[k] for k in names])
    valid = np.ones(tracks.shape[:2], dtype=bool)
    return tracks, valid, names


EXPECTED = {
    "follow": "follow",
    "overtake": "overtake",
    "yield": "yield",
    "avoid": "avoid",
    "avoid_standing": "avoid",
    "far_crosser": "not_consider",
    "near_crosser": "not_consider",
    "parallel": "not_consider",
}


def _check_expected(labels, names):
    got = {n: (ACTIONS[labels[i]] if labels[i] >= 0 else -1) for i, n in enumerate(names)}
    want = {n: EXPECTED.get(n, -1) for n in names}
    assert got == want


@pytest.mark.parametrize("rate", [2.5, 5.0, 10.0])
@pytest.mark.parametrize("name", list(EXPECTED))
def test_hand_built_behaviour_gets_its_label_at_any_rate(name, rate):
    tracks, valid, names = _scene(rate, only=(name,))
    labels = label_actions(tracks, valid, robot_index=0, rate=rate)
    assert labels.dtype == np.int64 and labels.shape == (2,)
    assert labels[0] == -1  # the robot
    assert ACTIONS[labels[1]] == EXPECTED[name]


def test_pedestrians_far_apart_keep_their_labels_in_one_scene():
    sep = ("follow", "overtake", "yield", "far_crosser", "parallel")
    tracks, valid, names = _scene(only=sep)
    _check_expected(label_actions(tracks, valid, 0, 5.0), names)


def test_explain_matches_label_and_reports_evidence():
    tracks, valid, names = _scene()
    ev = explain_actions(tracks, valid, 0, 5.0)
    np.testing.assert_array_equal(ev.label, label_actions(tracks, valid, 0, 5.0))
    tracks, valid, names = _scene(only=("follow", "overtake", "yield", "near_crosser"))
    ev = explain_actions(tracks, valid, 0, 5.0)
    i = names.index
    # hand-computed evidence
    assert ev.min_dist_m[i("follow")] == pytest.approx(1.5, abs=1e-6)
    assert ev.follow_run_s[i("follow")] == pytest.approx(8.0)  # all 40 steps
    assert ev.follow_dist_std_m[i("follow")] == pytest.approx(0.0, abs=1e-6)
    assert ev.trajnet_leader_follower_s[i("follow")] == pytest.approx(8.0)
    assert ev.overtake_gain_m[i("overtake")] == pytest.approx(4.0, abs=1e-6)
    # the pass (from x = -0.5 to 0.5 m) integrated from the velocities: about 1 m
    assert ev.overtake_advance_m[i("overtake")] == pytest.approx(1.0, abs=0.3)
    assert ev.overtake_lateral_m[i("overtake")] == pytest.approx(0.8, abs=1e-6)
    assert ev.avoid_shift_m[i("near_crosser")] == pytest.approx(0.0, abs=1e-6)
    # the yielder stands for 5.5 - 1.67 = 3.8 s with the robot near and in front
    assert 2.5 <= ev.yield_slow_s[i("yield")] <= 4.0
    d = ev.as_dict()
    tracks, valid, names = _scene(only=("avoid",))
    ev = explain_actions(tracks, valid, 0, 5.0)
    # the avoider side-steps 0.8 m/s x 1.5 s = 1.2 m relative to its earlier velocity
    assert ev.avoid_shift_m[1] == pytest.approx(1.2, abs=0.25)
    # a head-on approach is TrajNet++'s collision-avoidance configuration
    assert ev.trajnet_collision_avoidance_s[1] > 0
    assert set(d) >= {"label", "fired_yield", "avoid_shift_m"}


def test_priority_order_decides_between_rules_that_both_fire():
    tracks, valid, names = _scene(only=("yield",))
    j = 1
    ev = explain_actions(tracks, valid, 0, 5.0)
    # stopping also bends the pedestrian's extrapolated path away from the robot's ray
    assert ev.fired["yield"][j] and ev.fired["avoid"][j]
    other = LabelParams(priority=("avoid", "overtake", "follow", "yield"))
    assert label_actions(tracks, valid, 0, 5.0, other)[j] == A["avoid"]
    with pytest.raises(ValueError, match="priority"):
        LabelParams(priority=("avoid", "follow"))


def test_labels_invariant_to_rigid_motion_of_the_scene():
    tracks, valid, names = _scene()
    base = label_actions(tracks, valid, 0, 5.0)
    rng = np.random.default_rng(0)
    for _ in range(5):
        phi = rng.uniform(-np.pi, np.pi)
        shift = rng.uniform(-50, 50, size=2)
        rot = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
        moved = tracks.copy()
        moved[..., :2] = tracks[..., :2] @ rot.T + shift
        moved[..., 2] = tracks[..., 2] + phi
        np.testing.assert_array_equal(label_actions(moved, valid, 0, 5.0), base)
    # a reflection swaps left and right, which no rule depends on
    mirrored = tracks.copy()
    mirrored[..., 1] *= -1
    mirrored[..., 2] *= -1
    np.testing.assert_array_equal(label_actions(mirrored, valid, 0, 5.0), base)


def test_labels_equivariant_to_permutation_of_agents():
    tracks, valid, names = _scene()
    base = label_actions(tracks, valid, 0, 5.0)
    rng = np.random.default_rng(1)
    for _ in range(5):
        perm = rng.permutation(len(names))
        robot = int(np.flatnonzero(perm == 0)[0])
        got = label_actions(tracks[perm], valid[perm], robot, 5.0)
        np.testing.assert_array_equal(got, base[perm])


def test_stopping_behind_another_pedestrian_is_not_yielding_to_the_robot():
    t = _times(5.0)
    tracks, valid, names = _scene(only=("yield",))
    assert label_actions(tracks, valid, 0, 5.0)[1] == A["yield"]
    # someone stands 0.6 m ahead of the yielder's stopping point: it stopped for that person
    blocker = _track_from_velocity((0.0, -0.9), lambda s: (0.0, 0.0), t)
    tracks = np.concatenate([tracks, blocker[None]])
    valid = np.ones(tracks.shape[:2], dtype=bool)
    assert label_actions(tracks, valid, 0, 5.0)[1] != A["yield"]


def test_a_robot_turning_toward_a_pedestrian_is_not_overtaken_by_it():
    t = _times(5.0)
    # walking side by side, the pedestrian slightly behind on the left; the robot then turns
    # 50 deg left, which puts the pedestrian "ahead" in its frame though nobody advanced
    turn = np.deg2rad(50.0)
    robot = _track_from_velocity(
        (-2.0, 0.0), lambda s: (0.8, 0.0) if s < 3.0 else (0.8 * np.cos(turn), 0.8 * np.sin(turn)), t
    )
    person = _track_from_velocity((-2.6, 1.5), lambda s: (0.8, 0.0), t)
    tracks = np.stack([robot, person])
    valid = np.ones(tracks.shape[:2], dtype=bool)
    ev = explain_actions(tracks, valid, 0, 5.0)
    assert ev.overtake_gain_m[1] > 1.0 and ev.overtake_heading_deg[1] < 60.0
    assert ev.overtake_advance_m[1] < 0.0
    assert ev.label[1] != A["overtake"]


def test_under_observed_pedestrians_get_no_label():
    tracks, valid, names = _scene(only=("follow", "overtake", "near_crosser"))
    valid = valid.copy()
    i = names.index("follow")
    valid[i, 5:] = False  # 1 s < min_valid_s
    j = names.index("overtake")
    valid[0, :] = True
    labels = label_actions(tracks, valid, 0, 5.0)
    assert labels[i] == -1 and labels[0] == -1 and labels[j] == A["overtake"]
    # a robot never observed leaves everyone unlabelled
    valid[0, :] = False
    assert (label_actions(tracks, valid, 0, 5.0) == -1).all()


def test_gaps_in_a_track_do_not_create_actions():
    tracks, valid, names = _scene(only=("near_crosser",))
    valid = valid.copy()
    i = names.index("near_crosser")
    valid[i, 10:14] = False
    tracks = np.where(valid[..., None], tracks, 0.0)  # invalid steps are zero in records
    labels = label_actions(tracks, valid, 0, 5.0)
    assert labels[i] == A["not_consider"]


def test_bad_inputs_raise_record_errors():
    tracks, valid, _ = _scene()
    with pytest.raises(RecordError, match="tracks"):
        label_actions(tracks[..., :2], valid, 0, 5.0)
    with pytest.raises(RecordError, match="valid"):
        label_actions(tracks, valid[:, :-1], 0, 5.0)
    with pytest.raises(RecordError, match="robot_index"):
        label_actions(tracks, valid, len(valid), 5.0)
    with pytest.raises(RecordError, match="rate"):
        label_actions(tracks, valid, 0, 0.0)
    bad = tracks.copy()
    bad[2, 3, 0] = np.nan
    with pytest.raises(RecordError, match=r"tracks\[2, 3\]"):
        label_actions(bad, valid, 0, 5.0)


# ----------------------------------------------------------------------------- robot


def _with_people(robot: np.ndarray, *people: np.ndarray):
    tracks = np.stack([robot, *people])
    return tracks, np.ones(tracks.shape[:2], dtype=bool)


def _standing(xy, t):
    return _track_from_velocity(xy, lambda s: (0.0, 0.0), t)


def _zigzag_with_stop(t):
    def vel(s):
        if 3.0 <= s < 4.0:
            return (0.0, 0.0)  # hesitation
        sign = 1.0 if int(s) % 2 == 0 else -1.0
        return (0.9 * np.cos(np.pi / 4), sign * 0.9 * np.sin(np.pi / 4))

    return _track_from_velocity((-4.0, 0.0), vel, t)


def test_robot_metrics_match_hand_computed_values():
    rate = 5.0
    t = _times(rate)
    # uniform acceleration a = 0.5 m/s^2: scalar step speeds grow by a*dt exactly
    robot = _track_from_velocity((0.0, 0.0), lambda s: (0.5 * s, 0.0), t)
    person = _standing((2.0, 0.6), t)
    tracks, valid = _with_people(robot, person)
    m = robot_metrics(tracks, valid, 0, rate)
    assert m["path_length"] == pytest.approx(0.25 * t[-1] ** 2, rel=1e-4)
    assert m["duration"] == pytest.approx(t[-1])
    assert m["avg_speed"] == pytest.approx(0.25 * t[-1], rel=1e-4)
    assert m["avg_accel"] == pytest.approx(0.5, rel=1e-3)
    assert m["avg_jerk"] == pytest.approx(0.0, abs=1e-2)
    x = 0.25 * t**2  # the robot passes x = 2 at t = 2.83 s, between two samples
    assert m["min_dist"] == pytest.approx(np.hypot(x - 2.0, 0.6).min(), abs=1e-6)
    assert m["min_clearance"] == pytest.approx(max(m["min_dist"] - 0.4, 0.0))
    # steps with centre distance < 0.4 + 0.5 m, counted by hand
    expected = 100.0 * np.mean(np.hypot(x - 2.0, 0.6) < 0.9)
    assert m["psc_violation_pct"] == pytest.approx(expected)
    assert m["ps_compliance"] == pytest.approx(1 - expected / 100)
    assert m["stops"] == 0


def test_straight_robot_to_goal_is_competent_intentional_not_surprising():
    t = _times(5.0)
    tracks, valid = _with_people(_robot(t), _standing((0.0, 2.0), t), _standing((2.0, -1.5), t))
    labels = robot_labels(tracks, valid, 0, 5.0, goal=np.array([6.0, 0.0]))
    assert tuple(labels) == ROBOT_LABELS
    assert labels == {"competence": 1, "surprise": 0, "intention": 1}
    assert robot_labels(tracks, valid, 0, 5.0, goal=None) == labels


def test_zigzag_with_stops_is_surprising_and_not_intentional():
    t = _times(5.0)
    tracks, valid = _with_people(_zigzag_with_stop(t), _standing((0.0, 4.0), t))
    m = robot_metrics(tracks, valid, 0, 5.0, goal=np.array([10.0, 0.0]))
    assert m["stops"] == 1
    assert m["max_yaw_rate"] > RobotLabelParams().surprise_max_yaw_rate
    assert m["goal_directness"] == pytest.approx(np.cos(np.pi / 4), abs=0.05)
    labels = robot_labels(tracks, valid, 0, 5.0, goal=np.array([10.0, 0.0]))
    assert labels["surprise"] == 1 and labels["intention"] == 0


def test_contact_with_a_person_is_not_competent():
    t = _times(5.0)
    tracks, valid = _with_people(_robot(t), _standing((0.0, 0.5), t))
    labels = robot_labels(tracks, valid, 0, 5.0, goal=np.array([6.0, 0.0]))
    assert labels["competence"] == 0 and labels["intention"] == 1
    # the same robot with the person 1.5 m away is competent
    tracks[1, :, 1] = 1.5
    assert robot_labels(tracks, valid, 0, 5.0, goal=np.array([6.0, 0.0]))["competence"] == 1


def test_label_noise_zero_is_deterministic_and_one_flips_all():
    t = _times(5.0)
    tracks, valid = _with_people(_robot(t), _standing((0.0, 2.0), t))
    goal = np.array([6.0, 0.0])
    clean = robot_labels(tracks, valid, 0, 5.0, goal)
    zero = robot_labels(tracks, valid, 0, 5.0, goal, noise=0.0, rng=np.random.default_rng(3))
    assert zero == clean
    flipped = robot_labels(tracks, valid, 0, 5.0, goal, noise=1.0, rng=np.random.default_rng(3))
    assert flipped == {k: 1 - v for k, v in clean.items()}
    # partial noise: same seed, same labels; flip rate near the probability over many draws
    a = robot_labels(tracks, valid, 0, 5.0, goal, noise=0.3, rng=np.random.default_rng(7))
    b = robot_labels(tracks, valid, 0, 5.0, goal, noise=0.3, rng=np.random.default_rng(7))
    assert a == b
    rng = np.random.default_rng(11)
    flips = [
        sum(v != clean[k] for k, v in robot_labels(tracks, valid, 0, 5.0, goal, noise=0.3, rng=rng).items())
        for _ in range(300)
    ]
    assert np.mean(flips) / 3 == pytest.approx(0.3, abs=0.05)
    with pytest.raises(ValueError, match="rng"):
        robot_labels(tracks, valid, 0, 5.0, goal, noise=0.5)
    with pytest.raises(ValueError, match="noise"):
        robot_labels(tracks, valid, 0, 5.0, goal, noise=1.5, rng=np.random.default_rng(0))


def test_a_route_with_a_via_point_counts_progress_along_the_route():
    t = _times(5.0)
    # L-shaped route: (-4, 0) -> via (0, 0) -> goal (0, 4) at 1 m/s, turning over 2 s (0.8 rad/s)
    def vel(s):
        a = np.clip((s - 3.0) / 2.0, 0.0, 1.0) * np.pi / 2
        return (np.cos(a), np.sin(a))

    robot = _track_from_velocity((-4.0, 0.0), vel, t)
    tracks, valid = _with_people(robot, _standing((3.0, 3.0), t))
    route = np.array([[0.0, 0.0], [0.0, 4.0]])
    m = robot_metrics(tracks, valid, 0, 5.0, goal=route)
    assert m["goal_dist_start"] == pytest.approx(8.0)
    assert m["goal_directness"] == pytest.approx(1.0, abs=0.1)
    assert m["goal_alignment"] > 0.9
    assert robot_labels(tracks, valid, 0, 5.0, goal=route) == {"competence": 1, "surprise": 0, "intention": 1}
    # judged against the final goal alone, the first leg looks like a detour
    direct = robot_metrics(tracks, valid, 0, 5.0, goal=route[-1])
    assert direct["goal_directness"] < 0.8
    with pytest.raises(RecordError, match="goal"):
        robot_metrics(tracks, valid, 0, 5.0, goal=np.zeros(3))


NAVWARESET = Path(os.environ.get("STARS_DATA_DIR", Path(__file__).resolve().parents[2] / "shared" / "data"))
NAVWARESET = NAVWARESET / "real" / "navwareset"


def _navwareset_track(path: Path):
    """Robot and people of one NavWareSet track file (either CSV layout), raw 10 Hz."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    t = np.array([float(r["timestamp"]) for r in rows]) * 1e-9
    robot = np.array([[float(r["robot_x"]), float(r["robot_y"]), float(r["robot_yaw_rad"])] for r in rows])
    cols = [("x", "y")] if "column" in rows[0] else [(f"x{k}", f"y{k}") for k in range(1, 6) if f"x{k}" in rows[0]]
    people = [np.array([[float(r[a] or "nan"), float(r[b] or "nan")] for r in rows]) for a, b in cols]
    tracks = np.zeros((1 + len(people), len(t), 3))
    tracks[0] = robot
    valid = np.ones(tracks.shape[:2], dtype=bool)
    for j, xy in enumerate(people, start=1):
        valid[j] = np.isfinite(xy).all(axis=1)
        tracks[j, :, :2] = np.nan_to_num(xy)
    return t, tracks, valid


@pytest.mark.skipif(not NAVWARESET.is_dir(), reason=f"NavWareSet not found at {NAVWARESET} (set STARS_DATA_DIR)")
@pytest.mark.parametrize(
    "group, scenes",
    [
        (("Frontal Approach", "HSR", "Compliant"), (1, 27)),
        (("Perpendicular Crossing", "Jackal", "Non-compliant"), (25, 51)),
        (("Circular Crossing", "HSR", "Compliant"), (6, 32)),
    ],
)
def test_robot_metrics_reproduce_navwareset_published_figures(group, scenes):
    """Per-track metrics aggregated as NavWareSet-Quant does land on its published table."""
    with open(NAVWARESET / "NavWareSet_Quantitative_Analysis_Results.csv", newline="") as f:
        pub = {(r["Scenario"], r["Robot"], r["Robot Behavior"]): r for r in csv.DictReader(f)}[group]
    dist = time = 0.0
    per_track = []
    for s in scenes:
        for path in sorted((NAVWARESET / "selected_tracks").glob(f"*/track_scene{s}_*.csv")):
            t, tracks, valid = _navwareset_track(path)
            m = robot_metrics(tracks, valid, 0, rate=(len(t) - 1) / (t[-1] - t[0]))
            dist += m["path_length"]
            time += t[-1] - t[0]
            per_track.append((m["path_length"], m["psc_violation_pct"], m["min_clearance"]))
    assert per_track, f"no track files for scenes {scenes}"
    pl, psc, dh = np.array(per_track).T
    assert dist / time == pytest.approx(float(pub["Vavg[1]"]), rel=1e-3)
    assert pl.mean() == pytest.approx(float(pub["PLavg (avg) [1]"]), rel=1e-3)
    assert psc.mean() == pytest.approx(float(pub["PSC [2]"]), rel=1e-3)
    assert dh.mean() == pytest.approx(float(pub["DHmin avg [3]"]), rel=1e-3)


def test_a_neighbour_on_the_path_side_explains_a_step_aside():
    t = _times(5.0)
    tracks, valid, names = _scene(only=("avoid",))
    assert label_actions(tracks, valid, 0, 5.0)[1] == A["avoid"]
    step = lambda s: (-0.8, 0.8) if 3.0 <= s < 4.5 else (-1.0, 0.0)  # noqa: E731
    out = {}
    for side in (-0.7, 0.7):
        # a companion walks beside the avoider, 0.7 m toward the robot's ray or away from it
        other = _track_from_velocity((6.0, side), step, t)
        tr = np.concatenate([tracks, other[None]])
        out[side] = label_actions(tr, np.ones(tr.shape[:2], dtype=bool), 0, 5.0)[1]
    # pushed out of the path by the companion on its inner side: no evidence it reacted to the robot
    assert out[-0.7] == A["not_consider"]
    # a companion on the outer side cannot have pushed it outward: still avoid
    assert out[0.7] == A["avoid"]
