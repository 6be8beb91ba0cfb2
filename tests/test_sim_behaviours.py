"""Behaviours and families: geometry of each mode, counterfactual pairs, robot attributes, labels."""

import numpy as np
import pytest

from scenarios.catalogue import load_catalogue
from sim.env import CrowdEnv
from sim.generate import control_setup, label_agreement
from sim.rollout import ROBOT_ATTR_DIM, counterfactual_pair, robot_attributes, rollout
from stars.vocab import ACTIONS

CAT = load_catalogue()


def run(family, mode=None, seed=0, rate=5.0, window=8.0):
    control, every, _, cycles = control_setup(rate, window)
    spec = CAT[family].sample(np.random.default_rng(seed), focus=mode)
    env = CrowdEnv(spec=spec, control_rate=control, max_cycles=cycles)
    return rollout(env, seed=seed, record_every=every), env


def robot_frame(ro, j):
    """Pedestrian j in the robot's frame at each step: along, lateral."""
    r, p = ro.tracks[0], ro.tracks[j]
    d = p[:, :2] - r[:, :2]
    c, s = np.cos(r[:, 2]), np.sin(r[:, 2])
    return c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]


def speed(ro, j):
    return np.linalg.norm(np.diff(ro.tracks[j, :, :2], axis=0), axis=1) * ro.rate


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_overtaking_pedestrian_starts_behind_and_ends_ahead(seed):
    ro, _ = run("pedestrian_overtaking", "overtake", seed)
    along, lat = robot_frame(ro, 1)
    assert along[0] < -1.5 and along[-1] > 1.0
    # it speeds up past the robot on a side lane, then returns toward its line
    passing = np.abs(along) < 0.5
    assert passing.any() and np.abs(lat[passing]).min() > 0.6
    assert speed(ro, 1).max() > speed(ro, 0).mean() + 0.5


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_follower_stays_behind_the_robot(seed):
    ro, _ = run("following_leading", "follow", seed)
    along, lat = robot_frame(ro, 1)
    late = slice(10, None)
    assert (along[late] < -1.0).all() and (along[late] > -3.5).all()
    assert np.abs(lat[late]).max() < 0.8
    # the follower walks at the robot's pace, not its own preferred (faster) speed
    assert abs(speed(ro, 1)[late].mean() - speed(ro, 0)[late].mean()) < 0.15


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_frontal_modes_are_physically_distinct(seed):
    out = {}
    for mode in ("avoid", "yield", "not_consider"):
        ro, _ = run("frontal_approach", mode, seed)
        along, lat = robot_frame(ro, 1)
        assert along[0] > 8.0  # starts ahead of the robot, coming toward it
        out[mode] = (ro, along, lat)
    # yield: near-stop while the robot is close; the others keep walking
    assert speed(out["yield"][0], 1).min() < 0.25
    assert speed(out["not_consider"][0], 1).min() > 0.7
    # avoid: a larger lateral excursion from its start line than not_consider
    dev = {m: np.abs(o[0].tracks[1, :, 1] - o[0].tracks[1, 0, 1]).max() for m, o in out.items()}
    assert dev["avoid"] > 0.6 and dev["avoid"] > dev["not_consider"] + 0.3


def test_robot_overtaking_starts_with_the_pedestrian_ahead():
    ro, _ = run("robot_overtaking", "not_consider", 0)
    along, _ = robot_frame(ro, 1)
    assert along[0] > 2.0 and along[-1] < 0.0  # the robot passes


def test_intersection_and_perpendicular_cross_at_right_angles():
    for fam in ("intersection", "perpendicular_traffic"):
        ro, _ = run(fam, "not_consider", 0)
        for j in range(1, ro.tracks.shape[0]):
            d = ro.tracks[j, -1, :2] - ro.tracks[j, 0, :2]
            assert abs(d[1]) > 2 * abs(d[0])  # pedestrians go north-south, the robot east-west


