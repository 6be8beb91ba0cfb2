"""Experiments as configuration: what pretrains, what is probed, which methods run.

An experiment file (TOML or JSON) holds the fields of :class:`Experiment`; for example::

    name = "synthetic-intents"
    data = "data/synthetic.h5"              # the store that is probed
    runs = ["runs/he", "runs/ho"]           # pretrained run folders (STARS-He / STARS-Ho)
    tasks = ["cause", "competence", "surprise", "intention"]
    fractions = [0.01, 0.05, 0.1, 0.25, 0.5, 1.0]
    seeds = 10
    baselines = ["weighted-random", "mlp", "autoencoder", "random-forest", "random-encoder"]
    ablations = ["robot", "bystander"]
    protocol = "split"                      # or "leave-one-group-out" (each scene held out in turn)
    pair_readouts = ["zcat", "zsym", "pre-mp", "raw"]   # pair tasks (e.g. same_group) only

    [[pretrain]]                            # optional: runs to pretrain first (into OUT/runs/)
    name = "he-synthetic-only"
    config = "cpu-he"
    data = ["data/synthetic.h5"]            # cross-dataset transfer: pretrain on another store
    epochs = 10

:func:`run_experiment` returns every number as rows ``(method, task, metric, fraction, seed,
value)``; :mod:`evaluation.report` writes them. Everything random is drawn from the seeds, so
two runs of one experiment write identical results.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from evaluation.baselines import (
    AEConfig,
    MLPConfig,
    mlp_sweep,
    random_forest_sweep,
    train_autoencoder,
    weighted_random,
)
from evaluation.metrics import task_metrics
from evaluation.pairs import LABELS as PAIR_LABELS
from evaluation.pairs import READOUTS as PAIR_READOUTS
from evaluation.pairs import RUN_READOUTS as PAIR_RUN_READOUTS
from evaluation.probe import ProbeConfig, fit_probes
from evaluation.readout import graph_readout, node_readout
from evaluation.subsets import DEFAULT_FRACTIONS, check_fractions, entry_levels
from evaluation.tasks import Items, LabelTable, Task, default_tasks, parse_task, task_items
from stars.errors import UserError

BASELINES = ("weighted-random", "mlp", "autoencoder", "random-forest", "random-encoder",
             "supervised", "raw-attributes", "raw-linear")
"""Baseline names an experiment may list."""
ABLATIONS = ("robot", "bystander")
PROTOCOLS = ("split", "leave-one-group-out")
"""``split``: the store's train/val/test; ``leave-one-group-out``: each group (scene) is the test
set in turn, the probe trains on the others (see :func:`logo_folds`)."""
INNER_VAL_STREAM = 0x10C0  # separates the inner validation draw of a fold from other seeds
LOGO_MIN_MEDIAN_TEST = 20
"""Leave-one-group-out refuses a task whose median held-out group holds fewer items: with a
handful of test items a fold's F1 is quantised (one item: macro F1 at most 1/C) and the mean over
folds says nothing."""
LOGO_MAX_GROUPS = 50
"""Leave-one-group-out refuses a task with items in more groups (one probe sweep per group, and
such stores are generated ones with a group per window: use their split)."""


@dataclass
class Experiment:
    """One evaluation experiment (every field may be set in the experiment file)."""

    name: str = "experiment"
    """Name of the experiment (report title)."""
    data: str = ""
    """The store whose labels are probed."""
    runs: list[str] = field(default_factory=list)
    """Pretrained run folders; each becomes a method (its name from the run's variant)."""
    pretrain: list[dict] = field(default_factory=list)
    """Runs to pretrain first: ``{name, config, data: [stores], epochs, seed, overrides}``."""
    tasks: list[str] = field(default_factory=list)
    """Task specs ``NAME[:CLASS,...]`` (empty: every label of the store)."""
    fractions: list[float] = field(default_factory=lambda: list(DEFAULT_FRACTIONS))
    """Labelled-data fractions in (0, 1]."""
    seeds: int | list[int] = 10
    """Number of seeds (0..n-1) or an explicit list."""
    baseline_seeds: int | None = None
    """Seeds for the costly baselines (mlp, random-forest, supervised): the first k (None = all)."""
    baselines: list[str] = field(default_factory=lambda: ["weighted-random", "mlp", "random-encoder"])
    """Baselines to run (see ``BASELINES``)."""
    ablations: list[str] = field(default_factory=list)
    """Readout ablations of every run: ``robot`` (z_r only), ``bystander`` (mean z_h / z_i only)."""
    class_weight: bool = False
    """Balanced class weights in the probes' and MLP's loss."""
    probe: dict = field(default_factory=dict)
    """:class:`evaluation.probe.ProbeConfig` fields."""
    mlp: dict = field(default_factory=dict)
    """:class:`evaluation.baselines.MLPConfig` fields."""
    autoencoder: dict = field(default_factory=dict)
    """:class:`evaluation.baselines.AEConfig` fields (``d_latent`` defaults to the first run's d_z)."""
    autoencoder_pool: list[str] = field(default_factory=list)
    """Stores the autoencoder pretrains on (train split; default: the first run's stores, else ``data``)."""
    supervised: dict = field(default_factory=dict)
    """Supervised end-to-end baseline: ``{config, epochs}`` (default: the first He run's config)."""
    latent_plots: bool = True
    """Write PCA/t-SNE projections of node latents per run and node task."""
    allow_transfer: bool = False
    """Probe a store of a dataset a run was not trained on (Ho only; He refuses)."""
    batch_size: int = 64
    """Encoding batch size."""
    protocol: str = "split"
    """``split`` (the store's train/val/test) or ``leave-one-group-out`` (each scene held out in turn)."""
    inner_val_fraction: float = 0.15
    """Leave-one-group-out: share of the training groups' windows kept for early stopping."""
    pair_readouts: list[str] = field(default_factory=lambda: list(PAIR_READOUTS))
    """Pair-task readouts (``zcat``, ``zsym``, ``pre-mp`` per run; ``raw``, the pooled edge-feature baseline)."""
    pair_class_weight: bool = True
    """Balanced class weights in the probes of pair tasks (rare positives)."""

    @property
    def seed_list(self) -> list[int]:
        if isinstance(self.seeds, int):
            if self.seeds < 1:
                raise UserError(f"seeds: must be >= 1, got {self.seeds}")
            return list(range(self.seeds))
        return [int(s) for s in self.seeds]

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict, where: str = "experiment") -> Experiment:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise UserError(f"{where}: unknown fields {unknown}; known: {sorted(known)}")
        exp = cls(**d)
        exp.validate(where)
        return exp

    def validate(self, where: str = "experiment"):
        self.fractions = list(check_fractions(self.fractions))
        for b in self.baselines:
            if b not in BASELINES:
                raise UserError(f"{where}: unknown baseline {b!r}; known: {list(BASELINES)}")
        for a in self.ablations:
            if a not in ABLATIONS:
                raise UserError(f"{where}: unknown ablation {a!r}; known: {list(ABLATIONS)}")
        for name, cls in (("probe", ProbeConfig), ("mlp", MLPConfig), ("autoencoder", AEConfig)):
            known = {f.name for f in dataclasses.fields(cls)}
            bad = sorted(set(getattr(self, name)) - known)
            if bad:
                raise UserError(f"{where}: [{name}] unknown fields {bad}; known: {sorted(known)}")
        if self.protocol not in PROTOCOLS:
            raise UserError(f"{where}: unknown protocol {self.protocol!r}; known: {list(PROTOCOLS)}")
        for r in self.pair_readouts:
            if r not in PAIR_READOUTS:
                raise UserError(f"{where}: unknown pair readout {r!r}; known: {list(PAIR_READOUTS)}")
        if not 0.0 < float(self.inner_val_fraction) < 1.0:
            raise UserError(f"{where}: inner_val_fraction must be in (0, 1), got {self.inner_val_fraction!r}")
        _ = self.seed_list
        if not self.data:
            raise UserError(f"{where}: no store to probe (data = ...)")


