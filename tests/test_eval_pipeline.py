"""`stars evaluate` end to end on a toy store: determinism, shared subsets, wrong inputs."""

import json
import shutil

import numpy as np
import pytest
import torch

from evaluation.testing import write_toy_store
from stars.cli import main

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    from stars.train import pretrain

    d = tmp_path_factory.mktemp("eval")
    store = write_toy_store(d / "toy.h5", num=60)
    run = pretrain([str(store)], "tiny-he", d / "run-he", epochs=1, progress=False)
    return d, store, run


def _evaluate(d, store, run, out, extra=()):
    return main(["evaluate", "--run", str(run), "--data", str(store), "--seeds", "2",
                 "--fractions", "0.2", "1", "--baselines", "weighted-random", "random-encoder",
                 "--no-plots", "--no-progress", "--out", str(out), *extra])


def test_report_is_written_and_deterministic(toy):
    d, store, run = toy
    assert _evaluate(d, store, run, d / "rep1") == 0
    assert _evaluate(d, store, run, d / "rep2") == 0
    a, b = (d / "rep1" / "results.csv").read_bytes(), (d / "rep2" / "results.csv").read_bytes()
    assert a == b
    report = (d / "rep1" / "report.md").read_text()
    assert "| Method | 20% | 100% |" in report and "STARS-He" in report and "Weighted random" in report
    assert "stars evaluate" in report  # the exact command is recorded
    res = json.loads((d / "rep1" / "results.json").read_text())
    assert {"STARS-He", "Weighted random", "Random encoder (He)"} <= set(res["methods"])
    assert not (d / "rep1" / "plots").exists()  # --no-plots: no plots/ folder at all
    assert "plots/" not in report
    lines = a.decode().splitlines()
    assert lines[0] == "method,task,metric,fraction,seed,value"
    # method x task(2) x metrics x fractions(2) x seeds(2)
    assert len(lines) > 3 * 2 * 2 * 2


def test_every_method_sees_the_same_subsets(toy, monkeypatch):
    import evaluation.context as co
    import evaluation.experiment as ex
    import evaluation.methods as me

    seen = {}

    def spy(name, fn, pos_levels):
        def wrapped(*args, **kwargs):
            seen.setdefault(name, []).append(np.array(args[pos_levels]))
            return fn(*args, **kwargs)
        return wrapped

    monkeypatch.setattr(co, "fit_probes", spy("probe", co.fit_probes, 2))
    monkeypatch.setattr(me, "weighted_random", spy("random", me.weighted_random, 1))
    monkeypatch.setattr(me, "mlp_sweep", spy("mlp", me.mlp_sweep, 2))
    d, store, run = toy
    exp = ex.Experiment(data=str(store), runs=[str(run)], seeds=2, fractions=[0.2, 0.5, 1.0],
                        baselines=["weighted-random", "mlp"], latent_plots=False,
                        mlp={"max_epochs": 3}, edge_readout=False)  # one probe per task (edge rows:
    ex.run_experiment(exp, progress=False)           # tests/test_edge_readout_eval.py)
    # per task (cause, fast): the probe, the random baseline and the MLP got identical levels
    for k in range(2):
        np.testing.assert_array_equal(seen["probe"][k], seen["random"][k])
        np.testing.assert_array_equal(seen["probe"][k], seen["mlp"][k])
        masks = seen["probe"][k][:, :, None] <= np.arange(3)  # [S, n, F]
        assert (masks[..., :-1] <= masks[..., 1:]).all(), "subsets are nested"


def _err(capsys, argv):
    rc = main(argv)
    return rc, capsys.readouterr().err


