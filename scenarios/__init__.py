"""The scenario catalogue: TOML scenario families over a few layouts, and their loader.

``load_catalogue()`` reads the built-in families (``scenarios/families/*.toml``) or any folder
or files a user names; every file is validated on load. ``Family.sample(rng)`` draws one
episode specification that ``sim`` turns into a simulation.
"""

from scenarios.catalogue import (  # noqa: F401
    FAMILIES_DIR,
    EpisodeSpec,
    Family,
    load_catalogue,
    load_family,
    select,
)
