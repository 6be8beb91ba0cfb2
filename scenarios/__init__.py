"""The scenario catalogue: TOML scenario families over a few layouts, and their loader.

``load_catalogue()`` reads the built-in families (``scenarios/families/*.toml``) or any folder
or files a user names; every file is validated on load. ``Family.sample(rng)`` draws one
episode specification that ``sim`` turns into a simulation.

- :mod:`scenarios.spec` -- ``EpisodeSpec``, regions, group and robot specs, body constants;
- :mod:`scenarios.family` -- ``Family`` and its episode sampler;
- :mod:`scenarios.schema` -- the TOML validation (one check and error message per key);
- :mod:`scenarios.catalogue` -- loading, selection, focus weights (and the names above);
- :mod:`scenarios.layouts`, :mod:`scenarios.robot_styles` -- layouts, robot style profiles.
"""

from scenarios.catalogue import (  # noqa: F401
    FAMILIES_DIR,
    EpisodeSpec,
    Family,
    load_catalogue,
    load_family,
    select,
)
