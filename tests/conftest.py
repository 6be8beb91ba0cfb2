"""Test-wide settings.

Hypothesis draws its examples from a fixed seed (``derandomize``): a property test explores the
same cases on every run and machine, so CI cannot pass one day and fail the next on a new draw.
Set ``HYPOTHESIS_PROFILE=explore`` to search with fresh random examples (and more of them).
"""

import os

from hypothesis import settings

settings.register_profile("default", derandomize=True, deadline=None)
settings.register_profile("explore", max_examples=500, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))
