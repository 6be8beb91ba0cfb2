"""The context certificate: how much each node task of a store needs context (issue 12, item 6).

For every node task (a node label of the store; items are the labelled pedestrians) two linear
probes are fitted on the store's train split and scored by macro F1 on its test split:

- **local**: the pedestrian's own track and its two edges with the robot, the layout of the raw
  baselines (:mod:`evaluation.raw`): ``[ego_i || e_{r,i} || e_{i,r}]`` (``24 T`` values, plus
  the node attributes where a non-robot type has them);
- **whole**: the local vector plus *context* pooled from every other agent ``j`` (neither ``i``
  nor the robot ``r``), per step ``t``, in a permutation-invariant way:

  ``ctx_i,t = [pool(e_{i,j,t}) || pool(e_{j,i,t}) || pool(e_{r,j,t}) || pool(e_{j,r,t})]``
  for two pools, the plain mean over the others valid with ``i`` at ``t`` and a *nearest* pool
  weighted by ``softmax_j(-d_{ij,t} / sigma)`` (``d`` the distance between ``i`` and ``j``), plus
  ``log(1 + n_t)`` of the number of such others: ``65`` channels per step.

The blocks are what a label decided by another agent needs: *who* that agent is relative to
``i`` (``e_{i,j}``, ``e_{j,i}``; the nearest pool singles out a companion, a leader, the one in
front) and *what it does toward the robot* (``e_{r,j}``, ``e_{j,r}``); the mean pool carries
what the crowd does. A decider that is not among the nearest is diluted and chains need two
hops, so the gap is a lower bound on how much the task needs context (docs/labels.md,
"Context certificate", has the full rationale and the measured tables).

Optionally (**context**, ``CertificateRow.context_f1``), where the store has binary pair labels
(e.g. ``same_group``, ``follows``; class 1 = related): the local vector plus, for each such
label, the per-step mean of ``e_{i,j}``, ``e_{r,j}``, ``e_{j,r}`` over the ``j`` the label pairs
with ``i`` (either direction) and ``log(1 + count)``: the agents the store says are related, the
ground-truth context. ``None`` when the store has no binary pair label.

Context blocks are averaged over blocks of ``block_steps`` steps (default 4: 0.8 s at 5 Hz),
so a window of ``T = 40`` gives ``960`` local and ``650`` context values.

Probe: per-feature standardisation (fitted on train) and scikit-learn's ``LogisticRegression``
(L2, lbfgs, ``class_weight="balanced"``). Its ``C`` (``c_grid``) is chosen by cross-validation
on the train split, folds by group (items of one window share their context, so they never
straddle folds, as the store's split keeps groups whole), macro F1 of the pooled out-of-fold
predictions; the probe scored on test is then fitted on the whole train split. The whole probe
is *nested*: the context block's weight (a separate L2 strength for it) is chosen the same way
from ``0`` and ``context_weights``, and a weight above 0 must beat the local probe's
cross-validated F1 by ``min_gain``: with a few hundred training items, ``650`` extra features
cost more than an uninformative context gives, and a whole probe below the local one would read
as "context hurts". So ``gap = 0`` exactly means the context earned no place. The val split is
not used. Every fit is deterministic (zero start, full-batch lbfgs, warm starts along the grid;
folds drawn from ``seed``). Macro F1 is over the classes present in the test split (binary tasks
too: both classes), with :func:`evaluation.metrics.macro_f1`; classes absent from test, or from
train (the probe cannot predict those), are named in ``notes``.

Features are built with array code only, windows of equal ``N`` batched together
(:func:`stars.graph.edge_features` with a leading batch axis); Python loops run over chunks of
windows (reading them), pair-label names, tasks and probe fits only.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from evaluation.metrics import macro_f1
from evaluation.raw import ego_motion
from evaluation.tasks import LabelTable, Task, task_items
from stars.errors import UserError
from stars.graph import EDGE_DIM, edge_features, resample_to_steps

CONTEXT_CHANNELS = 8 * EDGE_DIM + 1
"""Per step: 4 edge blocks x 2 pools x 8 channels, plus the log-count of the others."""


@dataclass
class CertificateConfig:
    """Settings of the certificate's features and probes."""

    sigma: float = 0.5
    """Length scale (m) of the nearest pool's ``softmax(-d / sigma)`` weights over the others."""
    c_grid: tuple[float, ...] = (0.01, 0.1, 1.0)
    """Inverse L2 strengths of the logistic regression, chosen per probe by cross-validation."""
    context_weights: tuple[float, ...] = (1.0,)
    """Weights of the standardised context block tried besides 0 (a separate L2 strength for it)."""
    folds: int = 3
    """Cross-validation folds (by group) on the train split that choose ``C`` and the weight."""
    min_gain: float = 0.01
    """Cross-validated macro F1 the context must add before the whole probe uses it."""
    block_steps: int = 4
    """Context channels are averaged over blocks of this many steps (fewer features per item)."""
    max_iter: int = 500
    """lbfgs iterations per fit."""
    chunk_elements: int = 1_000_000
    """Windows of one ``N`` are batched up to about this many ``N * N * T`` pair-steps."""


