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


RECORDED = sorted({k.split("/", 1)[0] for k in EXPECTED.files})
CHANGED_FAMILIES = {
    "crowd_navigation": "its background walkers now cross the room along its sides, so that each is "
                        "seen long enough to be labelled (docs/architecture.md, 'Differences from the fixtures')",
}
"""Recorded families whose *scenario file* changed since (the simulator step did not)."""


@pytest.fixture(scope="module")
def replay():
    return dict(fx.episodes([n for n in RECORDED if n not in CHANGED_FAMILIES]))


def test_every_recorded_episode_is_replayed(replay):
    from scenarios.catalogue import load_catalogue

    keys = {k.rsplit("/", 1)[0] for k in EXPECTED.files}
    assert keys == set(replay) | {k for k in keys if k.split("/")[0] in CHANGED_FAMILIES}
    assert set(RECORDED) <= set(load_catalogue())  # no recorded family was dropped
    assert set(CHANGED_FAMILIES) <= set(RECORDED)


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
