"""Importers of recorded trajectories into STARS stores.

One path for every source (docs/architecture.md, "Data path"):

- :mod:`stars.datasets.table`: the observation table every reader fills (one row per agent and
  time); :mod:`stars.datasets.grid`: a recording on its time grid, by the observed rows;
  :mod:`stars.datasets.windows`: ``cut_windows(table, WindowSpec)``, the windows;
- readers: :mod:`stars.datasets.csv` (the bring-your-own CSV format, ``stars import csv``;
  :mod:`stars.datasets.frames` for robot-frame recordings), :mod:`stars.datasets.navwareset`
  and :mod:`stars.datasets.eth_ucy` (the real-data importers, shared pieces in
  :mod:`stars.datasets.realdata`);
- :mod:`stars.datasets.pairs`: the labelled-pair listing; :mod:`stars.datasets.navwareset_metrics`:
  the published NavWareSet robot metrics.

Every importer module exposes ``add_arguments(parser)`` and ``run(args) -> int`` for
``stars import <format>``.
"""
