"""`stars/CrowdNav-v0`: Gymnasium's env checker, registration, and the metrics on hand-built episodes."""

import math
import subprocess
import sys
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import sim  # noqa: F401  (registers stars/CrowdNav-v0)
from scenarios.catalogue import EpisodeSpec
from sim.crowdnav import INFO_KEYS, CrowdNavEnv, CrowdNavReward, goal_seeking_action
from stars.errors import UserError

R_ROBOT, R_PED, V = 0.3, 0.25, 1.0


def spec(pos, goals, speed=None, delay=None, walls=None):
    """An episode by hand: agent 0 is the robot; ``goals[i]`` is one waypoint (the goal)."""
    pos = np.asarray(pos, float)
    n = len(pos)
    speed = np.array([V] + [0.0] * (n - 1)) if speed is None else np.asarray(speed, float)
    return EpisodeSpec(
        family="hand", layout="open", walls=np.zeros((0, 4)) if walls is None else np.asarray(walls, float),
        pos=pos, waypoints=np.asarray(goals, float)[:, None, :], speed=speed,
        radius=np.array([R_ROBOT] + [R_PED] * (n - 1)), mass=np.array([30.0] + [70.0] * (n - 1)),
        # pedestrians of speed 0 are held still by a speed limit of 0
        max_speed=np.where(np.arange(n) == 0, 1.2 * speed, speed),
        max_accel=np.array([1.5] + [2.5] * (n - 1)),
        delay=np.zeros(n) if delay is None else np.asarray(delay, float),
        modes=np.array([-1] + [2] * (n - 1)), group=np.arange(n), style={}, noise_seed=7)


def run(env, policy=goal_seeking_action, seed=0):
    obs, info = env.reset(seed=seed)
    rewards, infos, done = [], [], False
    while not done:
        obs, r, term, trunc, info = env.step(policy(obs))
        assert env.observation_space.contains(obs)
        rewards.append(r)
        infos.append(info)
        done = term or trunc
    return np.array(rewards), infos, term, trunc


