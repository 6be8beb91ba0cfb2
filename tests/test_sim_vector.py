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
        # the robot's action given, NaN left out (its built-in one); pedestrians built-in
        obs, rew, term, trunc, info = env.step({} if np.isnan(act).any() else {"robot": act})
        out.append((np.stack([obs[a] for a in env.possible_agents]), rew["robot"], info["robot"]["contact"],
                    info["robot"]["goal_reached"], trunc["robot"], env.pos.copy(), env.gone.copy(),
                    env.wp_index.copy()))
    return out


# what each case's 150 steps are known to hold (asserted, so the comparison covers it):
# c contacts, g the robot reaching its goal, d pedestrians leaving at theirs, w via points
# passed, a delayed pedestrians appearing
@pytest.mark.parametrize("family,n_ped,events", [("crowd_navigation", 6, "cgd"), ("door_queue", 5, "gdw"),
                                                 ("narrow_doorway", 3, "cdw"), ("perpendicular_traffic", 4, "gda")])
def test_lockstep_equals_lone_envs_bit_for_bit(family, n_ped, events):
    """Observations, rewards, contacts, goals, positions, departures and via points of every
    episode are a lone env's, exactly, over 150 steps."""
    b, cycles = 3, 150
    specs = _specs(family, n_ped, b)
    assert len({shape_key(s) for s in specs}) == 1
    # the robot on its own policy in episode 0, pushed about at random for the first 40 steps
    # in the others (contacts), then on its own policy (goals)
    acts = np.full((cycles, b, 2), np.nan)
    acts[:40, 1:] = np.random.default_rng(1).uniform(-1.5, 1.5, (40, b - 1, 2))
    venv = CrowdVectorEnv(specs=specs, max_cycles=cycles)
    obs0, _ = venv.reset()
    lone = [_lone_steps(s, acts[:, e], cycles) for e, s in enumerate(specs)]
    for e in range(b):
        assert np.array_equal(obs0[e], lone[e][0])
    seen = np.zeros(5, int)  # contacts, goals, departures, via points passed, appearances
    hidden = ~venv.active
    for t in range(cycles):
        v = np.full((b, n_ped + 1, 2), np.nan)
        v[:, 0] = acts[t]
        obs, rew, term, trunc, info = venv.step(v)
        for e in range(b):
            o, r, c, g, tr, pos, gone, wp = lone[e][t + 1]
            assert np.array_equal(obs[e], o), (family, t, e)
            assert rew[e, 0] == r and not rew[e, 1:].any()
            assert info["contact"][e] == c and info["goal_reached"][e] == g
            assert trunc[e].all() == tr and not term.any()
            assert np.array_equal(venv.pos[e], pos) and np.array_equal(venv.gone[e], gone)
            assert np.array_equal(venv.world.wp_index[e], wp)
        seen += [info["contact"].sum(), info["goal_reached"].sum(), venv.gone.sum(),
                 (venv.world.wp_index > 0).sum(), (hidden & venv.active).sum()]
    assert trunc.all()
    assert all(seen["cgdwa".index(k)] > 0 for k in events), (family, seen)
    with pytest.raises(RuntimeError, match="reset"):
        venv.step(None)


def test_an_episode_that_gives_every_action_stays_equal_while_others_fall_back():
    """Fallbacks in one episode advance every episode's behaviours, but one that gives all its
    actions never reads them: it stays equal to a lone env."""
    specs = _specs("robot_crowding", 5, 2, seed=6)
    rng = np.random.default_rng(2)
    venv = CrowdVectorEnv(specs=specs, max_cycles=40)
    venv.reset()
    env = CrowdEnv(spec=specs[0], max_cycles=40)
    env.reset(seed=0)
    for _ in range(40):
        v = np.full((2, 6, 2), np.nan)
        v[0] = rng.uniform(-1, 1, (6, 2))  # episode 0: every action; episode 1: built-in
        obs = venv.step(v)[0]
        o = env.step({a: v[0, i] for i, a in enumerate(env.possible_agents)})[0]
        assert np.array_equal(obs[0], np.stack([o[a] for a in env.possible_agents]))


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
    spaces = (venv.observation_space, venv.single_observation_space, venv.action_space, venv.single_action_space)
    assert venv.observation_space.shape == (4, 6, venv.obs_dim) and venv.action_space.shape == (4, 6, 2)
    for seed in (3, 4):  # a reset makes no new spaces
        obs, _ = venv.reset(seed=seed)
        now = (venv.observation_space, venv.single_observation_space, venv.action_space, venv.single_action_space)
        assert all(a is b for a, b in zip(spaces, now, strict=True))
        assert obs.dtype == np.float32 and venv.observation_space.contains(obs)
        for _ in range(6):
            obs = venv.step(venv.action_space.sample())[0]
            assert venv.observation_space.contains(obs)


def test_reset_specs_option_and_advance():
    """``reset(options={"specs"})`` swaps the episodes; ``advance`` is ``step`` without
    observations (the same rewards and states)."""
    venv = CrowdVectorEnv(num_envs=2, family="frontal_approach", num_pedestrians=2, max_cycles=20)
    specs = _specs("frontal_approach", 2, 2, seed=9)
    other = CrowdVectorEnv(specs=specs, max_cycles=20)
    venv.reset(seed=0, options={"specs": specs})
    assert venv.specs_now == specs
    other.reset()
    for _ in range(20):
        r, c = venv.advance(None)
        _, rew, _, _, info = other.step(None)
        assert np.array_equal(r, rew[:, 0]) and np.array_equal(c, info["contact"])
        assert np.array_equal(venv.pos, other.pos)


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
    with pytest.raises(UserError, match="num_envs: expected a whole number >= 1, got 0"):
        CrowdVectorEnv(num_envs=0)
    with pytest.raises(UserError, match="control_rate 7"):
        CrowdVectorEnv(control_rate=7.0)
    a = CAT["frontal_approach"].sample(np.random.default_rng(0), num_pedestrians=1)
    b = CAT["frontal_approach"].sample(np.random.default_rng(0), num_pedestrians=2)
    with pytest.raises(UserError, match="differ in shape"):
        CrowdVectorEnv(specs=[a, b])
    with pytest.raises(UserError, match="num_envs 3 but 1 specs"):
        CrowdVectorEnv(num_envs=3, specs=[a])
    # a family whose forced total can come out short (tests/test_sim_env.py)
    from short_family import parting_rows

    venv = CrowdVectorEnv(num_envs=16, family=parting_rows(), num_pedestrians=4)
    with pytest.raises(UserError, match="family parting_rows drew"):
        venv.reset(seed=0)
    venv = CrowdVectorEnv(num_envs=2, family="frontal_approach", num_pedestrians=2)
    venv.reset(seed=0)
    with pytest.raises(UserError, match=r"actions of shape \(2, 2\), expected \(2, 3, 2\)"):
        venv.step(np.zeros((2, 2)))
    with pytest.raises(UserError, match="numeric array .* got dict"):
        venv.step({"robot": [1.0, 0.0]})
    with pytest.raises(UserError, match="unknown option"):
        venv.reset(options={"spec": a})
    with pytest.raises(UserError, match=r"options\['specs'\] is empty"):
        venv.reset(options={"specs": []})
    with pytest.raises(UserError, match="num_envs: expected a whole number >= 1, got 2.5"):
        CrowdVectorEnv(num_envs=2.5)
    with pytest.raises(UserError, match="specs or family"):
        CrowdVectorEnv(specs=[a], family="frontal_approach")
