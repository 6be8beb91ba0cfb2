"""The HDF5 store: exact round trip, atomic writes, refusal of bad files, splits, merging."""

import hashlib
import os
import time

import h5py
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stars.errors import RecordError, UserError
from stars.record import DatasetInfo, Scenario
from stars.store import (
    FLUSH_WINDOWS,
    SCHEMA_VERSION,
    Store,
    assign_splits,
    merge_stores,
    write_store,
)

INFO = DatasetInfo(
    name="unit",
    node_attr_dim=2,
    has_attributes={"robot": True},
    node_label_vocabs={"cause": ("avoid", "follow", "yield"), "observed": ("a", "b")},
    graph_label_vocabs={"competence": ("low", "high")},
    pair_label_vocabs={"same_group": ("no", "yes")},
    rate=5.0,
)


def make_window(rng, w, n=None, t=None, labels=True):
    n = n or int(rng.integers(2, 7))
    t = t or int(rng.integers(1, 6))
    valid = rng.random((n, t)) > 0.3
    valid[:2] = True  # two agents seen together
    kw = {}
    if labels:
        kw = dict(node_labels={"cause": rng.integers(-1, 3, n)},
                  graph_labels={"competence": int(rng.integers(-1, 2))},
                  pair_labels={"same_group": rng.integers(-1, 2, (n, n))})
    return Scenario(
        tau=np.r_[0, np.ones(n - 1, int)], tracks=rng.normal(size=(n, t, 3)), valid=valid,
        node_attrs=rng.normal(size=(n, 2)), walls=rng.normal(size=(int(rng.integers(0, 3)), 4)),
        group=f"scene{w % 7}", rate=float(rng.choice([5.0, 8.0])), t0=float(rng.normal()),
        meta={"w": int(w), "who": ["a", "b"], "x": 0.25}, **kw,
    )


def windows(n, seed=0, **kw):
    rng = np.random.default_rng(seed)
    return [make_window(rng, w, **kw) for w in range(n)]


def sha(path):
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


def test_round_trip_exact_and_random_access(tmp_path):
    ws = windows(40) + windows(5, seed=1, labels=False)
    path = write_store(tmp_path / "s.h5", INFO, iter(ws))
    with Store(path) as st:
        assert len(st) == len(ws)
        assert st.info.to_json() == INFO.to_json()
        for i in np.random.default_rng(3).permutation(len(ws)):  # any order
            assert st[int(i)].equals(ws[i]), i
        assert st[-1].equals(ws[-1])
        # absent labels come back absent, not as -1 arrays
        assert st[44].node_labels == {} and st[44].graph_labels == {}
        np.testing.assert_array_equal(st.num_agents, [w.num_agents for w in ws])
        np.testing.assert_array_equal(st.groups, [w.group for w in ws])
        with pytest.raises(IndexError):
            st[len(ws)]


@settings(max_examples=15, deadline=None)
@given(st.lists(st.tuples(st.integers(2, 5), st.integers(1, 4), st.booleans()), min_size=1, max_size=6),
       st.integers(0, 1000))
def test_round_trip_property(tmp_path_factory, shapes, seed):
    rng = np.random.default_rng(seed)
    ws = [make_window(rng, w, n=n, t=t, labels=lab) for w, (n, t, lab) in enumerate(shapes)]
    path = write_store(tmp_path_factory.mktemp("p") / "s.h5", INFO, ws)
    with Store(path) as st:
        assert all(st[i].equals(w) for i, w in enumerate(ws))


def test_streams_across_flushes_and_no_file_on_error(tmp_path):
    """An exception from the scenarios iterator after several flushes leaves no file at all."""
    ws = windows(FLUSH_WINDOWS * 2 + 10)

    def interrupted():
        for k, w in enumerate(ws):
            if k == FLUSH_WINDOWS + 30:
                raise RuntimeError("simulated crash mid-write")
            yield w

    out = tmp_path / "s.h5"
    with pytest.raises(RuntimeError):
        write_store(out, INFO, interrupted())
    assert list(tmp_path.iterdir()) == []
    # An older file survives an interrupted overwrite.
    write_store(out, INFO, ws[:3])
    before = sha(out)
    with pytest.raises(RuntimeError):
        write_store(out, INFO, interrupted())
    assert sha(out) == before and sorted(p.name for p in tmp_path.iterdir()) == ["s.h5"]
    # A full write of the same stream reads back in full.
    write_store(out, INFO, iter(ws))
    with Store(out) as st:
        assert len(st) == len(ws) and st[len(ws) - 1].equals(ws[-1]) and st[FLUSH_WINDOWS].equals(ws[FLUSH_WINDOWS])


