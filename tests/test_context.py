"""Context families (issue 12): leaders and links in the catalogue and the behaviour model, the
cause-side labels they imply (sim.context) and the observed counterpart (stars.context_labels)."""

from __future__ import annotations

import numpy as np
import pytest

from scenarios.catalogue import load_catalogue, parse_family
from sim.context import cause_labels, chain_head, pair_truth
from stars.context_labels import context_actions
from stars.errors import UserError
from stars.labels import label_actions
from stars.vocab import ACTIONS

AV, FO, NC, OV, YI = (ACTIONS.index(m) for m in ("avoid", "follow", "not_consider", "overtake", "yield"))
CONTEXT_FAMILIES = ("companion_follower", "crowd_parting", "door_queue", "follower_companions", "group_gives_way",
                    "group_leader_choice")


# ----------------------------------------------------------------------------- sim.context by hand

def test_chain_head_follows_leaders_to_the_end():
    #          robot  1   2  3  4  5
    leader = [-1, -1, 1, 2, -1, 4]
    assert chain_head(leader).tolist() == [0, 1, 1, 1, 4, 4]
    # only the links marked true are followed: 3 -> 2 is cut, so 3 heads its own chain
    assert chain_head(leader, np.array([0, 0, 1, 0, 0, 1], bool)).tolist() == [0, 1, 1, 3, 4, 4]


def test_cause_labels_members_take_their_heads_label():
    modes = np.array([-1, YI, NC, NC, AV, NC, YI])
    engaged = np.array([0, 1, 0, 0, 0, 0, 1], bool)
    leader = np.array([-1, -1, 1, 2, -1, 4, -1])
    target = np.array([0, 0, 0, 0, 0, 0, 5])  # 6 gives way to pedestrian 5, not to the robot
    cause = cause_labels(modes, engaged, leader, target)
    # 1 yielded (engaged); 2 and 3 (a chain behind it) take yield; 4's avoid never engaged: nc,
    # and 5 takes that; 6 yielded toward a pedestrian: not_consider toward the robot
    assert cause.tolist() == [-1, YI, YI, YI, NC, NC, NC]


def test_pair_truth_by_hand():
    leader = np.array([-1, -1, 1, 1, 3, -1])
    link = np.array([0, 0, 1, 1, 2, 0])  # 2, 3 beside 1; 4 behind 3; 5 alone
    target = np.array([0, 0, 0, 0, 0, 1])  # 5 gives way to 1
    engaged = np.array([0, 0, 0, 0, 0, 1], bool)
    valid = np.ones((6, 4), bool)
    valid[5, :2] = False
    out = pair_truth(leader, link, target, engaged, valid)
    g, f, y = out["same_group"], out["follows"], out["yields_to"]
    assert (g[0] == -1).all() and (g[:, 0] == -1).all() and (np.diag(g) == -1).all()
    assert {(i, j) for i in range(6) for j in range(6) if g[i, j] == 1} == {
        (1, 2), (2, 1), (1, 3), (3, 1), (2, 3), (3, 2)}
    assert {(i, j) for i in range(6) for j in range(6) if f[i, j] == 1} == {(4, 3)}
    assert {(i, j) for i in range(6) for j in range(6) if y[i, j] == 1} == {(5, 1)}
    assert g[4, 1] == 0 and f[3, 4] == 0  # 4 follows 3; it is not in 1's group
    valid[5] = False  # never seen with anyone: no label at all
    assert (pair_truth(leader, link, target, engaged, valid)["yields_to"][5] == -1).all()


# ----------------------------------------------------------------------------- the catalogue

BASE = {
    "layout": {"name": "open", "size": 14.0},
    "robot": {"start": {"rect": [-6.0, -5.5, -0.5, 0.5]}, "goal": {"rect": [5.5, 6.0, -0.5, 0.5]}},
}


def fam(*groups, **top):
    return parse_family({**BASE, **top, "pedestrians": list(groups)}, "t.toml", "t")


def group(name, **kw):
    g = {"name": name, "count": [2, 2], "start": {"rect": [0.0, 3.0, 2.0, 5.0]},
         "goal": {"rect": [0.0, 3.0, -5.0, -4.0]}, "modes": {"yield": 1.0}}
    g.update(kw)
    return {k: v for k, v in g.items() if v is not None}


