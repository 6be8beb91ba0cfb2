"""``stars import <format>``: import recorded trajectories into a store.

Formats: ``csv`` (:mod:`stars.datasets.csv`), ``navwareset`` (:mod:`stars.datasets.navwareset`),
``eth-ucy`` (:mod:`stars.datasets.eth_ucy`). Each format module provides
``add_arguments(parser)`` and ``run(args) -> int``; a module missing from this build makes
its format answer "not available" instead of failing the whole verb.

A real-data format whose folder argument is left out (``_default_data`` set by
``stars.datasets.realdata.add_common_arguments``) reads the shared data
(``stars.commands.datadir``: ``$STARS_DATA_DIR`` or ``../shared/data``): the data location is
resolved here, on the command line, never in the importers.
"""

from __future__ import annotations

import argparse
import importlib
import math

from stars.errors import UserError

FORMATS: dict[str, tuple[str, str]] = {
    "csv": ("stars.datasets.csv", "the STARS CSV format (one row per agent and time)"),
    "navwareset": ("stars.datasets.navwareset", "NavWareSet robot-among-people tracks"),
    "eth-ucy": ("stars.datasets.eth_ucy", "ETH and UCY pedestrian crowds"),
}


def _load(module_name: str):
    """The format's module, or the reason it is not available (a broken sibling must not
    take ``stars import csv`` down with it)."""
    try:
        return importlib.import_module(module_name), None
    except ModuleNotFoundError as e:
        if e.name and module_name.startswith(e.name):
            return None, f"{module_name} missing"
        return None, f"{module_name} needs {e.name!r}, which is not installed"
    except Exception as e:  # noqa: BLE001 - reported to the user when that format is asked for
        return None, f"{module_name} failed to import: {type(e).__name__}: {e}"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="format", metavar="FORMAT", required=True)
    for name, (module_name, help_text) in FORMATS.items():
        p = sub.add_parser(name, help=help_text, description=help_text, formatter_class=parser.formatter_class)
        module, why = _load(module_name)
        if module is None:
            p.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
            p.set_defaults(_import_run=None, _import_why=why)
        else:
            module.add_arguments(p)
            p.add_argument("--force", action="store_true",
                           help="replace an existing --out store (only a store stars wrote) (default: off)")
            if not any("--no-progress" in a.option_strings for a in p._actions):
                p.add_argument("--no-progress", action="store_true", help="no progress bar (default: off)")
            p.set_defaults(_import_run=module.run, _import_why=None)


POSITIVE = {"window": "seconds", "rate": "Hz", "stride": "seconds", "max_gap": "seconds"}
"""Numeric options that must be a finite positive number (``None``: the option's default rule)."""
AT_LEAST = {"k": 1, "max_windows": 0, "seed": 0, "split_seed": 0}
"""Integer options and their least value (``--max-windows 0`` keeps every window)."""


def check_numbers(args) -> None:
    """One line naming the option for a negative, zero, NaN or infinite value, before anything
    is read or written (numpy would otherwise fail later with a traceback)."""
    for name, unit in POSITIVE.items():
        v = getattr(args, name, None)
        if v is not None and not (math.isfinite(v) and v > 0):
            raise UserError(f"--{name.replace('_', '-')}: must be a positive number of {unit}, got {v}")
    for name, least in AT_LEAST.items():
        v = getattr(args, name, None)
        if v is not None and v < least:
            what = "a non-negative integer" if least == 0 else f"an integer of at least {least}"
            raise UserError(f"--{name.replace('_', '-')}: must be {what}, got {v}")
    window, rate = getattr(args, "window", None), getattr(args, "rate", None)
    if window is not None and rate is not None and round(window * rate) < 2:
        raise UserError(f"--window {window:g} at --rate {rate:g} Hz is {round(window * rate)} step(s); "
                        f"a window needs at least 2")


def run(args) -> int:
    if args._import_run is None:
        raise UserError(f"format {args.format!r} is not available in this build ({args._import_why})")
    check_numbers(args)
    default = getattr(args, "_default_data", None)
    if default is not None and getattr(args, "dir", None) is None:
        from stars.commands.datadir import resolve

        args.dir = resolve(None, *([default] if default else []))
    from stars.outdir import check_output_file
    from stars.progress import silenced

    check_output_file(args.out, args.force)
    if args.no_progress:
        with silenced():
            return args._import_run(args)
    return args._import_run(args)
