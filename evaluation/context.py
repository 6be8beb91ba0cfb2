"""What the methods of one experiment share: the :class:`Context`, progress, feature helpers.

:class:`Context` holds the open store, the checked runs, the task folds, the probe settings and
the :class:`evaluation.results.Results` every method appends to; the helpers turn per-node rows
into a fold's Eq. 7 features and fit the linear probes on them.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from evaluation.baselines import MLPConfig
from evaluation.probe import ProbeConfig, fit_probes
from evaluation.readout import graph_readout, node_readout
from evaluation.results import Results, TaskData

if TYPE_CHECKING:
    from evaluation.experiment import Experiment, ProbedRun


class Progress:
    """The evaluation's progress (stderr, :func:`stars.progress.progress`: a bar on a terminal,
    plain lines without carriage returns in a log, nothing when off); one :meth:`step` per
    (method instance, fold)."""

    def __init__(self, total: int, enabled: bool):
        from stars.progress import progress

        self.bar = progress(total=total, desc="evaluate", unit="step", enabled=enabled, stream=sys.stderr)

    def step(self, what: str):
        self.bar.set_postfix_str(what[:60])
        self.bar.update(1)

    def note(self, what: str):
        self.bar.set_postfix_str(what[:60])

    def close(self):
        self.bar.close()


class TaskMemo:
    """Features of the current task, shared by its folds (cleared when the task changes)."""

    def __init__(self):
        self.task, self.store = None, {}

    def __call__(self, td: TaskData, key, fn, *args, **kwargs):
        """``fn(*args, **kwargs)``, computed once per task and ``key``."""
        if td.task.name != self.task:
            self.task, self.store = td.task.name, {}
        if key not in self.store:
            self.store[key] = fn(*args, **kwargs)
        return self.store[key]


@dataclass
class Context:
    """What every method of one experiment shares: the store, the runs, the folds, the settings."""

    exp: Experiment
    store: Any
    """The open :class:`stars.store.Store` of ``exp.data``."""
    runs: list[ProbedRun]
    """One per ``--run`` (a seed folder: its first seed's run)."""
    names: list[str]
    """The runs' method names (``STARS-He``, ...), see ``experiment.method_names``."""
    tds: list[TaskData]
    res: Results
    out_dir: Path | None
    pair_run_readouts: list[str]
    """The run readouts of pair tasks asked for (``zcat``, ``zsym``, ``pre-mp``)."""
    want_plots: bool
    """Latent projections of node tasks (the store's split only)."""
    pcfg: ProbeConfig
    pcfg_pair: ProbeConfig
    mcfg: MLPConfig
    members: list[list[ProbedRun]] = field(default_factory=list)
    """Per ``--run``, the runs measured as its method: ``[run]``, or a seed folder's runs."""
    pretrain_seeds: list[list[int] | None] = field(default_factory=list)
    """Per ``--run``, its members' pretraining seeds (``None``: one run)."""
    bar: Progress | None = None
    memo: TaskMemo = field(default_factory=TaskMemo)
    plots: list = field(default_factory=list)
    """``(method name, fold, latents)`` of the node tasks to project."""
    _raw: Any = None

    @property
    def seeds(self) -> list[int]:
        return self.exp.seed_list

    @property
    def k_costly(self) -> int:
        """Seeds of the costly baselines (``baseline_seeds``)."""
        s = self.exp.baseline_seeds
        return len(self.seeds) if s is None else max(1, min(len(self.seeds), int(s)))

    @property
    def robot(self) -> int:
        return self.store.info.robot_code

    @property
    def has_pair(self) -> bool:
        return any(td.task.level == "pair" for td in self.tds)

    def probe(self, x: np.ndarray, td: TaskData):
        return probe_predictions(x, td, self.pcfg_pair if td.task.level == "pair" else self.pcfg)

    def raw_rows(self):
        """The raw per-node vectors (:func:`evaluation.raw.raw_rows`), read once."""
        if self._raw is None:
            from evaluation.raw import raw_rows

            self.bar.note("raw features")
            self._raw = raw_rows(self.store, self.store.info)
        return self._raw

    def note_once(self, text: str):
        if text not in self.res.notes:
            self.res.notes.append(text)


def features(rows_feats, rows_window, rows_node, rows_tau, robot_code, td: TaskData, mode="full"):
    """Eq. 7 readout of per-node rows for the fold's items (graph or node task)."""
    it = td.items
    if td.task.level == "graph":
        return graph_readout(rows_feats, rows_window, rows_tau, robot_code, it.window, mode)
    return node_readout(rows_feats, rows_window, rows_node, rows_tau, robot_code, it.window, it.node, mode)


def probe_predictions(x: np.ndarray, td: TaskData, pcfg: ProbeConfig) -> tuple[np.ndarray, np.ndarray | None]:
    """``(predictions [S, F, n_test], positive-class probabilities [S, F, n_test] or None)``."""
    fit = fit_probes(x[td.train], td.y_train, td.levels, td.num_fractions, x[td.val], td.y_val,
                     len(td.task.classes), td.task.binary, pcfg)
    z = fit.logits(x[td.test])
    if td.task.binary:
        return (z[..., 0] > 0).long().numpy(), torch_sigmoid(z[..., 0])
    return z.argmax(dim=-1).numpy(), None


def torch_sigmoid(z) -> np.ndarray:
    import torch

    return torch.sigmoid(z).double().numpy()


def prior_scores(y_train: np.ndarray, levels: np.ndarray, num_fractions: int, n_test: int) -> np.ndarray:
    """``[S, F, n_test]`` constant score = the subset's share of positives (a chance-level AP)."""
    S = levels.shape[0]
    out = np.zeros((S, num_fractions, n_test))
    for s in range(S):
        for f in range(num_fractions):
            sub = y_train[levels[s] <= f]
            out[s, f] = (sub == 1).mean() if sub.size else 0.0
    return out