@pytest.mark.parametrize("groups, key, words", [
    ((group("a"), group("b", modes=None, leader="c")), "pedestrians[1].leader", "one other group"),
    ((group("a"), group("b", leader="a")), "pedestrians[1].modes", "leave modes out"),
    ((group("a", modes=None, leader="a"),), "pedestrians[0].leader", "cannot name itself"),
    ((group("a", modes=None, leader="b"), group("b", modes=None, leader="a")), "pedestrians[0].leader", "cycle"),
    ((group("a", link="queue"),), "pedestrians[0].link", "needs a leader"),
    ((group("a", leader="first", link="sideways"),), "pedestrians[0].link", "beside, behind, queue"),
    ((group("a", pause={"chance": 2.0, "seconds": [1, 2]}),), "pedestrians[0].pause.chance", "outside"),
    ((group("a", pause={"seconds": [1, 2]}),), "pedestrians[0].pause.chance", "missing"),
    ((group("a", yield_to_pedestrian={"group": "x"}),), "pedestrians[0].yield_to_pedestrian.group", "one other"),
    ((group("a"), group("b", modes=None, leader="a", focus=True)), "pedestrians[1].focus", "not the focus"),
])
def test_bad_context_keys_name_the_key(groups, key, words):
    with pytest.raises(UserError) as e:
        fam(*groups)
    assert f"t.toml: {key}:" in str(e.value) and words in str(e.value)


def test_sampled_links_point_at_the_leaders():
    f = fam(group("lead", count=[2, 2], modes={"avoid": 1.0}),
            group("side", count=[3, 3], modes=None, leader="lead", link="beside",
                  start={"rect": [-3.0, -1.0, 2.0, 5.0]}),
            group("line", count=[3, 3], modes=None, leader="lead", link="queue",
                  start={"rect": [-6.0, -4.0, -5.0, 5.0]}))
    spec = f.sample(np.random.default_rng(3))
    # agents: robot 0, leaders 1-2, beside 3-5, queue 6-8
    assert spec.leader[:3].tolist() == [-1, -1, -1]
    near = 1 + np.argmin(np.linalg.norm(spec.pos[3:6, None] - spec.pos[None, 1:3], axis=-1), axis=1)
    assert spec.leader[3:6].tolist() == near.tolist()  # each with the leader nearest its start
    assert spec.link.tolist() == [0, 0, 0, 1, 1, 1, 2, 2, 2]
    chain = spec.leader[6:9]
    assert sorted(chain.tolist()) == sorted([1] + [k for k in range(6, 9) if k != _last(chain)])
    # the queue is ordered by start distance from its head
    order = [1]
    while len(order) < 4:
        order.append(6 + int(np.flatnonzero(chain == order[-1])[0]))
    d = np.linalg.norm(spec.pos[order[1:]] - spec.pos[1], axis=1)
    assert (np.diff(d) >= 0).all()
    assert (spec.modes[3:] == NC).all() and (spec.modes[1:3] == AV).all()


def _last(chain):
    """The queue member nobody follows."""
    return next(k for k in range(6, 9) if k not in chain)


def test_pauses_go_to_not_consider_and_pedestrian_yields_to_yielding_pedestrians():
    f = fam(group("door", count=[1, 1], modes={"not_consider": 1.0}, start={"rect": [4.0, 5.0, 3.0, 4.0]}),
            group("walk", count=[8, 8], modes={"not_consider": 1.0, "yield": 1.0},
                  pause={"chance": 1.0, "at": [1.0, 2.0], "seconds": [1.5, 1.5]},
                  yield_to_pedestrian={"group": "door", "share": 0.5}))
    spec = f.sample(np.random.default_rng(0))
    walk = np.arange(2, 10)
    ped_yield = walk[spec.yield_target[walk] > 0]
    assert len(ped_yield) and (spec.yield_target[ped_yield] == 1).all() and (spec.modes[ped_yield] == YI).all()
    assert (spec.modes[walk] == YI).sum() > len(ped_yield)  # share 0.5: some yield to the robot
    paused = walk[np.isfinite(spec.pause[walk, 0])]
    assert set(paused) == set(walk[spec.modes[walk] == NC])  # chance 1: every nc one
    assert ((spec.pause[paused, 0] >= 1.0) & (spec.pause[paused, 0] <= 2.0)).all()
    assert np.isnan(spec.pause[1]).all()  # no pause key on that group
    # without anyone in the named group, yielding pedestrians give way to the robot
    alone = fam(group("door", count=[0, 0], modes={"not_consider": 1.0}, start={"rect": [4.0, 5.0, 3.0, 4.0]}),
                group("walk", count=[8, 8], modes={"yield": 1.0}, yield_to_pedestrian={"group": "door"}))
    assert (alone.sample(np.random.default_rng(0)).yield_target == 0).all()


