"""``stars scenarios``: list the scenario catalogue, one line per family."""

from __future__ import annotations


def add_arguments(parser) -> None:
    parser.add_argument("--scenarios-dir", action="append", default=None, metavar="PATH",
                        help="a folder of *.toml family files or one file (repeatable; "
                             "default: the built-in catalogue)")
    parser.add_argument("--verbose", "-v", action="store_true",
                        help="also print each family's file and pedestrian groups")


def run(args) -> int:
    from scenarios.catalogue import load_catalogue

    cat = load_catalogue(args.scenarios_dir)
    print(f"{'family':<24} {'layout':<9} {'peds':<6} {'modes':<42} description")
    for fam in cat.values():
        print(fam.summary())
        if args.verbose:
            print(f"    file: {fam.path}; window {fam.window:g} s at {fam.rate:g} Hz")
            for i, g in enumerate(fam.groups):
                mix = ", ".join(f"{m}={w:g}" for m, w in g.modes.items())
                print(f"    group {i} {g.name}: count {g.count[0]}-{g.count[1]}, "
                      f"speed {g.speed[0]:g}-{g.speed[1]:g} m/s, modes {mix}")
    print(f"{len(cat)} families")
    return 0
