"""The HDF5 store: many windows of one dataset in one file, ragged, split by group.

Layout (schema ``stars.store``, version :data:`SCHEMA_VERSION`; see docs/data-format.md)::

    /                 attrs: schema, schema_version, info (DatasetInfo JSON), num_windows,
                      split_rule (JSON: method, fractions, seed)
    /window/          one row per window (W rows)
        agent_offset  int64 [W+1]   rows of /agent/* belonging to window w: [o[w], o[w+1])
        step_offset   int64 [W+1]   rows of /step/* (agent-major N*T rows per window)
        pair_offset   int64 [W+1]   rows of /pair/labels (N*N per window; only with pair labels)
        wall_offset   int64 [W+1]   rows of /walls
        meta_offset   int64 [W+1]   bytes of /meta (JSON per window)
        num_agents    int32 [W]     N of each window
        num_steps     int32 [W]     T of each window
        rate, t0      float64 [W]
        group         int32 [W]     index into /groups
        split         uint8 [W]     0 train, 1 val, 2 test
        graph_labels  int16 [W, Kg] (-1 = none)          has_graph_labels bool [W, Kg]
        has_node_labels bool [W, Kn]                     has_pair_labels  bool [W, Kp]
    /agent/tau        int16 [A]     A = sum of N
    /agent/node_attrs float32 [A, d_v]          (only when d_v > 0)
    /agent/node_labels int16 [A, Kn]            (only with node labels)
    /step/tracks      float32 [R, 3]; /step/valid bool [R]    R = sum of N*T
    /pair/labels      int16 [P, Kp]             P = sum of N*N (only with pair labels)
    /walls            float32 [sum W_w, 4]
    /meta             uint8 [bytes]   concatenated JSON objects, one per window
    /groups           uint8 [bytes]   JSON list of group names, in order of first appearance

Label columns follow the sorted label names of the DatasetInfo. Windows are written in the
order given; arrays are appended in fixed flushes of :data:`FLUSH_WINDOWS` windows so the
bytes depend only on the sequence of windows (no timestamps are stored), and a merge of
shards (:func:`merge_stores`) is byte-identical to one run that wrote the same windows.

Splits are assigned per group (:func:`assign_splits`) so no group is in two splits:
``"exact"`` (default) sorts the distinct groups, permutes them with the seed and cuts them by
the fractions (largest-remainder counts); ``"hash"`` puts each group by a hash of (seed,
group) alone. Both depend only on the set of groups, never on which shard a window came from.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from stars.errors import RecordError, UserError
from stars.io import atomic_h5, check_write
from stars.record import DatasetInfo, Scenario
from stars.store_check import load_index

SCHEMA = "stars.store"
SCHEMA_VERSION = 1
SPLITS: tuple[str, ...] = ("train", "val", "test")
SPLIT_METHODS: tuple[str, ...] = ("exact", "hash")
FLUSH_WINDOWS = 256
"""Windows buffered before the ragged arrays are appended to the file."""

_COMPRESSION = {"compression": "gzip", "compression_opts": 1, "shuffle": True}
"""Level 1: on 1,024 windows of the default mix, 0.29 ms a window to write against level 4's
0.38 (the parent of ``stars generate --workers 2`` writes alone), 3% larger, as fast to read."""
_ROW_CHUNK = {"agent": 4096, "step": 2048, "pair": 16384, "walls": 1024, "meta": 65536}


# --------------------------------------------------------------------------- splits

def _largest_remainder(fractions: np.ndarray, total: int) -> np.ndarray:
    raw = fractions * total
    counts = np.floor(raw).astype(np.int64)
    order = np.argsort(-(raw - counts), kind="stable")
    counts[order[: total - counts.sum()]] += 1
    # Every split asked for gets a group when there are enough groups to go round.
    want = np.flatnonzero(fractions > 0)
    if total >= want.size:
        for k in want:
            if counts[k] == 0:
                counts[k] += 1
                counts[int(np.argmax(counts - (np.arange(len(counts)) == k)))] -= 1
    return counts


def _check_fractions(fractions) -> np.ndarray:
    f = np.asarray(fractions, dtype=np.float64)
    if f.shape != (3,) or (f < 0).any() or not np.isfinite(f).all() or f.sum() <= 0:
        raise UserError(f"split fractions: expected three non-negative numbers (train, val, test), got {fractions}")
    return f / f.sum()


def check_seed(seed, what: str = "seed") -> int:
    """A seed is a whole number >= 0 (numpy refuses negative ones); a :class:`UserError` otherwise."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise UserError(f"{what}: expected a whole number >= 0, got {seed!r}")
    return int(seed)


