"""stars.compat.check_compatible, the one run-store rule of encode, view and evaluate: agent types,
attribute dimension and flags, rate and steps (Ho: the window duration it resamples over), not
only the dataset name; --allow-transfer lets a Ho run (never a He run) read another dataset."""

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from stars.cli import main
from stars.compat import check_compatible
from stars.config import get_config
from stars.errors import UserError
from stars.model import DatasetSpec
from stars.model.testing import random_scenarios, synthetic_info
from stars.store import write_store
from stars.train import pretrain

torch.set_num_threads(1)

SYN = synthetic_info("synthetic", d_v=592, robot_attrs=True, window_steps=8)  # SEAN-style robot attributes
RENAMED = synthetic_info("synthetic", window_steps=8)  # named like it, without the 592 attributes


def fake_run(variant, *infos, steps=8):
    """What check_compatible reads of a Run: config, infos, specs, path."""
    cfg = get_config(f"tiny-{variant}")
    return SimpleNamespace(config=cfg, infos=list(infos), specs=[DatasetSpec.from_info(i, steps) for i in infos],
                           path="runs/x", model=None)


def fake_store(info, steps, rate=None):
    steps = np.asarray(steps)
    return SimpleNamespace(info=info, num_steps=steps, rates=np.full(len(steps), rate or info.rate), path="s.h5")


@pytest.mark.parametrize("variant", ["he", "ho"])
def test_the_same_dataset_passes_without_notes(variant):
    assert check_compatible(fake_run(variant, SYN), fake_store(SYN, [8, 8, 6])) == []
    assert check_compatible(fake_run(variant, SYN), SYN) == []


def test_a_renamed_store_without_the_attributes_is_refused_naming_fields_and_values():
    with pytest.raises(UserError) as e:
        check_compatible(fake_run("he", SYN), fake_store(RENAMED, [8]), allow_transfer=True)
    msg = str(e.value)
    assert msg.startswith("s.h5: dataset 'synthetic' is not the 'synthetic' the run runs/x was trained on")
    assert "node_attr_dim: run 592, store 0" in msg
    assert "has_attributes: run {'robot': True, 'human': False}, store {'robot': False, 'human': False}" in msg
    assert "STARS-He" in msg
    with pytest.raises(UserError, match="node_attr_dim: run 592, store 0.*pass --allow-transfer"):
        check_compatible(fake_run("ho", SYN), fake_store(RENAMED, [8]))
    notes = check_compatible(fake_run("ho", SYN), fake_store(RENAMED, [8]), allow_transfer=True)
    assert any("read as another dataset" in n for n in notes)
    assert any("no node attributes" in n and "width 592" in n for n in notes)


@pytest.mark.parametrize("change, needle", [
    (dict(rate=5.0), "rate: run 2.5, store 5"),
    (dict(window_steps=16), "window_steps: run 8, store 16"),
    (dict(agent_types=("human", "robot")), "agent_types: run ['robot', 'human'], store ['human', 'robot']"),
])
def test_he_compares_types_rate_and_steps(change, needle):
    info = dataclasses.replace(SYN, **change)
    with pytest.raises(UserError, match=needle.replace("[", r"\[").replace("]", r"\]")):
        check_compatible(fake_run("he", SYN), fake_store(info, [8]), allow_transfer=True)


def test_he_refuses_windows_longer_than_its_encoder():
    with pytest.raises(UserError, match=r"steps \(longest window\): run 8, store 12"):
        check_compatible(fake_run("he", SYN), fake_store(SYN, [8, 12]))


def test_ho_compares_the_window_duration_it_resamples_over():
    # 8 steps at 2.5 Hz and 32 steps at 10 Hz: both 3.2 s, resampled to the same num_steps
    fast = dataclasses.replace(SYN, rate=10.0, window_steps=32)
    notes = check_compatible(fake_run("ho", SYN), fake_store(fast, [32]))
    assert len(notes) == 1 and "resamples both to 8 steps over the same duration" in notes[0]
    # 4 steps at 2.5 Hz: 1.6 s against 3.2 s, a time step half as long after resampling
    short = dataclasses.replace(SYN, window_steps=4)
    with pytest.raises(UserError, match=r"window duration in s .*: run 3.2, store 1.6.*--allow-transfer"):
        check_compatible(fake_run("ho", SYN), fake_store(short, [4]))
    notes = check_compatible(fake_run("ho", SYN), fake_store(short, [4]), allow_transfer=True)
    assert any("time step differs by x0.5" in n for n in notes)
    # He has no resampling: the same two stores are another rate / another length
    with pytest.raises(UserError, match="rate: run 2.5, store 10"):
        check_compatible(fake_run("he", SYN), fake_store(fast, [8]))