def load_experiment(path) -> Experiment:
    """Read an experiment file (``.toml`` or ``.json``); relative paths are taken from its folder."""
    path = Path(path)
    if not path.exists():
        raise UserError(f"{path}: experiment file not found")
    text = path.read_text()
    try:
        if path.suffix == ".json":
            d = json.loads(text)
        else:
            import tomllib

            d = tomllib.loads(text)
    except (ValueError, json.JSONDecodeError) as e:
        raise UserError(f"{path}: cannot parse ({e})") from None
    base = path.parent

    def rel(p):
        return str(p) if Path(p).is_absolute() else str(base / p)

    if "data" in d:
        d["data"] = rel(d["data"])
    d["runs"] = [rel(p) for p in d.get("runs", [])]
    d["autoencoder_pool"] = [rel(p) for p in d.get("autoencoder_pool", [])]
    for p in d.get("pretrain", []):
        p["data"] = [rel(x) for x in p.get("data", [])]
    return Experiment.from_dict(d, where=str(path))


# --------------------------------------------------------------------------- results

@dataclass
class TaskData:
    """A task's items and the seeds' nested subsets, shared by every method."""

    task: Task
    items: Items
    train: np.ndarray
    val: np.ndarray
    test: np.ndarray
    levels: np.ndarray
    """``[S, n_train]`` entry levels (:func:`evaluation.subsets.entry_levels`)."""
    num_fractions: int
    fold: str = ""
    """Held-out group of a leave-one-group-out fold (``""`` under the store's split)."""

    @property
    def y_train(self):
        return self.items.y[self.train]

    @property
    def y_val(self):
        return self.items.y[self.val]

    @property
    def y_test(self):
        return self.items.y[self.test]


