"""Downstream tasks and their labelled items, read from a store's labels.

A task is one label of the store: a *node* task (one item per labelled non-robot node, e.g.
the simulator's ``cause``), a *graph* task (one item per labelled window, e.g. the robot
labels ``competence``/``surprise``/``intention``) or a *pair* task (one item per labelled
unordered pair ``i < j`` of a window, e.g. ETH/UCY's ``same_group``; the label is symmetric).
Two-class labels get a binary head and are scored by the F1 of the positive class (index 1);
others get one multi-class head and are scored by the macro F1 over a chosen subset of classes
(all by default). Pair tasks are rare-positive (4.5% of ETH/UCY pairs are in one group), so
their headline is the average precision of the positive class, with its F1 beside it.

Task syntax on the command line: ``NAME`` or ``NAME:CLASS,CLASS,...`` (the macro subset), e.g.
``cause:avoid,follow,not_consider``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from stars.errors import UserError
from stars.record import DatasetInfo


@dataclass(frozen=True)
class Task:
    """One downstream task of a dataset."""

    name: str
    level: str
    """``"node"``, ``"graph"`` or ``"pair"``."""
    classes: tuple[str, ...]
    subset: tuple[int, ...] | None = None
    """Macro-F1 classes (indices) for multi-class tasks; ``None`` = all."""

    @property
    def binary(self) -> bool:
        return len(self.classes) == 2

    @property
    def headline(self) -> str:
        """The metric the report's main table shows."""
        if self.level == "pair" and self.binary:
            return "ap"
        return "f1" if self.binary else "macro_f1"

    @property
    def label(self) -> str:
        """Human-readable name with the subset, e.g. ``cause (macro F1 over avoid, follow)``."""
        if self.headline == "ap":
            return f"{self.name} (average precision of {self.classes[1]!r})"
        if self.binary:
            return f"{self.name} (F1 of {self.classes[1]!r})"
        sub = self.classes if self.subset is None else [self.classes[k] for k in self.subset]
        return f"{self.name} (macro F1 over {', '.join(sub)})"


def parse_task(spec: str, info: DatasetInfo, where: str = "store") -> Task:
    """Resolve ``NAME[:CLASS,...]`` against a dataset's vocabularies; :class:`UserError` if unknown."""
    name, _, sub = spec.partition(":")
    name = name.strip()
    if name in info.node_label_vocabs:
        level, classes = "node", info.node_label_vocabs[name]
    elif name in info.graph_label_vocabs:
        level, classes = "graph", info.graph_label_vocabs[name]
    elif name in info.pair_label_vocabs:
        level, classes = "pair", info.pair_label_vocabs[name]
    else:
        known = sorted(info.node_label_vocabs) + sorted(info.graph_label_vocabs)
        pairs = sorted(info.pair_label_vocabs)
        raise UserError(f"{where}: task {name!r} is not a label of dataset {info.name!r}; "
                        f"its labels are {known + pairs}"
                        + ("" if pairs else " (the store has no pair labels)"))
    if level == "pair" and len(classes) != 2:
        raise UserError(f"{where}: pair task {name!r} has {len(classes)} classes {list(classes)}; "
                        "pair tasks must be binary (no/yes)")
    subset = None
    if sub.strip():
        subset = []
        for c in sub.split(","):
            c = c.strip()
            if c not in classes:
                raise UserError(f"{where}: task {name!r}: class {c!r} not in its classes {list(classes)}")
            subset.append(classes.index(c))
        subset = tuple(subset)
    return Task(name=name, level=level, classes=tuple(classes), subset=subset)


def default_tasks(info: DatasetInfo) -> list[Task]:
    """Every node and graph label of the dataset, macro over all classes (pair tasks are asked by name)."""
    return ([Task(n, "node", tuple(v)) for n, v in sorted(info.node_label_vocabs.items())]
            + [Task(n, "graph", tuple(v)) for n, v in sorted(info.graph_label_vocabs.items())])