@dataclass
class CertificateRow:
    """The certificate of one node task."""

    task: str
    local_f1: float
    """Macro F1 on test of the local probe (``nan`` when it could not be fitted)."""
    whole_f1: float
    """Macro F1 on test of the whole-graph probe (local + pooled context)."""
    gap: float
    """``whole_f1 - local_f1``: how much the task needs context (a lower bound)."""
    n_train: int
    n_test: int
    notes: str = ""
    context_f1: float | None = None
    """Macro F1 with the ground-truth context of the store's pair labels; ``None`` without them."""
    classes: tuple[str, ...] = field(default=())
    """The task's classes."""
    context_weight: float = 0.0
    """Weight the whole probe gave its standardised context block (0: it kept the local probe)."""
    c_local: float = float("nan")
    """``C`` the cross-validation chose for the local probe."""
    c_whole: float = float("nan")
    """``C`` of the whole probe."""


# -- features -----------------------------------------------------------------------------------

def local_features(tracks: np.ndarray, valid: np.ndarray, robot: np.ndarray,
                   feats: np.ndarray | None = None) -> np.ndarray:
    """``[B, N, 24 T]`` local vectors ``[ego_i || e_{r,i} || e_{i,r}]`` of a batch of windows.

    ``tracks [B, N, T, 3]``, ``valid [B, N, T]``, ``robot [B]`` the robot's node index per
    window; ``feats`` the batch's edge features when already computed. For a pedestrian this is
    its row of :func:`evaluation.raw.window_vectors` (without node attributes); the robot's own
    row is not meaningful here.
    """
    b, n, t = valid.shape
    if feats is None:
        feats, _ = edge_features(tracks, valid)
    ego = ego_motion(tracks.reshape(b * n, t, 3), valid.reshape(b * n, t)).reshape(b, n, t, EDGE_DIM)
    bi = np.arange(b)
    from_r = feats[bi, robot]  # [B, N, T, 8]: i seen from the robot
    to_r = feats[bi, :, robot]  # [B, N, T, 8]: the robot seen from i
    return np.concatenate([ego.reshape(b, n, -1), from_r.reshape(b, n, -1), to_r.reshape(b, n, -1)], axis=2)


def _others_mask(mask: np.ndarray, robot: np.ndarray) -> np.ndarray:
    """``[B, N, N, T]``: ``j`` is another pedestrian valid with pedestrian ``i`` at ``t``."""
    b, n = mask.shape[:2]
    human = np.ones((b, n), bool)
    human[np.arange(b), robot] = False
    return mask & human[:, :, None, None] & human[:, None, :, None]


