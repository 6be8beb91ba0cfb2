"""Small formatting helpers shared by the report's sections."""

from __future__ import annotations

METRIC_NAMES = {"f1": "F1", "macro_f1": "macro F1", "ap": "average precision"}
"""How the headline metrics are named in text."""


def md(name: str) -> str:
    """A method name safe inside a Markdown table cell."""
    return name.replace("|", "\\|")


BEYOND = "†"
"""Marks a row that goes beyond the paper (``Results.beyond_paper``) in the report's tables."""


def row(name: str, beyond=()) -> str:
    """:func:`md` of a method name, marked :data:`BEYOND` when it is one of ``beyond``."""
    return md(name) + (f" {BEYOND}" if name in beyond else "")


def beyond_footnote(names, beyond: dict) -> str:
    """The footnote of the marked rows among ``names`` (empty when none): that they go beyond the
    paper, and what they read."""
    by_reads: dict[str, list[str]] = {}
    for n in names:
        if n in beyond:
            by_reads.setdefault(beyond[n], []).append(md(n))
    return " ".join(f"{BEYOND} Beyond the paper: {', '.join(ns)}, {reads}." for reads, ns in by_reads.items())


def pct(f: float) -> str:
    """A label fraction as a percentage: ``0.05 -> 5%``."""
    return f"{f * 100:g}%"
