"""Test-wide settings.

Hypothesis draws its examples from a fixed seed (``derandomize``): a property test explores the
same cases on every run and machine, so CI cannot pass one day and fail the next on a new draw.
Set ``HYPOTHESIS_PROFILE=explore`` to search with fresh random examples (and more of them).
"""

import os

import pytest
from hypothesis import settings

settings.register_profile("default", derandomize=True, deadline=None)
settings.register_profile("explore", max_examples=500, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))


@pytest.fixture(scope="session")
def pipeline_inputs(tmp_path_factory):
    """The small synthetic CSV / NavWareSet / ETH-UCY inputs of the pipeline fixtures, written
    afresh (tests/fixtures/pipeline/make_fixtures.py)."""
    from fixtures import maker

    root = tmp_path_factory.mktemp("pipeline-inputs")
    maker("pipeline").write_inputs(root)
    return root