def context_features(tracks: np.ndarray, valid: np.ndarray, robot: np.ndarray, sigma: float = 0.5,
                     edges: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """``[B, N, 65 T]`` pooled context of every node of a batch of windows (module docstring).

    Per step the channels are ``[mean pool (32) || nearest pool (32) || log(1 + n)]``, each pool
    ``[e_{i,j} || e_{j,i} || e_{r,j} || e_{j,r}]``; zero where ``i`` has no other pedestrian.
    Invariant to any relabelling of the other pedestrians (up to float summation order).
    """
    b, n, t = valid.shape
    feats, mask = edge_features(tracks, valid) if edges is None else edges
    others = _others_mask(mask, robot)  # [B, N, N, T]
    of = others.astype(np.float32)
    count = of.sum(axis=2)  # [B, N, T]
    mean_w = of / np.maximum(count, 1)[:, :, None, :]
    d = np.hypot(feats[..., 0], feats[..., 1])  # [B, N, N, T]
    d_min = np.where(others, d, np.inf).min(axis=2, keepdims=True)
    near = np.exp(-(d - np.where(np.isfinite(d_min), d_min, 0.0)) / sigma) * of
    near /= np.maximum(near.sum(axis=2, keepdims=True), 1e-30)
    w = np.stack([mean_w, near])  # [2, B, N, N, T]
    bi = np.arange(b)
    e_ij = feats  # j seen from i
    e_ji = feats.transpose(0, 2, 1, 3, 4)  # i seen from j
    e_rj = feats[bi, robot]  # [B, N, T, 8]: j seen from the robot
    e_jr = feats[bi, :, robot]  # the robot seen from j
    pooled = [np.einsum("kbijt,bijtc->kbitc", w, e_ij, optimize=True),
              np.einsum("kbijt,bijtc->kbitc", w, e_ji, optimize=True),
              np.einsum("kbijt,bjtc->kbitc", w, e_rj, optimize=True),
              np.einsum("kbijt,bjtc->kbitc", w, e_jr, optimize=True)]
    pooled = np.concatenate(pooled, axis=-1)  # [2, B, N, T, 32]
    out = np.concatenate([pooled[0], pooled[1], np.log1p(count)[..., None]], axis=-1)
    return out.reshape(b, n, -1).astype(np.float32)


def pair_context_features(tracks: np.ndarray, valid: np.ndarray, robot: np.ndarray,
                          related: np.ndarray, edges: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """``[B, N, L * 25 T]`` ground-truth context: per pair label ``l``, per step, the mean of
    ``[e_{i,j} || e_{r,j} || e_{j,r}]`` over the ``j`` with ``related[l, b, i, j]`` (valid with ``i``
    at that step) and ``log(1 + count)``."""
    b, n, t = valid.shape
    feats, mask = edge_features(tracks, valid) if edges is None else edges
    bi = np.arange(b)
    e_rj, e_jr = feats[bi, robot], feats[bi, :, robot]
    parts = []
    for rel in related:  # one pass per pair label (a handful)
        w = (mask & rel[..., None]).astype(np.float32)  # [B, N, N, T]
        cnt = w.sum(axis=2)
        w /= np.maximum(cnt, 1)[:, :, None, :]
        parts += [np.einsum("bijt,bijtc->bitc", w, feats, optimize=True),
                  np.einsum("bijt,bjtc->bitc", w, e_rj, optimize=True),
                  np.einsum("bijt,bjtc->bitc", w, e_jr, optimize=True),
                  np.log1p(cnt)[..., None]]
    return np.concatenate(parts, axis=-1).reshape(b, n, -1).astype(np.float32)


def time_blocks(x: np.ndarray, num_steps: int, k: int) -> np.ndarray:
    """``[M, T * C] -> [M, ceil(T / k) * C]``: each channel averaged over blocks of ``k`` steps."""
    m = x.shape[0]
    z = x.reshape(m, num_steps, -1)
    starts = np.arange(0, num_steps, max(1, int(k)))
    lengths = np.diff(np.r_[starts, num_steps]).astype(np.float32)
    return (np.add.reduceat(z, starts, axis=1) / lengths[None, :, None]).reshape(m, -1)


# -- reading the store ---------------------------------------------------------------------------

def _binary_pair_labels(info) -> list[str]:
    return sorted(k for k, v in info.pair_label_vocabs.items() if len(v) == 2)


def _resolve_tasks(info, tasks, where: str) -> list[Task]:
    names = sorted(info.node_label_vocabs) if tasks is None else [str(t) for t in tasks]
    out = []
    for name in names:
        if name not in info.node_label_vocabs:
            raise UserError(f"{where}: {name!r} is not a node label of dataset {info.name!r}; "
                            f"its node labels are {sorted(info.node_label_vocabs)}")
        out.append(Task(name, "node", tuple(info.node_label_vocabs[name])))
    if not out:
        raise UserError(f"{where}: dataset {info.name!r} has no node labels")
    return out


@dataclass
class _Rows:
    """Feature rows of the agents that are items of some task."""

    local: np.ndarray
    whole_ctx: np.ndarray
    pair_ctx: np.ndarray | None
    row_of: np.ndarray
    """``[A]`` feature row of every agent row of the store (``-1`` for agents not built)."""


def _build_rows(store, windows: np.ndarray, needed: np.ndarray, config: CertificateConfig) -> _Rows:
    """Features of the ``needed [A]`` agent rows of ``windows``, windows of one ``N`` batched."""
    info = store.info
    pair_names = _binary_pair_labels(info)
    # Only pedestrians are items: the robot's attributes (where only it has some) stay out.
    ped_attrs = info.node_attr_dim > 0 and any(v for k, v in info.has_attributes.items() if k != "robot")
    t_common = info.window_steps or int(store.num_steps[windows[0]])
    num = np.asarray(store.num_agents, dtype=np.int64)
    off = np.concatenate([[0], np.cumsum(num)[:-1]])
    n_of = num[windows]
    local, ctx, pctx, keys = [], [], [], []
    for n in np.unique(n_of):
        same = windows[n_of == n]
        per_chunk = max(1, config.chunk_elements // int(n * n * t_common))
        for c0 in range(0, len(same), per_chunk):
            chunk = same[c0:c0 + per_chunk]
            scs = [store[int(w)] for w in chunk]
            tv = [(s.tracks, s.valid) if s.num_steps == t_common else resample_to_steps(s.tracks, s.valid, t_common)
                  for s in scs]
            tracks = np.stack([a for a, _ in tv]).astype(np.float32)
            valid = np.stack([m for _, m in tv])
            tau = np.stack([s.tau for s in scs])
            has_r = tau == info.robot_code
            if not has_r.any(axis=1).all():
                w = int(chunk[int(np.flatnonzero(~has_r.any(axis=1))[0])])
                raise UserError(f"{store.path}: window {w} has no robot node")
            robot = np.argmax(has_r, axis=1)
            agent = off[chunk][:, None] + np.arange(int(n))  # [B, N] agent rows
            kk, ii = np.nonzero(needed[agent])
            if not kk.size:
                continue
            edges = edge_features(tracks, valid)
            lf = local_features(tracks, valid, robot, feats=edges[0])
            if ped_attrs:
                attrs = np.stack([s.node_attrs for s in scs]).astype(np.float32)
                lf = np.concatenate([lf, attrs], axis=2)
            local.append(lf[kk, ii])
            cf = context_features(tracks, valid, robot, config.sigma, edges=edges)[kk, ii]
            ctx.append(time_blocks(cf, t_common, config.block_steps))
            if pair_names:
                related = np.zeros((len(pair_names),) + edges[1].shape[:3], bool)
                for li, name in enumerate(pair_names):
                    for k, s in enumerate(scs):
                        if name in s.pair_labels:
                            p = np.asarray(s.pair_labels[name]) == 1
                            related[li, k] = p | p.T
                    related[li] &= ~np.eye(int(n), dtype=bool)
                pf = pair_context_features(tracks, valid, robot, related, edges=edges)[kk, ii]
                pctx.append(time_blocks(pf, t_common, config.block_steps))
            keys.append(agent[kk, ii])
    keys = np.concatenate(keys)
    row_of = np.full(len(needed), -1, np.int64)
    row_of[keys] = np.arange(len(keys))
    return _Rows(np.concatenate(local), np.concatenate(ctx),
                 np.concatenate(pctx) if pair_names else None, row_of)


# -- probes -------------------------------------------------------------------------------------

def _standardise(x_tr: np.ndarray, x_te: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-feature standardisation fitted on train (constant features left at zero)."""
    m = x_tr.mean(axis=0)
    sd = x_tr.std(axis=0)
    sd[sd == 0] = 1.0
    return (x_tr - m) / sd, (x_te - m) / sd


def _folds(groups: np.ndarray, k: int, seed: int) -> np.ndarray | None:
    """``[n]`` fold of every training item, whole groups (windows or scenes) per fold, seeded.

    Items of one window share their context (each is the other's neighbour), so folds split by
    group, as the store's split does; ``None`` when there are fewer than two groups.
    """
    names, inv = np.unique(np.asarray(groups).astype(str), return_inverse=True)
    k = min(int(k), len(names))
    if k < 2:
        return None
    rank = np.random.default_rng(seed).permutation(len(names))
    return (rank % k)[inv]


def _classifier(config: CertificateConfig, seed: int):
    from sklearn.linear_model import LogisticRegression

    return LogisticRegression(class_weight="balanced", max_iter=config.max_iter, warm_start=True,
                              random_state=seed)


def _fit(clf, x, y, c):
    import warnings

    from sklearn.exceptions import ConvergenceWarning

    clf.set_params(C=c)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        clf.fit(x, y)
    return clf


def _cv_scores(x: np.ndarray, y: np.ndarray, fold: np.ndarray | None, num_classes: int,
               config: CertificateConfig, seed: int) -> np.ndarray:
    """``[len(c_grid)]`` macro F1 of the pooled out-of-fold predictions at each ``C`` (ascending)."""
    grid = sorted(config.c_grid)
    if fold is None:
        return np.r_[1.0, np.zeros(len(grid) - 1)]  # too few items to choose: the first C
    pred = np.empty((len(grid), len(y)), np.int64)
    for f in range(int(fold.max()) + 1):
        tr, va = fold != f, fold == f
        if np.unique(y[tr]).size < 2:
            return np.r_[1.0, np.zeros(len(grid) - 1)]
        clf = _classifier(config, seed)
        for k, c in enumerate(grid):  # warm start along the path
            pred[k, va] = _fit(clf, x[tr], y[tr], c).predict(x[va])
    return macro_f1(y, pred, num_classes, np.unique(y))


def _test_f1(x_tr, y_tr, x_te, y_te, c, num_classes, config, seed) -> float:
    clf = _fit(_classifier(config, seed), x_tr, y_tr, c)
    return float(macro_f1(y_te, clf.predict(x_te), num_classes, np.unique(y_te)))


@dataclass
class _Choice:
    f1: float
    c: float
    weight: float
    """Weight of the context block (0: the context was weighed down to nothing)."""


def _nested_probe(local, extra, y_tr, y_te, num_classes, fold, config, seed, base=None):
    """Local probe (``extra`` None) or local + weighted ``extra`` block, ``C`` and weight by CV.

    ``local``/``extra``: ``(train, test)`` standardised blocks. ``base``: the local probe's
    ``(cv scores, choice)``; with it, weight 0 (the local probe itself) is a candidate, so a
    context that does not help in cross-validation leaves the local probe's score unchanged.
    """
    grid = sorted(config.c_grid)
    if extra is None:
        cv = _cv_scores(local[0], y_tr, fold, num_classes, config, seed)
        k = int(np.argmax(cv))
        return cv, _Choice(_test_f1(local[0], y_tr, local[1], y_te, grid[k], num_classes, config, seed), grid[k], 0.0)
    base_cv, base_choice = base
    best, best_score = base_choice, float(np.max(base_cv))
    for w in config.context_weights:
        x_tr = np.concatenate([local[0], w * extra[0]], axis=1)
        cv = _cv_scores(x_tr, y_tr, fold, num_classes, config, seed)
        k = int(np.argmax(cv))
        if cv[k] > best_score + config.min_gain:
            x_te = np.concatenate([local[1], w * extra[1]], axis=1)
            best_score = float(cv[k])
            best = _Choice(_test_f1(x_tr, y_tr, x_te, y_te, grid[k], num_classes, config, seed), grid[k], w)
    return best


def certificate(store, tasks=None, max_windows: int | None = None, seed: int = 0,
                config: CertificateConfig | None = None) -> list[CertificateRow]:
    """The context certificate of every node task of ``store`` (a path or a :class:`stars.store.Store`).

    ``tasks``: node label names (default: all); ``max_windows``: use at most this many windows
    with labelled pedestrians, a seeded draw (``seed``) among them; ``seed`` also seeds the probes.
    """
    from stars.store import Store

    config = config or CertificateConfig()
    own = not hasattr(store, "info")
    if own:
        if not os.path.exists(store):
            raise UserError(f"{store}: no such store")
        store = Store(store)
    try:
        where = str(store.path)
        task_list = _resolve_tasks(store.info, tasks, where)
        table = LabelTable.from_store(store, pair_names=())
        items = {}
        for t in task_list:
            try:
                items[t.name] = task_items(table, t, where, check_splits=False)
            except UserError:  # the one refusal of a node task without splits: no labelled item
                items[t.name] = None
        found = [it.window for it in items.values() if it is not None]
        windows = np.unique(np.concatenate(found)) if found else np.zeros(0, np.int64)
        if max_windows is not None and int(max_windows) < 1:
            raise UserError(f"{where}: max_windows must be >= 1, got {max_windows}")
        if max_windows is not None and len(windows) > max_windows:
            rng = np.random.default_rng(seed)
            windows = np.sort(rng.choice(windows, size=int(max_windows), replace=False))
        keep_w = np.zeros(len(store), bool)
        keep_w[windows] = True
        num = np.asarray(store.num_agents, dtype=np.int64)
        off = np.concatenate([[0], np.cumsum(num)[:-1]])
        needed = np.zeros(int(num.sum()), bool)
        for it in items.values():
            if it is not None:
                needed[(off[it.window] + it.node)[keep_w[it.window]]] = True
        rows = _build_rows(store, windows, needed, config) if len(windows) else None
        nan = float("nan")
        return [_task_row(t, items[t.name], keep_w, off, rows, config, seed) if items[t.name] is not None
                else CertificateRow(t.name, nan, nan, nan, 0, 0, "no labelled pedestrian", classes=t.classes)
                for t in task_list]
    finally:
        if own:
            store.close()


def _task_row(task: Task, it, keep_w: np.ndarray, off: np.ndarray, rows: _Rows, config: CertificateConfig,
              seed: int) -> CertificateRow:
    k = keep_w[it.window]
    y, split = it.y[k], it.split[k]
    groups = it.window[k] if it.group is None else it.group[k]
    r = rows.row_of[off[it.window[k]] + it.node[k]]
    tr, te = np.flatnonzero(split == "train"), np.flatnonzero(split == "test")
    notes = []
    nan = float("nan")
    row = CertificateRow(task.name, nan, nan, nan, len(tr), len(te), classes=task.classes)
    c = len(task.classes)
    in_tr, in_te = set(np.unique(y[tr]).tolist()), set(np.unique(y[te]).tolist())
    absent_te = [task.classes[q] for q in range(c) if q not in in_te]
    absent_tr = [task.classes[q] for q in range(c) if q not in in_tr]
    if absent_te:
        notes.append("absent from test: " + ", ".join(absent_te))
    if absent_tr and len(in_tr) > 0:
        notes.append("absent from train: " + ", ".join(absent_tr))
    if len(in_tr) < 2 or not len(te):
        notes.append("fewer than 2 classes in train or no test item: not fitted")
        row.notes = "; ".join(notes)
        return row
    y_tr, y_te = y[tr], y[te]
    fold = _folds(groups[tr], config.folds, seed)
    local = _standardise(rows.local[r[tr]], rows.local[r[te]])
    base = _nested_probe(local, None, y_tr, y_te, c, fold, config, seed)
    whole = _nested_probe(local, _standardise(rows.whole_ctx[r[tr]], rows.whole_ctx[r[te]]), y_tr, y_te, c,
                          fold, config, seed, base=base)
    row.local_f1, row.whole_f1 = base[1].f1, whole.f1
    row.gap = row.whole_f1 - row.local_f1
    row.c_local, row.c_whole, row.context_weight = base[1].c, whole.c, whole.weight
    if whole.weight == 0:
        notes.append("context did not help in cross-validation: whole = local")
    if rows.pair_ctx is not None:
        gt = _nested_probe(local, _standardise(rows.pair_ctx[r[tr]], rows.pair_ctx[r[te]]), y_tr, y_te, c,
                           fold, config, seed, base=base)
        row.context_f1 = gt.f1
    if fold is None:
        notes.append("fewer than two training groups to cross-validate: first C")
    row.notes = "; ".join(notes)
    return row


def format_table(rows: list[CertificateRow]) -> str:
    """The certificate as a Markdown table (``-`` where a value is missing)."""
    with_ctx = any(r.context_f1 is not None for r in rows)

    def f(v):
        return "-" if v is None or not np.isfinite(v) else f"{v:.3f}"

    def g(v):
        return "-" if v is None or not np.isfinite(v) else f"{v:+.3f}"

    head = ["task", "local F1", "whole F1", "gap"] + (["context F1"] if with_ctx else []) + ["train", "test", "notes"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r.task, f(r.local_f1), f(r.whole_f1), g(r.gap)]
        if with_ctx:
            cells.append(f(r.context_f1))
        cells += [str(r.n_train), str(r.n_test), r.notes.replace("|", "/")]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