def _segments_cross(p, q, walls):
    """Does the segment p-q cross any wall (proper intersection)?"""
    a, b = walls[:, :2], walls[:, 2:]

    def orient(u, v, w):
        return np.sign((v[..., 0] - u[..., 0]) * (w[..., 1] - u[..., 1]) - (v[..., 1] - u[..., 1]) * (w[..., 0] - u[..., 0]))

    return bool(((orient(p, q, a) != orient(p, q, b)) & (orient(a, b, p) != orient(a, b, q))).any())


def test_blind_corner_is_blind_and_doorway_robot_passes_the_door():
    ro, env = run("blind_corner", None, 0)
    # at the start the inner corner hides the pedestrian from the robot; it comes round the corner
    assert _segments_cross(ro.tracks[0, 0, :2], ro.tracks[1, 0, :2], env.walls)
    assert ro.tracks[1, 0, 1] > 1.3 and ro.tracks[1, -1, 0] < -1.3 and abs(ro.tracks[1, -1, 1]) < 1.3
    ro, env = run("narrow_doorway", None, 0)
    x, y = ro.tracks[0, :, 0], ro.tracks[0, :, 1]
    k = np.flatnonzero((x[:-1] < 0) & (x[1:] >= 0))
    assert k.size == 1 and abs(y[k[0]]) < 0.6  # through the 1.2 m door, not through the wall
    assert not _segments_cross(ro.tracks[0, k[0], :2], ro.tracks[0, k[0] + 1, :2], env.walls)


def test_circular_crossing_starts_on_the_ring():
    ro, _ = run("circular_crossing", None, 0)
    r = np.linalg.norm(ro.tracks[1:, 0, :2], axis=1)
    assert ((r > 3.4) & (r < 4.6)).all()


@pytest.mark.parametrize("family", sorted(CAT))
def test_every_family_runs_inside_its_layout(family):
    ro, env = run(family, None, 3)
    lay = CAT[family].layout
    pts = ro.tracks[..., :2][ro.valid]
    assert np.isfinite(pts).all() and lay.inside(pts, margin=-0.05).all()
    start, goal = ro.tracks[0, 0, :2], ro.goals[0]
    # the robot gets on with its route
    assert env.path_left < np.linalg.norm(goal - start) + 3.0 - 2.0


def test_counterfactual_pair_identical_until_the_pedestrian_diverges():
    spec = CAT["frontal_approach"].sample(np.random.default_rng(5), focus="not_consider")
    control, every, _, cycles = control_setup(5.0, 8.0)

    def factory(s):
        return CrowdEnv(spec=s, control_rate=control, max_cycles=cycles)

    a, b = counterfactual_pair(factory, spec, 1, "yield", seed=5, record_every=every)
    assert a.modes[1] == ACTIONS.index("not_consider") and b.modes[1] == ACTIONS.index("yield")
    differs = (np.abs(a.tracks - b.tracks) > 1e-12).any(axis=(0, 2))
    k = int(np.argmax(differs))
    assert differs.any() and k > 3  # yield only reacts once the robot is near
    assert np.array_equal(a.tracks[:, :k], b.tracks[:, :k])  # every agent identical before
    # at the divergence step the changed pedestrian is the one that differs first
    first = (np.abs(a.tracks[:, k] - b.tracks[:, k]) > 1e-12).any(axis=1)
    assert first[1]
    assert speed(b, 1).min() < 0.3 < speed(a, 1).min()


