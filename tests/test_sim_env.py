"""The crowd environment against PettingZoo's own API tests, plus full-episode determinism."""

import importlib.util
import types

import numpy as np
import pytest
from pettingzoo.test import api_test, max_cycles_test, parallel_api_test, render_test, state_test
from pettingzoo.utils.conversions import parallel_to_aec

from scenarios.catalogue import load_catalogue
from sim.env import CrowdEnv
from sim.rollout import rollout
from stars.errors import UserError


def make(**kw):
    kw.setdefault("family", "frontal_approach")
    kw.setdefault("num_pedestrians", 3)
    kw.setdefault("max_cycles", 60)
    return CrowdEnv(**kw)


def test_parallel_api():
    parallel_api_test(make(), num_cycles=200)


def test_aec_api():
    api_test(parallel_to_aec(make()), num_cycles=50)


def test_max_cycles():
    mod = types.SimpleNamespace(
        parallel_env=lambda max_cycles: make(max_cycles=max_cycles),
        env=lambda max_cycles: parallel_to_aec(make(max_cycles=max_cycles)),
    )
    max_cycles_test(mod)


def test_state():
    state_test(parallel_to_aec(make()), make(), num_cycles=20)


def test_render(tmp_path):
    has_rerun = importlib.util.find_spec("rerun") is not None
    count = iter(range(100))

    def env_fn(render_mode=None):
        if render_mode == "human":
            render_mode = None  # render_test reads the metadata off a "human" env; ours refuses it
        if render_mode == "rerun" and not has_rerun:
            render_mode = None  # the viz extra is optional; rgb_array is always checked
        return parallel_to_aec(make(render_mode=render_mode, rerun_path=str(tmp_path / f"r{next(count)}.rrd")))

    render_test(env_fn)
    img = make(render_mode="rgb_array")
    img.reset(seed=0)
    pic = img.render()
    # the robot (red) and some wall pixels (grey) are drawn
    assert ((pic == np.array([214, 39, 40], np.uint8)).all(-1)).sum() > 10
    assert ((pic == np.array([90, 90, 90], np.uint8)).all(-1)).sum() > 100
    if has_rerun:
        assert any(p.suffix == ".rrd" and p.stat().st_size > 0 for p in tmp_path.iterdir())


def test_spaces_are_the_same_objects_and_observations_inside():
    env = make()
    obs, _ = env.reset(seed=1)
    for a in env.possible_agents:
        assert env.observation_space(a) is env.observation_space(a)
        assert env.action_space(a) is env.action_space(a)
        assert env.observation_space(a).contains(obs[a])
    assert env.state_space.contains(env.state())


def test_full_episode_determinism_1000_steps():
    """Two envs, same seed and actions: every returned dict equal at every step."""
    kw = dict(family="circular_crossing", num_pedestrians=4, max_cycles=1000, control_rate=20.0)
    a, b = CrowdEnv(**kw), CrowdEnv(**kw)
    oa, ia = a.reset(seed=7)
    ob, ib = b.reset(seed=7)
    assert ia == ib and oa.keys() == ob.keys()
    assert all(np.array_equal(oa[k], ob[k]) for k in oa)
    act_rng = np.random.default_rng(0)
    steps = 0
    while a.agents:
        acts = {ag: act_rng.uniform(-1.5, 1.5, 2).astype(np.float32) for ag in a.agents}
        ra, rb = a.step(acts), b.step(acts)
        for da, db in zip(ra, rb, strict=True):
            assert da.keys() == db.keys()
            for k in da:
                assert np.array_equal(da[k], db[k]), (steps, k)
        steps += 1
    assert steps == 1000
    # a different seed gives a different episode (the test can fail)
    c = CrowdEnv(**kw)
    oc, _ = c.reset(seed=8)
    assert not all(np.array_equal(oa[k], oc[k]) for k in oa)


# Largest overlap of two bodies (sum of radii minus centre distance) that the contact model
# allows, from `python bench/bench_soak.py` (1e5 env steps per row over random families and a
# family at the start-density cap; docs/simulator.md "Soak"): 7.4 cm robot-pedestrian and
# 5.7 cm between pedestrians under the built-in policies, 10.5 / 15.4 cm when every agent asks
# for three times its built-in command. Contacts start inside one 0.05 s physics step (a
# closing speed of 2 m/s is 10 cm per step) and pymunk then pushes the bodies apart.
OVERLAP_BUILTIN = 0.08
OVERLAP_X3 = 0.16


