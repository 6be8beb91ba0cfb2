"""Scenario record validation: every inconsistency names its field and index."""

import numpy as np
import pytest

from stars.errors import RecordError
from stars.record import DatasetInfo, Scenario

INFO = DatasetInfo(
    name="t",
    node_attr_dim=3,
    has_attributes={"robot": True},
    node_label_vocabs={"cause": ("a", "b")},
    graph_label_vocabs={"ok": ("low", "high")},
    pair_label_vocabs={"same_group": ("no", "yes")},
)


def make(**kw):
    n, t = 3, 4
    args = dict(
        tau=[0, 1, 1],
        tracks=np.zeros((n, t, 3)),
        valid=np.ones((n, t), bool),
        node_attrs=np.zeros((n, 3)),
        node_labels={"cause": [-1, 0, 1]},
        graph_labels={"ok": 1},
        pair_labels={"same_group": -np.ones((n, n))},
        group="g",
        rate=5.0,
    )
    args.update(kw)
    return Scenario(**args)


def test_valid_record_passes_and_canonicalises():
    s = make().validate(INFO)
    assert s.tracks.dtype == np.float32 and s.tau.dtype == np.int64
    assert s.num_agents == 3 and s.num_steps == 4 and s.duration == pytest.approx(0.8)
    assert INFO.has_attributes == {"robot": True, "human": False}
    assert INFO.has_attributes_mask(s.tau).tolist() == [True, False, False]
    assert DatasetInfo.from_json(INFO.to_json()) == INFO


def test_invalid_steps_are_zeroed():
    tracks = np.ones((3, 4, 3))
    valid = np.ones((3, 4), bool)
    valid[2, 1] = False
    s = make(tracks=tracks, valid=valid)
    assert not s.tracks[2, 1].any() and s.tracks[2, 0].all()


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(tau=[0], tracks=np.zeros((1, 4, 3)), valid=np.ones((1, 4), bool), node_attrs=np.zeros((1, 3)),
              node_labels={}, pair_labels={}), r"at least 2 agents"),
        (dict(tracks=np.zeros((3, 4, 2))), r"tracks: expected shape"),
        (dict(valid=np.ones((3, 5), bool)), r"valid: expected shape"),
        (dict(tau=[0, 1, 7]), r"tau\[2\]: unknown agent type code 7"),
        (dict(tracks=np.where(np.arange(3)[:, None, None] == 1, np.nan, np.zeros((3, 4, 3)))), r"tracks\[1, 0\]: non-finite"),
        (dict(valid=np.eye(3, 4, dtype=bool)), r"no step at which at least two agents"),
        (dict(node_attrs=np.zeros((3, 2))), r"node_attrs: expected shape"),
        (dict(node_labels={"cause": [0, 0, 2]}), r"node_labels\['cause'\]\[2\]: value 2"),
        (dict(node_labels={"other": [0, 0, 0]}), r"node_labels\['other'\]: not in"),
        (dict(graph_labels={"ok": 2}), r"graph_labels\['ok'\]: value 2"),
        (dict(pair_labels={"same_group": np.full((3, 3), 5)}), r"pair_labels\['same_group'\]\[0, 0\]"),
        (dict(rate=0.0), r"rate: must be a positive"),
        (dict(meta={"x": object()}), r"meta: not JSON"),
    ],
)
def test_validation_names_field(kw, match):
    with pytest.raises(RecordError, match=match):
        make(**kw).validate(INFO, where="file.csv window 3")


def test_nan_at_invalid_step_is_fine():
    tracks = np.zeros((3, 4, 3))
    tracks[2, 3] = np.nan
    valid = np.ones((3, 4), bool)
    valid[2, 3] = False
    make(tracks=tracks, valid=valid).validate(INFO)


def test_info_rejects_bad_vocabularies():
    with pytest.raises(RecordError, match="robot"):
        DatasetInfo(name="x", agent_types=("human", "dog"))
    with pytest.raises(RecordError, match="duplicate"):
        DatasetInfo(name="x", agent_types=("robot", "human", "human"))
    with pytest.raises(RecordError, match="unknown agent type"):
        DatasetInfo(name="x", has_attributes={"cat": True}, node_attr_dim=2)
    with pytest.raises(RecordError, match="node_attr_dim is 0"):
        DatasetInfo(name="x", has_attributes={"robot": True})


def test_equals_detects_differences():
    a, b = make(), make()
    assert a.equals(b)
    b.graph_labels["ok"] = 0
    assert not a.equals(b)
