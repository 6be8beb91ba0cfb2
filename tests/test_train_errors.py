"""Run folders and pretraining options under bad input: every corrupt run file and bad option is
one line naming it (exit 2, no traceback, no file changed); the Run dataclass; deterministic
checkpoint bytes; non-finite losses and latents stop with one line; interrupts say what is kept."""

import hashlib
import json
import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from stars.cli import main
from stars.errors import UserError
from stars.model.testing import random_scenarios, synthetic_info
from stars.store import write_store
from stars.train import Run, load_run, pretrain

torch.set_num_threads(1)


def digest(folder: Path) -> dict:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def one_line_error(capsys, *names):
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "error:" in err and "Traceback" not in err, err
    for n in names:
        assert n in err, (n, err)
    return err


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    info = synthetic_info("alpha", d_v=5, robot_attrs=True, window_steps=8)
    return write_store(tmp_path_factory.mktemp("store") / "a.h5", info, random_scenarios(20, info, 8, seed=1),
                       split_fractions=(0.6, 0.2, 0.2), seed=0)


@pytest.fixture(scope="module")
def run(store, tmp_path_factory):
    return pretrain([str(store)], "tiny-he", tmp_path_factory.mktemp("run") / "run", seed=0, epochs=2, progress=False)


# --------------------------------------------------------------------------- the Run dataclass

def test_load_run_returns_a_run_with_its_files_parsed(run):
    r = load_run(run)
    assert isinstance(r, Run) and r.path == run and not r.model.training
    meta = json.loads((run / "run.json").read_text())
    assert r.meta == meta and r.seed == 0 and r.data == meta["data"]
    assert r.config.to_dict() == json.loads((run / "config.json").read_text())
    assert [s.to_dict() for s in r.specs] == meta["datasets"] and r.dataset_names == ["alpha"]
    assert r.scaler.to_dict() == json.loads((run / "scaler.json").read_text())
    best_epochs = [m["epoch"] for m in map(json.loads, (run / "metrics.jsonl").read_text().splitlines()) if m["best"]]
    assert r.checkpoint == run / "checkpoints" / "best.pt" and r.epoch == best_epochs[-1]
    # the weights are best.pt's
    best = torch.load(run / "checkpoints" / "best.pt", weights_only=True)["model"]
    assert all(torch.equal(v, best[k]) for k, v in r.model.state_dict().items())
    last = load_run(run, "last")
    assert last.checkpoint.name == "last.pt" and last.epoch == 1
    # code written against the old 4-tuple keeps working
    model, cfg, scaler, infos = r
    assert model is r.model and cfg is r.config and scaler is r.scaler and infos is r.infos and r[1] is r.config


def test_load_run_falls_back_to_last_without_best(run, tmp_path):
    d = tmp_path / "r"
    shutil.copytree(run, d)
    (d / "checkpoints" / "best.pt").unlink()
    assert load_run(d).checkpoint == d / "checkpoints" / "last.pt"


# --------------------------------------------------------------------------- corrupt run files

def _write(rel, data):
    def f(d):
        (d / rel).write_bytes(data(d) if callable(data) else data)
    return f


def _tensor(rel):
    return lambda d: torch.save(torch.zeros(3), d / rel)


def _drop(rel, key):
    def f(d):
        s = torch.load(d / rel, weights_only=True)
        s.pop(key)
        torch.save(s, d / rel)
    return f


