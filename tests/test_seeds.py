"""``stars pretrain --seeds``: K runs that differ only in their seed, an index listing them,
``seed_runs`` to find them, ``--resume`` per seed run, and refusals before anything is written."""

import hashlib
import json
import shutil

import pytest
import torch

from stars.cli import main
from stars.errors import UserError
from stars.model.testing import random_scenarios, synthetic_info
from stars.store import write_store
from stars.train import load_run
from stars.train.runs import seed_runs
from stars.train.seeds import parse_seeds

torch.set_num_threads(1)


def sha(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def tree(folder):
    return {str(p.relative_to(folder)): sha(p) for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    info = synthetic_info("alpha", d_v=5, robot_attrs=True, window_steps=8)
    return write_store(tmp_path_factory.mktemp("seeds") / "a.h5", info, random_scenarios(20, info, 8, seed=1),
                       split_fractions=(0.6, 0.2, 0.2), seed=0)


@pytest.fixture(scope="module")
def seeds_dir(store, tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "he"
    assert main(["pretrain", "--data", str(store), "--config", "tiny-he", "--out", str(out), "--seeds", "3",
                 "--epochs", "1", "--no-progress"]) == 0
    return out


def test_parse_seeds():
    assert parse_seeds("3") == [0, 1, 2]
    assert parse_seeds("2", base=5) == [5, 6]
    assert parse_seeds("4,1,7") == [4, 1, 7]
    for bad, needle in [("0", "at least 1"), ("1,1", "given twice"), ("x", "expected a count"),
                        ("1,-2", "-2"), ("", "expected a count")]:
        with pytest.raises(UserError, match=needle):
            parse_seeds(bad)
    with pytest.raises(UserError, match="--seed 3 together"):
        parse_seeds("0,1", base=3)


def test_seed_runs_differ_only_in_their_seed(seeds_dir, store):
    index = json.loads((seeds_dir / "seeds.json").read_text())
    assert index["seeds"] == [0, 1, 2] and index["runs"] == ["seed-0", "seed-1", "seed-2"]
    assert index["datasets"] == ["alpha"]
    runs = seed_runs(seeds_dir)
    assert runs == [seeds_dir / "seed-0", seeds_dir / "seed-1", seeds_dir / "seed-2"]
    configs = {(r / "config.json").read_bytes() for r in runs}
    assert len(configs) == 1 and json.loads(configs.pop()) == index["config"]
    metas = [json.loads((r / "run.json").read_text()) for r in runs]
    assert [m.pop("seed") for m in metas] == [0, 1, 2]
    assert metas[0] == metas[1] == metas[2]  # everything but the seed
    assert len({(r / "scaler.json").read_bytes() for r in runs}) == 1  # the scaler does not depend on the seed
    loaded = [load_run(r) for r in runs]
    for a, b in [(0, 1), (0, 2), (1, 2)]:
        sa, sb = loaded[a].model.state_dict(), loaded[b].model.state_dict()
        assert sa.keys() == sb.keys()
        differing = [k for k in sa if sa[k].is_floating_point() and not torch.equal(sa[k], sb[k])]
        assert len(differing) > len(sa) // 2, (a, b, len(differing))
    # a seed run equals the single run of that seed, byte for byte
    single = seeds_dir.parent / "single-1"
    assert main(["pretrain", "--data", str(store), "--config", "tiny-he", "--out", str(single), "--seed", "1",
                 "--epochs", "1", "--no-progress"]) == 0
    assert sha(single / "checkpoints" / "last.pt") == sha(seeds_dir / "seed-1" / "checkpoints" / "last.pt")


def test_seed_runs_of_a_single_run_and_of_bad_folders(seeds_dir, tmp_path):
    assert seed_runs(seeds_dir / "seed-2") == [seeds_dir / "seed-2"]
    with pytest.raises(UserError, match="not found"):
        seed_runs(tmp_path / "nothing")
    with pytest.raises(UserError, match="seeds.json"):
        seed_runs(tmp_path)
    broken = tmp_path / "broken"
    shutil.copytree(seeds_dir, broken)
    shutil.rmtree(broken / "seed-1" / "checkpoints")
    with pytest.raises(UserError, match="seed-1.*has not finished an epoch.*--resume"):
        seed_runs(broken)
    (broken / "seeds.json").write_text('{"format": "stars-seed-runs/1", "seeds": [0, 0], "runs": ["a", "b"]}')
    with pytest.raises(UserError, match="seeds.json: not a STARS seed-run index"):
        seed_runs(broken)


def test_load_run_on_the_seed_folder_names_a_seed_run(seeds_dir, capsys, tmp_path):
    assert main(["encode", "--run", str(seeds_dir), "--data", str(seeds_dir / ".." / "x.h5"),
                 "--out", str(tmp_path / "l.h5")]) == 2
    err = capsys.readouterr().err
    assert "a folder of 3 pretraining seed runs" in err and "seed-0" in err


def test_resume_continues_every_seed_run_and_starts_the_missing_one(seeds_dir, store, tmp_path, capsys):
    d = tmp_path / "he"
    shutil.copytree(seeds_dir, d)
    seed2 = tree(d / "seed-2")
    shutil.rmtree(d / "seed-2")  # as if interrupted before seed 2 began
    # without --seeds: the index's seeds; seed 2 starts with the index's configuration, not the default preset
    assert main(["pretrain", "--data", str(store), "--out", str(d), "--resume", "--epochs", "2", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert out.count("epochs 2-2; 2 in all") == 2 and "(2 epochs;" in out
    for s in (0, 1, 2):
        assert len((d / f"seed-{s}" / "metrics.jsonl").read_text().splitlines()) == 2
    assert json.loads((d / "seed-2" / "config.json").read_text())["name"] == "tiny-he"
    # seed 2 trained for 2 epochs from scratch; its first epoch equals the original one
    first = json.loads((d / "seed-2" / "metrics.jsonl").read_text().splitlines()[0])
    orig = json.loads((seeds_dir / "seed-2" / "metrics.jsonl").read_text().splitlines()[0])
    assert first["train"] == orig["train"] and tree(d / "seed-2") != seed2
    # and a resumed seed run equals one trained for 2 epochs at once
    once = tmp_path / "once"
    assert main(["pretrain", "--data", str(store), "--config", "tiny-he", "--out", str(once), "--seeds", "0,1",
                 "--epochs", "2", "--no-progress"]) == 0
    for s in (0, 1):
        assert sha(once / f"seed-{s}" / "checkpoints" / "last.pt") == sha(d / f"seed-{s}" / "checkpoints" / "last.pt")


@pytest.mark.parametrize("argv, needle", [
    (["--seeds", "3"], "already holds seed runs"),
    (["--seeds", "0,1,2,3", "--resume"], "lists seeds 0,1,2"),
    (["--seeds", "3", "--resume", "--set", "lr=0.5"], "lr=0.5 differs"),
    (["--seeds", "0,0"], "given twice"),
    (["--seeds", "0,1", "--seed", "4"], "together"),
])
def test_refusals_leave_the_folder_as_it_was(seeds_dir, store, capsys, argv, needle):
    before = tree(seeds_dir)
    assert main(["pretrain", "--data", str(store), "--config", "tiny-he", "--out", str(seeds_dir), *argv]) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1 and "Traceback" not in err
    assert tree(seeds_dir) == before


def test_seeds_into_a_single_run_folder_or_resume_without_index(seeds_dir, store, capsys, tmp_path):
    single = seeds_dir / "seed-0"
    before = tree(single)
    assert main(["pretrain", "--data", str(store), "--out", str(single), "--seeds", "2"]) == 2
    assert "already holds a run" in capsys.readouterr().err
    assert main(["pretrain", "--data", str(store), "--out", str(single), "--seeds", "2", "--resume"]) == 2
    assert "holds a single run: drop --seeds" in capsys.readouterr().err
    assert tree(single) == before
    assert main(["pretrain", "--data", str(store), "--out", str(tmp_path / "none"), "--seeds", "2",
                 "--resume"]) == 2
    assert "holds no seed runs" in capsys.readouterr().err and not (tmp_path / "none").exists()


def test_a_single_run_into_a_seed_folder_is_refused(seeds_dir, store, capsys):
    before = tree(seeds_dir)
    assert main(["pretrain", "--data", str(store), "--config", "tiny-he", "--out", str(seeds_dir)]) == 2
    assert "holds the seed runs" in capsys.readouterr().err
    assert tree(seeds_dir) == before