@dataclass
class Results:
    """Every number of an experiment."""

    rows: list[dict] = field(default_factory=list)
    """``{method, task, metric, fraction, seed, value}``."""
    methods: list[str] = field(default_factory=list)
    tasks: list[Task] = field(default_factory=list)
    fractions: list[float] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    """What was skipped and why, and other remarks for the report."""
    latent_stats: list[dict] = field(default_factory=list)
    """``{method, task, silhouette, knn_accuracy, k, png}``."""
    extra: dict = field(default_factory=dict)

    folds: dict[str, list[str]] = field(default_factory=dict)
    """Leave-one-group-out: ``{task: [held-out groups scored]}`` (empty under the store's split)."""
    oof: dict[tuple, list] = field(default_factory=dict, repr=False)
    """Leave-one-group-out: ``{(method, task): [(fold data, preds, scores, seeds)]}``, the
    out-of-fold predictions :meth:`add_pooled` scores at once."""

    def add(self, method: str, td: TaskData, preds: np.ndarray, seeds: list[int],
            scores: np.ndarray | None = None):
        """Score ``preds [S, F, n_test]`` (and positive-class ``scores``, pair tasks) and append the rows.

        Rows of a leave-one-group-out fold carry ``fold`` (the held-out group).
        """
        t = td.task
        m = task_metrics(td.y_test, preds, t.classes, t.binary, t.subset,
                         scores=scores if t.level == "pair" else None)
        if method not in self.methods:
            self.methods.append(method)
        extra = {"fold": td.fold} if td.fold else {}
        if td.fold:
            self.oof.setdefault((method, t.name), []).append((td, preds, scores, list(seeds)))
        for name, v in m.items():
            for s, seed in enumerate(seeds):
                for f, frac in enumerate(self.fractions):
                    self.rows.append(dict(method=method, task=t.name, metric=name, fraction=frac,
                                          seed=int(seed), value=float(v[s, f]), **extra))

    def add_probe(self, method: str, td: TaskData, out: tuple, seeds: list[int]):
        """:meth:`add` for a probe's ``(predictions, scores)``."""
        self.add(method, td, out[0], seeds, out[1])

    def add_fold_means(self):
        """Rows ``fold = "mean"``: per method, task, metric, fraction and seed, the mean over the folds."""
        acc: dict[tuple, list[float]] = {}
        for r in self.rows:
            if r.get("fold", "") not in ("", "mean", "pooled"):
                acc.setdefault((r["method"], r["task"], r["metric"], r["fraction"], r["seed"]), []).append(r["value"])
        for (m, t, k, f, s), v in acc.items():
            self.rows.append(dict(method=m, task=t, metric=k, fraction=f, seed=s,
                                  value=float(np.mean(v)), fold="mean"))


    def add_pooled(self):
        """Rows ``fold = "pooled"``: per method, task and seed, the out-of-fold predictions (and
        scores) of every held-out group concatenated and scored once.

        Only for a method scored on every fold of the task (with the same seeds); the AP only
        where every fold has scores.
        """
        for (method, task_name), parts in self.oof.items():
            if [p[0].fold for p in parts] != self.folds.get(task_name, []):
                continue
            seeds = parts[0][3]
            if any(p[3] != seeds for p in parts):
                continue
            t = parts[0][0].task
            y = np.concatenate([p[0].y_test for p in parts])
            preds = np.concatenate([np.asarray(p[1]) for p in parts], axis=-1)
            scores = None
            if t.level == "pair" and all(p[2] is not None for p in parts):
                scores = np.concatenate([np.asarray(p[2]) for p in parts], axis=-1)
            m = task_metrics(y, preds, t.classes, t.binary, t.subset, scores=scores)
            for name, v in m.items():
                for s, seed in enumerate(seeds):
                    for f, frac in enumerate(self.fractions):
                        self.rows.append(dict(method=method, task=task_name, metric=name, fraction=frac,
                                              seed=int(seed), value=float(v[s, f]), fold="pooled"))


class _Progress:
    def __init__(self, total: int, enabled: bool):
        from tqdm import tqdm

        self.bar = tqdm(total=total, desc="evaluate", disable=not enabled, file=sys.stderr,
                        dynamic_ncols=True)

    def step(self, what: str):
        self.bar.set_postfix_str(what[:60])
        self.bar.update(1)

    def note(self, what: str):
        self.bar.set_postfix_str(what[:60])

    def close(self):
        self.bar.close()


# --------------------------------------------------------------------------- methods

