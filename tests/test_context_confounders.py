"""Confounders timed like the decider (issue 12, item 6): the ``same_count``, ``present``,
``near`` start, ``unseen_by_robot``, ``overtake_lane`` and ``noise`` keys, and the property the
context families are built on:
a pedestrian that gives way to a person moves like one that gives way to the robot, relative to
the robot too (docs/labels.md, "Context certificate")."""

from __future__ import annotations

import numpy as np
import pytest

from scenarios.catalogue import load_catalogue, parse_family
from sim.windows import DEFAULT_RATE as RATE
from sim.windows import simulate_batch, simulate_window, to_scenario
from stars.errors import UserError
from stars.vocab import ACTIONS

NC, YI = ACTIONS.index("not_consider"), ACTIONS.index("yield")
BASE = {
    "layout": {"name": "open", "size": 14.0},
    "robot": {"start": {"rect": [-6.0, -5.5, -0.5, 0.5]}, "goal": {"rect": [5.5, 6.0, -0.5, 0.5]}},
}


def fam(*groups):
    return parse_family({**BASE, "pedestrians": list(groups)}, "t.toml", "t")


def group(name, **kw):
    g = {"name": name, "count": [0, 3], "start": {"rect": [-3.0, 3.0, 1.0, 6.0]},
         "goal": {"rect": [0.0, 3.0, -5.0, -4.0]}, "modes": {"not_consider": 1.0}}
    g.update(kw)
    return {k: v for k, v in g.items() if v is not None}


def test_same_count_groups_are_present_together():
    f = fam(group("a"), group("b", count=None, same_count="a", start={"rect": [-3.0, 3.0, -6.0, -1.0]}),
            group("c", count=[1, 2], start={"rect": [-6.0, -4.0, -6.0, 6.0]}))
    assert f.groups[1].count == f.groups[0].count == (0, 3)
    seen = set()
    for seed in range(40):
        g = f.sample(np.random.default_rng(seed)).group
        na, nb, nc = ((g == k).sum() for k in range(3))
        assert na == nb and 1 <= nc <= 2
        seen.add(int(na))
    assert seen == {0, 1, 2, 3}  # the model's own draw decides, over its whole range


def test_same_count_keeps_the_stream_of_a_plain_count():
    # the pair's count is drawn (and overridden), so what follows samples as with count = the model's
    a, c = group("a", count=[1, 1]), group("c", count=[1, 2], start={"rect": [-6.0, -4.0, -6.0, 6.0]})
    plain = fam(a, group("b", count=[1, 1], start={"rect": [-3.0, 3.0, -6.0, -1.0]}), c)
    paired = fam(a, group("b", count=None, same_count="a", start={"rect": [-3.0, 3.0, -6.0, -1.0]}), c)
    for seed in range(5):
        s0, s1 = plain.sample(np.random.default_rng(seed)), paired.sample(np.random.default_rng(seed))
        assert np.array_equal(s0.pos, s1.pos) and np.array_equal(s0.group, s1.group)


@pytest.mark.parametrize("groups, key, words", [
    ((group("a"), group("b", same_count="a")), "pedestrians[1].count", "not both"),
    ((group("a"), group("b", count=None, same_count="x")), "pedestrians[1].same_count", "one other group"),
    ((group("a"), group("b", count=None, same_count="b")), "pedestrians[1].same_count", "cannot name itself"),
    ((group("a"), group("b", count=None, same_count=3)), "pedestrians[1].same_count", "a group's name"),
    ((group("a"), group("b", count=None, same_count="a"), group("c", count=None, same_count="b")),
     "pedestrians[2].same_count", "takes its count from another group"),
    ((group("a", count=[0, 9]), group("b", count=None, same_count="a", start={"rect": [0.0, 1.0, 0.0, 1.0]})),
     "pedestrians[1].count", "per m^2"),
])
def test_bad_same_count_names_the_key(groups, key, words):
    with pytest.raises(UserError) as e:
        fam(*groups)
    assert f"t.toml: {key}:" in str(e.value) and words in str(e.value)


# ----------------------------------------------------------------------------- a start by another's