def test_check_env_passes_with_only_the_box_range_advice():
    env = gymnasium.make("stars/CrowdNav-v0", family="circular_crossing", seed=0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    messages = [str(w.message) for w in caught]
    # the action is a velocity in m/s, deliberately not normalised to [-1, 1]
    assert all("symmetric and normalized" in m for m in messages), messages


def test_make_without_importing_sim_by_module_prefix():
    code = ("import gymnasium, sys; e = gymnasium.make('sim:stars/CrowdNav-v0', family='intersection', seed=1); "
            "o, i = e.reset(); assert o.shape == (54,) and set(i) >= {'success', 'path_length_ratio'}; print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


def test_spaces_and_seeding():
    env = gymnasium.make("stars/CrowdNav-v0", family="frontal_approach", num_pedestrians=3, seed=5)
    assert env.observation_space.shape == (54,) and env.action_space.shape == (2,)
    a, _ = env.reset()
    b, _ = env.reset(seed=5)  # the constructor's seed is the first reset's
    c, _ = env.reset(seed=6)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    ra, ia, _, _ = run(env.unwrapped, seed=11)
    rb, ib, _, _ = run(env.unwrapped, seed=11)
    assert np.array_equal(ra, rb) and ia == ib


def test_straight_walk_alone_has_path_length_ratio_one():
    # robot alone (one pedestrian that never appears), 10 m straight east
    env = CrowdNavEnv(episode=spec([[0, 0], [50, 50]], [[10, 0], [60, 50]], delay=[0, 1e9]))
    rewards, infos, term, trunc = run(env)
    end = infos[-1]
    assert set(end) == set(INFO_KEYS)
    assert term and not trunc and end["success"] and not end["collision"] and not end["timeout"]
    assert end["path_length_ratio"] == pytest.approx(1.0, abs=0.01)
    # it stops within its radius of the goal: path 10 - 0.3 m, at most one 0.1 s step short
    assert 9.7 - 1e-6 <= end["path_length"] <= 9.7 + 0.1 + 1e-3
    assert end["time"] == pytest.approx(9.7 / V, abs=0.15)
    assert math.isinf(end["min_distance"]) and end["intrusion_time"] == 0.0
    assert rewards[-1] == 1.0 and (rewards[:-1] == 0).all()  # CrowdNav's sparse reward


def test_driven_into_a_standing_pedestrian_collides():
    env = CrowdNavEnv(episode=spec([[0, 0], [3, 0]], [[10, 0], [3, 20]]))
    rewards, infos, term, _ = run(env)
    end = infos[-1]
    assert term and end["collision"] and not end["success"] and not end["timeout"] and not end["wall_collision"]
    assert rewards[-1] == -0.25
    assert end["min_distance"] < 0.02
    # surface gap 2.45 - 0.1 k after k steps at 1 m/s: contact (< 2 cm) at k = 25; inside the
    # 0.2 m personal space from k = 23 (gaps 0.15, 0.05, then the contact step)
    assert end["time"] == pytest.approx(2.5, abs=0.1 + 1e-9)
    assert end["intrusion_time"] == pytest.approx(0.3, abs=0.1 + 1e-9)


def test_driven_into_a_wall_collides_with_the_wall():
    # a wall across the route at x = 4: surface gap 4 - 0.3 = 3.7 m, contact (< 2 cm) at 3.7 s
    env = CrowdNavEnv(episode=spec([[0, 0], [50, 50]], [[10, 0], [60, 50]], delay=[0, 1e9],
                                   walls=[[4, -3, 4, 3]]))
    rewards, infos, term, _ = run(env)
    end = infos[-1]
    assert term and end["collision"] and end["wall_collision"] and not end["success"]
    assert rewards[-1] == -0.25 and math.isinf(end["min_distance"])  # no pedestrian was near
    assert end["time"] == pytest.approx(3.7, abs=0.1 + 1e-9)


def test_passing_close_counts_intrusion_time_and_min_distance():
    # a standing pedestrian 0.1 m beside the robot's straight line (surface gap 0.1 m at closest)
    d = R_ROBOT + R_PED + 0.1
    env = CrowdNavEnv(episode=spec([[0, 0], [5, d]], [[10, 0], [5, 30]]))
    rewards, infos, term, _ = run(env)
    end = infos[-1]
    assert term and end["success"] and not end["collision"]
    assert 0.1 - 1e-4 <= end["min_distance"] <= 0.1 + 0.01  # sampled every 0.1 m
    # gap < 0.2 m while |x - 5| < sqrt((0.2 + R)^2 - (0.1 + R)^2), R = both radii
    span = 2 * math.sqrt((0.2 + R_ROBOT + R_PED) ** 2 - d**2) / V
    assert end["intrusion_time"] == pytest.approx(span, abs=0.1 + 1e-9)
    # CrowdNav's discomfort penalty (gap - 0.2) * 0.5 * dt at the robot's x = 0.1 k
    x = 0.1 * np.arange(1, len(rewards))
    gap = np.hypot(x - 5, d) - R_ROBOT - R_PED
    expect = np.where(gap < 0.2, (gap - 0.2) * 0.5 * 0.1, 0.0)
    assert np.allclose(rewards[:-1], expect, atol=1e-5) and (expect < 0).sum() == 7
    assert (rewards[:-1] < 0).sum() * 0.1 == pytest.approx(end["intrusion_time"])


def test_detour_raises_the_ratio_and_timeout_truncates():
    # a policy that walks at 45 degrees off the goal bearing never arrives: timeout at 3 s
    env = CrowdNavEnv(episode=spec([[0, 0], [50, 50]], [[10, 0], [60, 50]], delay=[0, 1e9]), time_limit=3.0)

    def skew(obs):
        a = goal_seeking_action(obs)
        c = s = math.sqrt(0.5)
        return np.array([c * a[0] - s * a[1], s * a[0] + c * a[1]], np.float32)

    _, infos, term, trunc = run(env, skew)
    end = infos[-1]
    assert trunc and not term and end["timeout"] and not end["success"] and len(infos) == 30
    assert end["time"] == pytest.approx(3.0)


def test_body_and_world_frames():
    # the robot heads north: body (v, 0) is world (0, v)
    sp = spec([[0, 0], [50, 50]], [[0, 10], [60, 50]], delay=[0, 1e9])
    body = CrowdNavEnv(episode=sp, time_limit=2.0)
    world = CrowdNavEnv(episode=sp, time_limit=2.0, action_frame="world")
    _, ib, _, _ = run(body, lambda o: np.array([V, 0.0], np.float32))
    _, iw, _, _ = run(world, lambda o: np.array([0.0, V], np.float32))
    assert len(ib) == len(iw) == 20
    assert all(a == pytest.approx(b, rel=1e-9, abs=1e-9) for a, b in zip(ib, iw, strict=True))
    assert ib[-1]["path_length"] == pytest.approx(2.0, abs=0.02)
    state = body.sim.state().reshape(-1, 8)
    assert abs(state[0, 0]) < 1e-3 and state[0, 1] == pytest.approx(2.0, abs=0.02)


def test_progress_term_and_rgb_render():
    sp = spec([[0, 0], [50, 50]], [[10, 0], [60, 50]], delay=[0, 1e9])
    env = CrowdNavEnv(episode=sp, reward=CrowdNavReward(progress=1.0), render_mode="rgb_array")
    rewards, _, _, _ = run(env)
    # progress telescopes to the route length covered: 10 m minus the final gap to the goal
    final_gap = np.linalg.norm(env.sim.state().reshape(-1, 8)[0, :2] - [10, 0])
    assert rewards.sum() == pytest.approx(1.0 + 10.0 - final_gap, abs=1e-3)
    img = env.render()
    assert img.dtype == np.uint8 and img.shape == (320, 320, 3)


@pytest.mark.parametrize("kw, needle", [
    ({"render_mode": "human"}, "render_mode"),
    ({"render_mode": "bogus"}, "render_mode"),
    ({"action_frame": "polar"}, "action_frame"),
    ({"time_limit": 0}, "time_limit"),
    ({"family": "nope"}, "nope"),
])
def test_bad_arguments_raise_a_clear_error(kw, needle):
    with pytest.raises(UserError, match=needle):
        CrowdNavEnv(**kw)


def test_step_after_the_end_raises():
    env = CrowdNavEnv(episode=spec([[0, 0], [50, 50]], [[10, 0], [60, 50]], delay=[0, 1e9]), time_limit=0.1)
    env.reset(seed=0)
    env.step(np.zeros(2, np.float32))
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(2, np.float32))
