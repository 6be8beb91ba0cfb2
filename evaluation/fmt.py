"""Small formatting helpers shared by the report's sections."""

from __future__ import annotations

METRIC_NAMES = {"f1": "F1", "macro_f1": "macro F1", "ap": "average precision"}
"""How the headline metrics are named in text."""


def md(name: str) -> str:
    """A method name safe inside a Markdown table cell."""
    return name.replace("|", "\\|")


def pct(f: float) -> str:
    """A label fraction as a percentage: ``0.05 -> 5%``."""
    return f"{f * 100:g}%"
