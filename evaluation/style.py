"""One look per method in every plot: a fixed colour per method family, a line style per variant.

The colour depends on the method's name alone, never on which other methods a report holds, so
``STARS-He`` is the same blue in every report. A family is recognised by its name's prefix
(:data:`FAMILIES`); rows of one family that differ in what follows the prefix (``STARS-He
(robot only)``, ``STARS-Ho (ho-real)``, ``STARS-Ho pre-MP edge``, ``Random encoder (Ho)``) share
its colour and get their own line style and marker, chosen from the suffix: known suffixes by
:data:`VARIANTS`, others by a CRC-32 of the suffix. A name of no known family gets a colour of
:data:`SPARE` by the CRC-32 of the whole name (deterministic across processes, unlike
``hash``).
"""

from __future__ import annotations

import zlib

FAMILIES: tuple[tuple[str, str, str], ...] = (
    # (name prefix, family, colour); the first prefix that matches wins
    ("STARS-He", "stars-he", "#1f77b4"),             # blue
    ("STARS-Ho", "stars-ho", "#ff7f0e"),             # orange
    ("Random encoder", "random-encoder", "#7f7f7f"),  # grey
    ("MLP", "mlp", "#d62728"),                       # red
    ("Random forest", "random-forest", "#8c564b"),   # brown
    ("Autoencoder", "autoencoder", "#9467bd"),       # purple
    ("Supervised", "supervised", "#e377c2"),         # pink
    ("Linear (raw)", "raw-linear", "#bcbd22"),       # olive
    ("Weighted random", "weighted-random", "#17becf"),  # cyan
    ("Raw robot attributes", "raw-attributes", "#2ca02c"),  # green
    ("Raw pooled edge features", "pair-raw", "#00429d"),    # dark blue
)
SPARE = ("#393b79", "#637939", "#8c6d31", "#843c39", "#7b4173", "#3182bd", "#e6550d", "#31a354",
         "#756bb1", "#636363", "#b5cf6b", "#e7ba52")
"""Colours of names of no known family (none is a family's colour)."""
CHANCE_COLOUR = "#000000"
"""The chance line."""

STYLES = ("-", "--", ":", "-.")
MARKERS = ("o", "s", "^", "D", "v", "P")
VARIANTS: dict[str, tuple[str, str]] = {
    "": ("-", "o"),
    "(robot only)": ("--", "s"),
    "(bystander only)": (":", "^"),
    "[z_i||z_j]": ("-", "o"),
    "[z_i+z_j||abs(z_i-z_j)]": ("--", "s"),
    "pre-MP edge": ("-.", "D"),
    "(edge-aware)": ("-.", "v"),
    "(He)": ("-", "o"),
    "(Ho)": ("--", "s"),
    "(He) (edge-aware)": ("-.", "v"),
    "(Ho) (edge-aware)": (":", "v"),
    "(raw)": ("-", "o"),
    "(no graph)": ("-", "o"),
    "end-to-end (He)": ("-", "o"),
    "end-to-end (Ho)": ("--", "s"),
}
"""Line style and marker of the known suffixes after a family prefix."""


def family(name: str) -> tuple[str, str, str]:
    """``(family, colour, suffix)`` of a method name (``("", colour, name)`` for an unknown one)."""
    for prefix, fam, colour in FAMILIES:
        if name.startswith(prefix):
            return fam, colour, name[len(prefix):].strip()
    return "", SPARE[zlib.crc32(name.encode()) % len(SPARE)], name


def method_style(name: str) -> dict:
    """``{color, linestyle, marker}`` of a method's line: the same in every report."""
    fam, colour, suffix = family(name)
    if fam and suffix in VARIANTS:
        ls, marker = VARIANTS[suffix]
    else:
        h = zlib.crc32(suffix.encode())
        ls, marker = STYLES[h % len(STYLES)], MARKERS[(h // len(STYLES)) % len(MARKERS)]
    return {"color": colour, "linestyle": ls, "marker": marker}