def test_a_near_group_has_one_pedestrian_by_each_yielder_who_gives_way_to_it():
    # "p" starts 1 m ahead (along the robot's start direction) and 0.5 m to the left of each
    # yielding pedestrian of "a", and each of those gives way to its own "p"
    f = fam(group("a", count=[3, 3], modes={"yield": 1.0, "not_consider": 1.0},
                  yield_to_pedestrian={"group": "p"}),
            group("p", count=None, start={"near": "a", "only": "yield", "by": [1.0, 1.0, 0.5, 0.5]},
                  goal={"offset": [0.0, 0.0, 2.0, 2.0]}))
    assert f.groups[1].count == (0, 3)  # as many as "a" may have
    sizes = set()
    for seed in range(30):
        spec = f.sample(np.random.default_rng(seed))
        a, p = np.flatnonzero(spec.group == 0), np.flatnonzero(spec.group == 1)
        yielders = a[spec.modes[a] == YI]
        assert len(p) == len(yielders)
        sizes.add(len(p))
        d = spec.waypoints[0, 0] - spec.pos[0]
        d /= np.linalg.norm(d)
        left = np.array([-d[1], d[0]])
        assert np.allclose(spec.pos[p], spec.pos[yielders] + d + 0.5 * left)
        assert spec.yield_target[yielders].tolist() == p.tolist()  # the k-th yielder to the k-th "p"
        assert (spec.yield_target[a[spec.modes[a] != YI]] == 0).all()
    assert sizes == {0, 1, 2, 3}


def test_groups_with_a_present_share_appear_together():
    f = fam(group("a", count=[1, 1], present=0.5),
            group("b", count=[2, 2], present=0.5, start={"rect": [-3.0, 3.0, -6.0, -1.0]}),
            group("c", count=[1, 1], start={"rect": [-6.0, -4.0, -6.0, 6.0]}))
    there = []
    for seed in range(60):
        g = f.sample(np.random.default_rng(seed)).group
        na, nb, nc = ((g == k).sum() for k in range(3))
        assert (na, nb) in ((0, 0), (1, 2)) and nc == 1
        there.append(na == 1)
    assert 0.3 <= np.mean(there) <= 0.7
    # present = 1 draws nothing: the stream is that of a family without the key
    plain, kept = fam(group("a", count=[1, 2])), fam(group("a", count=[1, 2], present=1.0))
    for seed in range(5):
        assert np.array_equal(plain.sample(np.random.default_rng(seed)).pos, kept.sample(np.random.default_rng(seed)).pos)


NEAR = {"near": "a", "by": [1.0, 1.0, 0.0, 0.0]}


@pytest.mark.parametrize("groups, key, words", [
    ((group("a"), group("b", count=None, start={"near": "x", "by": [0, 1, 0, 1]})), "pedestrians[1].start.near",
     "one other group"),
    ((group("b", count=None, start={"near": "a", "by": [0, 1, 0, 1]}), group("a")), "pedestrians[0].start.near",
     "listed before"),
    ((group("a"), group("b", start=NEAR)), "pedestrians[1].count", "leave it out"),
    ((group("a"), group("b", count=None, start={"near": "a"})), "pedestrians[1].start.by", "missing"),
    ((group("a"), group("b", count=None, start={"near": "a", "by": [0, 1]})), "pedestrians[1].start.by",
     "[a0, a1, l0, l1]"),
    ((group("a"), group("b", count=None, start={**NEAR, "only": "run"})), "pedestrians[1].start.only", "run"),
    ((group("a", start={"rect": [-3.0, 3.0, 1.0, 6.0], "by": [0, 1, 0, 1]}),), "pedestrians[0].start.by",
     "only a near start"),
    ((group("a"), group("b", goal=NEAR)), "pedestrians[1].goal.near", "only a start"),
    ((group("a", present=1.5),), "pedestrians[0].present", "outside"),
    ((group("a", unseen_by_robot="yes"),), "pedestrians[0].unseen_by_robot", "true or false"),
    ((group("a", overtake_lane=2.0),), "pedestrians[0].overtake_lane", "only a group that may overtake"),
    ((group("a", modes={"overtake": 1.0}, start={"rect": [-6.0, -5.8, 1.0, 2.0]}, goal={"offset": [8.0, 8.0, 0.0, 0.0]},
            overtake_lane=0.1),), "pedestrians[0].overtake_lane", "outside"),
    ((group("a", noise=-1.0),), "pedestrians[0].noise", "outside"),
    ((group("a", noise="none"),), "pedestrians[0].noise", "finite number"),
])
def test_bad_near_present_and_unseen_keys_name_the_key(groups, key, words):
    with pytest.raises(UserError) as e:
        fam(*groups)
    assert f"t.toml: {key}:" in str(e.value) and words in str(e.value)