def assign_splits(groups: Sequence[str], fractions=(0.8, 0.1, 0.1), seed: int = 0,
                  method: str = "exact") -> np.ndarray:
    """Split of every window, by its group, so that no group is in two splits.

    Args:
        groups: ``[W]`` group of each window (scene, participant, scenario instance).
        fractions: train, val, test shares of the *groups* (normalised to sum 1).
        seed: the split seed.
        method: ``"exact"``: the sorted distinct groups are permuted with
            ``np.random.default_rng(seed)`` and cut into largest-remainder counts (each split
            with a positive share gets at least one group when there are enough groups);
            ``"hash"``: each group goes by ``blake2b(f"{seed}:{group}")`` read as a number in
            [0, 1) against the cumulative fractions (independent of the other groups).

    Returns:
        ``[W]`` array of ``"train"`` / ``"val"`` / ``"test"``.
    """
    f = _check_fractions(fractions)
    seed = check_seed(seed, "split seed")
    groups = np.asarray([str(g) for g in groups], dtype=object)
    names = sorted(set(groups.tolist()))
    if method == "exact":
        perm = np.random.default_rng(int(seed)).permutation(len(names))
        counts = _largest_remainder(f, len(names))
        which = np.repeat(np.arange(3), counts)
        code = {names[p]: int(which[r]) for r, p in enumerate(perm)}
    elif method == "hash":
        edges = np.cumsum(f)
        code = {}
        for g in names:
            h = hashlib.blake2b(f"{int(seed)}:{g}".encode(), digest_size=8).digest()
            u = int.from_bytes(h, "big") / 2.0**64
            code[g] = int(min(np.searchsorted(edges, u, side="right"), 2))
    else:
        raise UserError(f"split method: expected one of {list(SPLIT_METHODS)}, got {method!r}")
    out = np.array([SPLITS[code[g]] for g in groups.tolist()], dtype=object)
    return out.astype(str) if out.size else np.zeros(0, dtype="<U5")


def parse_fractions(text: str, what: str = "split fractions") -> tuple[float, float, float]:
    """``"0.8,0.1,0.1"`` -> ``(0.8, 0.1, 0.1)``; a :class:`UserError` naming ``what`` otherwise."""
    try:
        parts = tuple(float(p) for p in str(text).split(","))
    except ValueError:
        parts = ()
    if len(parts) != 3:
        raise UserError(f"{what}: expected three comma-separated fractions (train,val,test), got {text!r}")
    _check_fractions(parts)
    return parts


def _split_codes(splits, n: int, where: str) -> np.ndarray:
    s = np.asarray(splits)
    if s.shape != (n,):
        raise UserError(f"{where}: splits: expected {n} entries (one per window), got {s.shape[0] if s.ndim else 'a scalar'}")
    codes = np.full(n, 255, np.uint8)
    for k, name in enumerate(SPLITS):
        codes[s == name] = k
    bad = np.flatnonzero(codes == 255)
    if bad.size:
        raise UserError(f"{where}: splits[{bad[0]}]: {str(s[bad[0]])!r} is not one of {list(SPLITS)}")
    return codes


# --------------------------------------------------------------------------- writing

def _h5py():
    import h5py

    return h5py


