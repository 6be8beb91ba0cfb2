"""Edge states of the model ([B, N, N, d]) and the edge-aware readout [z_r || z_i || e_ri || e_ir]."""

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from evaluation.readout import PairTable, edge_node_readout, encode_edge_states, node_readout
from stars.config import get_config
from stars.model import DatasetSpec, StarsVAE
from stars.model.testing import make_batch, random_scenarios, synthetic_info

torch.set_num_threads(1)


def test_edge_node_readout_by_hand():
    # two windows; window 7: robot is node 1, humans 0 and 2; window 9: robot 0, human 1
    mu = np.arange(5 * 2, dtype=np.float32).reshape(5, 2)
    window = np.array([7, 7, 7, 9, 9])
    node = np.array([0, 1, 2, 0, 1])
    tau = np.array([1, 0, 1, 0, 1])
    emb = 100 + np.arange(4 * 3, dtype=np.float32).reshape(4, 3)
    # pairs (window, i, j): (7, 1, 0) = human 0 seen from the robot, (7, 0, 1), (7, 1, 2), (9, 1, 0)
    pairs = SimpleNamespace(embedding=emb, window=np.array([7, 7, 7, 9]), i=np.array([1, 0, 1, 1]),
                            j=np.array([0, 1, 2, 0]))
    x = edge_node_readout(mu, window, node, tau, 0, [7, 7, 9], [0, 2, 1], pairs)
    assert x.shape == (3, 2 * 2 + 2 * 3) and x.dtype == np.float32
    np.testing.assert_array_equal(x[0], np.r_[mu[1], mu[0], emb[0], emb[1]])
    np.testing.assert_array_equal(x[1], np.r_[mu[1], mu[2], emb[2], np.zeros(3)])  # (7, 2, 1) unseen
    np.testing.assert_array_equal(x[2], np.r_[mu[3], mu[4], np.zeros(3), emb[3]])
    # the first 2 d_z columns are the paper's readout
    np.testing.assert_array_equal(x[:, :4], node_readout(mu, window, node, tau, 0, [7, 7, 9], [0, 2, 1]))


def test_pair_table_marks_missing_pairs():
    t = PairTable([0, 0, 3], [0, 1, 2], [1, 0, 0])
    np.testing.assert_array_equal(t.rows([0, 3, 3, 0], [1, 2, 0, 5], [0, 0, 2, 0]), [1, 2, -1, -1])


@pytest.mark.parametrize("variant", ["ho", "he"])
def test_model_edge_states_shapes_and_contents(variant):
    info = synthetic_info(d_v=3, robot_attrs=True)
    torch.manual_seed(0)
    model = StarsVAE(get_config(f"tiny-{variant}", {"num_steps": 6}), [DatasetSpec.from_info(info, 6)])
    batch = make_batch(random_scenarios(3, info, 6, n_range=(2, 5), seed=4, partial=0.5), info, pad_to=6)
    model.train()
    states, valid = model.edge_states(batch)
    assert model.training  # the mode is restored
    d = model.config.d_hidden
    assert states.shape == (3, 6, 6, d) and valid.shape == (3, 6, 6) and valid.dtype == torch.bool
    assert torch.equal(valid, batch.edge_mask.any(-1))
    assert not states[~valid].any()
    model.eval()
    with torch.no_grad():
        out = model(batch)
    b, i, j = out["pair_index"].unbind(-1)
    enc, _ = model.edge_states(batch, "encoder")
    torch.testing.assert_close(enc[b, i, j], out["edge_embedding"])
    if variant == "ho":
        assert torch.equal(states, enc)
        with pytest.raises(ValueError, match="Ho"):
            model.edge_states(batch, "updated")
    else:  # He: after the HEAT layers, not the encoder output
        torch.testing.assert_close(states[b, i, j], out["edge_state"])
        assert not torch.allclose(states[b, i, j], enc[b, i, j])


def test_encode_edge_states_of_a_run_equal_the_model_per_window(tmp_path):
    from stars.store import Store, write_store
    from stars.train import load_run, pretrain

    info = synthetic_info("alpha", d_v=3, robot_attrs=True, window_steps=8)
    store = write_store(tmp_path / "a.h5", info, random_scenarios(10, info, 8, seed=1, partial=0.3),
                        split_fractions=(0.6, 0.2, 0.2), seed=0)
    run = pretrain([str(store)], "tiny-he", tmp_path / "run", seed=0, epochs=1, progress=False)
    loaded = load_run(run)
    pairs = encode_edge_states(loaded, store, batch_size=3)
    model, scaler = loaded[0], loaded[2]
    with Store(store) as s:
        for w in (0, 4, 9):
            sc = s[w]
            states, valid = model.edge_states(make_batch([sc], s.info, scaler=scaler))
            r = int(np.flatnonzero(sc.tau == s.info.robot_code)[0])
            rows = np.flatnonzero(pairs.window == w)
            want = {(i, j) for i, j in zip(*np.nonzero(valid[0].numpy()), strict=True) if r in (i, j)}
            assert {(int(a), int(b)) for a, b in zip(pairs.i[rows], pairs.j[rows], strict=True)} == want
            for k in rows:
                np.testing.assert_allclose(pairs.embedding[k], states[0, pairs.i[k], pairs.j[k]].numpy(),
                                           rtol=1e-4, atol=1e-5)
        lat_w = np.repeat(np.arange(len(s)), s.num_agents)
        lat_n = np.concatenate([np.arange(n) for n in s.num_agents])
        lat_tau = np.concatenate([s[k].tau for k in range(len(s))])
    mu = np.zeros((len(lat_w), 8), np.float32)
    items = np.flatnonzero(lat_tau != info.robot_code)
    x = edge_node_readout(mu, lat_w, lat_n, lat_tau, info.robot_code, lat_w[items], lat_n[items], pairs)
    assert x.shape == (len(items), 2 * 8 + 2 * loaded[1].d_hidden)