def test_invalid_window_named_and_no_file(tmp_path):
    ws = windows(5)
    ws[3].tau[1] = 9  # unknown type code
    with pytest.raises(RecordError, match=r"window 3: tau\[1\]"):
        write_store(tmp_path / "s.h5", INFO, ws)
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(UserError, match="no windows"):
        write_store(tmp_path / "s.h5", INFO, [])


def test_same_inputs_same_bytes(tmp_path):
    ws = windows(30)
    a = write_store(tmp_path / "a.h5", INFO, ws)
    time.sleep(1.1)  # HDF5 timestamps have 1 s resolution: none may be stored
    b = write_store(tmp_path / "b.h5", INFO, ws)
    assert sha(a) == sha(b)


def test_truncated_file_refused(tmp_path):
    path = write_store(tmp_path / "s.h5", INFO, windows(50))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(UserError, match=f"{path}.*truncated"):
        Store(path)


def test_wrong_schema_or_version_refused(tmp_path):
    path = write_store(tmp_path / "s.h5", INFO, windows(3))
    with h5py.File(path, "r+") as h5:
        h5.attrs["schema_version"] = SCHEMA_VERSION + 1
    with pytest.raises(UserError, match=f"{path}: store schema version {SCHEMA_VERSION + 1}"):
        Store(path)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as h5:
        h5["x"] = np.arange(3)
    with pytest.raises(UserError, match=f"{other}: not a STARS store"):
        Store(other)
    text = tmp_path / "t.h5"
    text.write_text("hello")
    with pytest.raises(UserError, match=f"{text}: not a readable HDF5 file"):
        Store(text)
    with pytest.raises(UserError, match="file not found"):
        Store(tmp_path / "missing.h5")


@pytest.mark.parametrize("edit", ["num_agents", "offset_end", "split", "tracks_rows"])
def test_disagreeing_arrays_refused(tmp_path, edit):
    path = write_store(tmp_path / "s.h5", INFO, windows(6))
    with h5py.File(path, "r+") as h5:
        if edit == "num_agents":
            na = h5["window/num_agents"][()]
            na[2] += 1
            del h5["window/num_agents"]
            h5["window/num_agents"] = na
        elif edit == "offset_end":
            o = h5["window/step_offset"][()]
            o[-1] -= 1
            o[-2] -= 1
            del h5["window/step_offset"]
            h5["window/step_offset"] = o
        elif edit == "split":
            del h5["window/split"]
            h5["window/split"] = np.full(6, 7, np.uint8)
        else:
            tr = h5["step/tracks"][()]
            del h5["step/tracks"]
            h5["step/tracks"] = tr[:-3]
    with pytest.raises(UserError, match=f"{path}: corrupt store"):
        Store(path)


def test_assign_splits_exact_counts_by_group():
    # Largest remainder over distinct groups: 10 -> 8/1/1, 8 -> 6.4/0.8/0.8 -> 6/1/1, 3 -> 1/1/1.
    for g, want in ((10, (8, 1, 1)), (8, (6, 1, 1)), (3, (1, 1, 1)), (20, (16, 2, 2))):
        groups = [f"g{k}" for k in range(g)] * 3  # every group has three windows
        s = assign_splits(groups, (0.8, 0.1, 0.1), seed=5)
        by_group = {}
        for grp, split in zip(groups, s, strict=True):
            assert by_group.setdefault(grp, split) == split  # no group in two splits
        got = tuple(sum(v == name for v in by_group.values()) for name in ("train", "val", "test"))
        assert got == want
    groups = [f"g{k}" for k in range(30)]
    np.testing.assert_array_equal(assign_splits(groups, seed=1), assign_splits(groups[::-1], seed=1)[::-1])
    assert not np.array_equal(assign_splits(groups, seed=1), assign_splits(groups, seed=2))
    with pytest.raises(UserError, match="fractions"):
        assign_splits(groups, (0.5, -0.1, 0.6))


def test_assign_splits_hash_is_per_group():
    a = [f"s{k}" for k in range(200)]
    b = [f"t{k}" for k in range(50)]
    full = assign_splits(a + b, seed=3, method="hash")
    np.testing.assert_array_equal(full[:200], assign_splits(a, seed=3, method="hash"))
    share = np.mean(full == "train")
    assert 0.7 < share < 0.9  # binomial(250, 0.8): sd 0.025


