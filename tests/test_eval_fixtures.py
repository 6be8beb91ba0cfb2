"""The evaluation-registry refactor changed no number: every report equals the fixture written
before it (`tests/fixtures/evaluation/make_fixtures.py`); since then, only the edge-aware rows
(beyond the paper, on by default for node tasks) and the context certificate of node tasks
(`extra["certificate"]`) were added."""

from __future__ import annotations

import csv
import hashlib
import json
import math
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


CPU_DEPENDENT = "Linear (raw)"
"""A method whose numbers depend on the CPU, not on the code: the linear probe on the raw inputs
(about 1,900 values per node) reads the edge features' last bits, which numpy's SIMD
transcendental functions and summation orders set per instruction set, and on the fixtures'
few-item splits a last-bit change of that many inputs flips predictions. Measured on an AMD
EPYC against the Intel Xeon the fixtures were written on (2026-12-16): 25-99 of its rows per
report differed, every other method's row was equal, byte for byte. Its rows are compared by
key (method, task, metric, fraction, seed), with values in [0, 1]."""


def _split_cpu_dependent(lines):
    keep = [ln for ln in lines if _method(ln) != CPU_DEPENDENT]
    keys = [ln.rsplit(",", 1) for ln in lines if _method(ln) == CPU_DEPENDENT]
    return keep, keys


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_results_csv_equals_the_fixture(outputs, name):
    lines, want = outputs[name]["csv"].splitlines(), EXPECTED[name]["csv"].splitlines()
    got = [ln for ln in lines if not _method(ln).endswith(EDGE)]
    if hashlib.sha256("".join(ln + "\n" for ln in got).encode()).hexdigest() != EXPECTED[name]["csv_sha256"]:
        # another CPU than the fixtures': every row but the CPU-dependent method's, byte for byte
        (got_rows, got_raw), (want_rows, want_raw) = _split_cpu_dependent(got), _split_cpu_dependent(want)
        assert got_rows == want_rows  # a row-by-row diff on failure
        assert [k for k, _ in got_raw] == [k for k, _ in want_raw]
        assert all(0.0 <= float(v) <= 1.0 for _, v in got_raw)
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
    assert _close(got, EXPECTED[name][key]), (got, EXPECTED[name][key])


def _close(got, want) -> bool:
    """Equal, floats to float32 rounding (rel 1e-5): the latent-space silhouettes are computed in
    float32, whose last bits move with the CPU's summation order (1e-7 apart on an AMD EPYC)."""
    if isinstance(want, float) and isinstance(got, (int, float)):
        return math.isclose(got, want, rel_tol=1e-5, abs_tol=1e-7)
    if isinstance(want, dict):
        return isinstance(got, dict) and got.keys() == want.keys() and all(_close(got[k], want[k]) for k in want)
    if isinstance(want, list):
        return isinstance(got, list) and len(got) == len(want) and all(map(_close, got, want))
    return got == want