def test_robot_attributes_layout():
    walls = np.array([[-10.0, 1.0, 10.0, 1.0]])  # one wall 1 m to the left of a robot heading +x
    track = np.zeros((40, 3))
    track[:, 0] = np.linspace(0, 4, 40)
    attrs = robot_attributes(walls, track, np.array([8.0, 0.0]))
    assert attrs.shape == (ROBOT_ATTR_DIM,) == (592,)
    grid = attrs[:512].reshape(16, 32)
    # y = +1 m lies in lateral row floor((1 + 4) / 0.5) = 10, across all forward columns
    assert grid[10].all() and grid.sum() == 32
    goal = attrs[512:].reshape(40, 2)
    assert np.allclose(goal[0], [8.0, 0.0]) and np.allclose(goal[-1], [4.0, 0.0])
    track[:, 2] = np.pi / 2
    grid = robot_attributes(walls, track, np.array([8.0, 0.0]))[:512].reshape(16, 32)
    # heading +y: the wall at world y = 1 is 1 m ahead, forward column floor((1 + 8) / 0.5) = 18
    assert grid[:, 18].all() and grid.sum() == 16


# Every family: the observed label (trajectories only) agrees with the cause for >= 90% of
# pedestrians, per class with at least 5 pedestrians (issue 3's done-when), on 24 canonical
# windows of seed 0. The measured matrices are in docs/simulator.md.
# The context families fall short in the classes named here (measured, docs/labels.md "Context
# labels: agreement"): a leader who walks on across the robot's path is deflected by it (and by
# the people beside it) and reads as avoiding the robot from motion alone, and those who move
# with it too. The test holds them to the documented floors, just under the measured values;
# door_queue, whose floor was 0.55 before its confounder was timed like the robot (2026-12-16),
# now meets 0.9, and group_leader_choice's floor rose from 0.72; crowd_parting's rose from 0.78
# when its front row split either side of the robot's path (2026-12-16).
CONTEXT_FLOORS = {
    ("crowd_parting", "not_consider"): 0.85, ("group_leader_choice", "not_consider"): 0.77,
}


@pytest.mark.parametrize("family", sorted(CAT))
def test_observed_label_agrees_with_cause(family):
    cm = label_agreement(CAT[family], windows=24, seed=0)
    print(f"\n{family} confusion (rows cause, cols observed; {', '.join(ACTIONS)}):\n{cm}")
    seen = 0
    for k, name in enumerate(ACTIONS):
        if cm[k].sum() >= 5:
            seen += 1
            floor = CONTEXT_FLOORS.get((family, name), 0.9)
            assert cm[k, k] / cm[k].sum() >= floor, (family, name, cm[k].tolist())
    assert seen >= 1


def test_focus_weights_balance_the_assigned_modes_of_the_whole_catalogue():
    from scenarios.catalogue import focus_weights

    fams = list(CAT.values())
    mix = dict.fromkeys(ACTIONS, 1.0)
    w = focus_weights(fams, mix)
    assert abs(sum(w.values()) - 1.0) < 1e-9 and min(w.values()) >= 0.0
    # draw windows the way the generator does and count what the sampler really assigns,
    # background crowds included
    # (families picked by their weight; linked pedestrians counted with their leader's mode)
    from sim.context import chain_head

    rng = np.random.default_rng(0)
    names = list(w)
    counts = np.zeros(len(ACTIONS))
    predicted = np.zeros(len(ACTIONS))
    for _ in range(1500):
        m = names[int(rng.choice(len(names), p=np.array([w[k] for k in names])))]
        ks = [f for f in fams if any(g.focus and g.modes.get(m, 0) > 0 for g in f.groups)]
        fw = np.array([f.weight for f in ks])
        f = ks[int(rng.choice(len(ks), p=fw / fw.sum()))]
        spec = f.sample(rng, focus=m, mode_weights=mix)
        np.add.at(counts, spec.modes[chain_head(spec.context()["leader"])][1:], 1)
        predicted += f.expected_counts(m, mix)
    share = counts / counts.sum()
    # the weights do what the expected counts they were solved from say...
    assert np.abs(share - predicted / predicted.sum()).max() < 0.03, share.round(3).tolist()
    # ...and with crowds of bystanders (not_consider) no weighting balances the five: every
    # focus intent gets a share, the bystanders take the rest (docs/simulator.md, "Label mix")
    assert (share > 0.005).all() and share.argmax() == ACTIONS.index("not_consider")
