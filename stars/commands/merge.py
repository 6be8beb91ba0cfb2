"""``stars merge SHARD... --out X.h5``: join stores of one dataset (e.g. generation shards).

Windows keep the order of the inputs. Splits follow the shards' rule applied to the union of
groups, so shards of index ranges merge into the file a single run writes (byte for byte);
``--split-seed``/``--split``/``--split-method`` assign splits anew by group.
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("shards", nargs="+", help="input stores, in order")
    parser.add_argument("--out", required=True, help="output store (.h5)")
    parser.add_argument("--split-seed", type=int, default=None, help="assign splits anew with this seed")
    parser.add_argument("--split", default=None, help="train,val,test fractions of groups (assign anew)")
    parser.add_argument("--split-method", choices=("exact", "hash"), default=None,
                        help="group split rule when assigning anew")


def run(args) -> int:
    from stars.store import Store, merge_stores, parse_fractions

    fractions = parse_fractions(args.split, "--split") if args.split is not None else None
    out = merge_stores(args.shards, args.out, split_fractions=fractions, seed=args.split_seed,
                       split_method=args.split_method, progress=True)
    with Store(out) as st:
        print(f"merged {len(args.shards)} stores into {out}: {len(st)} windows, "
              f"{len(st.group_names)} groups of {st.info.name!r}")
    return 0
