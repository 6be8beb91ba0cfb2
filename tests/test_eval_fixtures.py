"""The evaluation-registry refactor changed no number: every report equals the fixture written
before it (`tests/fixtures/evaluation/make_fixtures.py`)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from fixtures import maker

HERE = Path(__file__).parent / "fixtures" / "evaluation"
fx = maker("evaluation")
EXPECTED = json.loads((HERE / "expected.json").read_text())


@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    return fx.run_all(tmp_path_factory.mktemp("evaluation"))


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_results_csv_equals_the_fixture(outputs, name):
    got, want = outputs[name]["csv"].splitlines(), EXPECTED[name]["csv"].splitlines()
    assert got == want  # a row-by-row diff on failure
    assert outputs[name]["csv_sha256"] == EXPECTED[name]["csv_sha256"]


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(k for k in EXPECTED if "methods" in EXPECTED[k]))
@pytest.mark.parametrize("key", fx.JSON_KEYS)
def test_results_json_equals_the_fixture(outputs, name, key):
    assert outputs[name][key] == EXPECTED[name][key]