# ----------------------------------------------------------------------------- a robot that does not see

def test_the_robot_does_not_steer_for_an_unseen_pedestrian():
    """A slow walker 0.9 m beside the robot's line: the robot swerves for it, and drives as if
    it were not there when it is unseen_by_robot (bodies never touch: 0.9 m > both radii)."""
    def episode(unseen: bool, far: bool = False):
        y = 6.0 if far else 0.9
        f = parse_family({"layout": {"name": "open", "size": 14.0},
                          "robot": {"start": {"rect": [-6.0, -6.0, 0.0, 0.0]}, "goal": {"rect": [6.0, 6.0, 0.0, 0.0]},
                                    "speed": [0.8, 0.8]},
                          "pedestrians": [{"name": "p", "count": [1, 1], "start": {"rect": [-3.5, -3.5, y, y]},
                                           "goal": {"offset": [0.0, 0.0, 3.0, 3.0]}, "speed": [0.1, 0.1],
                                           "modes": {"not_consider": 1.0}, "unseen_by_robot": unseen}]},
                         "t.toml", "t")
        spec = f.sample(np.random.default_rng(0))
        assert spec.context()["unseen"].tolist() == [False, unseen]
        return simulate_batch([spec])[0].tracks[0]
    seen, unseen, alone = episode(False), episode(True), episode(True, far=True)
    assert np.abs(seen[:, 1] - alone[:, 1]).max() > 0.05  # it steers away from a person it sees
    np.testing.assert_allclose(unseen, alone, atol=1e-9)


# ----------------------------------------------------------------------------- a passing lane, no noise

def _overtaker(lane: float | None, lateral: float = -1.9):
    """The robot drives +x at 0.8 m/s; an overtaker starts 4 m behind it, ``lateral`` m to its
    side, at 1.8 m/s (with ``overtake_lane`` = ``lane`` when given), unseen by the robot (which
    would otherwise edge away from it). Returns the spec and the rollout."""
    g = {"name": "o", "count": [1, 1], "start": {"rect": [-9.0, -9.0, lateral, lateral]},
         "goal": {"offset": [14.0, 14.0, 0.0, 0.0]}, "speed": [1.8, 1.8], "modes": {"overtake": 1.0},
         "unseen_by_robot": True}
    if lane is not None:
        g["overtake_lane"] = lane
    f = parse_family({"layout": {"name": "open", "size": 26.0},
                      "robot": {"start": {"rect": [-5.0, -5.0, 0.0, 0.0]}, "goal": {"rect": [10.0, 10.0, 0.0, 0.0]},
                                "speed": [0.8, 0.8]},
                      "pedestrians": [g]}, "t.toml", "t")
    spec = f.sample(np.random.default_rng(0))
    return spec, simulate_batch([spec])[0]


def test_an_overtaker_on_its_own_lane_passes_without_a_sideways_step():
    """Without the key the overtaker steps in to the behaviour model's lane (``overtake_lane``
    0.75 m plus both radii from the robot's line) to pass; with ``overtake_lane`` equal to its
    start offset it passes on its own line: it gets ahead either way."""
    spec, plain = _overtaker(None)
    lane = 0.75 + spec.radius[1] + spec.radius[0]
    lat = plain.tracks[1, :, 1] - plain.tracks[0, :, 1]
    assert abs(np.abs(lat).min() - lane) < 0.1  # it walked the model's lane
    spec, own = _overtaker(1.9)
    assert np.isnan(spec.context()["lane"][0]) and spec.context()["lane"][1] == 1.9
    lat = own.tracks[1, :, 1] - own.tracks[0, :, 1]
    assert np.abs(lat + 1.9).max() < 0.06  # on its line throughout, but for its own velocity noise
    for ro in (plain, own):
        along = ro.tracks[1, :, 0] - ro.tracks[0, :, 0]
        assert along[0] < -3.5 and along[-1] > 1.0  # behind, then ahead


