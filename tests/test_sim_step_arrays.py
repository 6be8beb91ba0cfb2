"""The simulator step works in place where it can; what it hands out stays as it was.

The step reuses buffers and updates arrays in place for speed (sim.world, sim.behaviours,
sim.env), and replaces Python-float operands by 0-d arrays. These tests check the two things
that makes easy to break: arrays a caller got before a step (state, observations, its own
actions) keep their values after it, and a 0-d operand gives the Python float's bits.
"""

from __future__ import annotations

import numpy as np

from scenarios.catalogue import load_catalogue
from sim.env import CrowdEnv
from sim.geometry import _c
from sim.world import World


def _env(seed: int = 3) -> CrowdEnv:
    spec = load_catalogue()["crowd_navigation"].sample(np.random.default_rng(seed), num_pedestrians=6)
    env = CrowdEnv(spec=spec, max_cycles=50)
    env.reset(seed=seed)
    return env


def test_state_handed_out_before_a_step_keeps_its_values():
    env = _env()
    for _ in range(5):
        env.step_array(env.builtin_actions())
    got = {"pos": env.pos, "vel": env.vel, "heading": env.heading, "active": env.active}
    kept = {k: v.copy() for k, v in got.items()}
    obs, *_ = env.step_array(env.builtin_actions())
    obs_kept = {a: o.copy() for a, o in obs.items()}
    for _ in range(3):
        env.step_array(env.builtin_actions())
    assert not np.array_equal(env.pos, kept["pos"])  # the state did move on
    for k, v in got.items():
        np.testing.assert_array_equal(v, kept[k], err_msg=k)
    for a, o in obs.items():
        np.testing.assert_array_equal(o, obs_kept[a], err_msg=a)


def test_the_callers_actions_are_not_written_to():
    env = _env()
    n = len(env.possible_agents)
    v = np.full((n, 2), 9.0)  # above the action bound and every max speed
    v[1] = np.nan
    before = v.copy()
    env.step_array(v)
    np.testing.assert_array_equal(v, before)
    world = World([env.spec_now])
    vb = np.full((1, n, 2), -9.0)
    world.advance(vb)
    assert (vb == -9.0).all()


def test_a_0d_operand_gives_the_python_floats_bits():
    rng = np.random.default_rng(0)
    a = np.concatenate([rng.normal(size=500) * 10.0 ** rng.integers(-12, 12, 500), [0.0, -0.0, np.inf, -np.inf]])
    for x in (0.0, 1e-9, 0.35, -0.18, 2.0, np.pi, 2 * np.pi, 7.0):
        cx = _c(x)
        for op in (np.add, np.subtract, np.multiply, np.divide, np.maximum, np.minimum, np.remainder):
            with np.errstate(all="ignore"):
                want, got = op(a, x), op(a, cx)
                want_l, got_l = op(x, a), op(cx, a)
            assert got.dtype == want.dtype == np.float64
            # bit for bit, signed zeros and NaN payloads included
            assert np.array_equal(got.view(np.int64), want.view(np.int64)), (op.__name__, x)
            assert np.array_equal(got_l.view(np.int64), want_l.view(np.int64)), (op.__name__, x)
        assert np.array_equal(a < cx, a < x) and np.array_equal(a > cx, a > x)
    assert not _c(1.0).flags.writeable  # a shared constant cannot be written by accident


def test_whole_number_and_numpy_parameters_step_as_their_floats():
    # BehaviourParams' float fields given as an int or a NumPy float: the same trajectories
    from sim.params import BehaviourParams

    def run(**kw):
        env = CrowdEnv(family="companion_follower", params=BehaviourParams(**kw), num_pedestrians=6)
        env.reset(seed=3)
        for _ in range(20):
            env.step_array(env.builtin_actions())
        return env.pos.copy(), env.vel.copy()

    ref = run(arrive=1.0, agent_cutoff=3.0)
    for kw in (dict(arrive=1, agent_cutoff=3), dict(arrive=np.float64(1.0), agent_cutoff=np.float32(3.0))):
        got = run(**kw)
        assert all(np.array_equal(a, b) for a, b in zip(got, ref, strict=True)), kw
