"""Stratified group splits: val and test hold every class that has the groups for it.

The unit of splitting is the group (scene, recording, scenario instance): no group is ever in
two splits. :func:`stars.store.assign_splits` splits the groups as one set, which on a few
groups easily leaves a class out of val or test. :func:`stratified_group_splits` first gives
every group one class of a label and splits each class's groups by the same rule:

1. **A group's class.** Graph labels give one class per window; node and pair labels one per
   labelled agent or pair. A group whose items all share one class has that class. A group
   holding several classes counts as the **rarest** of them: the class held by the fewest
   groups (ties: the lower class index). A class that few groups hold is then spread over
   the splits first; a common class is in many groups and reaches every split anyway (the
   majority rule would let a rare class hide inside groups counted as a common one). A group
   with no labelled item forms a stratum of its own.
2. **Enough groups.** A class with at least one group per split with a positive fraction
   (3 with the default 0.8/0.1/0.1) is split alone by ``assign_splits`` with the same seed
   (its groups sorted, permuted by ``default_rng(seed)``, cut in largest-remainder counts
   with at least one group per split): val and test hold it.
3. **Too few groups.** The classes with fewer groups are pooled and the pool is split the same
   way, so their groups follow the fractions as closely as their number allows.

Stratifying trades the overall fractions for coverage: 5 classes of 3 groups give 5/5/5
groups, not 12/2/1. The result depends only on (groups, classes, fractions, seed).

:class:`Stratifier` is the command-line side: ``--stratify LABEL`` named as a store label
(:func:`resolve_labels`), the classes collected while windows stream into ``write_store``
(``splits=stratifier.splits``). :func:`split_class_report` lists the classes a store's splits
lack (``stars import`` and ``stars info`` print it).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from stars.errors import UserError
from stars.store import SPLITS, _check_fractions, assign_splits

LEVELS = ("graph", "node", "pair")
PREFIXES = {"graph_": "graph", "label_": "node", "node_": "node", "pair_": "pair"}
"""Prefixes that name a label's level on the command line (``label_`` as in the CSV format)."""
NONE = "none"


# --------------------------------------------------------------------------- the rule

def _items(labels, num_windows: int) -> tuple[np.ndarray, np.ndarray]:
    """``(window [I], class [I])`` of the labelled items (class >= 0) of ``labels``: one class
    per window (a 1-D integer array or list) or a sequence of per-window class arrays."""
    if isinstance(labels, np.ndarray) and labels.dtype != object:
        per_window = labels.ndim == 1
    else:
        per_window = all(np.ndim(x) == 0 for x in labels)
    if per_window:
        cls = np.asarray(labels, dtype=np.int64).reshape(-1)
        win = np.arange(cls.size)
        found = cls.size
    else:
        parts = [np.asarray(x, dtype=np.int64).reshape(-1) for x in labels]
        win = np.repeat(np.arange(len(parts)), [p.size for p in parts])
        cls = np.concatenate(parts) if parts else np.zeros(0, np.int64)
        found = len(parts)
    if found != num_windows:
        raise ValueError(f"labels: expected {num_windows} windows, got {found}")
    keep = cls >= 0
    return win[keep], cls[keep]


def group_classes(group_index: np.ndarray, num_groups: int, win: np.ndarray, cls: np.ndarray) -> np.ndarray:
    """``[G]`` class of every group (-1: no labelled item), by the rarest-class rule of the
    module docstring. ``group_index [W]``: each window's group; ``win``, ``cls``: the items."""
    out = np.full(num_groups, -1, np.int64)
    if cls.size == 0:
        return out
    g = np.asarray(group_index)[win]
    pairs = np.unique(np.stack([g, cls], 1), axis=0)  # (group, class) held
    pg, pc = pairs[:, 0], pairs[:, 1]
    held = np.bincount(pc)  # groups holding each class
    order = np.lexsort((pc, held[pc], pg))
    first = np.ones(order.size, bool)
    first[1:] = pg[order][1:] != pg[order][:-1]
    out[pg[order][first]] = pc[order][first]
    return out


def stratified_group_splits(groups: Sequence[str], labels, fractions=(0.8, 0.1, 0.1), seed: int = 0) -> np.ndarray:
    """Split of every window, by group and stratified by class (rules: module docstring).

    Args:
        groups: ``[W]`` group of each window.
        labels: ``[W]`` class index of each window (-1 = none), or a sequence of ``W`` arrays,
            the classes of each window's items (node or pair labels; -1 entries ignored).
        fractions: train, val, test shares of the groups of each class (normalised).
        seed: the split seed (the same for every class).

    Returns:
        ``[W]`` array of ``"train"`` / ``"val"`` / ``"test"``; a group is in one split only.
    """
    f = _check_fractions(fractions)
    names, ginv = np.unique(np.asarray([str(g) for g in groups], dtype=str), return_inverse=True)
    if names.size == 0:
        return np.zeros(0, dtype="<U5")
    win, cls = _items(labels, ginv.size)
    gcls = group_classes(ginv, names.size, win, cls)
    out = np.empty(names.size, dtype="<U5")
    classes, counts = np.unique(gcls, return_counts=True)
    enough = classes[counts >= np.count_nonzero(f > 0)]
    for c in enough:
        sel = gcls == c
        out[sel] = assign_splits(names[sel], fractions, seed)
    pool = ~np.isin(gcls, enough)
    if pool.any():
        out[pool] = assign_splits(names[pool], fractions, seed)
    return out[ginv]