class _Column:
    """A chunked, compressed dataset that grows by appended row blocks."""

    def __init__(self, h5, name: str, dtype, tail: tuple[int, ...], chunk_rows: int):
        # A cache of two chunks: a filled chunk goes to the file while the stream goes on, so
        # a full disk shows at the next check (check_write) rather than at the final close.
        chunk_bytes = chunk_rows * int(np.prod(tail, dtype=np.int64)) * np.dtype(dtype).itemsize
        self.ds = h5.create_dataset(name, shape=(0, *tail), maxshape=(None, *tail), dtype=dtype,
                                    chunks=(chunk_rows, *tail), track_times=False,
                                    rdcc_nbytes=2 * chunk_bytes, rdcc_nslots=211, **_COMPRESSION)
        self.buf: list[np.ndarray] = []
        self.n = 0

    def add(self, rows: np.ndarray):
        self.buf.append(rows)

    def flush(self):
        if not self.buf:
            return
        data = np.concatenate(self.buf, axis=0)
        self.buf = []
        if len(data):
            self.ds.resize(self.n + len(data), axis=0)
            self.ds[self.n:] = data
            self.n += len(data)


def _fixed(h5, name: str, data: np.ndarray):
    data = np.ascontiguousarray(data)
    chunks = (max(1, min(len(data), 8192)), *data.shape[1:]) if data.size else None
    kw = _COMPRESSION if chunks else {}
    h5.create_dataset(name, data=data, chunks=chunks, track_times=False, **kw)


def _label_names(info: DatasetInfo):
    return (sorted(info.node_label_vocabs), sorted(info.graph_label_vocabs), sorted(info.pair_label_vocabs))


def _check_info(info: DatasetInfo):
    for kind, vocabs in (("node", info.node_label_vocabs), ("graph", info.graph_label_vocabs),
                         ("pair", info.pair_label_vocabs)):
        for name, classes in vocabs.items():
            if len(classes) >= 2**15 - 1:
                raise UserError(f"{kind} label {name!r}: {len(classes)} classes is more than a store holds")
    if len(info.agent_types) >= 2**15 - 1:
        raise UserError(f"agent_types: {len(info.agent_types)} types is more than a store holds")


def _rule_json(method: str, fractions, seed: int) -> str:
    if method == "given":
        return json.dumps({"method": "given"}, sort_keys=True)
    return json.dumps({"method": method, "fractions": [float(x) for x in _check_fractions(fractions)],
                       "seed": check_seed(seed, "split seed")}, sort_keys=True)


