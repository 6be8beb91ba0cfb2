"""CrowdVectorEnv: B episodes in lockstep equal B lone CrowdEnvs, step for step."""

import numpy as np
import pytest

from scenarios.catalogue import load_catalogue
from sim.env import CrowdEnv
from sim.geometry import DENSE_MAX
from sim.vector import CrowdVectorEnv
from sim.world import shape_key
from stars.errors import UserError

CAT = load_catalogue()


def _specs(family, n_ped, b, seed=0):
    rng = np.random.default_rng(seed)
    return [CAT[family].sample(rng, num_pedestrians=n_ped) for _ in range(b)]


def _lone_steps(spec, robot_acts, max_cycles):
    env = CrowdEnv(spec=spec, max_cycles=max_cycles)
    obs, _ = env.reset(seed=0)
    out = [np.stack([obs[a] for a in env.possible_agents])]
    for act in robot_acts:
        obs, rew, term, trunc, info = env.step({"robot": act})  # pedestrians: built-in
        out.append((np.stack([obs[a] for a in env.possible_agents]), rew["robot"], info["robot"]["contact"],
                    info["robot"]["goal_reached"], trunc["robot"], env.pos.copy()))
    return out


@pytest.mark.parametrize("family,n_ped", [("crowd_navigation", 6), ("door_queue", 5), ("intersection", 3)])
def test_lockstep_equals_lone_envs_bit_for_bit(family, n_ped):
    """Observations, rewards, contacts and positions of every episode are a lone env's, exactly
    (families with walls, via points and a one-pedestrian-or-more crowd)."""
    b, cycles = 3, 25
    specs = _specs(family, n_ped, b)
    assert len({shape_key(s) for s in specs}) == 1
    acts = np.random.default_rng(1).uniform(-1.2, 1.2, (cycles, b, 2))
    venv = CrowdVectorEnv(specs=specs, max_cycles=cycles)
    obs0, _ = venv.reset()
    lone = [_lone_steps(s, acts[:, e], cycles) for e, s in enumerate(specs)]
    for e in range(b):
        assert np.array_equal(obs0[e], lone[e][0])
    for t in range(cycles):
        v = np.full((b, n_ped + 1, 2), np.nan)
        v[:, 0] = acts[t]
        obs, rew, term, trunc, info = venv.step(v)
        for e in range(b):
            o, r, c, g, tr, pos = lone[e][t + 1]
            assert np.array_equal(obs[e], o), (family, t, e)
            assert rew[e, 0] == r and not rew[e, 1:].any()
            assert info["contact"][e] == c and info["goal_reached"][e] == g
            assert trunc[e].all() == tr and not term.any()
            assert np.array_equal(venv.pos[e], pos)
    assert trunc.all()
    with pytest.raises(RuntimeError, match="reset"):
        venv.step(None)


def test_builtin_everyone_equals_lone_envs_at_crowd_size():
    """``step(None)``: every agent on its built-in behaviour, 30 pedestrians."""
    specs = _specs("crowd_navigation", 30, 2, seed=4)
    venv = CrowdVectorEnv(specs=specs, max_cycles=15)
    venv.reset()
    envs = [CrowdEnv(spec=s, max_cycles=15) for s in specs]
    for env in envs:
        env.reset(seed=0)
    for _ in range(15):
        obs = venv.step(None)[0]
        for e, env in enumerate(envs):
            o = env.step({})[0]
            assert np.array_equal(obs[e], np.stack([o[a] for a in env.possible_agents]))


def test_above_the_dense_limit_a_batch_agrees_with_sparse_lone_envs():
    """Above DENSE_MAX agents a lone env forms sparse pairs and a batch dense ones: the same
    pairs, sums that may differ in the last bits (sim.geometry), so the steps agree closely."""
    n_ped = DENSE_MAX + 4
    specs = _specs("crowd_navigation", n_ped, 2, seed=2)
    venv = CrowdVectorEnv(specs=specs, max_cycles=5)
    obs = venv.reset()[0]
    envs = [CrowdEnv(spec=s, max_cycles=5) for s in specs]
    for e, env in enumerate(envs):
        o = env.reset(seed=0)[0]
        assert np.array_equal(obs[e], np.stack([o[a] for a in env.possible_agents]))
    for _ in range(5):
        obs = venv.step(None)[0]
        for e, env in enumerate(envs):
            o = env.step({})[0]
            np.testing.assert_allclose(obs[e], np.stack([o[a] for a in env.possible_agents]), atol=1e-5)


def test_spaces_are_fixed_objects_and_hold_the_observations():
    venv = CrowdVectorEnv(num_envs=4, family="robot_crowding", num_pedestrians=5, max_cycles=6)
    assert venv.observation_space is venv.observation_space
    assert venv.single_observation_space is venv.single_observation_space
    assert venv.observation_space.shape == (4, 6, venv.obs_dim)
    assert venv.action_space.shape == (4, 6, 2)
    obs, _ = venv.reset(seed=3)
    assert obs.dtype == np.float32 and venv.observation_space.contains(obs)
    for _ in range(6):
        obs = venv.step(venv.action_space.sample())[0]
        assert venv.observation_space.contains(obs)


def test_the_same_seed_gives_the_same_bytes():
    def run(seed):
        venv = CrowdVectorEnv(num_envs=3, family="circular_crossing", num_pedestrians=4, max_cycles=10)
        out = [venv.reset(seed=seed)[0]]
        for _ in range(10):
            out.append(venv.step(None)[0])
        return np.stack(out).tobytes()

    assert run(7) == run(7)
    assert run(7) != run(8)


def test_bad_input_is_refused_by_name():
    with pytest.raises(UserError, match="unknown family 'nope'"):
        CrowdVectorEnv(family="nope")
    with pytest.raises(UserError, match="num_envs must be >= 1"):
        CrowdVectorEnv(num_envs=0)
    with pytest.raises(UserError, match="control_rate 7"):
        CrowdVectorEnv(control_rate=7.0)
    a = CAT["frontal_approach"].sample(np.random.default_rng(0), num_pedestrians=1)
    b = CAT["frontal_approach"].sample(np.random.default_rng(0), num_pedestrians=2)
    with pytest.raises(UserError, match="differ in shape"):
        CrowdVectorEnv(specs=[a, b])
    with pytest.raises(UserError, match="num_envs 3 but 1 specs"):
        CrowdVectorEnv(num_envs=3, specs=[a])
    # crowd_parting's crowd size varies between samples: one vector env cannot hold them
    venv = CrowdVectorEnv(num_envs=16, family="crowd_parting", num_pedestrians=8)
    with pytest.raises(UserError, match="crowd_parting"):
        venv.reset(seed=0)
    venv = CrowdVectorEnv(num_envs=2, family="frontal_approach", num_pedestrians=2)
    venv.reset(seed=0)
    with pytest.raises(UserError, match=r"actions of shape \(2, 2\), expected \(2, 3, 2\)"):
        venv.step(np.zeros((2, 2)))
