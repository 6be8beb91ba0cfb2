"""CLI verb modules of the data layer (``stars import``, ``stars info``, ``stars merge``).

Each exposes ``add_arguments(parser)`` and ``run(args) -> int`` (see :mod:`stars.cli`).
"""