def write_store(
    path: str | os.PathLike,
    info: DatasetInfo,
    scenarios: Iterable[Scenario],
    splits=None,
    split_fractions=(0.8, 0.1, 0.1),
    seed: int = 0,
    split_method: str = "exact",
    validate: bool = True,
    progress: bool = False,
    total: int | None = None,
) -> Path:
    """Write windows to an HDF5 store, streaming, atomically.

    Args:
        path: the output file; written to a temporary name beside it and renamed when
            complete, so a failure or interruption leaves no file (and an older file intact).
        info: the dataset's :class:`DatasetInfo` (stored as an attribute).
        scenarios: any iterable of :class:`Scenario`; consumed once, never held whole.
        splits: ``None`` to assign splits by group (``split_fractions``, ``seed``,
            ``split_method``, see :func:`assign_splits`), or one of ``"train"``/``"val"``/
            ``"test"`` per window, or a function of the ``[W]`` window groups that returns them
            (called once the stream has ended).
        validate: check every window against ``info`` (error names the window).
        progress: show a tqdm bar on stderr (``total`` windows if known).

    Returns:
        The path written.
    """
    path = Path(path)
    _check_info(info)
    if splits is None:
        rule = _rule_json(split_method, split_fractions, seed)
        if split_method not in SPLIT_METHODS:
            raise UserError(f"split method: expected one of {list(SPLIT_METHODS)}, got {split_method!r}")
    else:
        rule = _rule_json("given", None, 0)
    node_names, graph_names, pair_names = _label_names(info)
    kn, kg, kp = len(node_names), len(graph_names), len(pair_names)
    dv = info.node_attr_dim

    with atomic_h5(path, libver="earliest", track_order=False) as h5:
        cols = {
            "tau": _Column(h5, "agent/tau", np.int16, (), _ROW_CHUNK["agent"]),
            "tracks": _Column(h5, "step/tracks", np.float32, (3,), _ROW_CHUNK["step"]),
            "valid": _Column(h5, "step/valid", bool, (), _ROW_CHUNK["step"]),
            "walls": _Column(h5, "walls", np.float32, (4,), _ROW_CHUNK["walls"]),
            "meta": _Column(h5, "meta", np.uint8, (), _ROW_CHUNK["meta"]),
        }
        if dv:
            # about 1 MB per chunk: a random read decompresses one chunk, not 4096 x d_v floats
            cols["attrs"] = _Column(h5, "agent/node_attrs", np.float32, (dv,),
                                    max(16, min(_ROW_CHUNK["agent"], (1 << 20) // (4 * dv))))
        if kn:
            cols["node"] = _Column(h5, "agent/node_labels", np.int16, (kn,), _ROW_CHUNK["agent"])
        if kp:
            cols["pair"] = _Column(h5, "pair/labels", np.int16, (kp,), _ROW_CHUNK["pair"])
        n_agents, n_steps, n_walls, n_meta = [], [], [], []
        rates, t0s, group_idx, group_names, group_code = [], [], [], [], {}
        graph_lab, has_node, has_graph, has_pair = [], [], [], []

        it = scenarios
        if progress:
            from stars.progress import progress as progress_bar

            it = progress_bar(scenarios, total=total, desc=f"writing {path.name}", unit="window")
        w = -1
        for w, sc in enumerate(it):
            if validate:
                sc.validate(info, where=f"window {w}")
            n, t = sc.num_agents, sc.num_steps
            cols["tau"].add(sc.tau.astype(np.int16))
            cols["tracks"].add(sc.tracks.reshape(n * t, 3))
            cols["valid"].add(sc.valid.reshape(n * t))
            cols["walls"].add(sc.walls.reshape(-1, 4))
            meta = json.dumps(sc.meta, sort_keys=True, separators=(",", ":")).encode()
            cols["meta"].add(np.frombuffer(meta, np.uint8))
            if dv:
                cols["attrs"].add(sc.node_attrs.reshape(n, dv))
            if kn:
                lab = np.full((n, kn), -1, np.int16)
                for k, name in enumerate(node_names):
                    if name in sc.node_labels:
                        lab[:, k] = sc.node_labels[name]
                cols["node"].add(lab)
                has_node.append([name in sc.node_labels for name in node_names])
            if kp:
                lab = np.full((n * n, kp), -1, np.int16)
                for k, name in enumerate(pair_names):
                    if name in sc.pair_labels:
                        lab[:, k] = sc.pair_labels[name].reshape(n * n)
                cols["pair"].add(lab)
                has_pair.append([name in sc.pair_labels for name in pair_names])
            if kg:
                graph_lab.append([sc.graph_labels.get(name, -1) for name in graph_names])
                has_graph.append([name in sc.graph_labels for name in graph_names])
            extra = set(sc.node_labels) - set(node_names) or set(sc.graph_labels) - set(graph_names) \
                or set(sc.pair_labels) - set(pair_names)
            if extra:  # only reachable with validate=False
                raise RecordError(f"window {w}: labels {sorted(extra)} are not in the dataset's vocabularies")
            n_agents.append(n)
            n_steps.append(t)
            n_walls.append(len(sc.walls))
            n_meta.append(len(meta))
            rates.append(sc.rate)
            t0s.append(sc.t0)
            if sc.group not in group_code:
                group_code[sc.group] = len(group_names)
                group_names.append(sc.group)
            group_idx.append(group_code[sc.group])
            if (w + 1) % FLUSH_WINDOWS == 0:
                for c in cols.values():
                    c.flush()
                check_write(h5)
        for c in cols.values():
            c.flush()
        num = w + 1
        if num == 0:
            raise UserError(f"{path}: no windows to write")

        groups_per_window = [group_names[g] for g in group_idx]
        if splits is None:
            split_codes = _split_codes(assign_splits(groups_per_window, split_fractions, seed, split_method),
                                       num, str(path))
        elif callable(splits):
            split_codes = _split_codes(splits(groups_per_window), num, str(path))
        else:
            split_codes = _split_codes(splits, num, str(path))

        na = np.asarray(n_agents, np.int64)
        nt = np.asarray(n_steps, np.int64)

        def offsets(sizes):
            return np.concatenate([[0], np.cumsum(sizes, dtype=np.int64)]).astype(np.int64)

        _fixed(h5, "window/agent_offset", offsets(na))
        _fixed(h5, "window/step_offset", offsets(na * nt))
        if kp:
            _fixed(h5, "window/pair_offset", offsets(na * na))
        _fixed(h5, "window/wall_offset", offsets(n_walls))
        _fixed(h5, "window/meta_offset", offsets(n_meta))
        _fixed(h5, "window/num_agents", na.astype(np.int32))
        _fixed(h5, "window/num_steps", nt.astype(np.int32))
        _fixed(h5, "window/rate", np.asarray(rates, np.float64))
        _fixed(h5, "window/t0", np.asarray(t0s, np.float64))
        _fixed(h5, "window/group", np.asarray(group_idx, np.int32))
        _fixed(h5, "window/split", split_codes)
        if kn:
            _fixed(h5, "window/has_node_labels", np.asarray(has_node, bool).reshape(num, kn))
        if kg:
            _fixed(h5, "window/graph_labels", np.asarray(graph_lab, np.int16).reshape(num, kg))
            _fixed(h5, "window/has_graph_labels", np.asarray(has_graph, bool).reshape(num, kg))
        if kp:
            _fixed(h5, "window/has_pair_labels", np.asarray(has_pair, bool).reshape(num, kp))
        groups_json = json.dumps(group_names, separators=(",", ":")).encode()
        _fixed(h5, "groups", np.frombuffer(groups_json, np.uint8))
        h5.attrs["schema"] = SCHEMA
        h5.attrs["schema_version"] = SCHEMA_VERSION
        h5.attrs["info"] = info.to_json()
        h5.attrs["num_windows"] = num
        h5.attrs["split_rule"] = rule
    return path


# --------------------------------------------------------------------------- reading

CACHE_CHUNKS = 4
"""Chunks of each ragged array a reader keeps decompressed (a window spans one or two)."""
CACHE_WHOLE_BYTES = 32 << 20
"""An array of at most this many bytes (uncompressed) is cached whole: random reads of a small
store (shuffled training batches) then decompress each chunk once, as sequential reads do."""


def chunk_cache(ds) -> tuple[int, int]:
    """``(bytes, hash slots)`` of the chunk cache for dataset ``ds``, from its own chunks: the
    whole array when it is small (:data:`CACHE_WHOLE_BYTES`), else :data:`CACHE_CHUNKS` chunks."""
    chunk = int(np.prod(ds.chunks)) * ds.dtype.itemsize
    n_chunks = -(-int(ds.shape[0]) // int(ds.chunks[0])) if ds.shape[0] else 0
    whole = n_chunks * chunk
    cached = max(n_chunks if whole <= CACHE_WHOLE_BYTES else 0, CACHE_CHUNKS)
    return cached * chunk, _prime_at_least(max(401, 10 * cached))


def _prime_at_least(n: int) -> int:
    """HDF5 wants a prime number of hash slots (about 10 to 100 per cached chunk)."""
    while any(n % k == 0 for k in range(2, int(n**0.5) + 1)):
        n += 1
    return n


class Store:
    """Read access to one store: ``len(store)``, ``store[i] -> Scenario``, splits, counts.

    Only the small per-window index is read on opening; a window is read by slicing the
    ragged arrays. The HDF5 file stays open (and is reopened in a forked DataLoader worker).
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self._h5 = None
        self._pid = None
        self._ds = {}
        h5 = self._file()
        try:
            self._load_index(h5)
        except UserError:
            self.close()
            raise
        except (KeyError, OSError, ValueError, TypeError) as e:
            self.close()
            raise UserError(f"{self.path}: corrupt store ({type(e).__name__}: {e})") from None

    # -- file handle
    def _file(self):
        if self._h5 is not None and self._pid == os.getpid():
            return self._h5
        h5py = _h5py()
        if not self.path.exists():
            raise UserError(f"{self.path}: file not found")
        try:
            # window reads get a chunk cache sized to their dataset's chunks (see _dataset)
            self._h5 = h5py.File(self.path, "r")
        except OSError as e:
            msg = str(e)
            why = "truncated file" if "truncated" in msg else "not a readable HDF5 file"
            raise UserError(f"{self.path}: {why} ({msg.splitlines()[0] if msg else type(e).__name__})") from None
        self._pid = os.getpid()
        self._ds = {}
        return self._h5

    def _dataset(self, name: str):
        """Dataset ``name`` opened with a chunk cache sized from its own chunks (:func:`chunk_cache`).

        A window's rows are a slice of each ragged array, and consecutive windows share the
        chunk at their boundary: a cache smaller than one chunk (node attribute chunks of
        older stores are 9.7 MB) decompresses that chunk again for every window. Sizing per
        dataset bounds an open store's cache by its data (a small store) or by a few chunks
        per array (a large one), rather than a fixed 64 MB per array whatever the store.
        """
        ds = self._ds.get(name)
        if ds is None:
            h5py = _h5py()
            h5 = self._file()
            ds = h5[name]
            if ds.chunks is not None:
                nbytes, nslots = chunk_cache(ds)
                ds.id.close()  # HDF5 keeps the access properties of a dataset already open
                dapl = h5py.h5p.create(h5py.h5p.DATASET_ACCESS)
                dapl.set_chunk_cache(nslots, nbytes, 0.75)
                ds = h5py.Dataset(h5py.h5d.open(h5.id, name.encode(), dapl=dapl), readonly=True)
            self._ds[name] = ds
        return ds

    def _rows(self, name: str, a: int, b: int) -> np.ndarray:
        """Rows ``[a, b)`` of dataset ``name`` (low-level read: a fraction of h5py's slicing cost)."""
        ds = self._dataset(name)
        a, b = int(a), int(b)
        tail = ds.shape[1:]
        out = np.empty((b - a, *tail), ds.dtype)
        if b > a:
            h5py = _h5py()
            fspace = ds.id.get_space()
            fspace.select_hyperslab((a,) + (0,) * len(tail), out.shape)
            ds.id.read(h5py.h5s.create_simple(out.shape), fspace, out)
        return out

    def close(self):
        if self._h5 is not None and self._pid == os.getpid():
            self._h5.close()
        self._h5 = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __getstate__(self):
        d = dict(self.__dict__)
        d["_h5"] = None
        d["_pid"] = None
        d["_ds"] = {}
        return d

    def _fail(self, problem: str):
        raise UserError(f"{self.path}: corrupt store: {problem}")

    def _load_index(self, h5):
        """Read the per-window index and check the layout (:func:`stars.store_check.load_index`)."""
        load_index(self, h5)

    # -- values
    def check_values(self) -> list:
        """Every stored value against the dataset info (a full pass over the file, in blocks):
        a list of :class:`stars.store_check.Problem`, empty when all hold."""
        from stars.store_check import check_values

        try:
            return check_values(self)
        except OSError as e:
            raise UserError(f"{self.path}: cannot read ({e})") from None

    def validate(self) -> Store:
        """Refuse a store holding values its dataset info does not allow (a :class:`UserError`
        naming the file, the dataset and the first bad entry); returns ``self``."""
        problems = self.check_values()
        if problems:
            more = f"; {len(problems) - 1} more kinds (see `stars info {self.path}`)" if len(problems) > 1 else ""
            raise UserError(f"{self.path}: invalid store: {problems[0]}{more}")
        return self

    # -- whole-store arrays (cheap: held in memory)
    def __len__(self) -> int:
        return self._len

    def __repr__(self) -> str:
        return f"Store({str(self.path)!r}: {self._len} windows of {self.info.name!r})"

    @property
    def splits(self) -> np.ndarray:
        """``[W]`` split name of every window."""
        return np.asarray(SPLITS)[self._split_codes]

    @property
    def groups(self) -> np.ndarray:
        """``[W]`` group of every window."""
        return np.asarray(self._group_names, dtype=object)[self._group_idx].astype(str)

    @property
    def group_names(self) -> list[str]:
        return list(self._group_names)

    def indices(self, split: str | None = None) -> np.ndarray:
        """Indices of the windows in ``split`` (all windows when ``None``)."""
        if split is None:
            return np.arange(self._len)
        if split not in SPLITS:
            raise UserError(f"split: expected one of {list(SPLITS)}, got {split!r}")
        return np.flatnonzero(self._split_codes == SPLITS.index(split))

    def graph_label_array(self, name: str) -> np.ndarray:
        """``[W]`` graph label ``name`` of every window (-1 = none)."""
        k = self._graph_names.index(name)
        return np.where(self._has_graph[:, k], self._graph_labels[:, k], -1)

    def node_label_array(self, name: str) -> np.ndarray:
        """``[A]`` node label ``name`` of every agent row of the store (-1 = none)."""
        k = self._node_names.index(name)
        lab = self._file()["agent/node_labels"][:, k].astype(np.int64)
        present = np.repeat(self._has_node[:, k], self.num_agents)
        return np.where(present, lab, -1)

    def pair_label_array(self, name: str, diagonal: bool = False) -> np.ndarray:
        """Pair label ``name`` of every ordered pair ``i != j`` of every window (-1 = none),
        window by window, row-major; ``diagonal=True``: all ``N x N`` entries, ``i == j`` too."""
        k = self._pair_names.index(name)
        lab = self._file()["pair/labels"][:, k].astype(np.int64)
        sizes = self.num_agents * self.num_agents
        lab = np.where(np.repeat(self._has_pair[:, k], sizes), lab, -1)
        if diagonal:
            return lab
        local = np.arange(lab.size) - np.repeat(self._pair_off[:-1], sizes)
        n = np.repeat(self.num_agents, sizes)
        return lab[(local // n) != (local % n)]

    def tau_array(self) -> np.ndarray:
        """``[A]`` agent type of every agent row."""
        return self._file()["agent/tau"][()].astype(np.int64)

    # -- one window
    def __getitem__(self, i: int) -> Scenario:
        i = int(i)
        if i < 0:
            i += self._len
        if not 0 <= i < self._len:
            raise IndexError(f"{self.path}: window {i} out of range (store has {self._len})")
        try:
            return self._read(i)
        except OSError as e:
            raise UserError(f"{self.path}: cannot read window {i} ({e})") from None
        except ValueError as e:  # metadata that is not JSON (UnicodeDecodeError, JSONDecodeError)
            raise UserError(f"{self.path}: corrupt store: window {i}: meta unreadable ({e})") from None

    def _read(self, i: int) -> Scenario:
        rows = self._rows
        n, t = int(self.num_agents[i]), int(self.num_steps[i])
        a0, a1 = self._agent_off[i], self._agent_off[i + 1]
        s0, s1 = self._step_off[i], self._step_off[i + 1]
        tracks = rows("step/tracks", s0, s1).reshape(n, t, 3)
        valid = rows("step/valid", s0, s1).reshape(n, t)
        tau = rows("agent/tau", a0, a1)
        attrs = rows("agent/node_attrs", a0, a1) if self.info.node_attr_dim else np.zeros((n, 0), np.float32)
        node_labels = {}
        if self._node_names and self._has_node[i].any():
            lab = rows("agent/node_labels", a0, a1)
            node_labels = {name: lab[:, k] for k, name in enumerate(self._node_names) if self._has_node[i, k]}
        pair_labels = {}
        if self._pair_names and self._has_pair[i].any():
            lab = rows("pair/labels", self._pair_off[i], self._pair_off[i + 1])
            pair_labels = {name: lab[:, k].reshape(n, n) for k, name in enumerate(self._pair_names)
                           if self._has_pair[i, k]}
        graph_labels = {}
        if self._graph_names:
            graph_labels = {name: int(self._graph_labels[i, k]) for k, name in enumerate(self._graph_names)
                            if self._has_graph[i, k]}
        w0, w1 = self._wall_off[i], self._wall_off[i + 1]
        walls = rows("walls", w0, w1) if w1 > w0 else None
        m0, m1 = self._meta_off[i], self._meta_off[i + 1]
        meta = json.loads(rows("meta", m0, m1).tobytes().decode()) if m1 > m0 else {}
        return Scenario(tau=tau, tracks=tracks, valid=valid, node_attrs=attrs, node_labels=node_labels,
                        graph_labels=graph_labels, pair_labels=pair_labels, walls=walls,
                        group=self._group_names[self._group_idx[i]], rate=float(self.rates[i]),
                        t0=float(self.t0s[i]), meta=meta)

    def __iter__(self):
        for i in range(self._len):
            yield self[i]

    def split_of(self, i: int) -> str:
        return SPLITS[int(self._split_codes[i])]


def open_store(path: str | os.PathLike) -> Store:
    """Open a store (same as :class:`Store`)."""
    return Store(path)


# --------------------------------------------------------------------------- merging

def info_difference(a: DatasetInfo, b: DatasetInfo) -> str:
    """The first field in which two dataset infos differ, with both values (for messages)."""
    da, db = json.loads(a.to_json()), json.loads(b.to_json())
    for key in da:
        x, y = da[key], db.get(key)
        if x == y:
            continue
        if isinstance(x, dict) and isinstance(y, dict):
            for k in sorted(set(x) | set(y)):
                if x.get(k) != y.get(k):
                    def show(d, k=k):
                        return json.dumps(d[k]) if k in d else "absent"
                    return f"{key}[{k!r}]: {show(x)} vs {show(y)}"
        return f"{key}: {json.dumps(x)} vs {json.dumps(y)}"
    return "dataset info differs"


def merge_stores(paths: Sequence[str | os.PathLike], out: str | os.PathLike, resplit: bool | None = None,
                 split_fractions=None, seed: int | None = None, split_method: str | None = None,
                 progress: bool = False) -> Path:
    """Join stores of one dataset into ``out``, windows in the order of ``paths``.

    All inputs must carry the same :class:`DatasetInfo` (else a :class:`UserError` names the
    first that differs). Splits: when every input was written with the same group rule
    (``exact`` or ``hash``, same fractions and seed) the merged file applies that rule to the
    union of groups, which is what a single run over the same windows writes; so shards by
    index range merge into a byte-identical file. With ``"given"`` splits the inputs' splits
    are kept. ``resplit=True`` (or any of ``split_fractions``/``seed``/``split_method``)
    assigns splits anew by group.
    """
    if not paths:
        raise UserError("merge: no input stores given")
    if seed is not None:
        check_seed(seed, "split seed")
    stores: list[Store] = []
    try:
        for p in paths:
            stores.append(Store(p))
        info = stores[0].info
        for st in stores[1:]:
            if st.info.to_json() != info.to_json():
                raise UserError(f"{st.path}: not the dataset of {stores[0].path} "
                                f"({info_difference(st.info, info)}); only stores of one dataset merge")
        for st in stores:  # before anything is written: a merge must not launder bad values
            st.validate()
        rules = [st.split_rule for st in stores]
        asked = resplit or split_fractions is not None or seed is not None or split_method is not None
        kw = {}
        if asked:
            base = rules[0] if rules[0].get("method") != "given" else {}
            kw = dict(split_fractions=split_fractions if split_fractions is not None else base.get("fractions", (0.8, 0.1, 0.1)),
                      seed=seed if seed is not None else base.get("seed", 0),
                      split_method=split_method or base.get("method", "exact"))
        elif any(r != rules[0] for r in rules[1:]):
            bad = next(st for st, r in zip(stores, rules, strict=True) if r != rules[0])
            raise UserError(f"{bad.path}: split rule {bad.split_rule} differs from {stores[0].path} "
                            f"{rules[0]}; pass a split seed to assign splits anew")
        elif rules[0].get("method") == "given":
            kw = dict(splits=np.concatenate([st.splits for st in stores]))
        else:
            kw = dict(split_fractions=rules[0]["fractions"], seed=rules[0]["seed"], split_method=rules[0]["method"])

        def windows():
            for st in stores:
                yield from st

        return write_store(out, info, windows(), validate=False, progress=progress,
                           total=sum(len(st) for st in stores), **kw)
    finally:
        for st in stores:
            st.close()
