"""``stars scenarios``: list the scenario catalogue, one line per family."""

from __future__ import annotations


def add_arguments(parser) -> None:
    parser.add_argument("--scenarios-dir", action="append", default=None, metavar="PATH",
                        help="a folder of *.toml family files or one file, added to the catalogue (repeatable; "
                             "a family name already defined is an error naming both files)")
    parser.add_argument("--scenarios-only-dir", action="append", default=None, metavar="PATH",
                        help="a folder of *.toml family files or one file, instead of the built-in catalogue "
                             "(repeatable)")
    parser.add_argument("--verbose", "-v", action="store_true",
                        help="also print each family's file and pedestrian groups")


def run(args) -> int:
    from scenarios.catalogue import FAMILIES_DIR, load_catalogue

    paths = args.scenarios_only_dir
    if args.scenarios_dir is not None:
        paths = list(paths or [FAMILIES_DIR]) + list(args.scenarios_dir)
    cat = load_catalogue(paths)
    print(f"{'family':<24} {'layout':<9} {'peds':<6} {'modes':<42} description")
    for fam in cat.values():
        print(fam.summary())
        if args.verbose:
            print(f"    file: {fam.path}; window {fam.window:g} s at {fam.rate:g} Hz")
            for i, g in enumerate(fam.groups):
                mix = ", ".join(f"{m}={w:g}" for m, w in g.modes.items())
                ctx = ""  # the context keys: a linked group takes its leader's label
                if g.leader:
                    ctx += f", leader {g.leader} ({g.link}; takes its leader's label)"
                if g.present < 1.0:
                    ctx += f", present {g.present:g}"
                if g.unseen_by_robot:
                    ctx += ", unseen by the robot"
                if g.overtake_lane is not None:
                    ctx += f", overtake lane {g.overtake_lane:g} m"
                if g.noise != 1.0:
                    ctx += f", noise x{g.noise:g}"
                print(f"    group {i} {g.name}: count {g.count[0]}-{g.count[1]}, "
                      f"speed {g.speed[0]:g}-{g.speed[1]:g} m/s, modes {mix}{ctx}")
    print(f"{len(cat)} families")
    return 0
