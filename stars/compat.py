"""Can a pretrained run read a store? The one rule of ``stars encode``, ``stars view --run`` and
``stars evaluate``.

A dataset name says little: a store can be renamed, or imported again with other options. The
rule compares what the model was built on (``run.json``: each training dataset's
:class:`~stars.record.DatasetInfo` and :class:`~stars.model.DatasetSpec`) with the store's
``DatasetInfo``, field by field:

- **agent types** (``tau`` codes index this vocabulary), **node-attribute dimension** ``d_v`` and
  the per-type **has-attributes flags** (which input projection and decoder a node uses);
- **rate and steps**. STARS-He encodes each dataset at its native rate and length: the store's
  rate and nominal window length must be the run's, and no window may be longer than the run's
  encoder for that dataset. STARS-Ho resamples every window to ``config.num_steps`` steps over
  its own span, so what the model sees is the time step ``window duration / num_steps``: the
  rule compares the window duration ``window_steps / rate`` (equal within 1%), not the raw rate
  and step count.

A store **of a dataset the run was trained on** (same name) must match that dataset on every
field. Otherwise the store is another dataset:

- STARS-He keeps per-dataset encoders and input projections and cannot read it: refused always;
- STARS-Ho shares every component and may read it with ``allow_transfer`` (``--allow-transfer``,
  the same flag for the three verbs), as long as the attributes fit its input (``d_v`` at most
  the run's); what differs is returned as notes for the verb to print or report. Without the
  flag it is refused, naming the flag.

A refusal is one :class:`~stars.errors.UserError` naming the store, the run, each mismatching
field and both values.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from stars.errors import UserError

DURATION_RTOL = 0.01
"""Relative tolerance on window durations (STARS-Ho's resampled time step)."""


@dataclass
class _Trained:
    """One training dataset of a run, as the rule sees it."""

    name: str
    agent_types: tuple
    node_attr_dim: int
    has_attributes: dict
    num_steps: int
    """He: the dataset's encoder length; Ho: ``config.num_steps``."""
    rate: float | None = None
    """``DatasetInfo.rate`` (0: varies per window); ``None`` when the run's infos are unknown."""
    window_steps: int | None = None
    """``DatasetInfo.window_steps`` (0: varies); ``None`` when unknown."""


@dataclass
class _StoreView:
    info: object
    where: str
    max_steps: int | None = None
    """The longest window of the store (``None`` when only a ``DatasetInfo`` was given)."""
    duration: float | None = None
    """Nominal window duration in seconds (``window_steps / rate``), else the median over windows."""


def _run_view(run):
    """``(variant, ho num_steps, [_Trained], where)`` of a :class:`stars.train.Run`, a run folder or a
    ``(model, config, scaler, infos)`` tuple (e.g. a random encoder of a run's architecture)."""
    if isinstance(run, (str, os.PathLike)):
        from stars.train import load_run

        run = load_run(run)
    if hasattr(run, "config"):
        model, cfg, infos, specs, where = run.model, run.config, run.infos, run.specs, str(run.path)
    else:
        model, cfg, infos = run[0], run[1], (run[3] if len(run) > 3 else None)
        specs, where = list(model.datasets.values()), "the run"
    by_name = {i.name: i for i in (infos or [])}
    out = []
    for s in specs:
        i = by_name.get(s.name)
        out.append(_Trained(s.name, tuple(s.agent_types), int(s.node_attr_dim), dict(s.has_attributes),
                            int(s.num_steps), float(i.rate) if i else None, int(i.window_steps) if i else None))
    return cfg.variant, int(cfg.num_steps), out, where


def _duration(rate, steps) -> float | None:
    return steps / rate if rate and steps and rate > 0 and steps > 0 else None


def _store_view(store) -> _StoreView:
    """A :class:`stars.store.Store`, a store path or a bare :class:`~stars.record.DatasetInfo`."""
    if isinstance(store, (str, os.PathLike)):
        from stars.store import Store

        with Store(store) as s:
            return _store_view(s)
    if hasattr(store, "info"):
        info = store.info
        steps = np.asarray(store.num_steps)
        rates = np.asarray(getattr(store, "rates", np.zeros(len(steps))), dtype=np.float64)
        dur = _duration(info.rate, info.window_steps)
        if dur is None and len(steps) and (rates > 0).all():
            dur = float(np.median(steps / rates))
        return _StoreView(info, str(store.path), int(steps.max()) if len(steps) else 0, dur)
    return _StoreView(store, "the store", None, _duration(store.rate, store.window_steps))


def _fmt(x) -> str:
    if isinstance(x, float):
        return f"{x:g}"
    if isinstance(x, tuple):
        return repr(list(x))
    return repr(x)


def _close(a: float, b: float, rtol: float) -> bool:
    return math.isclose(a, b, rel_tol=rtol, abs_tol=1e-9)


def differences(trained: _Trained, st: _StoreView, variant: str, ho_steps: int) -> list[tuple[str, object, object]]:
    """``(field, run value, store value)`` of every field where the store is not the run's dataset."""
    info = st.info
    out = []
    if tuple(info.agent_types) != trained.agent_types:
        out.append(("agent_types", trained.agent_types, tuple(info.agent_types)))
    if int(info.node_attr_dim) != trained.node_attr_dim:
        out.append(("node_attr_dim", trained.node_attr_dim, int(info.node_attr_dim)))
    run_flags = {t: bool(trained.has_attributes.get(t, False)) for t in trained.agent_types}
    store_flags = {t: bool(v) for t, v in info.has_attributes.items()}
    if run_flags != store_flags:
        out.append(("has_attributes", run_flags, store_flags))
    if variant == "he":
        if trained.rate is not None and not _close(trained.rate, float(info.rate), 1e-6):
            out.append(("rate", float(trained.rate), float(info.rate)))
        if trained.window_steps is not None and trained.window_steps != int(info.window_steps):
            out.append(("window_steps", trained.window_steps, int(info.window_steps)))
        if st.max_steps is not None and st.max_steps > trained.num_steps:
            out.append(("steps (longest window)", trained.num_steps, st.max_steps))
    else:
        run_dur = _duration(trained.rate, trained.window_steps)
        if run_dur is not None and st.duration is not None and not _close(run_dur, st.duration, DURATION_RTOL):
            out.append((f"window duration in s (window_steps / rate, resampled to {ho_steps} steps)",
                        run_dur, st.duration))
    return out


def _listing(diffs) -> str:
    return "; ".join(f"{f}: run {_fmt(a)}, store {_fmt(b)}" for f, a, b in diffs)


def check_compatible(run, store, allow_transfer: bool = False) -> list[str]:
    """Check that ``run`` may encode ``store``; return notes on what differs (empty when nothing).

    ``run``: a :class:`stars.train.Run`, a run folder, or a ``(model, config, scaler, infos)``
    tuple. ``store``: a :class:`stars.store.Store`, a store path, or a ``DatasetInfo``.
    ``allow_transfer``: let a STARS-Ho run read a store of another dataset (a store named like
    one of its datasets but differing from it counts as another dataset).
    Raises :class:`UserError` naming every mismatching field and both values.
    """
    variant, ho_steps, trained, run_where = _run_view(run)
    st = _store_view(store)
    name = st.info.name
    names = [t.name for t in trained]
    same = next((t for t in trained if t.name == name), None)
    hint = "; pass --allow-transfer to apply this STARS-Ho run to it as another dataset"
    notes: list[str] = []
    if same is not None:
        diffs = differences(same, st, variant, ho_steps)
        if not diffs:
            if variant == "ho" and same.rate is not None and \
                    (same.rate, same.window_steps) != (st.info.rate, st.info.window_steps):
                notes.append(f"{st.where}: windows of {st.info.window_steps} steps at {st.info.rate:g} Hz, the run's "
                             f"{name!r} had {same.window_steps} at {same.rate:g} Hz; STARS-Ho resamples both to "
                             f"{ho_steps} steps over the same duration")
            return notes
        head = (f"{st.where}: dataset {name!r} is not the {name!r} the run {run_where} was trained on "
                f"({_listing(diffs)})")
        if variant == "he":
            raise UserError(head + "; a STARS-He run encodes only its training datasets, as they were")
        if not allow_transfer:
            raise UserError(head + hint)
        notes.append(f"Transfer: {head[len(st.where) + 2:]}; read as another dataset (allow transfer)")
    else:
        head = f"{st.where}: dataset {name!r} is not one the run {run_where} was trained on ({', '.join(names)})"
        if variant == "he":
            raise UserError(head + "; a STARS-He run has per-dataset encoders and reads only those datasets")
        if not allow_transfer:
            raise UserError(head + hint)
        notes.append(f"Transfer: the STARS-Ho run {run_where} was pretrained on {names} and reads dataset "
                     f"{name!r} (allow transfer)")
    # STARS-Ho across datasets: only the attribute width is a hard limit (inputs are zero-padded)
    width = max(t.node_attr_dim for t in trained)
    if st.info.node_attr_dim > width:
        raise UserError(f"{st.where}: dataset {name!r} has node_attr_dim {st.info.node_attr_dim}; the STARS-Ho run "
                        f"{run_where} takes at most {width} (node_attr_dim: run {width}, store "
                        f"{st.info.node_attr_dim}), even with --allow-transfer")
    run_attrs = any(any(t.has_attributes.values()) for t in trained)
    store_attrs = any(st.info.has_attributes.values())
    if run_attrs and not store_attrs:
        notes.append(f"Transfer: {name!r} has no node attributes; the run's input projection sees zeros "
                     f"(it was trained with attributes of width {width})")
    elif store_attrs:
        notes.append(f"Transfer: the {st.info.node_attr_dim} node attributes of {name!r} fill the run's input of "
                     f"width {width} in another dataset's layout")
    durs = [d for d in (_duration(t.rate, t.window_steps) for t in trained) if d is not None]
    if st.duration is not None and durs and not any(_close(d, st.duration, DURATION_RTOL) for d in durs):
        shown = ", ".join(f"{d:g}" for d in durs)
        notes.append(f"Transfer: windows of {st.duration:g} s against the run's {shown} s: resampled to "
                     f"{ho_steps} steps, the model's time step differs by x{st.duration / durs[0]:.3g}")
    return notes