def test_given_splits_stored(tmp_path):
    ws = windows(4)
    path = write_store(tmp_path / "s.h5", INFO, ws, splits=["test", "train", "val", "train"])
    with Store(path) as st:
        assert st.splits.tolist() == ["test", "train", "val", "train"]
        np.testing.assert_array_equal(st.indices("train"), [1, 3])
        assert st.split_rule == {"method": "given"}
    with pytest.raises(UserError, match=r"splits\[2\]: 'dev'"):
        write_store(tmp_path / "t.h5", INFO, ws, splits=["test", "train", "dev", "train"])
    with pytest.raises(UserError, match="expected 4 entries"):
        write_store(tmp_path / "t.h5", INFO, ws, splits=["test"])
    assert not (tmp_path / "t.h5").exists()


@pytest.mark.parametrize("method", ["exact", "hash"])
def test_shards_merge_into_single_run_bytes(tmp_path, method):
    ws = windows(FLUSH_WINDOWS + 40)
    single = write_store(tmp_path / "single.h5", INFO, ws, seed=4, split_method=method)
    cut = [0, 100, FLUSH_WINDOWS + 1, len(ws)]
    shards = [write_store(tmp_path / f"shard{k}.h5", INFO, ws[a:b], seed=4, split_method=method)
              for k, (a, b) in enumerate(zip(cut[:-1], cut[1:], strict=True))]
    merged = merge_stores(shards, tmp_path / "merged.h5")
    assert sha(merged) == sha(single)


def test_merge_keeps_given_splits_and_refuses_other_dataset(tmp_path):
    ws = windows(6)
    a = write_store(tmp_path / "a.h5", INFO, ws[:3], splits=["val", "train", "test"])
    b = write_store(tmp_path / "b.h5", INFO, ws[3:], splits=["test", "test", "train"])
    with Store(merge_stores([a, b], tmp_path / "m.h5")) as st:
        assert st.splits.tolist() == ["val", "train", "test", "test", "test", "train"]
        assert all(st[i].equals(w) for i, w in enumerate(ws))
    with Store(merge_stores([a, b], tmp_path / "r.h5", seed=0)) as st:
        np.testing.assert_array_equal(st.splits, assign_splits([w.group for w in ws], seed=0))
    other = DatasetInfo(name="other", node_attr_dim=2, has_attributes={"robot": True},
                        node_label_vocabs=INFO.node_label_vocabs, graph_label_vocabs=INFO.graph_label_vocabs,
                        pair_label_vocabs=INFO.pair_label_vocabs, rate=5.0)
    c = write_store(tmp_path / "c.h5", other, ws[:2])
    with pytest.raises(UserError, match=r'c\.h5: not the dataset of .*a\.h5 \(name: "other" vs "unit"\)'):
        merge_stores([a, c], tmp_path / "bad.h5")
    assert not (tmp_path / "bad.h5").exists()
    # same name, another vocabulary: the message names the label and both class lists
    vocab = DatasetInfo(name="unit", node_attr_dim=2, has_attributes={"robot": True},
                        node_label_vocabs={"cause": ("avoid", "follow", "yield"), "observed": ("a", "c")},
                        graph_label_vocabs=INFO.graph_label_vocabs, pair_label_vocabs=INFO.pair_label_vocabs,
                        rate=5.0)
    d = write_store(tmp_path / "d.h5", vocab, ws[:2])
    with pytest.raises(UserError, match=r"""node_label_vocabs\['observed'\]: \["a", "c"\] vs \["a", "b"\]"""):
        merge_stores([a, d], tmp_path / "bad.h5")
    assert not (tmp_path / "bad.h5").exists()
    s1 = write_store(tmp_path / "s1.h5", INFO, ws[:2], seed=1)
    with pytest.raises(UserError, match="split rule"):
        merge_stores([a, s1], tmp_path / "bad.h5")


def test_store_survives_pickling_for_workers(tmp_path):
    # Spawned DataLoader workers receive the store through its __getstate__ (the open h5py
    # handle must be dropped and reopened); deepcopy goes through the same state protocol.
    import copy

    ws = windows(3)
    st = Store(write_store(tmp_path / "s.h5", INFO, ws))
    clone = copy.deepcopy(st)
    assert clone[1].equals(ws[1])
    st.close()
    clone.close()
    assert os.path.exists(tmp_path / "s.h5")


