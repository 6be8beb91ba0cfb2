"""The simulator's trajectories equal those recorded before its step was rewritten
(`tests/fixtures/sim/make_fixtures.py`), to the tolerance of docs/simulator.md."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from fixtures import maker

HERE = Path(__file__).parent / "fixtures" / "sim"
fx = maker("sim")
EXPECTED = np.load(HERE / "trajectories.npz")
ATOL_M = 1e-6
"""Positions and headings agree to a micrometre (float summation order may differ)."""


@pytest.fixture(scope="module")
def replay():
    return dict(fx.episodes())


def test_every_recorded_episode_is_replayed(replay):
    keys = {k.rsplit("/", 1)[0] for k in EXPECTED.files}
    assert keys == set(replay)


@pytest.mark.parametrize("field", ["valid", "modes", "engaged"])
def test_masks_modes_and_engagement_are_equal(replay, field):
    for key, ro in replay.items():
        np.testing.assert_array_equal(getattr(ro, field), EXPECTED[f"{key}/{field}"], err_msg=key)


def test_tracks_agree_to_tolerance(replay):
    for key, ro in replay.items():
        exp = EXPECTED[f"{key}/tracks"]
        assert ro.tracks.shape == exp.shape, key
        d = ro.tracks - exp
        d[..., 2] = (d[..., 2] + np.pi) % (2 * np.pi) - np.pi
        assert np.abs(d).max() <= ATOL_M, key