def test_expected_counts_give_linked_groups_their_leaders_shares():
    f = fam(group("lead", count=[1, 1], modes={"avoid": 1.0, "yield": 1.0}),
            group("side", count=[4, 4], modes=None, leader="lead"))
    exp = f.expected_counts()
    assert exp[AV] == pytest.approx(2.5) and exp[YI] == pytest.approx(2.5) and exp[NC] == 0
    assert f.expected_counts("yield")[YI] == pytest.approx(5.0)


# ----------------------------------------------------------------------------- the behaviour model

def _roll(f, seed=0, mode=None):
    from sim.windows import simulate_batch

    spec = f.sample(np.random.default_rng(seed))
    if mode is not None:
        spec = spec.with_mode(1, mode)
    return simulate_batch([spec], 5.0, 8.0)[0]


def _speed(ro):
    v = np.diff(ro.tracks[..., :2], axis=1) * ro.rate
    return np.hypot(v[..., 0], v[..., 1])


def test_members_beside_a_yielding_leader_stop_with_it():
    """The leader yields to the robot; its members, which ignore the robot and start farther from
    its path, slow down with it, and walk on the same way when it walks on."""
    f = fam(group("lead", count=[1, 1], modes={"yield": 1.0}, start={"rect": [0.0, 0.2, 2.4, 2.6]},
                  speed=[1.1, 1.1]),
            group("side", count=[2, 2], modes=None, leader="lead", start={"rect": [-1.0, 1.2, 3.4, 4.6]},
                  speed=[1.1, 1.1]),
            robot={"start": {"rect": [-3.5, -3.4, -0.1, 0.1]}, "goal": {"rect": [5.5, 6.0, -0.5, 0.5]}})
    yielding = _roll(f)
    walking = _roll(f, mode="not_consider")
    s_y, s_w = _speed(yielding), _speed(walking)
    assert yielding.engaged[1] and not walking.engaged[1]
    # the leader and both members slow to under half their speed when it yields, and walk
    # faster when it walks on
    early = slice(0, 30)  # before anyone nears its goal
    assert (s_y[1:4, early].min(1) < 0.5).all()
    assert (s_w[1:4, early].mean(1) > s_y[1:4, early].mean(1) + 0.2).all()
    # members end where they started relative to the leader (to the link's cap of 1.3 m)
    off0 = yielding.tracks[2:4, 0, :2] - yielding.tracks[1, 0, :2]
    off1 = yielding.tracks[2:4, -1, :2] - yielding.tracks[1, -1, :2]
    assert np.linalg.norm(off1 - off0 * np.minimum(1, 1.3 / np.linalg.norm(off0, axis=1))[:, None], axis=1).max() < 0.5


def test_a_queue_keeps_its_gaps_behind_its_head():
    f = fam(group("head", count=[1, 1], modes={"not_consider": 1.0}, start={"rect": [0.0, 0.2, 4.0, 4.2]},
                  goal={"rect": [0.0, 0.2, -6.0, -5.8]}),
            group("line", count=[3, 3], modes=None, leader="head", link="queue",
                  start={"rect": [-0.8, 0.8, 5.2, 6.8]}, goal={"rect": [0.0, 0.2, -6.0, -5.8]}))
    ro = _roll(f, seed=1)
    spec = ro.spec
    for k in range(2, 5):
        j = spec.leader[k]
        d = np.linalg.norm(ro.tracks[k, 12:28, :2] - ro.tracks[j, 12:28, :2], axis=1)  # walking
        gap = 0.8 + spec.radius[k] + spec.radius[j]
        assert np.abs(d - gap).max() < 0.35, (k, d, gap)