@dataclass
class Gap:
    """Classes of one label that one split lacks while other splits hold them."""

    level: str
    name: str
    split: str
    classes: list[tuple[str, int]]
    """``(class name, groups holding it)`` of each missing class."""

    def __str__(self) -> str:
        what = ", ".join(f"{c!r} ({n} group{'s' * (n != 1)})" for c, n in self.classes)
        return (f"{self.level} label {self.name!r}: split {self.split!r} lacks class{'es' * (len(self.classes) > 1)} "
                f"{what}")


def _gaps(split_codes: np.ndarray, group_index: np.ndarray, win: np.ndarray, cls: np.ndarray,
          vocab: Sequence[str], level: str = "", name: str = "") -> list[Gap]:
    """The classes held by some split but missing from another split that has windows."""
    if cls.size == 0:
        return []
    held = np.zeros((len(SPLITS), max(len(vocab), int(cls.max()) + 1)), bool)
    held[split_codes[win], cls] = True
    pairs = np.unique(np.stack([np.asarray(group_index)[win], cls], 1), axis=0)
    ngroups = np.bincount(pairs[:, 1], minlength=held.shape[1])
    anywhere = held.any(axis=0)
    used = np.bincount(split_codes, minlength=len(SPLITS)) > 0
    out = []
    for s, split in enumerate(SPLITS):
        lack = np.flatnonzero(anywhere & ~held[s]) if used[s] else []
        if len(lack):
            out.append(Gap(level, name, split, [(str(vocab[k]) if k < len(vocab) else str(k), int(ngroups[k]))
                                                for k in lack]))
    return out


def _codes(splits) -> np.ndarray:
    s = np.asarray(splits).astype(str)
    codes = np.full(s.shape, -1, np.int64)
    for k, name in enumerate(SPLITS):
        codes[s == name] = k
    if (codes < 0).any():
        raise ValueError(f"splits: {s[codes < 0][0]!r} is not one of {list(SPLITS)}")
    return codes


def missing_classes(splits, labels, vocab: Sequence[str]) -> dict[str, list[str]]:
    """``{split: [class names]}``: the classes that some split holds and this split lacks;
    splits with no window, and classes in no window, are not listed. ``splits [W]``;
    ``labels`` as in :func:`stratified_group_splits`; ``vocab``: the class names."""
    codes = _codes(splits)
    win, cls = _items(labels, codes.size)
    return {g.split: [c for c, _ in g.classes] for g in _gaps(codes, np.arange(codes.size), win, cls, vocab)}


def split_class_gaps(store) -> list[Gap]:
    """Every (label, split) of a :class:`stars.store.Store` whose split lacks classes."""
    info = store.info
    codes = _codes(store.splits)
    gidx = np.unique(store.groups, return_inverse=True)[1]
    n = np.asarray(store.num_agents, np.int64)
    out: list[Gap] = []
    for name, vocab in sorted(info.graph_label_vocabs.items()):
        cls = store.graph_label_array(name)
        keep = cls >= 0
        out += _gaps(codes, gidx, np.flatnonzero(keep), cls[keep], vocab, "graph", name)
    for name, vocab in sorted(info.node_label_vocabs.items()):
        cls = store.node_label_array(name)
        win = np.repeat(np.arange(n.size), n)
        keep = cls >= 0
        out += _gaps(codes, gidx, win[keep], cls[keep], vocab, "node", name)
    for name, vocab in sorted(info.pair_label_vocabs.items()):
        cls = store.pair_label_array(name)
        win = np.repeat(np.arange(n.size), n * (n - 1))
        keep = cls >= 0
        out += _gaps(codes, gidx, win[keep], cls[keep], vocab, "pair", name)
    return out


def split_class_report(store) -> list[str]:
    """One line per (label, split) of ``store`` whose split lacks classes that another split
    holds, naming the label, the split and the classes with their group counts (empty when
    every split holds every class)."""
    return [str(g) for g in split_class_gaps(store)]


# --------------------------------------------------------------------------- --stratify LABEL

@dataclass(frozen=True)
class Label:
    """A store label: level (graph, node, pair) and name."""

    level: str
    name: str

    def option(self, csv: bool = False) -> str:
        """How ``--stratify`` names it (the CSV's column prefixes with ``csv``)."""
        if csv:
            return {"graph": "graph_", "node": "label_", "pair": "pair_"}[self.level] + self.name
        return self.name


def _vocabs(info, level: str) -> dict:
    return {"graph": info.graph_label_vocabs, "node": info.node_label_vocabs, "pair": info.pair_label_vocabs}[level]


