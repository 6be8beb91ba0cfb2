"""What a store must hold, checked by value: dtypes and shapes (cheap, on opening) and every
value (a full pass: type codes within the vocabulary, labels within their class ranges,
finite tracks where valid, finite attributes and walls, JSON metadata).

The layout checks run in :class:`stars.store.Store` whenever a store is opened; the full pass
(:func:`check_values`, ``Store.validate()``) reads the ragged arrays once, in blocks of
windows, and is what ``stars merge``, ``stars info`` and training call before trusting the
values. Every problem names the dataset path inside the file, how many entries are wrong and
the first one (window, agent, step, value), so a user can find it.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from stars.errors import RecordError, UserError
from stars.record import DatasetInfo

BLOCK_ROWS = 1 << 22
"""Step rows (``N*T`` per window) read per block of the full pass: about 70 MB of tracks."""

_KIND = {"i": "integer", "u": "integer", "f": "floating-point", "b": "bool"}


def _attr_text(value) -> str:
    """An HDF5 string attribute as ``str`` (h5py gives ``str``, ``bytes`` or a numpy scalar)."""
    if isinstance(value, bytes | np.bytes_):
        return bytes(value).decode()
    if isinstance(value, str):
        return value
    raise TypeError(f"expected a string, got {type(value).__name__}")


def check_dataset(h5, name: str, kinds: str, tail: tuple[int, ...] | None, fail: Callable[[str], None],
                  rows: int | None = None):
    """The dataset ``name`` exists with a dtype of one of ``kinds`` (numpy kind letters) and
    shape ``[rows, *tail]``; returns it."""
    import h5py

    ds = h5.get(name)
    if not isinstance(ds, h5py.Dataset):
        fail(f"{name} is missing")
    if ds.dtype.kind not in kinds:
        want = " or ".join(dict.fromkeys(_KIND[k] for k in kinds))
        fail(f"{name} has dtype {ds.dtype}, expected {want}")
    if tail is not None and (ds.ndim != 1 + len(tail) or ds.shape[1:] != tail):
        dims = ", ".join(["*", *map(str, tail)])
        fail(f"{name} has shape {list(ds.shape)}, expected [{dims}]")
    if rows is not None and ds.shape[0] != rows:
        fail(f"{name} has {ds.shape[0]} rows, expected {rows}")
    return ds


def load_index(store, h5) -> None:
    """Read ``store``'s per-window index from ``h5`` and check the layout: schema, dtypes and
    shapes of every dataset, offsets against the window sizes, and the values held in memory
    anyway (rates, start times, graph labels, groups, splits). The ragged values are checked
    by :func:`check_values`. Sets the index attributes of :class:`stars.store.Store`."""
    from stars.store import SCHEMA, SCHEMA_VERSION, SPLITS, _label_names

    fail = store._fail
    schema = h5.attrs.get("schema")
    if isinstance(schema, bytes):
        schema = schema.decode(errors="replace")
    if schema != SCHEMA:
        raise UserError(f"{store.path}: not a STARS store (schema {schema!r}, expected {SCHEMA!r})")
    version = h5.attrs.get("schema_version")
    try:
        version_ok = version is not None and int(version) == SCHEMA_VERSION
    except (TypeError, ValueError):
        version_ok = False
    if not version_ok:
        raise UserError(f"{store.path}: store schema version {version}, this build reads version {SCHEMA_VERSION}")
    try:
        store.info = DatasetInfo.from_json(_attr_text(h5.attrs["info"]))
    except (KeyError, ValueError, TypeError, AttributeError, RecordError) as e:
        fail(f"dataset info attribute unreadable ({type(e).__name__}: {e})")
    try:
        store.split_rule = json.loads(_attr_text(h5.attrs.get("split_rule", '{"method": "given"}')))
    except (ValueError, TypeError) as e:
        fail(f"split_rule attribute unreadable ({e})")
    if not isinstance(store.split_rule, dict) or not isinstance(store.split_rule.get("method"), str):
        fail(f"split_rule attribute is not a split rule: {store.split_rule!r}")
    store._node_names, store._graph_names, store._pair_names = _label_names(store.info)
    try:
        w = int(h5.attrs["num_windows"])
    except (KeyError, TypeError, ValueError):
        fail("num_windows attribute missing or not a number")
    if w < 1:
        fail(f"num_windows is {w}; a store holds at least one window")
    if "window" not in h5:
        fail("window is missing")
    win = h5["window"]
    kn, kg, kp = len(store._node_names), len(store._graph_names), len(store._pair_names)
    spec = {k: ("iu", (), w + 1) for k in ("agent_offset", "step_offset", "wall_offset", "meta_offset")}
    spec.update({"num_agents": ("iu", (), w), "num_steps": ("iu", (), w), "rate": ("fiu", (), w),
                 "t0": ("fiu", (), w), "group": ("iu", (), w), "split": ("iu", (), w)})
    if kn:
        spec["has_node_labels"] = ("b", (kn,), w)
    if kg:
        spec["graph_labels"] = ("iu", (kg,), w)
        spec["has_graph_labels"] = ("b", (kg,), w)
    if kp:
        spec["pair_offset"] = ("iu", (), w + 1)
        spec["has_pair_labels"] = ("b", (kp,), w)
    arr = {}
    for k, (kinds, tail, n) in spec.items():
        arr[k] = check_dataset(win, k, kinds, tail, lambda m: fail(f"window/{m}"), rows=n)[()]
    na = arr["num_agents"].astype(np.int64)
    nt = arr["num_steps"].astype(np.int64)
    if (na < 2).any() or (nt < 1).any():
        fail("window/num_agents or num_steps out of range")

    def check_offsets(key, sizes, rows, what):
        o = arr[key].astype(np.int64)
        if o[0] != 0 or not np.array_equal(np.diff(o), sizes):
            bad = int(np.flatnonzero(np.diff(o) != sizes)[0]) if o[0] == 0 else 0
            fail(f"window/{key} disagrees with the window sizes at window {bad}")
        if o[-1] != rows:
            fail(f"window/{key} ends at {o[-1]} but {what} has {rows} rows")
        return o

    def rows(name, kinds, tail=()):
        return check_dataset(h5, name, kinds, tail, fail).shape[0]

    def counts(key):
        d = np.diff(arr[key].astype(np.int64))
        if (d < 0).any():
            fail(f"window/{key} decreases at window {int(np.flatnonzero(d < 0)[0])}")
        return d

    n_agent_rows = rows("agent/tau", "iu")
    store._agent_off = check_offsets("agent_offset", na, n_agent_rows, "agent/tau")
    store._step_off = check_offsets("step_offset", na * nt, rows("step/tracks", "f", (3,)), "step/tracks")
    if rows("step/valid", "b") != store._step_off[-1]:
        fail("step/valid and step/tracks have different lengths")
    store._wall_off = check_offsets("wall_offset", counts("wall_offset"), rows("walls", "f", (4,)), "walls")
    store._meta_off = check_offsets("meta_offset", counts("meta_offset"), rows("meta", "u"), "meta")
    if store.info.node_attr_dim:
        if rows("agent/node_attrs", "f", (store.info.node_attr_dim,)) != n_agent_rows:
            fail("agent/node_attrs and agent/tau have different lengths")
    if kn:
        if rows("agent/node_labels", "iu", (kn,)) != n_agent_rows:
            fail("agent/node_labels and agent/tau have different lengths")
        store._has_node = arr["has_node_labels"]
    if kp:
        store._pair_off = check_offsets("pair_offset", na * na, rows("pair/labels", "iu", (kp,)), "pair/labels")
        store._has_pair = arr["has_pair_labels"]
    if kg:
        store._graph_labels = arr["graph_labels"].astype(np.int64)
        store._has_graph = arr["has_graph_labels"]
        for k, name in enumerate(store._graph_names):
            size = len(store.info.graph_label_vocabs[name])
            lab = store._graph_labels[:, k]
            bad = np.flatnonzero(store._has_graph[:, k] & ((lab < -1) | (lab >= size)))
            if bad.size:
                fail(f"window/graph_labels: {bad.size} {name!r} labels outside -1..{size - 1} "
                     f"(first: window {bad[0]}, value {lab[bad[0]]})")
    try:
        check_dataset(h5, "groups", "u", (), fail)
        store._group_names = json.loads(bytes(h5["groups"][()]).decode())
    except (ValueError, UnicodeDecodeError) as e:
        fail(f"groups unreadable ({e})")
    if not isinstance(store._group_names, list) or not all(isinstance(g, str) for g in store._group_names):
        fail("groups is not a JSON list of names")
    g = arr["group"].astype(np.int64)
    if g.min() < 0 or g.max() >= len(store._group_names):
        fail("window/group points outside the group table")
    s = arr["split"].astype(np.int64)
    if s.min() < 0 or s.max() >= len(SPLITS):
        fail("window/split holds a code other than train/val/test")
    rates, t0s = arr["rate"].astype(np.float64), arr["t0"].astype(np.float64)
    bad = np.flatnonzero(~(np.isfinite(rates) & (rates > 0)))
    if bad.size:
        fail(f"window/rate: {bad.size} rates are not positive numbers of Hz (first: window {bad[0]}, {rates[bad[0]]})")
    bad = np.flatnonzero(~np.isfinite(t0s))
    if bad.size:
        fail(f"window/t0: {bad.size} start times are not finite (first: window {bad[0]}, {t0s[bad[0]]})")
    store._group_idx = g
    store._split_codes = s
    store.num_agents = na
    store.num_steps = nt
    store.rates = rates
    store.t0s = t0s
    store._len = w


@dataclass(frozen=True)
class Problem:
    """Wrong values of one kind in one dataset."""

    dataset: str
    """Path of the dataset inside the file, e.g. ``agent/tau``."""
    count: int
    """How many entries are wrong."""
    what: str
    """What is wrong with them."""
    first: str
    """Where the first one is and its value."""

    def __str__(self) -> str:
        return f"{self.dataset}: {self.count} {self.what} (first: {self.first})"


def _blocks(step_off: np.ndarray, max_rows: int = BLOCK_ROWS):
    """``(w0, w1)`` ranges of windows with about ``max_rows`` step rows each (at least one window)."""
    w, n = 0, len(step_off) - 1
    while w < n:
        w1 = int(np.searchsorted(step_off, step_off[w] + max_rows, side="right")) - 1
        w1 = min(max(w1, w + 1), n)
        yield w, w1
        w = w1


class _Tally:
    def __init__(self):
        self.found: dict[tuple[str, str], list] = {}

    def add(self, dataset: str, what: str, count: int, first: str):
        if count:
            entry = self.found.setdefault((dataset, what), [0, first])
            entry[0] += int(count)

    def problems(self) -> list[Problem]:
        return [Problem(d, c, w, f) for (d, w), (c, f) in self.found.items()]


def check_values(store) -> list[Problem]:
    """Every value of an open :class:`stars.store.Store` against its ``DatasetInfo``; ``[]``
    when all hold. Reads the ragged arrays once, in blocks of windows."""
    info = store.info
    h5 = store._file()
    tally = _Tally()
    na, nt = store.num_agents, store.num_steps
    agent_off, step_off = store._agent_off, store._step_off
    n_types = len(info.agent_types)
    node_vocab = [len(info.node_label_vocabs[k]) for k in store._node_names]
    pair_vocab = [len(info.pair_label_vocabs[k]) for k in store._pair_names]
    ds = {k: h5[k] for k in ("agent/tau", "step/tracks", "step/valid")}
    if info.node_attr_dim:
        ds["agent/node_attrs"] = h5["agent/node_attrs"]
    if store._node_names:
        ds["agent/node_labels"] = h5["agent/node_labels"]
    if store._pair_names:
        ds["pair/labels"] = h5["pair/labels"]

    for w0, w1 in _blocks(step_off):
        a0, a1 = int(agent_off[w0]), int(agent_off[w1])
        s0, s1 = int(step_off[w0]), int(step_off[w1])
        agent_window = np.repeat(np.arange(w0, w1), na[w0:w1])
        agent_local = np.arange(a0, a1) - np.repeat(agent_off[w0:w1], na[w0:w1])

        def at_agent(r, agent_window=agent_window, agent_local=agent_local):
            return f"window {agent_window[r]}, agent {agent_local[r]}"

        tau = ds["agent/tau"][a0:a1].astype(np.int64)
        bad = np.flatnonzero((tau < 0) | (tau >= n_types))
        if bad.size:
            tally.add("agent/tau", f"type codes outside the vocabulary {list(info.agent_types)}", bad.size,
                      f"{at_agent(bad[0])}, code {tau[bad[0]]}")

        tracks = ds["step/tracks"][s0:s1]
        valid = ds["step/valid"][s0:s1].astype(bool)
        step_window = np.repeat(np.arange(w0, w1), (na * nt)[w0:w1])
        local = np.arange(s0, s1) - np.repeat(step_off[w0:w1], (na * nt)[w0:w1])
        t_of = nt[step_window]
        bad = np.flatnonzero(valid & ~np.isfinite(tracks).all(axis=1))
        if bad.size:
            r = bad[0]
            tally.add("step/tracks", "non-finite values at valid steps", bad.size,
                      f"window {step_window[r]}, agent {local[r] // t_of[r]}, step {local[r] % t_of[r]}: "
                      f"{tracks[r].tolist()}")
        # a window needs a step at which two agents are seen together (Scenario.validate)
        step_base = np.concatenate([[0], np.cumsum(nt[w0:w1])])
        key = step_base[step_window - w0] + local % t_of
        seen = np.bincount(key[valid], minlength=int(step_base[-1]))
        most = np.maximum.reduceat(seen, step_base[:-1]) if seen.size else np.zeros(0, np.int64)
        lonely = np.flatnonzero(most < 2)
        if lonely.size:
            tally.add("step/valid", "windows without a step where two agents are seen together",
                      lonely.size, f"window {w0 + lonely[0]}")

        if info.node_attr_dim:
            attrs = ds["agent/node_attrs"][a0:a1]
            bad = np.flatnonzero(~np.isfinite(attrs).all(axis=1))
            if bad.size:
                tally.add("agent/node_attrs", "agents with non-finite attributes", bad.size, at_agent(bad[0]))
        if store._node_names:
            lab = ds["agent/node_labels"][a0:a1].astype(np.int64)
            for k, name in enumerate(store._node_names):
                present = np.repeat(store._has_node[w0:w1, k], na[w0:w1])
                bad = np.flatnonzero(present & ((lab[:, k] < -1) | (lab[:, k] >= node_vocab[k])))
                if bad.size:
                    tally.add("agent/node_labels", f"{name!r} labels outside -1..{node_vocab[k] - 1}", bad.size,
                              f"{at_agent(bad[0])}, value {lab[bad[0], k]}")
        if store._pair_names:
            p0, p1 = int(store._pair_off[w0]), int(store._pair_off[w1])
            lab = ds["pair/labels"][p0:p1].astype(np.int64)
            sizes = (na * na)[w0:w1]
            pair_window = np.repeat(np.arange(w0, w1), sizes)
            for k, name in enumerate(store._pair_names):
                present = np.repeat(store._has_pair[w0:w1, k], sizes)
                bad = np.flatnonzero(present & ((lab[:, k] < -1) | (lab[:, k] >= pair_vocab[k])))
                if bad.size:
                    r = bad[0]
                    w = pair_window[r]
                    loc = p0 + r - int(store._pair_off[w])
                    tally.add("pair/labels", f"{name!r} labels outside -1..{pair_vocab[k] - 1}", bad.size,
                              f"window {w}, pair ({loc // na[w]}, {loc % na[w]}), value {lab[r, k]}")

    walls = h5["walls"][()]
    bad = np.flatnonzero(~np.isfinite(walls).all(axis=1)) if walls.size else np.zeros(0, int)
    if bad.size:
        w = int(np.searchsorted(store._wall_off, bad[0], side="right")) - 1
        tally.add("walls", "non-finite wall segments", bad.size, f"window {w}: {walls[bad[0]].tolist()}")

    meta = h5["meta"][()].tobytes()
    off = store._meta_off
    for w in range(len(store)):
        m0, m1 = int(off[w]), int(off[w + 1])
        if m1 == m0:
            continue
        try:
            ok = isinstance(json.loads(meta[m0:m1].decode()), dict)
        except ValueError:  # JSONDecodeError, UnicodeDecodeError
            ok = False
        if not ok:
            tally.add("meta", "windows whose metadata is not a JSON object", 1,
                      f"window {w}: {meta[m0:min(m1, m0 + 16)]!r}")
    return tally.problems()
