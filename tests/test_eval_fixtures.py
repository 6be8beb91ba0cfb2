"""The evaluation-registry refactor changed no number: every report equals the fixture written
before it (`tests/fixtures/evaluation/make_fixtures.py`); since then, only the edge-aware rows
(beyond the paper, on by default for node tasks) and the context certificate of node tasks
(`extra["certificate"]`) were added."""

from __future__ import annotations

import csv
import hashlib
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


EDGE = " (edge-aware)"
"""The rows added since the fixture (docs/architecture.md, "Differences from the fixtures"): the
edge-aware node readout of every run and random encoder, on node tasks, on by default."""


def _method(line: str) -> str:
    return next(csv.reader([line]))[0]


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_results_csv_equals_the_fixture(outputs, name):
    lines, want = outputs[name]["csv"].splitlines(), EXPECTED[name]["csv"].splitlines()
    got = [ln for ln in lines if not _method(ln).endswith(EDGE)]
    assert got == want  # a row-by-row diff on failure
    assert hashlib.sha256("".join(ln + "\n" for ln in got).encode()).hexdigest() == EXPECTED[name]["csv_sha256"]
    # the added rows: one per row of the paper's node readout of each run and random encoder
    node_tasks = {t["name"] for t in EXPECTED[name].get("tasks", []) if t["level"] == "node"}
    added = list(csv.reader(ln for ln in lines if _method(ln).endswith(EDGE)))
    paper = {row[0] + EDGE for row in csv.reader(want[1:]) if row[1] in node_tasks
             and row[0].startswith(("STARS-", "Random encoder")) and " only)" not in row[0]}
    assert {row[0] for row in added} == paper
    assert {row[1] for row in added} <= node_tasks


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(k for k in EXPECTED if "methods" in EXPECTED[k]))
@pytest.mark.parametrize("key", fx.JSON_KEYS)
def test_results_json_equals_the_fixture(outputs, name, key):
    got = outputs[name][key]
    if key == "methods":
        got = [m for m in got if not m.endswith(EDGE)]
    if key == "extra" and "certificate" in got:  # added since, for node tasks (the report's certificate)
        got = {k: v for k, v in got.items() if k != "certificate"}
        assert "certificate" not in EXPECTED[name][key]
    assert got == EXPECTED[name][key]