def method_names(configs, run_dirs) -> list[str]:
    """``STARS-He`` / ``STARS-Ho`` per run; every run of a variant that appears more than once
    carries its folder name, e.g. ``STARS-Ho (ho-real)`` (never one bare name among them)."""
    variants = [c.variant for c in configs]
    names = []
    for c, r in zip(configs, run_dirs, strict=True):
        base = f"STARS-{c.variant.capitalize()}"
        name = f"{base} ({Path(r).name})" if variants.count(c.variant) > 1 else base
        while name in names:  # two runs in folders of one name
            name += "'"
        names.append(name)
    return names


def _features(rows_feats, rows_window, rows_node, rows_tau, robot_code, td: TaskData, mode="full"):
    it = td.items
    if td.task.level == "graph":
        return graph_readout(rows_feats, rows_window, rows_tau, robot_code, it.window, mode)
    return node_readout(rows_feats, rows_window, rows_node, rows_tau, robot_code, it.window, it.node, mode)


def _probe(x: np.ndarray, td: TaskData, pcfg: ProbeConfig) -> tuple[np.ndarray, np.ndarray | None]:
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


def logo_folds(items: Items, fractions, seeds, inner_val_fraction: float, where: str = "store",
               all_groups=None, min_median_test: int = LOGO_MIN_MEDIAN_TEST,
               max_groups: int = LOGO_MAX_GROUPS) -> tuple[list[TaskData], list[str]]:
    """Leave-one-group-out folds of a task: each group (scene) with items is the test set in turn.

    The probe trains on the other groups' items; a seeded share ``inner_val_fraction`` of their
    windows (at least one; drawn from ``SeedSequence([INNER_VAL_STREAM, fold])``, the same for
    every seed and method) is the validation set for early stopping. Windows, not items, are
    drawn, so the pairs or nodes of one window are never split between training and validation;
    the test group never enters either. Returns the folds and a note per group that was skipped
    (a binary task's group without a positive, a training side of one window or of one class)
    and, given ``all_groups`` (every group of the store), one naming the groups without items.

    Refuses (:class:`UserError`) a task whose folds are too small to score: median held-out
    items per group below ``min_median_test``, or items in more than ``max_groups`` groups.
    """
    if items.group is None:
        raise UserError(f"{where}: leave-one-group-out needs the windows' groups")
    groups, sizes = np.unique(items.group, return_counts=True)
    groups = groups.tolist()
    name = items.task.name
    if len(groups) < 2:
        raise UserError(f"{where}: task {name!r}: leave-one-group-out needs items in two "
                        f"groups at least; all are in {groups}")
    med = float(np.median(sizes))
    if med < min_median_test or len(groups) > max_groups:
        raise UserError(f"{where}: task {name!r}: leave-one-group-out would hold out {len(groups)} groups "
                        f"with a median of {med:g} labelled items each (needs at least {min_median_test} "
                        f"and at most {max_groups} groups): the folds are too small to score; "
                        "use --protocol split (the store's train/val/test)")
    folds, notes = [], []
    if all_groups is not None:
        empty = sorted(set(np.asarray(all_groups).astype(str).tolist()) - set(groups))
        if empty:
            notes.append(f"{name}: groups with no labelled item of the task (no fold): {', '.join(empty)}.")
    for k, g in enumerate(groups):
        test = np.flatnonzero(items.group == g)
        rest = np.flatnonzero(items.group != g)
        if items.task.binary and not (items.y[test] == 1).any():
            notes.append(f"{name}: group {g!r} not scored (no {items.task.classes[1]!r} item).")
            continue
        wins = np.unique(items.window[rest])
        rng = np.random.default_rng(np.random.SeedSequence([INNER_VAL_STREAM, k]))
        n_val = int(min(len(wins) - 1, max(1, round(inner_val_fraction * len(wins)))))
        val_w = wins[rng.permutation(len(wins))[:n_val]]
        is_val = np.isin(items.window[rest], val_w)
        train, val = rest[~is_val], rest[is_val]
        why = []
        if not len(val):
            why.append(f"the other groups' items lie in {len(wins)} window, none left for the inner "
                       "validation set")
        if len(np.unique(items.y[train])) < 2:
            why.append("the other groups' training items hold one class only")
        if why:
            notes.append(f"{name}: group {g!r} not scored ({'; '.join(why)}).")
            continue
        levels = entry_levels(items.y[train], fractions, seeds)
        folds.append(TaskData(items.task, items, train, val, test, levels, len(fractions), fold=g))
    if not folds:
        raise UserError(f"{where}: task {name!r}: no group can be held out ({'; '.join(notes)})")
    return folds, notes


class _TaskMemo:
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


def check_run_dataset(run_dir, infos, store_info, allow_transfer: bool, variant: str):
    names = [i.name for i in infos]
    if store_info.name in names:
        return
    if allow_transfer and variant == "ho":
        return
    raise UserError(f"{run_dir}: the run was trained on {names}, not on the store's dataset "
                    f"{store_info.name!r}" + ("" if variant == "he" else
                                              " (pass --allow-transfer to probe a Ho run across datasets)"))