def test_a_pedestrian_without_noise_walks_straight_and_leaves_the_others_streams_alone():
    """``noise = 0``: a pedestrian alone in an open room walks a straight line to its goal (its
    own velocity noise is the only thing that could turn it); one with the default noise does
    not, and a pedestrian far from it moves exactly as before."""
    def episode(noise: float | None):
        a = {"name": "a", "count": [1, 1], "start": {"rect": [-6.0, -6.0, 3.0, 3.0]},
             "goal": {"offset": [10.0, 10.0, 0.0, 0.0]}, "speed": [1.2, 1.2], "modes": {"not_consider": 1.0}}
        if noise is not None:
            a["noise"] = noise
        b = {"name": "b", "count": [1, 1], "start": {"rect": [-6.0, -6.0, -4.0, -4.0]},
             "goal": {"offset": [10.0, 10.0, 0.0, 0.0]}, "speed": [1.2, 1.2], "modes": {"not_consider": 1.0}}
        f = parse_family({"layout": {"name": "open", "size": 20.0},
                          "robot": {"start": {"rect": [-6.0, -6.0, -8.0, -8.0]}, "goal": {"rect": [6.0, 6.0, -8.0, -8.0]}},
                          "pedestrians": [a, b]}, "t.toml", "t")
        return simulate_batch([f.sample(np.random.default_rng(0))])[0].tracks
    plain, quiet, one = episode(None), episode(0.0), episode(1.0)
    assert np.abs(quiet[1, :, 1] - 3.0).max() < 1e-6
    assert np.abs(plain[1, :, 1] - 3.0).max() > 0.01
    np.testing.assert_array_equal(one, plain)  # noise = 1 is the default
    np.testing.assert_allclose(quiet[2], plain[2], atol=1e-9)  # 7 m away: beyond every force


# ----------------------------------------------------------------------------- timed like the decider

CAT = load_catalogue()
DECIDERS = {"group_gives_way": ("leader",), "group_leader_choice": ("north leader",), "door_queue": ("head",),
            "crowd_parting": ("front, left", "front, right")}
FOCUS = {"crowd_parting": "yield"}  # its front row takes three modes: yield-focus windows have enough


def _stops(family: str, windows: int):
    """Per decider that waited: (cause, first and last slow step, its closest distance to the
    robot, the robot's mean heading in degrees)."""
    f = CAT[family]
    out = []
    for i in range(windows):
        ro = simulate_window(f, np.random.default_rng(np.random.SeedSequence([5, i])), focus=FOCUS.get(family))
        sc = to_scenario(ro, f"{family}/{i}", {})
        deciders = [k for k in range(1, len(ro.spec.group)) if f.groups[ro.spec.group[k]].name in DECIDERS[family]]
        assert deciders, family
        for a in deciders:
            if ro.spec.modes[a] != YI:
                continue
            xy = sc.tracks[:, :, :2]
            slow = np.flatnonzero(np.hypot(*np.diff(xy[a], axis=0).T) * RATE < 0.3)
            d = np.hypot(*(xy[a] - xy[0]).T).min()
            out.append((int(sc.node_labels["cause"][a]), slow[0], slow[-1], d, np.degrees(sc.tracks[0, :, 2]).mean()))
    return np.array(out, float)


@pytest.mark.parametrize("family", sorted(DECIDERS))
def test_waiting_for_a_person_looks_like_waiting_for_the_robot(family):
    """The decider waits from the same step to the same step, as close to the robot, and the
    robot drives the same way, whether the decider waits for the robot (yield) or for the person
    beside it (not_consider): the difference lies in the others only."""
    s = _stops(family, 24)
    y, p = s[s[:, 0] == YI], s[s[:, 0] == NC]
    assert len(y) >= 4 and len(p) >= 4, (len(y), len(p))
    assert abs(y[:, 1].mean() - p[:, 1].mean()) / RATE <= 0.3  # starts (s)
    assert abs(y[:, 2].mean() - p[:, 2].mean()) / RATE <= 0.4  # ends (s)
    assert abs(y[:, 3].mean() - p[:, 3].mean()) <= 0.25  # closest approach (m)
    assert abs(y[:, 4].mean() - p[:, 4].mean()) <= 1.0  # the robot's heading (deg)


# ----------------------------------------------------------------------------- a follower's companions

FO = ACTIONS.index("follow")
COMPANIONS = ("left companion", "right companion")


