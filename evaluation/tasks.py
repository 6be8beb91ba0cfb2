"""Downstream tasks and their labelled items, read from a store's labels.

A task is one label of the store: a *node* task (one item per labelled non-robot node, e.g.
the simulator's ``cause``) or a *graph* task (one item per labelled window, e.g. the robot
labels ``competence``/``surprise``/``intention``). Two-class labels get a binary head and are
scored by the F1 of the positive class (index 1); others get one multi-class head and are scored
by the macro F1 over a chosen subset of classes (all by default).

Task syntax on the command line: ``NAME`` or ``NAME:CLASS,CLASS,...`` (the macro subset), e.g.
``cause:avoid,follow,not_consider``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from stars.errors import UserError
from stars.record import DatasetInfo


@dataclass(frozen=True)
class Task:
    """One downstream task of a dataset."""

    name: str
    level: str
    """``"node"`` or ``"graph"``."""
    classes: tuple[str, ...]
    subset: tuple[int, ...] | None = None
    """Macro-F1 classes (indices) for multi-class tasks; ``None`` = all."""

    @property
    def binary(self) -> bool:
        return len(self.classes) == 2

    @property
    def headline(self) -> str:
        """The metric the report's main table shows."""
        return "f1" if self.binary else "macro_f1"

    @property
    def label(self) -> str:
        """Human-readable name with the subset, e.g. ``cause (macro F1 over avoid, follow)``."""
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
    else:
        known = sorted(info.node_label_vocabs) + sorted(info.graph_label_vocabs)
        raise UserError(f"{where}: task {name!r} is not a label of dataset {info.name!r}; "
                        f"its labels are {known}")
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
    """Every node and graph label of the dataset, macro over all classes."""
    return ([Task(n, "node", tuple(v)) for n, v in sorted(info.node_label_vocabs.items())]
            + [Task(n, "graph", tuple(v)) for n, v in sorted(info.graph_label_vocabs.items())])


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

    @classmethod
    def from_store(cls, store) -> LabelTable:
        n = np.asarray(store.num_agents, dtype=np.int64)
        w = np.repeat(np.arange(len(n)), n)
        off = np.concatenate([[0], np.cumsum(n)[:-1]])
        node = np.arange(int(n.sum())) - np.repeat(off, n)
        return cls(info=store.info, splits=np.asarray(store.splits).astype(str), agent_window=w,
                   agent_node=node, agent_tau=store.tau_array(),
                   node_labels={k: store.node_label_array(k) for k in store.info.node_label_vocabs},
                   graph_labels={k: store.graph_label_array(k) for k in store.info.graph_label_vocabs})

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
        return cls(info=info, splits=np.asarray(splits).astype(str), agent_window=w, agent_node=node,
                   agent_tau=tau, node_labels=nl, graph_labels=gl)


@dataclass
class Items:
    """Labelled items of one task: what a method must predict."""

    task: Task
    window: np.ndarray
    """``[n]`` window index of each item."""
    node: np.ndarray
    """``[n]`` node index (``-1`` for graph tasks)."""
    y: np.ndarray
    """``[n]`` class index."""
    split: np.ndarray
    """``[n]`` split name of the item's window."""

    def index(self, split: str) -> np.ndarray:
        return np.flatnonzero(self.split == split)


def task_items(table: LabelTable, task: Task, where: str = "store") -> Items:
    """Items of ``task``: labelled non-robot nodes (node tasks) or labelled windows (graph tasks)."""
    if task.level == "node":
        lab = table.node_labels[task.name]
        keep = (lab >= 0) & (table.agent_tau != table.info.robot_code)
        win = table.agent_window[keep]
        items = Items(task, win, table.agent_node[keep], lab[keep], table.splits[win])
    else:
        lab = table.graph_labels[task.name]
        keep = np.flatnonzero(lab >= 0)
        items = Items(task, keep, np.full(len(keep), -1), lab[keep], table.splits[keep])
    for split in ("train", "val", "test"):
        if not (items.split == split).any():
            raise UserError(f"{where}: task {task.name!r} has no labelled items in the {split!r} split")
    return items