def test_wrong_inputs_exit_2(toy, tmp_path, capsys):
    d, store, run = toy
    base = ["evaluate", "--data", str(store), "--out", str(tmp_path / "r"), "--no-progress"]
    empty = tmp_path / "norun"
    shutil.copytree(run, empty)
    shutil.rmtree(empty / "checkpoints")
    rc, err = _err(capsys, base + ["--run", str(empty)])
    assert rc == 2 and "no checkpoint" in err and "Traceback" not in err
    rc, err = _err(capsys, base + ["--run", str(run), "--tasks", "nonsense"])
    assert rc == 2 and "'nonsense'" in err and "cause" in err
    rc, err = _err(capsys, base + ["--run", str(run), "--fractions", "0.5", "1.5"])
    assert rc == 2 and "1.5" in err and "(0, 1]" in err
    other = write_toy_store(tmp_path / "other.h5", num=20, name="elsewhere")
    rc, err = _err(capsys, ["evaluate", "--data", str(other), "--out", str(tmp_path / "r"),
                            "--run", str(run), "--no-progress"])
    assert rc == 2 and "elsewhere" in err and "trained on" in err
    assert not (tmp_path / "r").exists()


def test_predictions_csv(tmp_path, capsys):
    p = tmp_path / "vlm.csv"
    p.write_text("item,method,prediction,reference\n"
                 "1,vlm,avoid,avoid;avoid;follow\n"
                 "2,vlm,follow,follow\n"
                 "3,vlm,not_consider,avoid;not_consider\n"
                 "4,vlm,avoid,follow\n")
    rc = main(["evaluate", "--predictions", str(p), "--out", str(tmp_path / "o")])
    assert rc == 0
    rows = json.loads((tmp_path / "o" / "predictions_scores.json").read_text())
    pa = next(r["value"] for r in rows if r["metric"] == "pa")
    assert pa == pytest.approx((2 / 3 + 1 + 1 / 2 + 0) / 4)
    # accuracy is against the majority answer; item 3's tie goes to the first listed (avoid)
    acc = next(r["value"] for r in rows if r["metric"] == "accuracy")
    assert acc == pytest.approx(2 / 4)


def test_predictions_bad_class(tmp_path, capsys):
    p = tmp_path / "bad.csv"
    p.write_text("prediction,reference\navoid,avoid\n")
    rc, err = _err(capsys, ["evaluate", "--predictions", str(p), "--classes", "follow"])
    assert rc == 2 and "avoid" in err


def test_tune_without_optuna(capsys):
    pytest.importorskip("evaluation.tune")
    try:
        import optuna  # noqa: F401
        pytest.skip("optuna is installed")
    except ImportError:
        pass
    rc, err = _err(capsys, ["tune", "--data", "x.h5", "--out", "runs/t"])
    assert rc == 2 and "pip install" in err and "tune" in err


def test_experiment_file(tmp_path):
    from evaluation.experiment import load_experiment
    from stars.errors import UserError

    (tmp_path / "sub").mkdir()
    f = tmp_path / "sub" / "e.toml"
    f.write_text('data = "../d.h5"\nruns = ["../runs/a"]\nseeds = 3\nfractions = [1.0, 0.1]\n'
                 'baselines = ["mlp"]\n[probe]\npatience = 5\n[[pretrain]]\nname = "x"\ndata = ["p.h5"]\n')
    exp = load_experiment(f)
    assert exp.data == str(tmp_path / "sub" / "../d.h5")
    assert exp.runs == [str(tmp_path / "sub" / "../runs/a")]
    assert exp.pretrain[0]["data"] == [str(tmp_path / "sub" / "p.h5")]
    assert exp.fractions == [0.1, 1.0] and exp.seed_list == [0, 1, 2] and exp.probe == {"patience": 5}
    f.write_text('data = "d.h5"\nbaselines = ["nope"]\n')
    with pytest.raises(UserError, match="nope"):
        load_experiment(f)
    f.write_text('data = "d.h5"\ncolour = 3\n')
    with pytest.raises(UserError, match="colour"):
        load_experiment(f)
    # the shipped example parses
    from pathlib import Path

    import evaluation

    shipped = sorted((Path(evaluation.__file__).parent / "experiments").glob("*.toml"))
    assert len(shipped) >= 9  # synthetic, navwareset, sim2real, eth_observed, eth_groups, pretraining_* (4)
    for path in shipped:
        exp = load_experiment(path)
        exp.validate(where=str(path))
        for r in exp.pretrain:  # pretraining presets exist
            from stars.config import get_config

            get_config(r["config"])