def _members(family: str, members: tuple[str, ...], leaders: tuple[str, ...], windows: int):
    """Per pedestrian of the ``members`` groups of ``family``: (its leader group present, cause,
    observed, mean along and |lateral| offset from the robot in its frame, own mean speed, robot
    mean speed, mean |lateral| offset while abreast of the robot (along within 0.5 m; nan if
    never))."""
    f = CAT[family]
    out = []
    for i in range(windows):
        ro = simulate_window(f, np.random.default_rng(np.random.SeedSequence([5, i])))
        sc = to_scenario(ro, f"{family}/{i}", {})
        names = [f.groups[g].name for g in ro.spec.group]
        led = any(n in leaders for n in names)
        xy, h = sc.tracks[:, :, :2], sc.tracks[0, :, 2]
        fwd = np.stack([np.cos(h), np.sin(h)], -1)
        left = np.stack([-np.sin(h), np.cos(h)], -1)
        r_speed = np.hypot(*np.diff(xy[0], axis=0).T).mean() * RATE
        for a in (k for k in range(1, len(names)) if names[k] in members):
            rel = xy[a] - xy[0]
            along, lat = (rel * fwd).sum(-1), np.abs((rel * left).sum(-1))
            abreast = np.abs(along) <= 0.5
            out.append((led, sc.node_labels["cause"][a], sc.node_labels["observed"][a], along.mean(), lat.mean(),
                        np.hypot(*np.diff(xy[a], axis=0).T).mean() * RATE, r_speed,
                        lat[abreast].mean() if abreast.any() else np.nan))
    return np.array(out, float)


def _companions(windows: int):
    """The left and right companions of follower_companions (:func:`_members`)."""
    return _members("follower_companions", COMPANIONS, ("walker",), windows)


def test_the_walker_decides_the_companions_label():
    """With a walker following the robot its companions follow; without one they do not
    consider the robot; both cases occur, and the observed labels agree."""
    s = _companions(24)
    w = s[:, 0] == 1
    assert w.sum() >= 8 and (~w).sum() >= 8
    assert (s[w, 1] == FO).all() and (s[~w, 1] == NC).all()
    assert (s[:, 2] == s[:, 1]).mean() >= 0.9


def test_a_follower_companion_walks_like_one_on_its_own():
    """The companions keep the same place and pace relative to the robot, and the robot drives
    as fast, whether they walk beside a follower or by themselves: what tells the label is the
    walker, another agent (docs/labels.md, "Context certificate"; measured, seed 5: along
    -1.78 / -1.78 m, lateral 1.13 / 1.06 m, speed 0.85 / 0.82 m/s, the robot 0.85 / 0.82 m/s,
    with / without)."""
    s = _companions(24)
    w, o = s[s[:, 0] == 1], s[s[:, 0] == 0]
    assert abs(w[:, 3].mean() - o[:, 3].mean()) <= 0.1  # along the robot's heading (m)
    assert abs(w[:, 4].mean() - o[:, 4].mean()) <= 0.12  # beside it (m): the walker pushes them out a little
    assert abs(w[:, 5].mean() - o[:, 5].mean()) <= 0.05  # own speed (m/s)
    assert abs(w[:, 6].mean() - o[:, 6].mean()) <= 0.06  # the robot's speed (m/s): a walker pushes it from behind
    # and the spread of the companions' own speeds covers the robot's
    assert o[:, 5].min() <= w[:, 5].min() and o[:, 5].max() >= w[:, 5].max()


# ----------------------------------------------------------------------------- an overtaker's companion

OV = ACTIONS.index("overtake")
CF_FOLLOW = ("left companion", "companion behind")


def test_companion_follower_leaders_decide_their_companions_labels():
    """With a follower its two companions follow and with an overtaker the passing companion
    overtakes; without them the same companions do not consider the robot; each case occurs, and
    the observed labels agree (the companions themselves stay where the local rules say
    not_consider: the context rule gives them their leader's)."""
    for members, leader, mode in ((CF_FOLLOW, "follower", FO), (("passing companion",), "overtaker", OV)):
        s = _members("companion_follower", members, (leader,), 24)
        w = s[:, 0] == 1
        assert w.sum() >= 8 and (~w).sum() >= 8, leader
        assert (s[w, 1] == mode).all() and (s[~w, 1] == NC).all(), leader
        assert (s[:, 2] == s[:, 1]).mean() >= 0.9, leader