def _half(rel):
    return _write(rel, lambda d: (d / rel).read_bytes()[: (d / rel).stat().st_size // 2])


class _Boom:
    def __reduce__(self):
        return (print, ("this must never run",))


CORRUPT = {
    "empty best.pt": ("checkpoints/best.pt", _write("checkpoints/best.pt", b"")),
    "truncated best.pt": ("checkpoints/best.pt", _half("checkpoints/best.pt")),
    "tensor as best.pt": ("checkpoints/best.pt", _tensor("checkpoints/best.pt")),
    "pickle with code as best.pt": ("checkpoints/best.pt", _write("checkpoints/best.pt", pickle.dumps(_Boom()))),
    "best.pt of another model": ("checkpoints/best.pt", lambda d: torch.save(
        {"model": {"w": torch.zeros(2)}}, d / "checkpoints/best.pt")),
    "empty last.pt": ("checkpoints/last.pt", _write("checkpoints/last.pt", b"")),
    "truncated last.pt": ("checkpoints/last.pt", _half("checkpoints/last.pt")),
    "tensor as last.pt": ("checkpoints/last.pt", _tensor("checkpoints/last.pt")),
    "last.pt without optimizer": ("checkpoints/last.pt", _drop("checkpoints/last.pt", "optimizer")),
    "config.json not JSON": ("config.json", _write("config.json", b"{not json")),
    "config.json a list": ("config.json", _write("config.json", b"[1, 2]")),
    "config.json bad value": ("config.json", _write("config.json", b'{"d_hidden": "abc"}')),
    "config.json unknown field": ("config.json", _write("config.json", b'{"colour": 1}')),
    "missing run.json": ("run.json", lambda d: (d / "run.json").unlink()),
    "run.json without datasets": ("run.json", _write("run.json", b'{"seed": 0}')),
    "truncated run.json": ("run.json", _half("run.json")),
    "scaler.json foreign": ("scaler.json", _write("scaler.json", b"{}")),
}
# load_run reads best.pt (not last.pt); --resume reads every file
LOAD = [k for k in CORRUPT if "last.pt" not in k]


def _corrupt(run, tmp_path, case):
    d = tmp_path / "run"
    shutil.copytree(run, d)
    name, mutate = CORRUPT[case]
    mutate(d)
    return d, name


@pytest.mark.parametrize("case", LOAD)
def test_corrupt_run_file_is_one_line_for_load_run(run, store, tmp_path, capsys, case):
    d, name = _corrupt(run, tmp_path, case)
    before = digest(d)
    out = tmp_path / "lat.h5"
    assert main(["encode", "--run", str(d), "--data", str(store), "--out", str(out)]) == 2
    one_line_error(capsys, str(d / name))
    assert digest(d) == before and not out.exists()
    assert "this must never run" not in capsys.readouterr().out


@pytest.mark.parametrize("case", list(CORRUPT))
def test_corrupt_run_file_is_one_line_for_resume(run, store, tmp_path, capsys, case):
    d, name = _corrupt(run, tmp_path, case)
    before = digest(d)
    assert main(["pretrain", "--data", str(store), "--config", "tiny-he", "--out", str(d), "--resume",
                 "--epochs", "3", "--no-progress"]) == 2
    one_line_error(capsys, str(d / name))
    assert digest(d) == before


def test_metrics_log_corrupt_is_one_line_for_resume(run, store, tmp_path, capsys):
    d = tmp_path / "run"
    shutil.copytree(run, d)
    (d / "metrics.jsonl").write_text("garbage\n")
    before = digest(d)
    assert main(["pretrain", "--data", str(store), "--out", str(d), "--resume", "--epochs", "3", "--no-progress"]) == 2
    one_line_error(capsys, str(d / "metrics.jsonl"))
    assert digest(d) == before


# --------------------------------------------------------------------------- bad options

BAD_PRETRAIN = {
    "--set d_hidden=abc": (["--set", "d_hidden=abc"], "d_hidden"),
    "--set d_hidden=-4": (["--set", "d_hidden=-4"], "d_hidden"),
    "--set lr=NaN": (["--set", "lr=NaN"], "lr"),
    "--set batch_size=0": (["--set", "batch_size=0"], "batch_size"),
    "--set epochs=ten": (["--set", "epochs=ten"], "epochs"),
    "--set amp=1": (["--set", "amp=1"], "amp"),
    "--set colour=red": (["--set", "colour=red"], "colour"),
    "--epochs 0": (["--epochs", "0"], "--epochs"),
    "--threads -1": (["--threads", "-1"], "--threads"),
    "--threads 0": (["--threads", "0"], "--threads"),
    "--device bogus": (["--device", "bogus"], "--device"),
    "--resume without a run": (["--resume"], "--resume"),
}


@pytest.mark.parametrize("case", list(BAD_PRETRAIN))
def test_bad_pretrain_option_is_refused_before_anything_is_written(store, tmp_path, capsys, case):
    extra, name = BAD_PRETRAIN[case]
    out = tmp_path / "new"
    assert main(["pretrain", "--data", str(store), "--config", "tiny-he", "--out", str(out), "--no-progress",
                 *extra]) == 2
    one_line_error(capsys, name)
    assert not out.exists()


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a GPU")
def test_device_cuda_without_a_gpu_is_refused_before_the_run_folder(store, tmp_path, capsys):
    out = tmp_path / "new"
    assert main(["pretrain", "--data", str(store), "--config", "tiny-he", "--out", str(out), "--device", "cuda"]) == 2
    one_line_error(capsys, "--device cuda")
    assert not out.exists()


@pytest.mark.parametrize("extra", [["--batch-size", "0"], ["--batch-size", "-2"], ["--threads", "0"]])
def test_bad_encode_option(run, store, tmp_path, capsys, extra):
    out = tmp_path / "lat.h5"
    assert main(["encode", "--run", str(run), "--data", str(store), "--out", str(out), *extra]) == 2
    one_line_error(capsys, extra[0])
    assert not out.exists()


def test_resume_refuses_a_changed_config_and_reports_nothing_to_do(run, store, tmp_path, capsys):
    d = tmp_path / "run"
    shutil.copytree(run, d)
    before = digest(d)
    with pytest.raises(UserError, match="d_hidden"):
        pretrain([str(store)], "tiny-he", d, resume=True, overrides={"d_hidden": 32}, progress=False)
    assert main(["pretrain", "--data", str(store), "--out", str(d), "--resume", "--epochs", "2", "--no-progress"]) == 0
    assert "nothing to train" in capsys.readouterr().out
    assert digest(d) == before
    with pytest.raises(UserError, match="epochs"):
        pretrain([str(store)], "tiny-he", tmp_path / "zero", epochs=0, progress=False)


# --------------------------------------------------------------------------- bytes, NaN, interrupts

def test_checkpoint_bytes_are_identical_between_identical_runs(store, tmp_path):
    a = pretrain([str(store)], "tiny-he", tmp_path / "a", seed=1, epochs=2, progress=False)
    b = pretrain([str(store)], "tiny-he", tmp_path / "b", seed=1, epochs=2, progress=False)
    for name in ("checkpoints/best.pt", "checkpoints/last.pt", "config.json", "scaler.json"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


def test_non_finite_loss_stops_with_one_line(store, tmp_path, capsys):
    out = tmp_path / "diverged"
    # AdamW steps of ~lr whatever the gradient: weights of 1e30 overflow the first epoch
    assert main(["pretrain", "--data", str(store), "--config", "tiny-he", "--out", str(out), "--no-progress",
                 "--set", "lr=1e30"]) == 2
    one_line_error(capsys, "not finite", "epoch 1")
    assert not (out / "checkpoints").exists() and not (out / "metrics.jsonl").exists()


def test_non_finite_loss_keeps_the_last_finite_epoch(store, tmp_path, monkeypatch):
    from stars.train import loop

    one = pretrain([str(store)], "tiny-he", tmp_path / "one", seed=2, epochs=1, progress=False)
    real = loop.train_step

    def poisoned(model, opt, grad_scaler, batch, beta, *a, **k):
        losses = real(model, opt, grad_scaler, batch, beta, *a, **k)
        if model.training and beta > 0.006:  # tiny-he: beta 0.005 in epoch 0, 0.01 from epoch 1
            losses = dict(losses, total=losses["total"] * float("nan"))
        return losses

    monkeypatch.setattr(loop, "train_step", poisoned)
    with pytest.raises(UserError, match="epoch 2: the training loss is not finite"):
        pretrain([str(store)], "tiny-he", tmp_path / "nan", seed=2, epochs=3, progress=False)
    # epoch 1's checkpoint, byte for byte as an uninterrupted one-epoch run writes it
    for name in ("checkpoints/last.pt", "checkpoints/best.pt"):
        assert (tmp_path / "nan" / name).read_bytes() == (one / name).read_bytes(), name
    assert len((tmp_path / "nan" / "metrics.jsonl").read_text().splitlines()) == 1


def test_encode_refuses_non_finite_latents(run, store, tmp_path):
    from stars.encode import encode_store

    r = load_run(run)
    with torch.no_grad():
        for p in r.model.parameters():
            p.fill_(float("nan"))
    with pytest.raises(UserError, match="latents are not finite"):
        encode_store(r, store)


@pytest.mark.parametrize("terminated", [False, True])
def test_interrupt_message_says_what_is_kept(store, tmp_path, monkeypatch, capsys, terminated):
    from stars.cli import Terminated
    from stars.train import loop

    real = loop.train_step

    def interrupted(model, opt, grad_scaler, batch, beta, *a, **k):
        if beta > 0.006:  # the second epoch
            raise Terminated() if terminated else KeyboardInterrupt()
        return real(model, opt, grad_scaler, batch, beta, *a, **k)

    monkeypatch.setattr(loop, "train_step", interrupted)
    out = tmp_path / "run"
    argv = ["pretrain", "--data", str(store), "--config", "tiny-he", "--out", str(out), "--epochs", "3", "--no-progress"]
    assert main(argv) == (143 if terminated else 130)
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--resume" in err and "is kept" in err, err
    assert (out / "checkpoints" / "last.pt").exists()
    monkeypatch.setattr(loop, "train_step", real)
    assert main(argv + ["--resume"]) == 0
    assert len((out / "metrics.jsonl").read_text().splitlines()) == 3


def test_interrupt_before_the_first_epoch_says_so(store, tmp_path, monkeypatch, capsys):
    from stars.train import loop

    def interrupted(*a, **k):
        raise KeyboardInterrupt()

    monkeypatch.setattr(loop, "train_step", interrupted)
    out = tmp_path / "run"
    assert main(["pretrain", "--data", str(store), "--config", "tiny-he", "--out", str(out), "--no-progress"]) == 130
    err = capsys.readouterr().err
    assert "before the first epoch finished" in err and "without --resume" in err, err
    assert not (out / "checkpoints").exists()
    assert np.all([(out / n).exists() for n in ("config.json", "run.json", "scaler.json")])