def unordered_pairs(num_agents: np.ndarray, labels: np.ndarray, where: str = "store",
                    name: str = "") -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Labelled pairs ``(window, i, j, y)`` of pair label ``name``: unordered (``i < j``) for a
    symmetric label, ordered (``i != j``) for a directed one such as ``follows``; the one
    listing, :func:`stars.datasets.pairs.labelled_pairs`."""
    from stars.datasets.pairs import labelled_pairs

    return labelled_pairs(num_agents, labels, where, name)


@dataclass
class PairLabels:
    """The labelled pairs of one pair label: unordered (``i < j``), or ordered for a directed label
    (:data:`stars.vocab.DIRECTED_PAIR_LABELS`)."""

    window: np.ndarray
    i: np.ndarray
    j: np.ndarray
    y: np.ndarray


@dataclass
class LabelTable:
    """The labels of one store as flat arrays (no tracks read)."""

    info: DatasetInfo
    splits: np.ndarray
    """``[W]`` split name per window."""
    agent_window: np.ndarray
    """``[A]`` window of every agent row."""
    agent_node: np.ndarray
    """``[A]`` index of the agent within its window."""
    agent_tau: np.ndarray
    """``[A]``."""
    node_labels: dict[str, np.ndarray]
    """``{name: [A]}``."""
    graph_labels: dict[str, np.ndarray]
    """``{name: [W]}``."""
    pair_labels: dict[str, PairLabels] = field(default_factory=dict)
    """``{name: labelled unordered pairs}``."""
    groups: np.ndarray | None = None
    """``[W]`` group (scene) name per window; leave-one-group-out holds these out."""

    @classmethod
    def from_store(cls, store, pair_names: Sequence[str] | None = None) -> LabelTable:
        """The store's labels; ``pair_names`` limits the pair labels read (``None``: all of them)."""
        n = np.asarray(store.num_agents, dtype=np.int64)
        w = np.repeat(np.arange(len(n)), n)
        off = np.concatenate([[0], np.cumsum(n)[:-1]])
        node = np.arange(int(n.sum())) - np.repeat(off, n)
        where = str(store.path)
        pairs = {k: PairLabels(*unordered_pairs(n, store.pair_label_array(k, diagonal=True), where, k))
                 for k in store.info.pair_label_vocabs if pair_names is None or k in pair_names}
        return cls(info=store.info, splits=np.asarray(store.splits).astype(str), agent_window=w,
                   agent_node=node, agent_tau=store.tau_array(),
                   node_labels={k: store.node_label_array(k) for k in store.info.node_label_vocabs},
                   graph_labels={k: store.graph_label_array(k) for k in store.info.graph_label_vocabs},
                   pair_labels=pairs, groups=np.asarray(store.groups).astype(str))

    @classmethod
    def from_scenarios(cls, info: DatasetInfo, scenarios: Sequence, splits: Sequence[str]) -> LabelTable:
        """Same table from records held in memory (tests, small experiments)."""
        n = np.array([s.num_agents for s in scenarios], dtype=np.int64)
        w = np.repeat(np.arange(len(n)), n)
        node = np.concatenate([np.arange(k) for k in n]) if len(n) else np.zeros(0, np.int64)
        tau = np.concatenate([s.tau for s in scenarios]) if len(n) else np.zeros(0, np.int64)
        nl = {k: np.concatenate([s.node_labels.get(k, np.full(s.num_agents, -1)) for s in scenarios])
              for k in info.node_label_vocabs}
        gl = {k: np.array([s.graph_labels.get(k, -1) for s in scenarios], dtype=np.int64)
              for k in info.graph_label_vocabs}
        pl = {}
        for k in info.pair_label_vocabs:
            full = [np.asarray(s.pair_labels.get(k, np.full((s.num_agents, s.num_agents), -1))).ravel()
                    for s in scenarios]
            pl[k] = PairLabels(*unordered_pairs(n, np.concatenate(full) if full else np.zeros(0, np.int64),
                                                "scenarios", k))
        return cls(info=info, splits=np.asarray(splits).astype(str), agent_window=w, agent_node=node,
                   agent_tau=tau, node_labels=nl, graph_labels=gl, pair_labels=pl,
                   groups=np.array([s.group for s in scenarios], dtype=str))


@dataclass
class Items:
    """Labelled items of one task: what a method must predict."""

    task: Task
    window: np.ndarray
    """``[n]`` window index of each item."""
    node: np.ndarray
    """``[n]`` node index (``-1`` for graph tasks; the lower node ``i`` of a pair task)."""
    y: np.ndarray
    """``[n]`` class index."""
    split: np.ndarray
    """``[n]`` split name of the item's window."""
    node2: np.ndarray | None = None
    """``[n]`` the higher node ``j > i`` of a pair task (``None`` for node and graph tasks)."""
    group: np.ndarray | None = None
    """``[n]`` group (scene) of the item's window, when the table knows it."""

    def index(self, split: str) -> np.ndarray:
        return np.flatnonzero(self.split == split)


def task_items(table: LabelTable, task: Task, where: str = "store", check_splits: bool = True) -> Items:
    """Items of ``task``: labelled non-robot nodes (node tasks), labelled windows (graph tasks) or
    labelled unordered pairs ``i < j`` (pair tasks, any node types).

    ``check_splits``: refuse (:class:`UserError`) a task with no item in one of the store's
    train/val/test splits (the default protocol needs all three).
    """
    node2 = None
    if task.level == "node":
        lab = table.node_labels[task.name]
        keep = (lab >= 0) & (table.agent_tau != table.info.robot_code)
        win = table.agent_window[keep]
        node, y = table.agent_node[keep], lab[keep]
    elif task.level == "pair":
        if task.name not in table.pair_labels:
            raise UserError(f"{where}: the store has no pair label {task.name!r}")
        p = table.pair_labels[task.name]
        win, node, node2, y = p.window, p.i, p.j, p.y
    else:
        lab = table.graph_labels[task.name]
        win = np.flatnonzero(lab >= 0)
        node, y = np.full(len(win), -1), lab[win]
    group = None if table.groups is None else table.groups[win]
    items = Items(task, win, node, y, table.splits[win], node2=node2, group=group)
    if not len(items.y):
        raise UserError(f"{where}: task {task.name!r} has no labelled items")
    if check_splits:
        for split in ("train", "val", "test"):
            if not (items.split == split).any():
                hint = (" (try --protocol leave-one-group-out)" if table.groups is not None
                        and len(np.unique(items.group)) > 1 else "")
                raise UserError(f"{where}: task {task.name!r} has no labelled items in the {split!r} split"
                                + hint)
    return items
