"""``stars merge SHARD... --out X.h5``: join stores of one dataset (e.g. generation shards).

Windows keep the order of the inputs. Splits follow the shards' rule applied to the union of
groups, so shards of index ranges merge into the file a single run writes (byte for byte);
``--split-seed``/``--split``/``--split-method`` assign splits anew by group.

Every input is opened and checked by value (:meth:`stars.store.Store.validate`) before
anything is written: stores of different datasets (names, vocabularies, attribute layout)
are refused naming the first field that differs, and a store holding values its dataset does
not allow (type codes outside the vocabulary, labels out of range, non-finite tracks) is
refused naming the dataset and the first bad entry, so a merge never hands on bad values in
a file that looks valid.
"""

from __future__ import annotations

import argparse

from stars.errors import UserError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("shards", nargs="+", help="input stores, in order")
    parser.add_argument("--out", required=True, help="output store (.h5)")
    parser.add_argument("--split-seed", default=None, help="assign splits anew with this seed (a whole number >= 0)")
    parser.add_argument("--split", default=None, help="train,val,test fractions of groups (assign anew)")
    parser.add_argument("--split-method", choices=("exact", "hash"), default=None,
                        help="group split rule when assigning anew")
    parser.add_argument("--force", action="store_true",
                        help="replace an existing --out store (only a store stars wrote)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def parse_seed(text: str | None, what: str) -> int | None:
    """``"7"`` -> 7; ``None`` stays ``None``; anything but a whole number >= 0 is a :class:`UserError`."""
    if text is None:
        return None
    try:
        seed = int(text)
    except ValueError:
        seed = None
    if seed is None or seed < 0:
        raise UserError(f"{what}: expected a whole number >= 0, got {text!r}")
    return seed


def run(args) -> int:
    from stars.store import Store, merge_stores, parse_fractions

    fractions = parse_fractions(args.split, "--split") if args.split is not None else None
    seed = parse_seed(args.split_seed, "--split-seed")
    from stars.outdir import check_output_file

    check_output_file(args.out, args.force)
    out = merge_stores(args.shards, args.out, split_fractions=fractions, seed=seed,
                       split_method=args.split_method, progress=not args.no_progress)
    with Store(out) as st:
        print(f"merged {len(args.shards)} stores into {out}: {len(st)} windows, "
              f"{len(st.group_names)} groups of {st.info.name!r}")
    return 0