def test_a_pause_waits_until_the_robot_has_passed():
    f = fam(group("stroll", count=[1, 1], modes={"not_consider": 1.0}, start={"rect": [2.0, 2.2, 1.8, 2.0]},
                  goal={"rect": [2.0, 2.2, 6.0, 6.2]}, speed=[0.4, 0.4],
                  pause={"chance": 1.0, "at": [0.0, 0.0], "seconds": [2.0, 2.0]}),
            robot={"start": {"rect": [-2.0, -1.9, -0.1, 0.1]}, "goal": {"rect": [6.0, 6.5, -0.5, 0.5]}})
    ro = _roll(f)
    s = _speed(ro)[1]
    t = np.arange(s.size) / ro.rate
    rel = ro.tracks[1, 1:, :2] - ro.tracks[0, 1:, :2]
    passed = rel[:, 0] < -0.5  # the robot moves along +x: the walker is behind it
    stop = s < 0.1
    assert stop.any(), "the walker never paused"
    first = int(np.flatnonzero(stop)[0])
    assert passed[first] and not passed[first - 4], f"paused at {t[first]:.1f} s, not as the robot passed"
    assert stop.sum() / ro.rate == pytest.approx(2.0, abs=0.8)


# ----------------------------------------------------------------------------- observed, with context

def _tracks(rate=5.0, t=40):
    """A robot walking +x at 0.8 m/s, a pedestrian A ahead that stops in its path, and a
    pedestrian B 1 m beside A, 6 m or more from the robot, moving exactly as A does."""
    time = np.arange(t) / rate
    robot = np.stack([-4 + 0.8 * time, np.zeros(t)], 1)
    # A walks -y toward the robot's path, stops at y = 1.5 from 1.6 s to 6 s, then goes on
    ya = np.interp(time, [0.0, 1.6, 6.0, 8.0], [3.5, 1.5, 1.45, -0.9])
    a = np.stack([np.full(t, 1.5), ya], 1)
    b = a + np.array([0.0, 1.0]) + np.array([0.0, 4.5])
    c = b + np.array([0.0, 0.0])  # replaced below
    xy = np.stack([robot, a, b, c])
    xy[3] = np.stack([np.full(t, 3.0), np.linspace(9.0, 1.0, t)], 1)  # C: a stranger walking on
    tracks = np.concatenate([xy, np.zeros((4, t, 1))], -1)
    return tracks, np.ones((4, t), bool)


def test_context_gives_a_member_its_companions_yield():
    tracks, valid = _tracks()
    tracks[2, :, :2] = tracks[1, :, :2] + np.array([0.9, 0.6])  # B 1.1 m beside A
    local = label_actions(tracks, valid, 0, 5.0)
    assert local[1] == YI
    pairs = {"same_group": np.full((4, 4), -1), "follows": np.full((4, 4), -1)}
    pairs["same_group"][1, 2] = pairs["same_group"][2, 1] = 1
    ctx = context_actions(tracks, valid, 0, 5.0, pairs=pairs)
    assert ctx[1] == YI and ctx[2] == YI
    assert ctx[3] == local[3]  # the stranger keeps its own label
    # the observed pair labels find the same pair from motion alone
    from stars.pair_labels import observed_pair_labels

    assert observed_pair_labels(tracks, valid, 5.0)["same_group"][1, 2] == 1
    assert context_actions(tracks, valid, 0, 5.0)[2] == YI


def test_context_needs_the_member_to_slow_down_for_a_yield():
    tracks, valid = _tracks()
    tracks[2, :, 0] = tracks[1, :, 0] + 0.9
    tracks[2, :, 1] = np.linspace(tracks[1, 0, 1] + 0.6, tracks[1, -1, 1] + 0.6, tracks.shape[1])  # never stops
    pairs = {"same_group": np.zeros((4, 4), int), "follows": np.zeros((4, 4), int)}
    pairs["same_group"][1, 2] = pairs["same_group"][2, 1] = 1
    ctx = context_actions(tracks, valid, 0, 5.0, pairs=pairs)
    assert ctx[1] == YI and ctx[2] == label_actions(tracks, valid, 0, 5.0)[2] != YI


def test_context_follows_chains_of_followers():
    """C follows B, B follows A, A follows the robot: all three read follow."""
    t, rate = 40, 5.0
    time = np.arange(t) / rate
    x = 0.8 * time
    xy = np.stack([np.stack([x - k * 1.6, np.zeros(t)], 1) for k in range(4)])
    tracks = np.concatenate([xy, np.zeros((4, t, 1))], -1)
    valid = np.ones((4, t), bool)
    local = label_actions(tracks, valid, 0, rate)
    assert local[1] == FO
    pairs = {"same_group": np.zeros((4, 4), int), "follows": np.zeros((4, 4), int)}
    pairs["follows"][2, 1] = pairs["follows"][3, 2] = 1
    assert context_actions(tracks, valid, 0, rate, pairs=pairs)[1:].tolist() == [FO, FO, FO]


