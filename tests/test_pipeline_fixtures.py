"""The one-pipeline refactor changed no output: stores and losses equal the fixtures written
before it (`tests/fixtures/pipeline/make_fixtures.py`; docs/architecture.md lists any
difference)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from fixtures import maker

HERE = Path(__file__).parent / "fixtures" / "pipeline"
fx = maker("pipeline")
# the fixtures predate robot style profiles: `--robot-style family` is the generator of then
# (docs/architecture.md, "Differences from the fixtures")
fx.COMMANDS["generate"] = [*fx.COMMANDS["generate"], "--robot-style", "family"]
EXPECTED = json.loads((HERE / "expected.json").read_text())


@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    return fx.run_all(tmp_path_factory.mktemp("pipeline"))


@pytest.mark.parametrize("name", sorted(fx.COMMANDS))
def test_store_contents_equal_the_fixture(outputs, name):
    assert outputs["stores"][name]["content_sha256"] == EXPECTED["stores"][name]["content_sha256"]


def test_first_20_losses_equal_the_fixture(outputs):
    def strip(rows):
        return [{k: r[k] for k in ("epoch", "train", "val", "beta", "lr")} for r in rows]

    assert len(outputs["losses"]) == 20
    got, want = strip(outputs["losses"]), strip(EXPECTED["losses"])
    # equal to float32 rounding: the stores are equal byte for byte, but torch's float32 kernels
    # sum in an order set by the CPU's instruction set (4e-7 apart on an AMD EPYC, 2026-12-16)
    for g, w in zip(got, want, strict=True):
        assert (g["epoch"], g["beta"], g["lr"]) == (w["epoch"], w["beta"], w["lr"])
        for part in ("train", "val"):
            assert g[part].keys() == w[part].keys()
            assert all(math.isclose(g[part][k], w[part][k], rel_tol=1e-5) for k in w[part]), (g, w)