def test_wide_node_attributes_are_chunked_for_random_access(tmp_path):
    """A random read decompresses one chunk per array: with d_v = 592 (SEAN's robot) a chunk of
    the usual 4,096 rows would be 9.7 MB, larger than the chunk cache, read again every window."""
    import dataclasses

    info = dataclasses.replace(INFO, node_attr_dim=592)
    rng = np.random.default_rng(0)
    ws = []
    for w in range(40):
        s = make_window(rng, w)
        s.node_attrs = rng.normal(size=(s.num_agents, 592)).astype(np.float32)
        ws.append(s)
    write_store(tmp_path / "wide.h5", info, ws)
    with h5py.File(tmp_path / "wide.h5") as f:
        ds = f["agent/node_attrs"]
        assert np.prod(ds.chunks) * ds.dtype.itemsize <= 1 << 20
    with Store(tmp_path / "wide.h5") as st:
        for w in (3, 39, 0):
            np.testing.assert_array_equal(st[w].node_attrs, ws[w].node_attrs)


# --------------------------------------------------------------------------- chunk cache

class _CountingFile:
    """A read-only file object for h5py's fileobj driver that counts the bytes HDF5 reads."""

    def __init__(self, path):
        self.f = open(path, "rb")
        self.read_bytes = 0

    def seek(self, *a):
        return self.f.seek(*a)

    def tell(self):
        return self.f.tell()

    def read(self, n):
        b = self.f.read(n)
        self.read_bytes += len(b)
        return b

    def flush(self):
        pass

    def truncate(self, *a):
        raise OSError("read-only")

    def write(self, b):
        raise OSError("read-only")


def _bytes_read(path, order):
    """Bytes HDF5 reads from the file while a store reads windows in ``order``."""
    st = Store(path)
    counting = _CountingFile(path)
    st.close()
    st._h5, st._ds = h5py.File(counting, "r"), {}
    try:
        for i in order:
            st[int(i)]
    finally:
        st._h5.close()
        counting.f.close()
    return counting.read_bytes