def test_a_lone_passer_walks_like_one_with_an_overtaker():
    """The passing companion keeps the same place and pace relative to the robot, and the robot
    drives as fast, whether it walks beside an overtaker or by itself; abreast of the robot it
    is more than the overtake rule's 3.0 m out either way, and the overtaker within it (measured,
    seed 5, 15 / 9 companions: along -1.78 / -1.77 m, lateral 3.19 / 3.16 m, abreast 3.19 / 3.15 m
    (3.05 at least), speed 1.81 / 1.81 m/s, the robot 0.767 / 0.765 m/s, with / without; the
    overtaker abreast 1.92-1.93 m)."""
    s = _members("companion_follower", ("passing companion",), ("overtaker",), 24)
    w, o = s[s[:, 0] == 1], s[s[:, 0] == 0]
    assert abs(w[:, 3].mean() - o[:, 3].mean()) <= 0.05  # along the robot's heading (m)
    assert abs(w[:, 4].mean() - o[:, 4].mean()) <= 0.05  # beside it (m): one alone wanders a little
    assert abs(w[:, 5].mean() - o[:, 5].mean()) <= 0.02  # own speed (m/s)
    assert abs(w[:, 6].mean() - o[:, 6].mean()) <= 0.01  # the robot's speed (m/s)
    assert (s[:, 7] > 3.0).all()  # every one passes the robot beyond the overtake rule's 3.0 m
    lead = _members("companion_follower", ("overtaker",), ("overtaker",), 24)
    assert len(lead) >= 8 and (lead[:, 7] < 2.1).all() and (lead[:, 1] == OV).all()


def test_a_companion_follower_follow_companion_walks_like_one_on_its_own():
    """The follower's companions too (as in follower_companions, but the robot sees no one, so
    its speed does not tell either; measured, seed 5, 30 / 18 companions: along -2.46 / -2.50 m,
    lateral 1.24 / 1.22 m, speed 0.769 / 0.760 m/s, the robot 0.767 / 0.765 m/s, with /
    without)."""
    s = _members("companion_follower", CF_FOLLOW, ("follower",), 24)
    w, o = s[s[:, 0] == 1], s[s[:, 0] == 0]
    assert abs(w[:, 3].mean() - o[:, 3].mean()) <= 0.1
    assert abs(w[:, 4].mean() - o[:, 4].mean()) <= 0.05
    assert abs(w[:, 5].mean() - o[:, 5].mean()) <= 0.02
    assert abs(w[:, 6].mean() - o[:, 6].mean()) <= 0.01


# ----------------------------------------------------------------------------- giving way to a person

def _give_way(lateral: float):
    """A yielder walking +x and the person placed by it, 2.2 m ahead and ``lateral`` m to its
    left, who walks +y at 0.3 m/s to a goal 1.2 m on and leaves there; the robot is 8 m away."""
    f = parse_family({"layout": {"name": "open", "size": 14.0},
                      "robot": {"start": {"rect": [-6.0, -6.0, -6.0, -6.0]}, "goal": {"rect": [6.0, 6.0, -6.0, -6.0]}},
                      "pedestrians": [
                          {"name": "a", "count": [1, 1], "start": {"rect": [-3.0, -3.0, 2.0, 2.0]},
                           "goal": {"offset": [6.0, 6.0, 0.0, 0.0]}, "speed": [1.0, 1.0], "modes": {"yield": 1.0},
                           "yield_to_pedestrian": {"group": "p"}},
                          {"name": "p", "start": {"near": "a", "by": [2.2, 2.2, lateral, lateral]},
                           "goal": {"offset": [0.0, 0.0, 1.2, 1.2]}, "speed": [0.3, 0.3], "modes": {"not_consider": 1.0},
                           "focus": False}]},
                     "t.toml", "t")
    spec = f.sample(np.random.default_rng(0))
    assert spec.yield_target.tolist() == [0, 2, 0]
    ro = simulate_batch([spec])[0]
    return np.hypot(*np.diff(ro.tracks[1, :, :2], axis=0).T) * RATE, ro.valid[2]


def test_a_yielder_waits_for_the_person_until_it_leaves_and_not_for_one_that_has_passed():
    speed, there = _give_way(-0.4)  # the person is about to cross its way
    gone = int(np.flatnonzero(there)[-1])  # the person's last step in the scene (at its goal)
    assert 10 < gone < 30
    assert (speed[8:gone - 1] < 0.15).all()  # stopped from the reaction on while the person is there
    assert (speed[gone + 3:] > 0.8).all()  # and walks on once it has left
    speed, _ = _give_way(1.0)  # 1 m past its way already (more than yield_release): no wait
    assert speed[2:25].min() > 0.8  # (it reaches its goal 6 m on at about 6 s)