# ----------------------------------------------------------------------------- the built-in families

def test_context_families_are_in_the_catalogue_with_their_deciders_documented():
    cat = load_catalogue()
    for name in CONTEXT_FAMILIES:
        f = cat[name]
        assert any(g.leader for g in f.groups), name
        assert "Who decides the labels" in open(f.path).read(), name


@pytest.mark.parametrize("name", CONTEXT_FAMILIES)
def test_context_family_windows_carry_pair_labels_and_label_everyone(name):
    from sim.windows import simulate_window, to_scenario

    f = load_catalogue()[name]
    for i in range(3):
        ro = simulate_window(f, np.random.default_rng(np.random.SeedSequence([0, i])))
        sc = to_scenario(ro, f"{name}/{i}", {})
        hum = sc.tau == 1
        assert (sc.node_labels["cause"][hum] >= 0).all() and (sc.node_labels["observed"][hum] >= 0).all()
        assert set(sc.pair_labels) == {"same_group", "follows", "yields_to", "observed_same_group",
                                       "observed_follows", "observed_yields_to"}
        linked = np.flatnonzero(ro.spec.leader >= 0)
        assert len(linked)
        head = chain_head(ro.spec.leader)
        np.testing.assert_array_equal(sc.node_labels["cause"][linked], sc.node_labels["cause"][head[linked]])


def test_a_context_store_has_the_six_pair_labels_and_the_same_bytes_with_two_workers(tmp_path):
    from sim.generate import GenerateConfig, generate_store
    from stars.store import Store

    kw = dict(scenarios="group_gives_way,crowd_parting", count=6, seed=4, progress=False)
    a = generate_store(GenerateConfig(out=tmp_path / "a.h5", **kw)).path
    b = generate_store(GenerateConfig(out=tmp_path / "b.h5", workers=2, **kw)).path
    assert a.read_bytes() == b.read_bytes()
    with Store(a) as st:
        assert set(st.info.pair_label_vocabs) == {
            "same_group", "follows", "yields_to", "observed_same_group", "observed_follows", "observed_yields_to"}
        same = st.pair_label_array("same_group")
        assert (same == 1).any() and (same == 0).any()
    # a store of families without context keeps no pair labels (and its old bytes)
    c = generate_store(GenerateConfig(out=tmp_path / "c.h5", scenarios="crowd_navigation", count=2, progress=False)).path
    with Store(c) as st:
        assert st.info.pair_label_vocabs == {}


def test_the_default_mix_is_crowded_and_labels_everyone(tmp_path):
    """Issue 12's targets, measured on 400 windows in docs/simulator.md (median 10, 31%); here
    120 windows with a margin."""
    from sim.generate import GenerateConfig, generate_store
    from stars.store import Store

    path = generate_store(GenerateConfig(out=tmp_path / "d.h5", count=120, seed=0, progress=False)).path
    with Store(path) as st:
        scs = list(st)
    n = np.array([sc.num_agents for sc in scs])
    assert np.median(n) >= 8 and (n >= 12).mean() >= 0.25, (np.median(n), (n >= 12).mean())
    for sc in scs:
        hum = sc.tau == 1
        assert (sc.node_labels["cause"][hum] >= 0).all() and (sc.node_labels["observed"][hum] >= 0).all()


def test_directed_pair_labels_are_listed_as_ordered_pairs():
    from evaluation.tasks import unordered_pairs as listing

    lab = np.full((3, 3), -1)
    lab[1, 2], lab[2, 1] = 1, 0  # 1 follows 2, 2 does not follow 1
    w, i, j, y = listing(np.array([3]), lab.ravel(), "t", "follows")
    assert list(zip(i.tolist(), j.tolist(), y.tolist(), strict=True)) == [(1, 2, 1), (2, 1, 0)]
    with pytest.raises(UserError, match="not symmetric"):  # a symmetric label must agree both ways
        listing(np.array([3]), lab.ravel(), "t", "same_group")