def test_another_dataset_needs_allow_transfer_and_a_ho_run():
    other = synthetic_info("other", window_steps=8)
    with pytest.raises(UserError, match="'other' is not one the run runs/x was trained on.*--allow-transfer"):
        check_compatible(fake_run("ho", SYN), other)
    notes = check_compatible(fake_run("ho", SYN), other, allow_transfer=True)
    assert notes[0] == ("Transfer: the STARS-Ho run runs/x was pretrained on ['synthetic'] and reads dataset "
                        "'other' (allow transfer)")
    with pytest.raises(UserError, match="'other' is not one the run.*per-dataset encoders"):
        check_compatible(fake_run("he", SYN), other, allow_transfer=True)
    wide = synthetic_info("wide", d_v=600, robot_attrs=True, window_steps=8)
    with pytest.raises(UserError, match="node_attr_dim: run 592, store 600.*even with --allow-transfer"):
        check_compatible(fake_run("ho", SYN), wide, allow_transfer=True)


def test_a_tuple_without_infos_is_checked_on_the_model_specs():
    spec = DatasetSpec.from_info(SYN, 8)
    model = SimpleNamespace(datasets={"synthetic": spec})
    loaded = (model, get_config("tiny-he"), None, None)
    assert check_compatible(loaded, fake_store(dataclasses.replace(SYN, rate=5.0), [8])) == []  # rate unknown
    with pytest.raises(UserError, match="node_attr_dim: run 592, store 0"):
        check_compatible(loaded, fake_store(RENAMED, [8]))


# --------------------------------------------------------------------------- the verbs


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    d = tmp_path_factory.mktemp("compat")
    syn = write_store(d / "syn.h5", SYN, random_scenarios(14, SYN, 8, seed=1), split_fractions=(0.6, 0.2, 0.2))
    renamed = write_store(d / "renamed.h5", RENAMED, random_scenarios(6, RENAMED, 8, seed=2))
    other_info = synthetic_info("other", window_steps=8)
    other = write_store(d / "other.h5", other_info, random_scenarios(6, other_info, 8, seed=3))
    runs = {v: pretrain([str(syn)], f"tiny-{v}", d / v, seed=0, epochs=1, progress=False) for v in ("he", "ho")}
    return runs, syn, renamed, other


def one_line(capsys):
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    return err


def test_encode_refuses_the_renamed_store_and_needs_allow_transfer(trained, tmp_path, capsys):
    runs, syn, renamed, other = trained
    out = tmp_path / "lat.h5"
    for v in ("he", "ho"):
        assert main(["encode", "--run", str(runs[v]), "--data", str(renamed), "--out", str(out), "--no-progress"]) == 2
        assert "node_attr_dim: run 592, store 0" in one_line(capsys) and not out.exists()
    assert main(["encode", "--run", str(runs["ho"]), "--data", str(other), "--out", str(out), "--no-progress"]) == 2
    assert "pass --allow-transfer" in one_line(capsys) and not out.exists()
    assert main(["encode", "--run", str(runs["ho"]), "--data", str(other), "--out", str(out), "--no-progress",
                 "--allow-transfer"]) == 0
    assert "note: Transfer: the STARS-Ho run" in capsys.readouterr().err and out.exists()
    assert main(["encode", "--run", str(runs["ho"]), "--data", str(syn), "--out", str(tmp_path / "s.h5"),
                 "--no-progress"]) == 0


def test_view_applies_the_same_rule(trained, tmp_path, capsys):
    pytest.importorskip("rerun")
    runs, syn, renamed, other = trained
    out = tmp_path / "x.rrd"
    for v in ("he", "ho"):
        assert main(["view", str(renamed), "--run", str(runs[v]), "--out", str(out), "--no-progress"]) == 2
        assert "node_attr_dim: run 592, store 0" in one_line(capsys) and not out.exists()
    assert main(["view", str(other), "--run", str(runs["ho"]), "--out", str(out), "--no-progress"]) == 2
    assert "pass --allow-transfer" in one_line(capsys) and not out.exists()
    assert main(["view", str(other), "--run", str(runs["ho"]), "--out", str(out), "--no-progress",
                 "--allow-transfer", "--threads", "1"]) == 0
    assert "note: Transfer: the STARS-Ho run" in capsys.readouterr().err and out.exists()
    assert main(["view", str(other), "--run", str(runs["he"]), "--out", str(tmp_path / "y.rrd"),
                 "--allow-transfer"]) == 2
    assert "per-dataset encoders" in one_line(capsys)
