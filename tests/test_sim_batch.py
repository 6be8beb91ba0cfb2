"""Batched rollouts (many episodes of one shape in lockstep) equal single ones bit for bit."""

import numpy as np
import pytest

from scenarios.catalogue import load_catalogue
from sim.env import CrowdEnv
from sim.generate import WindowSettings, _Worker, control_setup, parse_label_mix, simulate_batch
from sim.rollout import rollout, rollout_batch
from sim.world import World, shape_key

CAT = load_catalogue()


def _same(a, b):
    return (np.array_equal(a.tracks, b.tracks) and np.array_equal(a.valid, b.valid)
            and np.array_equal(a.engaged, b.engaged) and a.contacts == b.contacts
            and a.robot_return == b.robot_return and np.array_equal(a.robot_attrs, b.robot_attrs))


@pytest.mark.parametrize("mix", ["balanced", "natural"])
def test_batched_windows_equal_windows_alone(mix):
    cfg = WindowSettings(scenarios=tuple(sorted(CAT)), seed=5, label_mix=parse_label_mix(mix))
    specs = [_Worker(cfg)._episode(i)[3] for i in range(48)]
    keys = [shape_key(s) for s in specs]
    assert max(keys.count(k) for k in keys) >= 4  # some batches really hold several episodes
    batch = simulate_batch(specs)
    for s, b in zip(specs, batch, strict=True):
        assert b.spec is s and _same(b, simulate_batch([s])[0]), s.family


def test_batch_equals_the_pettingzoo_env():
    """rollout_batch and a CrowdEnv rollout of the same episode agree exactly."""
    control, every, _, cycles = control_setup(5.0, 8.0)
    specs = [CAT["robot_crowding"].sample(np.random.default_rng(s)) for s in range(6)]
    specs = [s for s in specs if shape_key(s) == shape_key(specs[0])]
    for s, b in zip(specs, rollout_batch(specs, control, cycles, every), strict=True):
        env = CrowdEnv(spec=s, control_rate=control, max_cycles=cycles)
        assert _same(rollout(env, seed=0, record_every=every), b)


def test_world_refuses_episodes_of_different_shapes():
    a = CAT["frontal_approach"].sample(np.random.default_rng(0), num_pedestrians=1)
    b = CAT["frontal_approach"].sample(np.random.default_rng(0), num_pedestrians=2)
    with pytest.raises(ValueError, match="shapes"):
        World([a, b])


def test_direct_pymunk_calls_equal_the_public_api(monkeypatch):
    """The world's direct C calls into pymunk give the trajectories of pymunk's public API."""
    import sim.world as world

    assert world.DIRECT is not None  # pymunk as pinned exposes them; else the public API serves
    specs = [CAT[f].sample(np.random.default_rng(1)) for f in ("crowd_navigation", "narrow_doorway")]
    fast = [rollout_batch([s], 10.0, 40, 2)[0] for s in specs]
    monkeypatch.setattr(world, "DIRECT", None)
    slow = [rollout_batch([s], 10.0, 40, 2)[0] for s in specs]
    for a, b in zip(fast, slow, strict=True):
        assert _same(a, b) and a.contacts + np.abs(a.tracks).sum() > 0