def test_chunk_cache_reads_each_chunk_once(tmp_path, monkeypatch):
    """Each ragged array's cache is sized from its own chunks: a small array is cached whole, so
    even windows read in random order (shuffled batches) read the file about once; a large one
    keeps four chunks, enough for windows read in order; a cache smaller than a chunk reads a
    chunk again for every window."""
    import dataclasses

    import stars.store as store_mod
    from stars.store import CACHE_CHUNKS, chunk_cache

    info = dataclasses.replace(INFO, node_attr_dim=592)
    rng = np.random.default_rng(0)
    ws = []
    for w in range(400):
        s = make_window(rng, w, n=6)
        s.node_attrs = rng.normal(size=(s.num_agents, 592)).astype(np.float32)
        ws.append(s)
    path = write_store(tmp_path / "wide.h5", info, ws)
    size = os.path.getsize(path)
    in_order, shuffled = np.arange(len(ws)), np.random.default_rng(1).permutation(len(ws))
    with Store(path) as st:
        ds = st._dataset("agent/node_attrs")
        chunk = int(np.prod(ds.chunks)) * 4
        n_chunks = -(-ds.shape[0] // ds.chunks[0])
        assert n_chunks > CACHE_CHUNKS  # so that "whole" and "four chunks" differ here
        assert chunk_cache(ds)[0] == n_chunks * chunk
        assert ds.id.get_access_plist().get_chunk_cache()[1] == n_chunks * chunk
    assert _bytes_read(path, shuffled) <= 1.05 * size
    monkeypatch.setattr(store_mod, "CACHE_WHOLE_BYTES", 0)  # as for a large store
    with Store(path) as st:
        assert chunk_cache(st._dataset("agent/node_attrs"))[0] == CACHE_CHUNKS * chunk
    assert _bytes_read(path, in_order) <= 1.05 * size
    assert _bytes_read(path, shuffled) > 1.5 * size
    monkeypatch.setattr(store_mod, "chunk_cache", lambda ds: (16, 401))
    assert _bytes_read(path, in_order) > 5 * size


# --------------------------------------------------------------------------- checks by value

def _edit(path, fn):
    with h5py.File(path, "r+") as h5:
        fn(h5)


def _replace(h5, name, data):
    del h5[name]
    h5.create_dataset(name, data=data)


def _good(tmp_path, n=12):
    ws = windows(n)
    return write_store(tmp_path / "s.h5", INFO, ws), ws


def test_written_stores_pass_the_full_check(tmp_path):
    path, _ = _good(tmp_path, 40)
    with Store(path) as st:
        assert st.check_values() == []
        assert st.validate() is st


def _set(name, row_of, value):
    """An edit setting one entry of dataset ``name``; ``row_of(store)`` gives its row."""
    def edit(path):
        with Store(path) as st:
            row = row_of(st)
        _edit(path, lambda h5: h5[name].__setitem__(row, value))
    return edit


# (id, edit, dataset, count, first) - counts and positions worked out from the edit
VALUE_CASES = [
    ("type-code", _set("agent/tau", lambda st: st._agent_off[3] + 1, 9), "agent/tau", 1, "window 3, agent 1, code 9"),
    ("negative-type-code", _set("agent/tau", lambda st: st._agent_off[0], -1), "agent/tau", 1,
     "window 0, agent 0, code -1"),
    ("nan-track", _set("step/tracks", lambda st: (st._step_off[5] + 0 * st.num_steps[5] + 0, 1), np.nan),
     "step/tracks", 1, "window 5, agent 0, step 0"),
    ("node-label", _set("agent/node_labels", lambda st: (st._agent_off[2] + 1, 0), 3), "agent/node_labels", 1,
     "window 2, agent 1, value 3"),
    ("pair-label", _set("pair/labels", lambda st: (st._pair_off[4] + 1, 0), 5), "pair/labels", 1,
     "window 4, pair (0, 1), value 5"),
    ("node-attrs", _set("agent/node_attrs", lambda st: (st._agent_off[1], 1), np.inf), "agent/node_attrs", 1,
     "window 1, agent 0"),
    ("lonely-window", lambda p: _edit(p, lambda h5: h5["step/valid"].__setitem__(
        slice(0, int(h5["window/step_offset"][1])), False)), "step/valid", 1, "window 0"),
]


@pytest.mark.parametrize("case", VALUE_CASES, ids=[c[0] for c in VALUE_CASES])
def test_full_check_names_the_bad_value(tmp_path, case):
    _, edit, dataset, count, first = case
    path, _ = _good(tmp_path)
    edit(path)
    with Store(path) as st:  # opening checks only the layout: these pass it
        problems = st.check_values()
        assert [(p.dataset, p.count) for p in problems] == [(dataset, count)]
        assert problems[0].first.startswith(first)
        with pytest.raises(UserError, match=f"s.h5: invalid store: {dataset}: {count} "):
            st.validate()


def test_values_at_invalid_steps_and_of_absent_labels_are_not_checked(tmp_path):
    ws = windows(6)
    ws[2].valid[1, 0] = False
    ws[2].valid[0, 0] = True
    path = write_store(tmp_path / "s.h5", INFO, ws)
    with Store(path) as st:
        row = st._step_off[2] + 1 * st.num_steps[2] + 0
        no_label = int(np.flatnonzero(~st._has_node[:, 1])[0])  # 'observed' is never given
        arow = st._agent_off[no_label]
    _edit(path, lambda h5: h5["step/tracks"].__setitem__((row, 0), np.nan))
    _edit(path, lambda h5: h5["agent/node_labels"].__setitem__((arow, 1), 99))
    with Store(path) as st:
        assert st.check_values() == []
        assert np.isfinite(st[2].tracks).all()  # the reader zeroes invalid steps


LAYOUT_CASES = [
    ("string-tracks", lambda h5: _replace(h5, "step/tracks", np.full(h5["step/tracks"].shape, b"x", "S1")),
     "step/tracks has dtype |S1, expected floating-point"),
    ("tau-2d", lambda h5: _replace(h5, "agent/tau", np.stack([h5["agent/tau"][()]] * 2, 1)), "agent/tau has shape"),
    ("valid-as-float", lambda h5: _replace(h5, "step/valid", h5["step/valid"][()].astype(np.float32)),
     "step/valid has dtype float32, expected bool"),
    ("graph-label-99", lambda h5: h5["window/graph_labels"].__setitem__((4, 0), 99),
     "window/graph_labels: 1 'competence' labels outside -1..1 (first: window 4, value 99)"),
    ("rate-zero", lambda h5: h5["window/rate"].__setitem__(3, 0.0), "window/rate: 1 rates are not positive"),
    ("t0-nan", lambda h5: h5["window/t0"].__setitem__(1, np.nan), "window/t0: 1 start times are not finite"),
    ("info-not-json", lambda h5: h5.attrs.__setitem__("info", "{"), "dataset info attribute unreadable"),
    ("info-wrong-types", lambda h5: h5.attrs.__setitem__("info", '{"name": 1, "agent_types": 3}'),
     "dataset info attribute unreadable"),
    ("info-without-robot", lambda h5: h5.attrs.__setitem__("info", INFO.to_json().replace('"robot"', '"car"')),
     "dataset info attribute unreadable (RecordError"),
    ("split-rule-garbage", lambda h5: h5.attrs.__setitem__("split_rule", "[1,"), "split_rule attribute unreadable"),
    ("num-windows-text", lambda h5: h5.attrs.__setitem__("num_windows", "many"), "num_windows attribute"),
    ("num-steps-missing", lambda h5: h5.__delitem__("window/num_steps"), "window/num_steps is missing"),
    ("has-labels-flat", lambda h5: _replace(h5, "window/has_node_labels", h5["window/has_node_labels"][()].reshape(-1)),
     "window/has_node_labels has shape"),
    ("groups-not-names", lambda h5: _replace(h5, "groups", np.frombuffer(b"[1, 2]", np.uint8)),
     "groups is not a JSON list of names"),
]


@pytest.mark.parametrize("case", LAYOUT_CASES, ids=[c[0] for c in LAYOUT_CASES])
def test_opening_refuses_a_wrong_layout_in_one_line(tmp_path, case):
    _, edit, message = case
    path, _ = _good(tmp_path)
    _edit(path, edit)
    with pytest.raises(UserError) as e:
        Store(path)
    assert str(e.value).startswith(f"{path}: corrupt store: ")
    assert message in str(e.value) and "\n" not in str(e.value)


def test_unreadable_window_metadata_is_a_user_error(tmp_path):
    path, _ = _good(tmp_path)
    _edit(path, lambda h5: h5["meta"].__setitem__(slice(0, 3), np.frombuffer(b"\xff\xfe{", np.uint8)))
    with Store(path) as st:
        with pytest.raises(UserError, match="window 0: meta unreadable"):
            st[0]
        assert st[1].meta == {"w": 1, "who": ["a", "b"], "x": 0.25}
        assert [p.dataset for p in st.check_values()] == ["meta"]


def test_merge_refuses_invalid_values_before_writing(tmp_path):
    ws = windows(6)
    a = write_store(tmp_path / "a.h5", INFO, ws[:3])
    b = write_store(tmp_path / "b.h5", INFO, ws[3:])
    with Store(b) as st:
        row = st._agent_off[1]
    _edit(b, lambda h5: h5["agent/tau"].__setitem__(row, 5))
    with pytest.raises(UserError, match=r"b\.h5: invalid store: agent/tau: 1 type codes .*window 1, agent 0, code 5"):
        merge_stores([a, b], tmp_path / "m.h5")
    assert not (tmp_path / "m.h5").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.h5", "b.h5"]


def test_negative_split_seeds_are_refused(tmp_path):
    from stars.store import assign_splits

    with pytest.raises(UserError, match="split seed: expected a whole number >= 0, got -1"):
        assign_splits(["a", "b"], seed=-1)
    with pytest.raises(UserError, match="split seed"):
        write_store(tmp_path / "x.h5", INFO, windows(2), seed=-3)
    path, _ = _good(tmp_path)
    with pytest.raises(UserError, match="split seed"):
        merge_stores([path], tmp_path / "m.h5", seed=-1)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.h5"]


def test_full_disk_while_writing_a_store_stops_early_and_leaves_nothing(tmp_path, monkeypatch):
    """The writer checks for a failed write after every block of windows, so a full disk stops
    it there (the simulator behind it stops too) instead of after the whole stream."""
    import errno

    import stars.io as sio

    def full(fd, data, offset):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(sio, "_pwrite", full)
    consumed = []

    def stream():
        for w in windows(3 * FLUSH_WINDOWS, labels=False):
            consumed.append(1)
            yield w

    with pytest.raises(OSError) as e:
        write_store(tmp_path / "s.h5", INFO, stream())
    assert e.value.errno == errno.ENOSPC and e.value.filename == str(tmp_path / "s.h5")
    assert len(consumed) < 3 * FLUSH_WINDOWS
    assert list(tmp_path.iterdir()) == []
