"""stars.progress: a tqdm bar on a terminal, plain lines (never a carriage return) elsewhere,
nothing with --no-progress; and the verbs that use it (pretrain, encode) write no '\\r' to a log."""

import io
import re

import pytest
import torch

from stars import progress as P
from stars.cli import main
from stars.model.testing import random_scenarios, synthetic_info
from stars.store import write_store

torch.set_num_threads(1)


class Terminal(io.StringIO):
    def isatty(self):
        return True


class Clock:
    """A hand-driven clock: each call returns the current time; ``tick`` advances it."""

    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_terminal_gets_a_tqdm_bar_with_carriage_returns():
    # the discriminating case: the same call on a terminal does redraw with '\r'
    out = Terminal()
    for _ in P.progress(range(50), desc="work", stream=out):
        pass
    assert "\r" in out.getvalue() and "work" in out.getvalue()


def test_log_gets_plain_lines_at_the_interval_and_no_carriage_return():
    out, clock = io.StringIO(), Clock()
    bar = P.LineProgress(range(100), desc="epoch 1/3", unit="batch", stream=out, interval=10.0, clock=clock)
    for i in bar:
        clock.t = i * 1.0  # one batch per second: a line every 10 batches
        bar.set_postfix(loss=f"{i / 100:.2f}")
    text = out.getvalue()
    assert "\r" not in text
    lines = text.splitlines()
    # updates at t = 1..99 s (the clock is read after each batch): lines at 10, 20, ..., 90 s, then the closing one
    assert len(lines) == 9 + 1
    assert lines[0].startswith("epoch 1/3: 11/100 batch (11%), 10 s")
    assert lines[-1].startswith("epoch 1/3: 100/100 batch (100%), 99 s") and "loss=0.99" in lines[-1]


def test_a_task_shorter_than_the_interval_writes_nothing_and_off_writes_nothing():
    out = io.StringIO()
    for _ in P.progress(range(1000), desc="quick", stream=out, interval=3600):
        pass
    assert out.getvalue() == ""
    out = Terminal()
    bar = P.progress(range(10), stream=out, enabled=False)
    assert list(bar) == list(range(10)) and bar.n == 10
    bar.set_postfix(loss=1.0)
    assert out.getvalue() == ""


def test_manual_updates_without_an_iterable():
    out, clock = io.StringIO(), Clock()
    with P.LineProgress(total=4, desc="shards", unit="shard", stream=out, interval=0.0, clock=clock) as bar:
        for _ in range(4):
            clock.t += 2.0
            bar.update(1)
    lines = out.getvalue().splitlines()
    assert lines[:4] == [f"shards: {k}/4 shard ({25 * k}%), {2 * k} s, 0.5 shard/s" for k in range(1, 5)]
    assert len(lines) == 5 and "\r" not in out.getvalue()


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    info = synthetic_info("alpha", d_v=5, robot_attrs=True, window_steps=8)
    return write_store(tmp_path_factory.mktemp("prog") / "a.h5", info, random_scenarios(20, info, 8, seed=1),
                       split_fractions=(0.6, 0.2, 0.2), seed=0)


def test_pretrain_and_encode_write_lines_not_frames_to_a_log(store, tmp_path, capsys, monkeypatch):
    # capsys' stderr is not a terminal, as with `2> log`; interval 0: every update writes a line
    monkeypatch.setattr(P, "LINE_INTERVAL_S", 0.0)
    run = tmp_path / "run"
    assert main(["pretrain", "--data", str(store), "--config", "tiny-he", "--out", str(run), "--epochs", "2"]) == 0
    err = capsys.readouterr().err
    assert "\r" not in err
    assert "edge scaler: 11/11 window (100%)" in err
    assert re.search(r"epoch 2/2: (\d+)/\1 batch \(100%\), \d+ s, .*loss=", err), err
    assert main(["encode", "--run", str(run), "--data", str(store), "--out", str(tmp_path / "l.h5")]) == 0
    err = capsys.readouterr().err
    assert "\r" not in err and "encode: 1/1 batch (100%)" in err
    # --no-progress: not a progress line
    assert main(["encode", "--run", str(run), "--data", str(store), "--out", str(tmp_path / "m.h5"),
                 "--no-progress"]) == 0
    assert "encode:" not in capsys.readouterr().err
