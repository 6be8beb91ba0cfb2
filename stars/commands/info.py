"""``stars info FILE.h5``: what a store holds.

Prints the dataset metadata, counts of windows, groups and agents, the distribution of N
(min / median / max and a histogram), the distribution of every label with its class names,
the split sizes in windows and groups, and what a full check of the values found
(:meth:`stars.store.Store.check_values`). A store with bad values is still described; the
problems are listed under ``check`` and the verb exits with code 2, naming the first on stderr.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from stars.errors import UserError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", help="a STARS store (.h5)")
    parser.add_argument("--certificate", action="store_true",
                        help="also print the context certificate of every node task: macro F1 of a local "
                             "probe (own track and the two robot edges) against a whole-graph probe "
                             "(docs/labels.md; seconds per thousand windows) (default: off)")
    parser.add_argument("--certificate-windows", type=int, default=3000,
                        help="windows (a seeded subset) the certificate reads (default: %(default)s)")


def _bar(count: int, most: int, width: int = 30) -> str:
    return "#" * max(1 if count else 0, int(round(width * count / max(most, 1))))


def histogram(values: np.ndarray, max_bins: int = 12) -> list[tuple[str, int]]:
    """``(label, count)`` rows: one per value when few, else ``max_bins`` integer ranges."""
    lo, hi = int(values.min()), int(values.max())
    if hi - lo + 1 <= max_bins:
        return [(str(v), int((values == v).sum())) for v in range(lo, hi + 1)]
    edges = np.unique(np.linspace(lo, hi + 1, max_bins + 1).round().astype(int))
    rows = []
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        rows.append((f"{a}-{b - 1}" if b - 1 > a else str(a), int(((values >= a) & (values < b)).sum())))
    return rows


def _distribution(codes: np.ndarray, classes: tuple[str, ...]) -> str:
    inside = (codes >= 0) & (codes < len(classes))
    total = int(inside.sum())  # shares of the validly labelled entries
    parts = []
    for k, name in enumerate(classes):
        c = int((codes == k).sum())
        parts.append(f"{name} {c} ({100 * c / max(total, 1):.1f}%)")
    none = int((codes == -1).sum())
    if none:
        parts.append(f"unlabelled {none}")
    bad = int((~inside & (codes != -1)).sum())
    if bad:
        parts.append(f"outside the classes {bad}")
    return ", ".join(parts)


def describe(path) -> str:
    """The report of :func:`inspect` as text."""
    return inspect(path)[0]


def inspect(path) -> tuple[str, list]:
    """``(report, problems)``: the text ``stars info`` prints and the value problems found."""
    from stars.store import SCHEMA, SCHEMA_VERSION, SPLITS, Store

    lines = []
    with Store(path) as st:
        problems = st.check_values()
        info = st.info
        w = len(st)
        na = st.num_agents
        tau = st.tau_array()
        lines.append(f"store     {st.path} ({st.path.stat().st_size / 1e6:.2f} MB, {SCHEMA} v{SCHEMA_VERSION})")
        lines.append(f"dataset   {info.name}")
        if info.attrs:
            lines.append(f"attrs     {json.dumps(info.attrs, sort_keys=True)}")
        flags = [t for t, f in info.has_attributes.items() if f]
        lines.append(f"types     {', '.join(info.agent_types)}; node attributes d_v={info.node_attr_dim}"
                     + (f" (on {', '.join(flags)})" if flags else ""))
        rates = np.unique(st.rates)
        steps = np.unique(st.num_steps)
        rate_s = f"{rates[0]:g} Hz" if rates.size == 1 else f"{rates.min():g}-{rates.max():g} Hz (varies)"
        step_s = f"T={steps[0]}" if steps.size == 1 else f"T={steps.min()}-{steps.max()} (varies)"
        lines.append(f"sampling  {rate_s}, {step_s}")
        type_counts = ", ".join(f"{t} {int((tau == k).sum())}" for k, t in enumerate(info.agent_types))
        unknown = int(((tau < 0) | (tau >= len(info.agent_types))).sum())
        if unknown:
            type_counts += f", {unknown} with codes outside the vocabulary"
        lines.append(f"counts    {w} windows, {len(st.group_names)} groups, {int(na.sum())} agent slots ({type_counts})")
        lines.append(f"N         min {int(na.min())}, median {float(np.median(na)):g}, max {int(na.max())}")
        hist = histogram(na)
        most = max(c for _, c in hist)
        width = max(len(lab) for lab, _ in hist)
        for lab, c in hist:
            lines.append(f"  N={lab:<{width}} {c:>7}  {_bar(c, most)}")
        lines.append("split     windows  groups")
        splits, groups = st.splits, st.groups
        for s in SPLITS:
            m = splits == s
            lines.append(f"  {s:<7} {int(m.sum()):>7}  {len(set(groups[m].tolist())):>6}")
        rule = st.split_rule
        lines.append(f"  rule    {json.dumps(rule, sort_keys=True)}")
        if not problems:  # a split lacking a class of a label (stars.splits)
            from stars.splits import split_class_report

            lines.extend(f"  warning: {w}" for w in split_class_report(st))
        for name in sorted(info.node_label_vocabs):
            lines.append(f"node label {name!r}: {_distribution(st.node_label_array(name), info.node_label_vocabs[name])}")
        for name in sorted(info.graph_label_vocabs):
            lines.append(f"graph label {name!r}: {_distribution(st.graph_label_array(name), info.graph_label_vocabs[name])}")
        for name in sorted(info.pair_label_vocabs):
            codes = st.pair_label_array(name)
            lines.append(f"pair label {name!r} (ordered pairs i != j): "
                         f"{_distribution(codes, info.pair_label_vocabs[name])}")
        if problems:
            lines.append(f"check     {len(problems)} kinds of invalid values:")
            lines.extend(f"  {p}" for p in problems)
        else:
            lines.append("check     every value within its dataset's vocabularies and ranges")
    return "\n".join(lines), problems


def run(args) -> int:
    if args.certificate_windows < 1:
        raise UserError(f"--certificate-windows: expected a positive number, got {args.certificate_windows}")
    text, problems = inspect(args.file)
    print(text)
    if problems:
        more = f"; {len(problems) - 1} more kinds listed above" if len(problems) > 1 else ""
        raise UserError(f"{args.file}: invalid values: {problems[0]}{more}")
    if args.certificate:
        # the wiring layer may reach evaluation/ (docs/architecture.md, layers)
        from evaluation.certificate import certificate, format_table

        rows = certificate(args.file, max_windows=args.certificate_windows, seed=0)
        print("context certificate (gap = whole - local: how much each node task needs context)")
        print(format_table(rows) if rows else "  no node task with labelled pedestrians")
    return 0