def load_run_checked(run_dir):
    """``stars.train.load_run`` (a ``Run``) with the run-folder checks of this harness (UserError)."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise UserError(f"{run_dir}: run folder not found")
    ckpt = run_dir / "checkpoints"
    if not ckpt.is_dir() or not any(ckpt.glob("*.pt")):
        raise UserError(f"{run_dir}: no checkpoint (expected {ckpt}/best.pt or last.pt)")
    from stars.train import load_run

    return load_run(run_dir)


def run_experiment(exp: Experiment, out_dir: Path | None = None, progress: bool = True,
                   tasks_override: list[Task] | None = None) -> Results:
    """Run every method of ``exp`` on every task; returns :class:`Results` (nothing written)."""
    import torch

    from stars.store import Store

    exp.validate()
    seeds = exp.seed_list
    fractions = list(check_fractions(exp.fractions))
    F = len(fractions)
    store = Store(exp.data)
    info = store.info
    tasks = tasks_override or ([parse_task(t, info, where=str(exp.data)) for t in exp.tasks]
                               if exp.tasks else default_tasks(info))
    table = LabelTable.from_store(store, pair_names=[t.name for t in tasks if t.level == "pair"])
    if not tasks:
        raise UserError(f"{exp.data}: the store has no labels to probe")
    res = Results(fractions=fractions, tasks=tasks)

    # Runs: check everything before the long work starts.
    run_dirs = [Path(r) for r in exp.runs]
    loaded = [load_run_checked(r) for r in run_dirs]
    for r, (_, cfg, _, infos) in zip(run_dirs, loaded, strict=True):
        check_run_dataset(r, infos, info, exp.allow_transfer, cfg.variant)

    tds: list[TaskData] = []
    logo = exp.protocol == "leave-one-group-out"
    for t in tasks:
        items = task_items(table, t, where=str(exp.data), check_splits=not logo)
        if logo:
            folds, notes = logo_folds(items, fractions, seeds, exp.inner_val_fraction, where=str(exp.data),
                                      all_groups=table.groups)
            tds.extend(folds)
            res.notes.extend(notes)
            res.folds[t.name] = [td.fold for td in folds]
            continue
        train, val, test = items.index("train"), items.index("val"), items.index("test")
        levels = entry_levels(items.y[train], fractions, seeds)
        td = TaskData(t, items, train, val, test, levels, F)
        tds.append(td)
    if logo:
        res.notes.append(
            "Protocol: leave one group (scene) out. Each group with items is the test set in turn; the "
            f"probe trains on the other groups, {exp.inner_val_fraction:g} of their windows (seeded) kept "
            "for early stopping. Tables show the mean over the held-out groups (per seed); the per-group "
            "table follows, with the pooled figure (every group's out-of-fold predictions scored at once).")
        res.extra["inner_val_fraction"] = float(exp.inner_val_fraction)
    transfer = {}
    for name, (_, _, _, infos) in zip(method_names([ld[1] for ld in loaded], run_dirs), loaded, strict=True):
        trained = [i.name for i in infos]
        if info.name not in trained:
            transfer[name] = trained
            res.notes.append(f"Transfer: {name} was pretrained on {trained} and is probed on dataset "
                             f"{info.name!r} (allow_transfer).")
    if transfer:
        res.extra["transfer"] = {"probed": info.name, "runs": transfer}
    has_pair = any(td.task.level == "pair" for td in tds)
    pair_run_readouts = [r for r in exp.pair_readouts if r in PAIR_RUN_READOUTS]
    if has_pair and pair_run_readouts and not loaded:
        res.notes.append(f"Pair readouts {', '.join(pair_run_readouts)}: no run given (--run), so no "
                         "STARS or random-encoder pair rows; they read a run's latents.")
    if has_pair and exp.pair_class_weight:
        res.notes.append("Pair tasks: the probes use balanced class weights (positives are rare); "
                         "the headline metric is the average precision (AP) of the positive class, "
                         "F1 at probability 0.5 beside it.")

    k_costly = len(seeds) if exp.baseline_seeds is None else max(1, min(len(seeds), int(exp.baseline_seeds)))
    pcfg = ProbeConfig(**{**exp.probe, "class_weight": exp.class_weight or exp.probe.get("class_weight", False)})
    pcfg_pair = dataclasses.replace(pcfg, class_weight=True) if exp.pair_class_weight else pcfg

    def probe(x, td):
        return _probe(x, td, pcfg_pair if td.task.level == "pair" else pcfg)

    memo = _TaskMemo()
    skipped_pair: set[str] = set()

    def node_or_graph(td, what: str) -> bool:
        """True for node/graph tasks; for a pair task records that ``what`` does not apply."""
        if td.task.level != "pair":
            return True
        if what not in skipped_pair:
            skipped_pair.add(what)
            res.notes.append(f"{what}: node and graph tasks only (pair tasks use the pair readouts "
                             "and the raw pooled edge features).")
        return False
    mcfg = MLPConfig(**{**exp.mlp, "class_weight": exp.class_weight or exp.mlp.get("class_weight", False)})
    # One intra-op thread unless asked: the probes' products are small, and on a shared
    # machine extra threads spin rather than help.
    import os

    torch.set_num_threads(int(os.environ.get("STARS_EVAL_THREADS", "1")))

    # One step per (method, fold) as the loops below take them; a baseline that does not apply
    # to a task steps too, so the bar ends at 100%.
    n_pair = sum(td.task.level == "pair" for td in tds)
    n_steps = ((len(tds) - n_pair) * len(loaded) * (1 + len(exp.ablations))
               + n_pair * (len(loaded) * len(pair_run_readouts) + ("raw" in exp.pair_readouts))
               + len(tds) * len(exp.baselines) + 1)
    bar = _Progress(n_steps, progress)
    # The latent-space section fits its k-NN on the store's training split and scores it on the
    # test split; leave-one-group-out has no such split (and a fold's would be one of many).
    want_plots = exp.latent_plots and not logo
    if logo and exp.latent_plots and loaded and any(td.task.level == "node" for td in tds):
        res.notes.append("Latent space (projections, silhouette, k-NN): skipped under leave-one-group-out "
                         "(it is measured on the store's own train/test split; run with --protocol split).")
    robot = info.robot_code
    plots = []
    try:
        # ---- STARS runs (frozen mu, Eq. 7 readouts, linear probes)
        from stars.encode import encode_store

        names = method_names([ld[1] for ld in loaded], run_dirs)
        for ld, name in zip(loaded, names, strict=True):
            bar.note(f"encode {name}")
            lat = encode_store(ld, exp.data, batch_size=exp.batch_size,
                               with_pairs=has_pair and "pre-mp" in pair_run_readouts)
            plotted = set()
            for td in tds:
                if td.task.level == "pair":
                    _pair_methods(res, name, lat, td, pair_run_readouts, probe, memo, seeds, bar)
                    if exp.ablations:
                        node_or_graph(td, "Ablations (" + ", ".join(f"{a} only" for a in exp.ablations) + ")")
                    continue
                x = memo(td, (name, "full"), _features, lat.mu, lat.window, lat.node, lat.tau, robot, td)
                res.add_probe(name, td, probe(x, td), seeds)
                bar.step(f"{name} {td.task.name}")
                if want_plots and td.task.level == "node" and td.task.name not in plotted:
                    plotted.add(td.task.name)
                    plots.append((name, td, lat))
                for ab in exp.ablations:
                    x = memo(td, (name, ab),
                             _features, lat.mu, lat.window, lat.node, lat.tau, robot, td, mode=ab)
                    res.add_probe(f"{name} ({ab} only)", td, probe(x, td), seeds)
                    bar.step(f"{name} {ab} {td.task.name}")
            del lat

        # ---- pair tasks: the raw pooled edge features (no run)
        if has_pair and "raw" in exp.pair_readouts:
            from evaluation.pairs import raw_pooled

            for td in tds:
                if td.task.level != "pair":
                    continue
                it = td.items
                x = memo(td, ("raw-pair",), raw_pooled, store, it.window, it.node, it.node2)
                res.add_probe(PAIR_LABELS["raw"], td, probe(x, td), seeds)
                bar.step(f"raw pooled edges {td.task.name}")

        raw = None

        def raw_rows_cached():
            nonlocal raw
            if raw is None:
                from evaluation.raw import raw_rows

                bar.note("raw features")
                raw = raw_rows(store, info)
            return raw

        for b in exp.baselines:
            if b == "weighted-random":
                for td in tds:
                    p = weighted_random(td.y_train, td.levels, F, len(td.test), len(td.task.classes), seeds)
                    sc = prior_scores(td.y_train, td.levels, F, len(td.test)) if td.task.binary else None
                    res.add("Weighted random", td, p, seeds, sc)
                    bar.step(f"weighted random {td.task.name}")
            elif b == "mlp":
                rw = raw_rows_cached() if any(t.task.level != "pair" for t in tds) else None
                for td in tds:
                    if not node_or_graph(td, "MLP (raw)"):
                        bar.step("MLP: node and graph tasks only")
                        continue
                    x = memo(td, ("mlp",), _features, rw.feats, rw.window, rw.node, rw.tau, robot, td)
                    p = mlp_sweep(x[td.train], td.y_train, td.levels[:k_costly], F, x[td.val], td.y_val,
                                  x[td.test], len(td.task.classes), td.task.binary, seeds[:k_costly], mcfg)
                    res.add("MLP (raw)", td, p, seeds[:k_costly])
                    bar.step(f"MLP {td.task.name}")
            elif b == "raw-linear":
                rw = raw_rows_cached() if any(t.task.level != "pair" for t in tds) else None
                for td in tds:
                    if not node_or_graph(td, "Linear (raw)"):
                        bar.step("linear raw: node and graph tasks only")
                        continue
                    x = memo(td, ("raw-linear",), _features, rw.feats, rw.window, rw.node, rw.tau, robot, td)
                    res.add_probe("Linear (raw)", td, probe(x, td), seeds)
                    bar.step(f"linear raw {td.task.name}")
            elif b == "random-forest":
                rw = raw_rows_cached() if any(t.task.level == "graph" for t in tds) else None
                for td in tds:
                    if td.task.level != "graph":
                        bar.step("random forest: graph tasks only")
                        continue
                    x = memo(td, ("rf",), _features, rw.feats, rw.window, rw.node, rw.tau, robot, td)
                    p = random_forest_sweep(x[td.train], td.y_train, td.levels[:k_costly], F, x[td.test],
                                            seeds[:k_costly])
                    res.add("Random forest (raw)", td, p, seeds[:k_costly])
                    bar.step(f"random forest {td.task.name}")
                if not any(td.task.level == "graph" for td in tds):
                    res.notes.append("Random forest: graph-level tasks only (as in the paper); none requested.")
            elif b == "autoencoder":
                if not any(t.task.level != "pair" for t in tds):
                    node_or_graph(tds[0], "Autoencoder (no graph)")
                    for _ in tds:
                        bar.step("autoencoder: node and graph tasks only")
                    continue
                rw = raw_rows_cached()
                codes = _autoencoder_codes(exp, loaded, run_dirs, store, rw, seeds[0], bar)
                for td in tds:
                    if not node_or_graph(td, "Autoencoder (no graph)"):
                        bar.step("autoencoder: node and graph tasks only")
                        continue
                    x = memo(td, ("ae",), _features, codes, rw.window, rw.node, rw.tau, robot, td)
                    res.add_probe("Autoencoder (no graph)", td, probe(x, td), seeds)
                    bar.step(f"autoencoder {td.task.name}")
            elif b == "random-encoder":
                if not loaded:
                    res.notes.append("Random encoder: skipped (needs a run to copy the architecture from).")
                    for _ in tds:
                        bar.step("random encoder skipped")
                    continue
                for r, ld, name in zip(run_dirs, loaded, names, strict=True):
                    rnd = _random_encoder(ld, r, seeds[0])
                    lat = encode_store(rnd, exp.data, batch_size=exp.batch_size,
                                       with_pairs=has_pair and "pre-mp" in pair_run_readouts)
                    # "STARS-Ho (ho-real)" -> "Random encoder (Ho, ho-real)"
                    label = "Random encoder (" + name[len("STARS-"):].replace(" (", ", ").rstrip(")") + ")"
                    plotted = set()
                    for td in tds:
                        if td.task.level == "pair":
                            _pair_methods(res, label, lat, td, pair_run_readouts, probe, memo, seeds, None)
                            continue
                        x = memo(td, (label,), _features, lat.mu, lat.window, lat.node, lat.tau, robot, td)
                        res.add_probe(label, td, probe(x, td), seeds)
                        if want_plots and td.task.level == "node" and td.task.name not in plotted:
                            plotted.add(td.task.name)
                            plots.append((label, td, lat))
                for _ in tds:
                    bar.step("random encoder")
            elif b == "raw-attributes":
                if not info.node_attr_dim or not info.has_attributes.get("robot", False):
                    res.notes.append(f"Raw robot-node attributes: skipped (dataset {info.name!r} has no robot attributes).")
                    for _ in tds:
                        bar.step("raw attributes skipped")
                    continue
                from evaluation.raw import attribute_rows

                ar = attribute_rows(store, info)
                for td in tds:
                    if td.task.level != "graph":  # the robot's own attributes say nothing per pedestrian
                        bar.step("raw attributes: graph tasks only")
                        continue
                    x = memo(td, ("attrs",),
                             _features, ar.feats, ar.window, ar.node, ar.tau, robot, td, mode="robot")
                    res.add_probe("Raw robot attributes", td, probe(x, td), seeds)
                    bar.step(f"raw attributes {td.task.name}")
            elif b == "supervised":
                from evaluation.supervised import supervised_sweep

                for td in tds:
                    if not node_or_graph(td, "Supervised"):
                        bar.step("supervised: node and graph tasks only")
                        continue
                    p, label, note = supervised_sweep(exp, loaded, run_dirs, td, seeds[:k_costly], fractions)
                    if p is not None:
                        res.add(label, td, p, seeds[:k_costly])
                    if note and note not in res.notes:
                        res.notes.append(note)
                    bar.step(f"supervised {td.task.name}")
        # ---- latent space analysis
        if plots and out_dir is not None:
            from evaluation.latent import plot_projections, separation

            bar.note("latent projections")
            (Path(out_dir) / "latents").mkdir(parents=True, exist_ok=True)
            for name, td, lat in plots:
                x = node_readout(lat.mu, lat.window, lat.node, lat.tau, robot, td.items.window,
                                 td.items.node, mode="bystander")
                st = separation(x, td.items.y, td.train, td.test, seed=seeds[0])
                slug = "".join(ch if ch.isalnum() else "_" for ch in f"{name}_{td.task.name}").strip("_")
                png = Path(out_dir) / "latents" / f"{slug}.png"
                plot_projections(x, td.items.y, td.task.classes, f"{name}: node latents z_i by {td.task.name}",
                                 png, st, seed=seeds[0])
                res.latent_stats.append(dict(method=name, task=td.task.name, png=str(png.relative_to(out_dir)), **st))
        bar.step("done")
    finally:
        bar.close()
        store.close()
    if logo:
        res.add_pooled()
        res.add_fold_means()
    res.extra["counts"] = {td.task.name: {"train": int(len(td.train)), "val": int(len(td.val)),
                                          "test": int(len(td.test)),
                                          "subset_sizes": [int((td.levels[0] <= f).sum()) for f in range(F)]}
                           for td in tds if not td.fold}
    if logo:
        res.extra["protocol"] = "leave-one-group-out"
        res.extra["fold_counts"] = {
            td.task.name: {} for td in tds}
        for td in tds:
            res.extra["fold_counts"][td.task.name][td.fold] = {
                "train": int(len(td.train)), "val": int(len(td.val)), "test": int(len(td.test)),
                "test_positive": int((td.y_test == 1).sum()) if td.task.binary else None,
                "subset_sizes": [int((td.levels[0] <= f).sum()) for f in range(F)]}
    res.extra["costly_seeds"] = seeds[:k_costly]
    return res


def _pair_methods(res: Results, name: str, lat, td: TaskData, readouts, probe, memo, seeds, bar):
    """One method row per pair readout of a run's (or a random encoder's) latents."""
    from evaluation.pairs import pair_readout

    it = td.items
    for ro in readouts:
        x = memo(td, (name, ro), pair_readout, ro, lat, it.window, it.node, it.node2)
        res.add_probe(f"{name} {PAIR_LABELS[ro]}", td, probe(x, td), seeds)
        if bar is not None:
            bar.step(f"{name} {ro} {td.task.name}")


def _random_encoder(loaded, run_dir, seed: int):
    """The run's architecture with fresh (seeded) weights and the run's scaler: no pretraining."""
    from stars.train import build_model

    model, cfg, scaler, infos, specs = loaded.model, loaded.config, loaded.scaler, loaded.infos, loaded.specs
    rnd = build_model(cfg, specs, seed=int(np.random.SeedSequence([seed, 0xE4C]).generate_state(1)[0]) % (2**31))
    # The untrained encoder shares only the input standardisation of the trained one: without
    # it the raw 592-d attributes would swamp the random projection.
    rnd.load_state_dict({k: v for k, v in model.state_dict().items() if k.startswith("attr_")}, strict=False)
    rnd.eval()
    return rnd, cfg, scaler, infos


def _autoencoder_codes(exp: Experiment, loaded, run_dirs, store, rw, seed: int, bar) -> np.ndarray:
    """Pretrain the no-graph autoencoder on the pool's training windows; codes of every row of ``rw``."""
    from evaluation.raw import raw_rows
    from stars.store import Store

    pool = list(exp.autoencoder_pool)
    if not pool and run_dirs:
        pool = loaded[0].data
    if not pool:
        pool = [exp.data]
    t_steps = int(rw.feats.shape[1] // 24) if store.info.node_attr_dim == 0 else None
    xs_tr, xs_va = [], []
    for p in pool:
        if Path(p).resolve() == Path(exp.data).resolve():
            s, own = store, True
        else:
            s, own = Store(p), False
        try:
            if s.info.node_attr_dim != store.info.node_attr_dim:
                continue  # a different attribute layout cannot share the autoencoder
            for split, acc in (("train", xs_tr), ("val", xs_va)):
                idx = s.indices(split)
                if own:
                    keep = np.isin(rw.window, idx)
                    acc.append(rw.feats[keep])
                else:
                    rr = raw_rows((s[int(i)] for i in idx), s.info, num_steps=t_steps, window_ids=idx)
                    acc.append(rr.feats)
        finally:
            if not own:
                s.close()
    cfg_d = dict(exp.autoencoder)
    if "d_latent" not in cfg_d and loaded:
        cfg_d["d_latent"] = int(loaded[0][1].d_latent)
    cfg = AEConfig(**cfg_d)
    bar.note("autoencoder pretraining")
    ae, _ = train_autoencoder(np.concatenate(xs_tr), np.concatenate(xs_va), cfg, seed=seed)
    return ae.encode(rw.feats)
