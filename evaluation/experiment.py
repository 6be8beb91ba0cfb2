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
    edge_readout = true                     # node tasks: also [z_r || z_i || e_ri || e_ir] (beyond the paper)
    certificate = true                      # node tasks: the context certificate of the probed store
    protocol = "split"                      # or "leave-one-group-out", or "kfold" (folds x repeats)
    pair_readouts = ["zcat", "zsym", "pre-mp", "raw"]   # pair tasks (e.g. same_group) only

    [[pretrain]]                            # optional: runs to pretrain first (into OUT-runs/NAME)
    name = "he-synthetic-only"
    config = "cpu-he"
    data = ["data/synthetic.h5"]            # cross-dataset transfer: pretrain on another store
    epochs = 10
    seeds = 3                               # or seed = 0; a count or a list, as `stars pretrain --seeds`
    overrides = { objective = "paper" }     # config fields, as `stars pretrain --set`

:func:`run_experiment` returns every number as rows ``(method, task, metric, fraction, seed,
value)``; :mod:`evaluation.report` writes them. Everything random is drawn from the seeds, so
two runs of one experiment write identical results.
"""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from evaluation.baselines import AEConfig, MLPConfig
from evaluation.context import Context, Progress
from evaluation.methods import BASELINES, latent_projections, num_steps, plan, run_method
from evaluation.pairs import READOUTS as PAIR_READOUTS
from evaluation.pairs import RUN_READOUTS as PAIR_RUN_READOUTS
from evaluation.probe import ProbeConfig
from evaluation.protocols import PROTOCOLS, fold_counts, task_folds
from evaluation.results import Results
from evaluation.subsets import DEFAULT_FRACTIONS, check_fractions
from evaluation.tasks import LabelTable, Task, default_tasks, parse_task
from stars.compat import check_compatible
from stars.config import get_config
from stars.errors import UserError
from stars.train.seeds import check_seeds

ABLATIONS = ("robot", "bystander")


@dataclass
class Experiment:
    """One evaluation experiment (every field may be set in the experiment file)."""

    name: str = "experiment"
    """Name of the experiment (report title)."""
    data: str = ""
    """The store whose labels are probed."""
    runs: list[str] = field(default_factory=list)
    """Pretrained run folders; each becomes a method (its name from the run's variant). A folder
    of pretraining seed runs (``stars pretrain --seeds``) is one method measured over its seeds."""
    pretrain: list[dict] = field(default_factory=list)
    """Runs to pretrain first: ``{name, config, data: [stores], epochs, seed | seeds, overrides}``
    (``seeds``: a count or a list, as ``stars pretrain --seeds``: one method over its seeds)."""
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
    edge_readout: bool = True
    """Node tasks: beside Eq. 7's ``[z_r || z_i]``, a row ``<run> (edge-aware)`` per run and random
    encoder reading ``[z_r || z_i || e_ri || e_ir]`` (beyond the paper; one more encoding pass)."""
    certificate: bool = True
    """Node tasks: the report's context certificate (:mod:`evaluation.certificate`: a local
    against a whole-graph linear probe on the raw inputs), on at most 3000 windows of the store."""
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
    plots: bool = True
    """Write the data-efficiency plots (``plots/``); false also skips the latent projections."""
    allow_transfer: bool = False
    """Probe a store of a dataset a run was not trained on (Ho only; He refuses)."""
    batch_size: int = 64
    """Encoding batch size."""
    protocol: str = "split"
    """``split`` (the store's train/val/test), ``leave-one-group-out`` (each scene held out in turn)
    or ``kfold`` (repeated stratified group k-fold)."""
    inner_val_fraction: float = 0.15
    """Leave-one-group-out and kfold: share of the training groups' windows kept for early stopping."""
    folds: int = 5
    """kfold: folds per repetition."""
    repeats: int = 5
    """kfold: repetitions (each a fresh seeded partition of the groups)."""
    bootstrap: int = 1000
    """Resamples of the 95% bootstrap interval of every headline score (0: no intervals)."""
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
        for name, low in (("folds", 2), ("repeats", 1), ("bootstrap", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise UserError(f"{where}: {name} must be an integer >= {low}, got {v!r}")
        if not isinstance(self.certificate, bool):
            raise UserError(f"{where}: certificate must be true or false, got {self.certificate!r}")
        if not isinstance(self.edge_readout, bool):
            raise UserError(f"{where}: edge_readout must be true or false, got {self.edge_readout!r}")
        if not 0.0 < float(self.inner_val_fraction) < 1.0:
            raise UserError(f"{where}: inner_val_fraction must be in (0, 1), got {self.inner_val_fraction!r}")
        _ = self.seed_list
        names = [check_pretrain_entry(p, i, where) for i, p in enumerate(self.pretrain)]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise UserError(f"{where}: [[pretrain]] names {dup} appear more than once (each is a run folder)")
        if not self.data:
            raise UserError(f"{where}: no store to probe (data = ...)")


PRETRAIN_KEYS = ("name", "config", "data", "epochs", "seed", "seeds", "overrides")
"""The fields of one ``[[pretrain]]`` entry."""


def check_pretrain_entry(p, i: int, where: str) -> str:
    """One ``[[pretrain]]`` entry checked (UserError naming the entry and field); returns its name."""
    what = f"{where}: [[pretrain]] entry {i + 1}"
    if not isinstance(p, dict):
        raise UserError(f"{what}: expected a table, got {p!r}")
    bad = sorted(set(p) - set(PRETRAIN_KEYS))
    if bad:
        raise UserError(f"{what}: unknown fields {bad}; known: {list(PRETRAIN_KEYS)}")
    name = p.get("name", "run")
    if not isinstance(name, str) or not name or "/" in name or name in (".", ".."):
        raise UserError(f"{what}: name must be a folder name, got {name!r}")
    if "seed" in p and "seeds" in p:
        raise UserError(f"{what} ({name}): give seed or seeds, not both")
    if "seeds" in p:
        pretrain_seed_list(p, f"{what} ({name})")
    elif "seed" in p and (isinstance(p["seed"], bool) or not isinstance(p["seed"], int) or p["seed"] < 0):
        raise UserError(f"{what} ({name}): seed must be a whole number >= 0, got {p['seed']!r}")
    ep = p.get("epochs")
    if ep is not None and (isinstance(ep, bool) or not isinstance(ep, int) or ep < 1):
        raise UserError(f"{what} ({name}): epochs must be a whole number >= 1, got {ep!r}")
    data = p.get("data", [])
    if not isinstance(data, list) or not all(isinstance(x, str) for x in data):
        raise UserError(f"{what} ({name}): data must be a list of store paths, got {data!r}")
    if not isinstance(p.get("overrides", {}), dict):
        raise UserError(f"{what} ({name}): overrides must be a table of config fields, got {p['overrides']!r}")
    try:  # the preset and its overrides, before any long work
        get_config(p.get("config", "cpu-he"), p.get("overrides"))
    except UserError as e:
        raise UserError(f"{what} ({name}): {e}") from None
    return name


def pretrain_seed_list(p: dict, what: str = "[[pretrain]]") -> list[int] | None:
    """The seeds of a ``[[pretrain]]`` entry: ``seeds = K`` (0..K-1) or a list; None for one run."""
    if "seeds" not in p:
        return None
    k = p["seeds"]
    if isinstance(k, list):
        return check_seeds(k, f"{what}: seeds")
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise UserError(f"{what}: seeds must be a count >= 1 or a list of seeds, got {k!r}")
    return list(range(k))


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
        if isinstance(p, dict) and isinstance(p.get("data"), list):  # anything else: validate names it
            p["data"] = [rel(x) if isinstance(x, str) else x for x in p["data"]]
    return Experiment.from_dict(d, where=str(path))



# --------------------------------------------------------------------------- runs

@dataclass
class ProbedRun:
    """A pretrained run as the harness uses it; the one place that reads ``load_run``'s result."""

    dir: Path
    loaded: object
    """``stars.train.load_run``'s result, handed on as it is (``encode_store``, the supervised baseline)."""
    model: object
    config: object
    """The run's ``StarsConfig``."""
    infos: list
    """``DatasetInfo`` of every dataset it was pretrained on."""
    datasets: list[dict] = field(default_factory=list)
    """Its ``DatasetSpec`` dicts (``run.json``)."""
    data: list[str] = field(default_factory=list)
    """The stores it was pretrained on (``run.json``)."""

    def with_model(self, model):
        """``loaded`` with another model (the same config, scaler and datasets): the random encoder."""
        return dataclasses.replace(self.loaded, model=model)


def load_run_checked(run_dir) -> ProbedRun:
    """``stars.train.load_run`` with the run-folder checks of this harness (UserError)."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise UserError(f"{run_dir}: run folder not found")
    ckpt = run_dir / "checkpoints"
    if not ckpt.is_dir() or not any(ckpt.glob("*.pt")):
        raise UserError(f"{run_dir}: no checkpoint (expected {ckpt}/best.pt or last.pt)")
    from stars.train import load_run

    run = load_run(run_dir)
    return ProbedRun(run_dir, run, run.model, run.config, run.infos, run.meta["datasets"], run.data)


def load_runs_checked(run_dir) -> tuple[list[ProbedRun], list[int] | None]:
    """The runs behind one ``--run``: ``([run], None)``, or a seed folder's runs and their
    pretraining seeds (``stars.train.runs.seed_runs``). The runs of a seed folder must share one
    configuration (they differ only in their seed)."""
    from stars.train.runs import is_seed_folder, seed_runs

    run_dir = Path(run_dir)
    if not is_seed_folder(run_dir):
        return [load_run_checked(run_dir)], None
    members = [load_run_checked(d) for d in seed_runs(run_dir)]
    first = members[0].config.to_dict()
    for m in members[1:]:
        diff = sorted(k for k, v in m.config.to_dict().items() if first.get(k) != v)
        if diff:
            raise UserError(f"{m.dir}: its configuration differs from {members[0].dir} in {diff}; the runs of "
                            f"a seed folder ({run_dir}) must differ only in their seed")
    return members, [int(m.loaded.seed) for m in members]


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


# --------------------------------------------------------------------------- the experiment

def eval_threads(threads: int | None = None) -> int:
    """torch intra-op threads of an evaluation: ``threads`` (``--threads``), else the environment's
    ``STARS_EVAL_THREADS``, else 1 (the probes' products are small, and on a shared machine extra
    threads spin rather than help)."""
    if threads is None:
        raw = os.environ.get("STARS_EVAL_THREADS", "1")
        try:
            threads = int(raw)
        except ValueError:
            raise UserError(f"STARS_EVAL_THREADS={raw!r}: expected a whole number of threads") from None
    if isinstance(threads, bool) or int(threads) < 1:
        raise UserError(f"--threads {threads}: expected at least 1")
    return int(threads)


def run_experiment(exp: Experiment, out_dir: Path | None = None, progress: bool = True,
                   tasks_override: list[Task] | None = None, threads: int | None = None) -> Results:
    """Run every method of ``exp`` on every task fold; returns :class:`Results` (nothing written).
    ``threads``: torch's intra-op threads (:func:`eval_threads`)."""
    import torch

    from stars.store import Store

    exp.validate()
    n_threads = eval_threads(threads)
    store = Store(exp.data)
    try:
        ctx = _context(exp, store, out_dir, tasks_override)
        torch.set_num_threads(n_threads)
        planned = plan(ctx)
        ctx.bar = Progress(num_steps(planned, ctx.tds), progress)
        try:
            for why_not, instances in planned:
                if why_not:
                    ctx.res.notes.append(why_not)
                for inst in instances:
                    run_method(ctx, inst)
            if ctx.plots and out_dir is not None:
                latent_projections(ctx)
            ctx.bar.step("done")
        finally:
            ctx.bar.close()
    finally:
        store.close()
    res = ctx.res
    res.finish()
    fold_counts(res, ctx.tds, exp.protocol)
    res.extra["costly_seeds"] = ctx.seeds[:ctx.k_costly]
    return res


def _context(exp: Experiment, store, out_dir, tasks_override) -> Context:
    """Tasks, runs and folds, checked before the long work starts, and the notes they call for."""
    info = store.info
    tasks = tasks_override or ([parse_task(t, info, where=str(exp.data)) for t in exp.tasks]
                               if exp.tasks else default_tasks(info))
    table = LabelTable.from_store(store, pair_names=[t.name for t in tasks if t.level == "pair"])
    if not tasks:
        raise UserError(f"{exp.data}: the store has no labels to probe")
    res = Results(fractions=list(exp.fractions), tasks=tasks, protocol=exp.protocol, n_boot=exp.bootstrap)
    loaded = [load_runs_checked(r) for r in exp.runs]
    members = [m for m, _ in loaded]
    runs = [m[0] for m in members]
    for group in members:
        for r in group:
            for note in check_compatible(r.loaded, store, exp.allow_transfer):
                if note not in res.notes:  # the runs of a seed folder share their notes
                    res.notes.append(note)
    tds = task_folds(exp, table, tasks, res)
    res.record_classes(tds)
    names = method_names([r.config for r in runs], [Path(d) for d in exp.runs])
    transfer = {}
    for name, r in zip(names, runs, strict=True):
        trained = [i.name for i in r.infos]
        if info.name not in trained:
            transfer[name] = trained
            res.notes.append(f"Transfer: {name} was pretrained on {trained} and is probed on dataset "
                             f"{info.name!r} (allow_transfer).")
    if transfer:
        res.extra["transfer"] = {"probed": info.name, "runs": transfer}
    has_pair = any(td.task.level == "pair" for td in tds)
    pair_run_readouts = [r for r in exp.pair_readouts if r in PAIR_RUN_READOUTS]
    if has_pair and pair_run_readouts and not runs:
        res.notes.append(f"Pair readouts {', '.join(pair_run_readouts)}: no run given (--run), so no "
                         "STARS or random-encoder pair rows; they read a run's latents.")
    if has_pair and exp.pair_class_weight:
        res.notes.append("Pair tasks: the probes use balanced class weights (positives are rare); "
                         "the headline metric is the average precision (AP) of the positive class, "
                         "F1 at probability 0.5 beside it.")
    # The latent-space section fits its k-NN on the store's training split and scores it on the
    # test split; the other protocols have no such split (and a fold's would be one of many).
    split = exp.protocol == "split"
    want_latents = exp.latent_plots and exp.plots
    seeded = [n for n, (_, ps) in zip(names, loaded, strict=True) if ps is not None]
    if seeded:
        res.notes.append(f"{', '.join(seeded)}: measured over pretraining seeds (a folder of `stars pretrain "
                         "--seeds` runs); tables show the mean ± std over pretraining x label-subset seeds, "
                         "and the table 'Over pretraining seeds' the std across pretraining seeds of each "
                         "seed's mean over label seeds; the random encoder draws one initialisation per "
                         "pretraining seed" + ("; latent projections show the first seed's run."
                                               if want_latents and split else "."))
    if not split and want_latents and runs and any(td.task.level == "node" for td in tds):
        res.notes.append(f"Latent space (projections, silhouette, k-NN): skipped under {exp.protocol} "
                         "(it is measured on the store's own train/test split; run with --protocol split).")
    pcfg = ProbeConfig(**{**exp.probe, "class_weight": exp.class_weight or exp.probe.get("class_weight", False)})
    return Context(
        exp=exp, store=store, runs=runs, names=names, tds=tds, res=res, out_dir=out_dir,
        members=members, pretrain_seeds=[ps for _, ps in loaded],
        pair_run_readouts=pair_run_readouts, want_plots=want_latents and split, pcfg=pcfg,
        pcfg_pair=dataclasses.replace(pcfg, class_weight=True) if exp.pair_class_weight else pcfg,
        mcfg=MLPConfig(**{**exp.mlp, "class_weight": exp.class_weight or exp.mlp.get("class_weight", False)}))
