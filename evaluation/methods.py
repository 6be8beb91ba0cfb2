"""The evaluation methods, as a registry: what each scores and how it runs.

Every method is a :class:`Method`: the task levels and label kinds it scores, what it needs
(a pretrained run, robot attributes), and three steps run by :func:`run_method` for each of its
instances (one per pretrained run for ``run`` and ``random-encoder``, one otherwise):

- ``prepare(ctx, inst)``: once, before the first task it applies to (encode the store with the
  run, pretrain the autoencoder, read the raw features); its result is handed to ``apply``;
- ``apply(ctx, inst, state, td)``: score one task fold, appending rows to ``ctx.res``;
- a task of a level it does not score is skipped, with ``skip_note`` once in the report.

Per-run methods (``run``, ``random-encoder``) add, on node tasks, the edge-aware readout
``[z_r || z_i || e_ri || e_ir]`` as a row of its own (``<label> (edge-aware)``, beyond the paper,
``Experiment.edge_readout``): their ``prepare`` then also encodes each member's robot-pair edge
states (:func:`evaluation.readout.encode_edge_states`), with the very model whose latents the
paper's row reads (for the random encoder, the same random initialisation).

``run_experiment`` loops over the planned instances and the task folds; the progress bar has
one step per (instance, fold), so its total is :func:`num_steps` of the plan.

A ``--run`` that is a folder of pretraining seeds (``stars pretrain --seeds``) is one instance
with one *member* run per seed: ``run`` encodes each member, ``random-encoder`` draws one random
initialisation per pretraining seed (seeded by it), and their probes' predictions go to the
results stacked, each row carrying its ``pretrain_seed``. ``predictions``
(external per-item predictions) reads a file instead of a store: ``stars evaluate --predictions``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from evaluation.baselines import (
    AEConfig,
    mlp_sweep,
    random_forest_sweep,
    train_autoencoder,
    weighted_random,
)
from evaluation.context import Context, features, prior_scores
from evaluation.pairs import LABELS as PAIR_LABELS
from evaluation.readout import edge_node_readout, encode_edge_states, node_readout
from evaluation.results import TaskData

if TYPE_CHECKING:
    from evaluation.experiment import ProbedRun

LEVELS = ("node", "graph", "pair")
LABEL_KINDS = ("binary", "multiclass")
EDGE_SUFFIX = " (edge-aware)"
"""Row-label suffix of the edge-aware node readout (beyond the paper)."""
EDGE_READS = ("the edge-aware node readout [z_r || z_i || e_ri || e_ir]: the paper's [z_r || z_i] with the "
              "states of the pairs (robot, i) and (i, robot) (He: after message passing; Ho: the edge "
              "encoder's embedding; zeros for a pair never observed together)")
"""What an edge-aware row reads (``Results.beyond_paper``, the report's footnote)."""
PAIR_SKIP = "node and graph tasks only (pair tasks use the pair readouts and the raw pooled edge features)."


# --------------------------------------------------------------------------- the registry

@dataclass
class Instance:
    """One method as it runs: its row label and, for per-run methods, the run."""

    method: Method
    label: str
    run: ProbedRun | None = None
    """The run (of a seed folder: its first seed's run, for what needs one architecture)."""
    plotted: set = field(default_factory=set)
    """Node tasks whose latents were already queued for projection."""
    members: list = field(default_factory=list)
    """Per-run methods: the runs behind it, ``[run]`` or one per pretraining seed."""
    pretrain_seeds: list[int] | None = None
    """The members' pretraining seeds (a seed folder), ``None`` for one run."""
    run_name: str = ""
    """Per-run methods: the STARS row of its run (``STARS-He``)."""


@dataclass
class Encoded:
    """What a per-run instance's ``prepare`` encodes: per member run, its latents and (node tasks
    with the edge-aware readout) its robot-pair edge states."""

    lats: list
    """``stars.encode.Latents`` per member."""
    edges: list | None = None
    """``stars.encode.PairLatents`` per member (:func:`evaluation.readout.encode_edge_states`), or ``None``."""


@dataclass(frozen=True)
class Method:
    """One evaluation method: which tasks it scores and how it runs (see the module docstring)."""

    name: str
    """Its name in an experiment (``baselines``; ``run`` and ``pair-raw`` follow ``runs`` and
    ``pair_readouts``)."""
    summary: str
    """One line for the docs and ``--help``."""
    levels: tuple[str, ...]
    """Task levels it scores."""
    apply: Callable | None
    """``apply(ctx, inst, state, td)``: score one fold (rows into ``ctx.res``)."""
    prepare: Callable | None = None
    """``prepare(ctx, inst) -> state``, once before its first applicable fold."""
    labels: tuple[str, ...] = LABEL_KINDS
    """Label kinds it scores (pair tasks are binary)."""
    per_run: bool = False
    """One instance per pretrained run, labelled by ``label(run name)``."""
    label: Callable[[str], str] | str = ""
    """Row label (per-run methods: a function of the run's method name)."""
    needs: Callable[[Context], str | None] | None = None
    """The note when it cannot run at all in this experiment (then it has no instance)."""
    skip_note: str | None = None
    """Noted once when a fold of a level it does not score comes."""
    none_note: str | None = None
    """Noted when no fold of the experiment is of a level it scores."""
    source: str = "store"
    """``store`` (runs in ``run_experiment``) or ``file`` (external predictions)."""
    score: Callable | None = None
    """File methods: ``score(path, classes, macro_classes, positive) -> rows``."""

    def applies(self, td: TaskData) -> bool:
        kind = "binary" if td.task.binary else "multiclass"
        return td.task.level in self.levels and kind in self.labels

    def instances(self, ctx: Context) -> tuple[list[Instance], str | None]:
        """The instances of this experiment, and the note saying why there are none."""
        why = self.needs(ctx) if self.needs else None
        if why is not None:
            return [], why
        if self.per_run:
            return [Instance(self, self.label(n), r, members=list(m), pretrain_seeds=ps, run_name=n)
                    for r, m, ps, n in zip(ctx.runs, ctx.members, ctx.pretrain_seeds, ctx.names, strict=True)], None
        return [Instance(self, self.label)], None


def _encode(ctx: Context, loaded, name: str):
    from stars.encode import encode_store

    ctx.bar.note(f"encode {name}")
    return encode_store(loaded, ctx.exp.data, batch_size=ctx.exp.batch_size,
                        with_pairs=ctx.has_pair and "pre-mp" in ctx.pair_run_readouts)


def _member_probes(ctx: Context, inst: Instance, lats: list, td: TaskData, suffix: str, key, readout):
    """Probe ``readout(latents)`` of every member run; one row set ``inst.label + suffix``."""
    outs = [ctx.probe(ctx.memo(td, (inst.label, k, key), readout, lat), td) for k, lat in enumerate(lats)]
    label = inst.label + suffix
    if inst.method.name == "random-encoder":
        ctx.res.random_of[label] = inst.run_name + suffix
    if inst.pretrain_seeds is None:
        ctx.res.add_probe(label, td, outs[0], ctx.seeds)
        return
    preds = np.concatenate([o[0] for o in outs], axis=0)  # [K S, F, n]: pretraining seed-major
    scores = None if outs[0][1] is None else np.concatenate([o[1] for o in outs], axis=0)
    ctx.res.add(label, td, preds, ctx.seeds * len(lats), scores,
                pretrain_seeds=[p for p in inst.pretrain_seeds for _ in ctx.seeds])


def _latent_rows(ctx: Context, inst: Instance, enc: Encoded, td: TaskData, ablations=()):
    """The frozen latents of a run's members (or random encoders): pair readouts, or Eq. 7, the
    edge-aware readout (node tasks) and the ablations."""
    it, lats = td.items, enc.lats
    if td.task.level == "pair":
        from evaluation.pairs import pair_readout

        for ro in ctx.pair_run_readouts:
            _member_probes(ctx, inst, lats, td, f" {PAIR_LABELS[ro]}", ro,
                           lambda lat, ro=ro: pair_readout(ro, lat, it.window, it.node, it.node2))
        if ablations:
            ctx.note_once("Ablations (" + ", ".join(f"{a} only" for a in ablations) + "): " + PAIR_SKIP)
        return
    _member_probes(ctx, inst, lats, td, "", "full",
                   lambda lat: features(lat.mu, lat.window, lat.node, lat.tau, ctx.robot, td))
    if enc.edges is not None and td.task.level == "node":
        ctx.res.beyond_paper[inst.label + EDGE_SUFFIX] = EDGE_READS
        _member_probes(ctx, inst, list(zip(lats, enc.edges, strict=True)), td, EDGE_SUFFIX, "edge",
                       lambda le: edge_node_readout(le[0].mu, le[0].window, le[0].node, le[0].tau, ctx.robot,
                                                    it.window, it.node, le[1]))
    if ctx.want_plots and td.task.level == "node" and td.task.name not in inst.plotted:
        inst.plotted.add(td.task.name)
        ctx.plots.append((inst.label, td, lats[0]))
    for ab in ablations:
        _member_probes(ctx, inst, lats, td, f" ({ab} only)", ab,
                       lambda lat, ab=ab: features(lat.mu, lat.window, lat.node, lat.tau, ctx.robot, td, mode=ab))


def _raw_probe(ctx: Context, label: str, key: str, rows, td: TaskData, mode="full"):
    x = ctx.memo(td, (key,), features, rows.feats, rows.window, rows.node, rows.tau, ctx.robot, td, mode=mode)
    ctx.res.add_probe(label, td, ctx.probe(x, td), ctx.seeds)


def _weighted_random(ctx, inst, state, td):
    F = td.num_fractions
    p = weighted_random(td.y_train, td.levels, F, len(td.test), len(td.task.classes), ctx.seeds)
    sc = prior_scores(td.y_train, td.levels, F, len(td.test)) if td.task.binary else None
    ctx.res.add(inst.label, td, p, ctx.seeds, sc)


def _mlp(ctx, inst, rw, td):
    k = ctx.k_costly
    x = ctx.memo(td, ("mlp",), features, rw.feats, rw.window, rw.node, rw.tau, ctx.robot, td)
    p = mlp_sweep(x[td.train], td.y_train, td.levels[:k], td.num_fractions, x[td.val], td.y_val,
                  x[td.test], len(td.task.classes), td.task.binary, ctx.seeds[:k], ctx.mcfg)
    ctx.res.add(inst.label, td, p, ctx.seeds[:k])


def _random_forest(ctx, inst, rw, td):
    k = ctx.k_costly
    x = ctx.memo(td, ("rf",), features, rw.feats, rw.window, rw.node, rw.tau, ctx.robot, td)
    p = random_forest_sweep(x[td.train], td.y_train, td.levels[:k], td.num_fractions, x[td.test],
                            ctx.seeds[:k])
    ctx.res.add(inst.label, td, p, ctx.seeds[:k])


def _pair_raw(ctx, inst, state, td):
    from evaluation.pairs import raw_pooled

    it = td.items
    x = ctx.memo(td, ("raw-pair",), raw_pooled, ctx.store, it.window, it.node, it.node2)
    ctx.res.add_probe(inst.label, td, ctx.probe(x, td), ctx.seeds)


def _attribute_rows(ctx, inst):
    from evaluation.raw import attribute_rows

    return attribute_rows(ctx.store, ctx.store.info)


def _no_robot_attributes(ctx) -> str | None:
    info = ctx.store.info
    if not info.node_attr_dim or not info.has_attributes.get("robot", False):
        return f"Raw robot-node attributes: skipped (dataset {info.name!r} has no robot attributes)."
    return None


def _autoencoder_state(ctx, inst):
    rw = ctx.raw_rows()
    return rw, autoencoder_codes(ctx, rw)


def _autoencoder(ctx, inst, state, td):
    rw, codes = state
    x = ctx.memo(td, ("ae",), features, codes, rw.window, rw.node, rw.tau, ctx.robot, td)
    ctx.res.add_probe(inst.label, td, ctx.probe(x, td), ctx.seeds)


def _member_name(inst: Instance, k: int) -> str:
    return inst.label if inst.pretrain_seeds is None else f"{inst.label} (pretraining seed {inst.pretrain_seeds[k]})"


def _encoded(ctx, inst, models: list) -> Encoded:
    """Latents of each member model and, where the edge-aware rows are asked for and a node task
    comes, its robot-pair edge states (one more pass over the store)."""
    lats = [_encode(ctx, m, _member_name(inst, k)) for k, m in enumerate(models)]
    if not (ctx.exp.edge_readout and any(td.task.level == "node" for td in ctx.tds)):
        return Encoded(lats)
    edges = []
    for k, m in enumerate(models):
        ctx.bar.note(f"edge states {_member_name(inst, k)}")
        edges.append(encode_edge_states(m, ctx.exp.data, batch_size=ctx.exp.batch_size))
    return Encoded(lats, edges)


def _run_latents(ctx, inst):
    return _encoded(ctx, inst, [m.loaded for m in inst.members])


def _random_encoder_latents(ctx, inst):
    # one run: seeded by the first label seed (as before seed folders); a seed folder: one random
    # initialisation per pretraining seed, seeded by it
    seeds = [ctx.seeds[0]] if inst.pretrain_seeds is None else inst.pretrain_seeds
    return _encoded(ctx, inst, [random_encoder(m, s) for m, s in zip(inst.members, seeds, strict=True)])


def _supervised(ctx, inst, state, td):
    from evaluation.supervised import supervised_sweep

    seeds = ctx.seeds[:ctx.k_costly]
    p, label, note = supervised_sweep(ctx.exp, [r.loaded for r in ctx.runs], [r.dir for r in ctx.runs], td,
                                      seeds, list(ctx.exp.fractions))
    if p is not None:
        ctx.res.add(label, td, p, seeds)
    if note:
        ctx.note_once(note)


def _score_file(path, classes=None, macro_classes=None, positive=None):
    from evaluation.predictions import score_predictions

    return score_predictions(path, classes, macro_classes, positive)


def _random_encoder_label(name: str) -> str:
    # "STARS-Ho (ho-real)" -> "Random encoder (Ho, ho-real)"
    return "Random encoder (" + name[len("STARS-"):].replace(" (", ", ").rstrip(")") + ")"


REGISTRY: dict[str, Method] = {m.name: m for m in (
    Method("run", "STARS: the run's frozen mu, Eq. 7 readouts (pair readouts for pair tasks), linear probes",
           LEVELS, per_run=True, label=lambda name: name,
           prepare=_run_latents,
           apply=lambda ctx, inst, enc, td: _latent_rows(ctx, inst, enc, td, ctx.exp.ablations)),
    Method("pair-raw", "the 8 edge features of (i, j) and (j, i), each averaged over its valid steps",
           ("pair",), label=PAIR_LABELS["raw"], apply=_pair_raw),
    Method("weighted-random", "each prediction drawn from the subset's training-label distribution",
           LEVELS, label="Weighted random", apply=_weighted_random),
    Method("mlp", "an MLP on the raw per-node vectors", ("node", "graph"), label="MLP (raw)",
           prepare=lambda ctx, inst: ctx.raw_rows(), apply=_mlp, skip_note=f"MLP (raw): {PAIR_SKIP}"),
    Method("autoencoder", "linear probe on the codes of an MLP autoencoder of the raw vectors (no graph)",
           ("node", "graph"), label="Autoencoder (no graph)", prepare=_autoencoder_state,
           apply=_autoencoder, skip_note=f"Autoencoder (no graph): {PAIR_SKIP}"),
    Method("random-forest", "scikit-learn's random forest on the graph-level raw vectors", ("graph",),
           label="Random forest (raw)", prepare=lambda ctx, inst: ctx.raw_rows(), apply=_random_forest,
           none_note="Random forest: graph-level tasks only (as in the paper); none requested."),
    Method("random-encoder", "each run's architecture with fresh seeded weights, probed like STARS",
           LEVELS, per_run=True, label=_random_encoder_label, prepare=_random_encoder_latents,
           apply=_latent_rows,
           needs=lambda ctx: None if ctx.runs else
           "Random encoder: skipped (needs a run to copy the architecture from)."),
    Method("supervised", "the run's architecture trained end to end on the subset's labels",
           ("node", "graph"), label="Supervised", apply=_supervised, skip_note=f"Supervised: {PAIR_SKIP}"),
    Method("raw-attributes", "linear probe on the robot's raw node attributes", ("graph",),
           label="Raw robot attributes", prepare=_attribute_rows, needs=_no_robot_attributes,
           apply=lambda ctx, inst, ar, td: _raw_probe(ctx, inst.label, "attrs", ar, td, mode="robot")),
    Method("raw-linear", "the linear probe on the raw per-node vectors", ("node", "graph"),
           label="Linear (raw)", prepare=lambda ctx, inst: ctx.raw_rows(),
           apply=lambda ctx, inst, rw, td: _raw_probe(ctx, inst.label, "raw-linear", rw, td),
           skip_note=f"Linear (raw): {PAIR_SKIP}"),
    Method("predictions", "per-item predictions made elsewhere, scored with the same metrics", LEVELS,
           apply=None, label="predictions", source="file", score=_score_file),
)}

BASELINES = tuple(n for n in REGISTRY if n not in ("run", "pair-raw", "predictions"))
"""Baseline names an experiment may list."""


def plan(ctx: Context) -> list[tuple[str | None, list[Instance]]]:
    """``(note, instances)`` per method of the experiment, in order: the runs, the raw pooled
    edge features (pair tasks), then the baselines as the experiment lists them."""
    names = ["run"] + (["pair-raw"] if ctx.has_pair and "raw" in ctx.exp.pair_readouts else [])
    out = []
    for name in names + list(ctx.exp.baselines):
        instances, why = REGISTRY[name].instances(ctx)
        out.append((why, instances))
    return out


def num_steps(planned, tds) -> int:
    """Progress steps: one per (instance, fold), and one for the end."""
    return sum(len(instances) for _, instances in planned) * len(tds) + 1


def run_method(ctx: Context, inst: Instance):
    """Every fold through one instance (see the module docstring)."""
    m = inst.method
    todo = [m.applies(td) for td in ctx.tds]
    state = m.prepare(ctx, inst) if m.prepare is not None and any(todo) else None
    for td, ok in zip(ctx.tds, todo, strict=True):
        if ok:
            m.apply(ctx, inst, state, td)
        elif m.skip_note:
            ctx.note_once(m.skip_note)
        ctx.bar.step(f"{inst.label} {td.task.name}")
    if m.none_note and not any(todo):
        ctx.res.notes.append(m.none_note)


def latent_projections(ctx: Context):
    """PCA/t-SNE plots and separation figures of the queued node latents (``ctx.plots``)."""
    from evaluation.latent import plot_projections, separation

    out_dir, seeds = Path(ctx.out_dir), ctx.seeds
    ctx.bar.note("latent projections")
    (out_dir / "latents").mkdir(parents=True, exist_ok=True)
    for name, td, lat in ctx.plots:
        x = node_readout(lat.mu, lat.window, lat.node, lat.tau, ctx.robot, td.items.window,
                         td.items.node, mode="bystander")
        st = separation(x, td.items.y, td.train, td.test, seed=seeds[0])
        slug = "".join(ch if ch.isalnum() else "_" for ch in f"{name}_{td.task.name}").strip("_")
        png = out_dir / "latents" / f"{slug}.png"
        plot_projections(x, td.items.y, td.task.classes, f"{name}: node latents z_i by {td.task.name}",
                         png, st, seed=seeds[0])
        ctx.res.latent_stats.append(dict(method=name, task=td.task.name, png=str(png.relative_to(out_dir)), **st))


# --------------------------------------------------------------------------- method internals

def random_encoder(run: ProbedRun, seed: int):
    """The run's architecture with fresh (seeded) weights and the run's scaler: no pretraining."""
    from stars.train import build_model

    rnd = build_model(run.config, list(run.loaded.specs),
                      seed=int(np.random.SeedSequence([seed, 0xE4C]).generate_state(1)[0]) % (2**31))
    # The untrained encoder shares only the input standardisation of the trained one: without
    # it the raw 592-d attributes would swamp the random projection.
    rnd.load_state_dict({k: v for k, v in run.model.state_dict().items() if k.startswith("attr_")}, strict=False)
    rnd.eval()
    return run.with_model(rnd)


def autoencoder_codes(ctx: Context, rw) -> np.ndarray:
    """Pretrain the no-graph autoencoder on the pool's training windows; codes of every row of ``rw``."""
    from evaluation.raw import raw_rows
    from stars.store import Store

    exp, store = ctx.exp, ctx.store
    pool = list(exp.autoencoder_pool)
    if not pool and ctx.runs:
        pool = list(ctx.runs[0].data)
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
    if "d_latent" not in cfg_d and ctx.runs:
        cfg_d["d_latent"] = int(ctx.runs[0].config.d_latent)
    cfg = AEConfig(**cfg_d)
    ctx.bar.note("autoencoder pretraining")
    ae, _ = train_autoencoder(np.concatenate(xs_tr), np.concatenate(xs_va), cfg, seed=ctx.seeds[0])
    return ae.encode(rw.feats)