def _resolve_one(info, text: str, csv: bool) -> Label:
    hits = [Label(lv, text) for lv in LEVELS if text in _vocabs(info, lv)]
    if not hits:
        for prefix, lv in PREFIXES.items():
            if text.startswith(prefix) and text[len(prefix):] in _vocabs(info, lv):
                hits = [Label(lv, text[len(prefix):])]
    if len(hits) == 1:
        return hits[0]
    known = [Label(lv, n).option(csv) for lv in LEVELS for n in sorted(_vocabs(info, lv))]
    if hits:
        raise UserError(f"--stratify: {text!r} is a label of several levels; name one of "
                        f"{[Label(h.level, h.name).option(True) for h in hits]}")
    raise UserError(f"--stratify: no label {text!r} (labels: {', '.join(known) or 'none'}; or 'none')")


def resolve_labels(info, text: str | None, aliases: dict[str, str] | None = None,
                   csv: bool = False) -> tuple[Label, ...]:
    """``--stratify`` text -> the labels whose classes are stratified (``()`` for none).

    ``text``: a label name (``behaviour``), with a level prefix (``graph_mood``, ``label_act``,
    ``pair_same_group``), several graph labels joined by commas (their combinations are the
    classes), ``none``, or a key of ``aliases`` (its value is resolved instead).
    """
    if text is None or text.strip() in ("", NONE):
        return ()
    text = (aliases or {}).get(text.strip(), text.strip())
    labels = tuple(_resolve_one(info, t.strip(), csv) for t in text.split(",") if t.strip())
    if len(labels) > 1 and any(lb.level != "graph" for lb in labels):
        raise UserError(f"--stratify: only graph labels combine, got {text!r}")
    if len(set(labels)) != len(labels):
        raise UserError(f"--stratify: a label named twice in {text!r}")
    return labels


class Stratifier:
    """Stratified splits for windows streamed into ``write_store``.

    ``windows = st.watch(windows)`` records each window's classes of the stratified labels as
    it passes; ``write_store(..., splits=st.splits)`` then calls :meth:`splits` with the window
    groups. :meth:`splits_of` does both for a list of windows.
    """

    def __init__(self, info, labels: Sequence[Label], fractions=(0.8, 0.1, 0.1), seed: int = 0):
        self.labels = tuple(labels)
        if not self.labels:
            raise ValueError("Stratifier: no label")
        self.fractions = tuple(float(x) for x in _check_fractions(fractions))
        self.seed = int(seed)
        vocabs = [_vocabs(info, lb.level)[lb.name] for lb in self.labels]
        self.radix = np.array([len(v) for v in vocabs], np.int64)
        self.vocab = ["/".join(t) for t in itertools.product(*vocabs)]  # ravel_multi_index order
        self._classes: list[np.ndarray] = []

    def classes_of(self, sc) -> np.ndarray:
        """The classes of one window's labelled items (combined graph labels: one index)."""
        first = self.labels[0]
        if first.level == "graph":
            v = np.array([sc.graph_labels.get(lb.name, -1) for lb in self.labels], np.int64)
            if (v < 0).any():
                return np.zeros(0, np.int64)
            return np.array([int(np.ravel_multi_index(tuple(v), tuple(self.radix)))], np.int64)
        lab = (sc.node_labels if first.level == "node" else sc.pair_labels).get(first.name)
        if lab is None:
            return np.zeros(0, np.int64)
        lab = np.asarray(lab, np.int64)
        if first.level == "pair":
            lab = lab[np.triu_indices(lab.shape[0], 1)]
        return lab[lab >= 0]

    def watch(self, windows: Iterable) -> Iterator:
        for sc in windows:
            self._classes.append(self.classes_of(sc))
            yield sc

    def splits(self, groups: Sequence[str]) -> np.ndarray:
        return stratified_group_splits(groups, self._classes, self.fractions, self.seed)

    def splits_of(self, windows: Sequence) -> np.ndarray:
        self._classes = [self.classes_of(sc) for sc in windows]
        return self.splits([sc.group for sc in windows])


def warn_split_gaps(path, stratified: Sequence[Label] = (), fractions=(0.8, 0.1, 0.1), csv: bool = False,
                    hints: bool = True, file=None) -> list[str]:
    """Print (stderr) and return one warning per (label, split) of the store at ``path`` whose
    split lacks classes, with a hint (unless ``hints`` is false: splits given by the input):
    ``--stratify`` for a label that was not stratified and has a missing class with enough
    groups; else that a class needs that many groups."""
    import sys

    from stars.store import Store

    need = int(np.count_nonzero(_check_fractions(fractions) > 0))
    with Store(path) as st:
        gaps = split_class_gaps(st)
    lines = []
    for g in gaps:
        lb = Label(g.level, g.name)
        if not hints:
            hint = ""
        elif all(n < need for _, n in g.classes):
            hint = f" (a class needs {need} groups to be in every split)"
        elif lb not in stratified:
            hint = f"; --stratify {lb.option(csv)} puts every class of {need} groups or more in every split"
        else:
            hint = ""
        lines.append(f"warning: {path}: {g}{hint}")
    for line in lines:
        print(line, file=file or sys.stderr)
    return lines
