"""Importers of recorded trajectories into STARS stores.

- :mod:`stars.datasets.windows`: cut long per-agent tracks of a group into windows (shared).
- :mod:`stars.datasets.csv`: the documented bring-your-own CSV format (``stars import csv``).
- :mod:`stars.datasets.navwareset`, :mod:`stars.datasets.eth_ucy`: the real-data importers.

Every importer module exposes ``add_arguments(parser)`` and ``run(args) -> int`` for
``stars import <format>``.
"""