@pytest.mark.parametrize("scale, bound", [(1.0, OVERLAP_BUILTIN), (3.0, OVERLAP_X3)])
def test_bodies_overlap_at_most_the_soak_bound_and_limits_hold(scale, bound):
    fam = load_catalogue()["crowd_navigation"]
    worst, worst_robot = 0.0, 0.0
    for seed in (3, 4):
        env = CrowdEnv(spec=fam.sample(np.random.default_rng(seed)), max_cycles=80)
        env.reset(seed=0)
        while env.agents:
            env.step_array(env.builtin_actions() * scale)  # x3: ask for more than allowed
            d = np.linalg.norm(env.pos[:, None] - env.pos[None], axis=-1)
            over = env.radius[:, None] + env.radius[None] - d
            np.fill_diagonal(over, -np.inf)
            act = env.active[:, None] & env.active[None]
            worst = max(worst, float(over[act].max()))
            worst_robot = max(worst_robot, float(over[0, 1:][act[0, 1:]].max(initial=-np.inf)))
            speed = np.linalg.norm(env.vel, axis=1)
            assert (speed <= env.max_speed + 0.35).all()  # contact impulses may add a little
    assert worst_robot <= worst < bound
    if scale > 1:
        assert worst > 0.0  # driven hard these crowds do touch: the bound is tested, not vacuous


def test_user_policy_replaces_builtin():
    fam = load_catalogue()["frontal_approach"]
    spec = fam.sample(np.random.default_rng(0))
    env = CrowdEnv(spec=spec, max_cycles=30)
    ro = rollout(env, policies={"robot": lambda obs: np.zeros(2)}, seed=0)
    # a robot commanded to stand decelerates to rest and then does not move
    assert np.linalg.norm(ro.tracks[0, -1, :2] - ro.tracks[0, -5, :2]) < 1e-3
    free = rollout(CrowdEnv(spec=spec, max_cycles=30), seed=0)
    assert np.linalg.norm(free.tracks[0, -1, :2] - free.tracks[0, 0, :2]) > 1.5
    with pytest.raises(KeyError):
        rollout(env, policies={"nobody": lambda o: o})


@pytest.mark.parametrize("mode", ["human", "bogus", "RGB_ARRAY"])
def test_unknown_render_mode_is_refused(mode):
    with pytest.raises(UserError, match="render_mode"):
        make(render_mode=mode)


def test_agents_missing_from_actions_keep_their_behaviour():
    """Leaving a pedestrian out of step()'s actions (or giving None) is the same as giving it
    its built-in action; agents that are given an action take it."""
    kw = dict(family="frontal_approach", num_pedestrians=2, max_cycles=40)
    a, b = CrowdEnv(**kw), CrowdEnv(**kw)
    a.reset(seed=3)
    b.reset(seed=3)
    robot_cmd = np.array([0.3, 0.0], np.float32)
    while a.agents:
        # a: robot only (ped_0 missing, ped_1 None); b: the built-in actions given explicitly
        oa = a.step({"robot": robot_cmd, "ped_1": None})
        v = b.builtin_actions()
        v[0] = robot_cmd
        ob = b.step_array(v)
        for da, db in zip(oa, ob, strict=True):
            assert da.keys() == db.keys()
            for k in da:
                assert np.array_equal(da[k], db[k])
    # the pedestrians walked (a missing agent no longer stands still); the robot took its command
    assert np.linalg.norm(a.pos[1] - a.spec_now.pos[1]) > 2.0
    assert np.allclose(a.vel[0], robot_cmd, atol=0.1)


def test_a_family_that_cannot_draw_the_forced_count_is_named():
    from short_family import parting_rows

    from stars.errors import UserError

    with pytest.raises(UserError, match=r"family parting_rows drew \d pedestrians for num_pedestrians=4"):
        CrowdEnv(family=parting_rows(), num_pedestrians=4).reset(seed=0)
