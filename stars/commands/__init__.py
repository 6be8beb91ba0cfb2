"""CLI verb modules of the wiring layer: the data verbs (``stars import``, ``stars info``,
``stars merge``) and the quickstart, which orchestrates every part (docs/architecture.md).

Each exposes ``add_arguments(parser)`` and ``run(args) -> int`` (see :mod:`stars.cli`).
"""
