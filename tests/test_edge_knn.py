"""The k-nearest edge set (``edge_knn``) through batching, pretraining, encoding and evaluation:
chosen on raw features where batches are built, kept by every reader of a run, equal to the
complete graph when ``k >= N - 1``."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from stars.batch import WindowDataset, collate
from stars.config import get_config
from stars.graph import EdgeScaler, edge_features
from stars.model import DatasetSpec, StarsVAE
from stars.model.sparsity import knn_pair_index
from stars.model.testing import random_scenarios, synthetic_info
from stars.record import Scenario

torch.set_num_threads(1)


def line_window(points, t: int = 3) -> Scenario:
    """Static agents at ``points`` (robot first), heading 0, valid throughout."""
    xy = np.asarray(points, float)
    n = len(xy)
    tracks = np.zeros((n, t, 3))
    tracks[:, :, :2] = xy[:, None]
    return Scenario(tau=np.array([0] + [1] * (n - 1)), tracks=tracks, valid=np.ones((n, t), bool),
                    node_attrs=np.zeros((n, 0), np.float32), node_labels={"observed": np.full(n, -1)},
                    group="g", rate=2.5)


def test_collate_keeps_the_k_nearest_by_raw_distance():
    # robot R at the origin, A at (10, 0), B 3 m north of A, C 4 m east of A (heading 0: the body
    # frame is the world frame). Raw distances: A-B 3, A-C 4, B-C 5, R-x 10 or more.
    info = synthetic_info()
    big = line_window([(0, 0), (10, 0), (10, 3), (14, 0)])
    small = line_window([(0, 0), (1, 0), (5, 0)])  # a second, smaller window: padding
    scaler = EdgeScaler().fit(*edge_features(big.tracks, big.valid))
    batch = collate([big, small], scaler=scaler, info=info, edge_knn=1)
    want = {(0, 0, 1), (0, 0, 2), (0, 0, 3), (0, 1, 0), (0, 2, 0), (0, 3, 0),  # robot pairs, always
            (0, 1, 2),  # A's nearest is B (3 m)
            (0, 2, 1),  # B's nearest is A (3 m)
            (0, 3, 1),  # C's nearest is A (4 m)
            (1, 0, 1), (1, 0, 2), (1, 1, 0), (1, 2, 0),  # second window: robot pairs
            (1, 2, 1)}  # its agent 2 keeps agent 1 (4 m, the robot 5 m away is kept anyway)
    got = batch.pair_index.numpy()
    assert {tuple(p) for p in got.tolist()} == want
    assert (np.diff(got[:, 0] * 100 + got[:, 1] * 10 + got[:, 2]) > 0).all()  # (b, i, j) order
    # the choice is made on the raw features: on the scaled ones (x offsets spread far wider
    # than y offsets) A's nearest would be C
    scaled_pick = {tuple(p) for p in knn_pair_index(batch.edge_feats, batch.edge_mask, batch.is_robot, 1).tolist()}
    assert (0, 1, 3) in scaled_pick and (0, 1, 2) not in scaled_pick
    # dense edge tensors stay complete; the scaled features are those of the complete batch
    full = collate([big, small], scaler=scaler, info=info)
    torch.testing.assert_close(batch.edge_feats, full.edge_feats, rtol=0, atol=0)
    assert torch.equal(batch.edge_mask, full.edge_mask)
    # k >= N - 1 and k = 0: every valid pair
    for k in (0, 3, 50):
        assert torch.equal(collate([big, small], scaler=scaler, info=info, edge_knn=k).pair_index, full.pair_index)


def _step(cfg, batch, info, t):
    torch.manual_seed(0)
    model = StarsVAE(cfg, [DatasetSpec.from_info(info, t)])
    model.train()
    out = model(batch, generator=torch.Generator().manual_seed(1))
    loss = model.loss(out, batch, beta=0.5)["total"]
    loss.backward()
    return loss.detach(), {k: p.grad.clone() for k, p in model.named_parameters() if p.grad is not None}, model


@pytest.mark.parametrize("preset", ["tiny-he", "tiny-ho"])
def test_large_k_gives_the_complete_graph_loss_gradients_and_latents(preset):
    t = 8
    info = synthetic_info(window_steps=t)
    windows = random_scenarios(4, info, t, n_range=(4, 6), seed=5, partial=0.4)
    cfg = get_config(preset, {"num_steps": t, "dropout": 0.0})
    results = {}
    for k in (0, 5, 2):  # N <= 6: k = 5 keeps every valid pair, k = 2 does not
        batch = collate(windows, info=info, edge_knn=k)
        results[k] = (*_step(cfg.replace(edge_knn=k), batch, info, t), batch)
    (l0, g0, m0, b0), (l5, g5, m5, b5), (l2, _, _, b2) = results[0], results[5], results[2]
    assert torch.equal(b5.pair_index, b0.pair_index)
    assert torch.equal(l5, l0)
    assert g5.keys() == g0.keys()
    for name in g0:
        assert torch.equal(g5[name], g0[name]), name
    m0.eval()
    m5.eval()
    with torch.no_grad():
        assert torch.equal(m5(b5)["mu"], m0(b0)["mu"])
    # the test can fail: fewer pairs give another loss
    assert len(b2.pair_index) < len(b0.pair_index)
    assert not torch.equal(l2, l0)


# --------------------------------------------------------------------------- a run end to end

def _cli(*argv) -> int:
    from stars.cli import main

    return main([str(a) for a in argv])


@pytest.fixture(scope="module")
def knn_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("knn")
    assert _cli("generate", "--out", d / "a.h5", "--count", "8", "--seed", "1", "--no-progress") == 0
    assert _cli("pretrain", "--data", d / "a.h5", "--config", "tiny-he", "--epochs", "1", "--out", d / "r",
                "--set", "edge_knn=2", "--no-progress") == 0
    return d


def _losses(run_dir) -> str:
    rows = [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines()]
    return json.dumps([(r["epoch"], r["train"], r["val"]) for r in rows])


def _raw_knn(store_path, k, robot_only: bool = False):
    """``{(window, i, j)}`` of the k-nearest pairs of every window, from its raw features (only
    those with the robot: ``robot_only``)."""
    from stars.store import Store

    out = set()
    with Store(store_path) as st:
        for w in range(len(st)):
            sc = st[w]
            f, m = edge_features(sc.tracks, sc.valid)
            robot = sc.tau == st.info.robot_code
            out |= {(w, int(i), int(j)) for _, i, j in knn_pair_index(f[None], m[None], robot[None], k)
                    if not robot_only or robot[i] or robot[j]}
    return out


def test_a_knn_run_is_read_on_its_own_graph(knn_run, tmp_path):
    from evaluation.pairs import pre_mp
    from evaluation.readout import encode_edge_states
    from evaluation.runs import store_batches
    from stars.encode import read_latents
    from stars.train import load_run

    store = knn_run / "a.h5"
    run = load_run(knn_run / "r")
    assert run.config.edge_knn == 2
    want = _raw_knn(store, 2)
    complete = _raw_knn(store, 0)
    assert len(want) < len(complete)
    # evaluation's batches (stars evaluate's edge states, stars diagnose)
    got = set()
    for b in store_batches(run, store, batch_size=3):
        p = b.pair_index.numpy()
        got |= {(int(b.window_index[q]), int(i), int(j)) for q, i, j in p}
    assert got == want
    # stars encode --pairs: the run's pairs, without repeating the option
    assert _cli("encode", "--run", knn_run / "r", "--data", store, "--out", tmp_path / "lat.h5", "--pairs",
                "--no-progress") == 0
    lat = read_latents(tmp_path / "lat.h5")
    pairs = lat.pairs
    assert set(zip(pairs.window.tolist(), pairs.i.tolist(), pairs.j.tolist(), strict=True)) == want
    # every robot pair keeps its state (the edge-aware readout reads e_ri and e_ir)
    states = encode_edge_states(run, store)
    robot_pairs = _raw_knn(store, 0, robot_only=True)
    assert robot_pairs < want
    assert set(zip(states.window.tolist(), states.i.tolist(), states.j.tolist(), strict=True)) == robot_pairs
    # a pair dropped in both directions reads as zeros in the pre-MP pair readout, as a pair never
    # observed together does; a pair kept in one direction reads that direction
    dropped = sorted((w, i, j) for w, i, j in complete if i < j and (w, i, j) not in want and (w, j, i) not in want)
    one_way = sorted((w, i, j) for w, i, j in complete if i < j and ((w, i, j) in want) != ((w, j, i) in want))
    assert dropped and one_way
    w, i, j = (np.array(a) for a in zip(*dropped, strict=True))
    assert not pre_mp(pairs.embedding, pairs.window, pairs.i, pairs.j, w, i, j).any()
    w, i, j = one_way[0]
    key = (w, i, j) if (w, i, j) in want else (w, j, i)
    row = [k for k, p in enumerate(zip(pairs.window, pairs.i, pairs.j, strict=True)) if tuple(map(int, p)) == key]
    np.testing.assert_array_equal(pre_mp(pairs.embedding, pairs.window, pairs.i, pairs.j, [w], [i], [j])[0],
                                  pairs.embedding[row[0]])
    # the dataset a run's config builds carries k to its batches (training, validation, view)
    ds = WindowDataset.for_config(store, run.config, scaler=run.scaler)
    assert ds.edge_knn == 2 and ds.subset([0, 1]).edge_knn == 2


def test_a_knn_run_resumes_on_its_graph_and_repeats_bytes(knn_run, tmp_path, capsys):
    import shutil

    from stars.train import load_run

    store = knn_run / "a.h5"
    resumed = tmp_path / "resumed"
    shutil.copytree(knn_run / "r", resumed)
    assert _cli("pretrain", "--data", store, "--config", "tiny-he", "--out", resumed, "--resume",
                "--set", "edge_knn=0", "--epochs", "2", "--no-progress") == 2
    assert "edge_knn" in capsys.readouterr().err
    assert _cli("pretrain", "--data", store, "--config", "tiny-he", "--out", resumed, "--resume", "--epochs", "2",
                "--no-progress") == 0
    assert load_run(resumed).config.edge_knn == 2
    # same seed, same bytes: two epochs in one go equal one epoch then a resumed one
    again = tmp_path / "again"
    assert _cli("pretrain", "--data", store, "--config", "tiny-he", "--epochs", "2", "--out", again,
                "--set", "edge_knn=2", "--no-progress") == 0
    assert _losses(again) == _losses(resumed)
    # and the option is used: the complete graph trains to other losses
    complete = tmp_path / "complete"
    assert _cli("pretrain", "--data", store, "--config", "tiny-he", "--epochs", "2", "--out", complete,
                "--no-progress") == 0
    assert _losses(complete) != _losses(again)


def test_the_training_speed_benchmark_builds_its_k_nearest_set_as_collate_does():
    """bench/bench_train_speed.py times batches from the pipeline's own collation: its knn8 case
    keeps each observer's 8 nearest sources plus the robot pairs, fewer than the complete graph."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "bench" / "bench_train_speed.py"
    spec = importlib.util.spec_from_file_location("bench_train_speed", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    n, t, b = 12, 8, 2
    rows = {r["option"]: r for r in bench.bench("tiny-he", n, t, b, ["baseline", "knn8"], rounds=1, warmup=1)}
    _, batch, _, _ = bench.build("tiny-he", n, t, b, "knn8")
    info = synthetic_info("syn", d_v=0, window_steps=t)
    raw = collate(random_scenarios(b, info, t, n_range=(n, n), seed=1, dropout_steps=0.05, partial=0.5),
                  info=info, scale=False)
    assert torch.equal(batch.pair_index, knn_pair_index(raw.edge_feats, raw.edge_mask, raw.is_robot, 8))
    assert rows["knn8"]["pairs"] == batch.pair_index.shape[0] < rows["baseline"]["pairs"]
    assert rows["baseline"]["pairs"] == raw.pair_index.shape[0]
