"""The paper objective (Eq. 5 as written, per graph) recomputed by plain loops on a hand-built batch."""

import math

import numpy as np
import pytest
import torch

from stars.config import get_config
from stars.model import DatasetSpec, StarsVAE
from stars.model.testing import make_batch, synthetic_info
from stars.record import Scenario

T = 4


def hand_batch():
    """Two windows: a robot and two humans (one unseen at step 0, one lost at step 3), and a
    robot with one human; the robot carries 3 attributes."""
    info = synthetic_info("hand", d_v=3, robot_attrs=True, window_steps=T)
    t = np.arange(T, dtype=np.float32)
    a = np.zeros((3, T, 3), np.float32)
    a[0, :, 0] = 0.5 * t                      # robot along +x
    a[1, :, 0], a[1, :, 1], a[1, :, 2] = 3.0, 1.0 - 0.3 * t, -1.2
    a[2, :, 0], a[2, :, 1], a[2, :, 2] = -1.0 + 0.2 * t, -2.0, 0.4
    va = np.ones((3, T), bool)
    va[1, 0] = False
    va[2, 3] = False
    b = np.zeros((2, T, 3), np.float32)
    b[0, :, 1] = 0.4 * t
    b[1, :, 0], b[1, :, 2] = 2.0 - 0.1 * t, 3.0
    vb = np.ones((2, T), bool)
    attrs_a = np.array([[0.3, -1.0, 2.0], [0, 0, 0], [0, 0, 0]], np.float32)
    attrs_b = np.array([[1.5, 0.2, -0.7], [0, 0, 0]], np.float32)
    windows = [
        Scenario(tau=np.array([0, 1, 1]), tracks=a, valid=va, node_attrs=attrs_a, rate=2.5),
        Scenario(tau=np.array([0, 1]), tracks=b, valid=vb, node_attrs=attrs_b, rate=2.5),
    ]
    return info, windows


def by_hand(model, out, batch, beta, lambda_node, lambda_edge):
    """Eq. 5 with every sum a Python loop: per graph, sum of per-pair edge MSEs per relation
    (weighted), sum of per-node attribute MSEs, full KL summed over nodes; divided by B."""
    feats = batch.edge_feats.numpy().astype(np.float64)
    emask = batch.edge_mask.numpy()
    rec = out["edge_recon"].detach().numpy().astype(np.float64)
    pairs = [tuple(p) for p in out["pair_index"].numpy()]
    mu, lv = out["mu"].detach().numpy().astype(np.float64), out["logvar"].detach().numpy().astype(np.float64)
    node_rec = out["node_recon"].detach().numpy().astype(np.float64)
    target = out["node_target"].detach().numpy().astype(np.float64)
    bsz, n = batch.node_mask.shape
    kind = lambda b, k: "robot" if bool(batch.is_robot[b, k]) else "bystander"  # noqa: E731
    edge_terms: dict[str, float] = {}
    node = kl = 0.0
    for b in range(bsz):
        for i in range(n):
            for j in range(n):
                if i == j or not emask[b, i, j].any():
                    continue
                e = pairs.index((b, i, j))
                sq, count = 0.0, 0
                for t in range(feats.shape[3]):
                    if emask[b, i, j, t]:
                        for c in range(8):
                            sq += (rec[e, t, c] - feats[b, i, j, t, c]) ** 2
                            count += 1
                name = f"{kind(b, j)}->{kind(b, i)}"  # the message j -> i
                edge_terms[name] = edge_terms.get(name, 0.0) + sq / count
        for i in range(n):
            if not batch.node_mask[b, i]:
                continue
            if batch.has_attrs[b, i]:
                d = target.shape[-1]
                node += sum((node_rec[b, i, k] - target[b, i, k]) ** 2 for k in range(d)) / d
            for k in range(mu.shape[-1]):
                kl += 0.5 * (mu[b, i, k] ** 2 + math.exp(lv[b, i, k]) - 1.0 - lv[b, i, k])
    edge_terms = {k: v / bsz for k, v in edge_terms.items()}
    edge = sum(lambda_edge.get(k, 1.0) * v for k, v in edge_terms.items())
    node, kl = node / bsz, kl / bsz
    return dict(total=lambda_node * node + edge + beta * kl, node=node, edge=edge, kl=kl,
                **{f"edge/{k}": v for k, v in edge_terms.items()})


@pytest.mark.parametrize("variant", ["ho", "he"])
def test_paper_objective_equals_the_sums_by_hand(variant):
    info, windows = hand_batch()
    lam_e = {"robot->bystander": 2.0, "bystander->bystander": 0.5}
    cfg = get_config(f"tiny-{variant}", {"objective": "paper", "lambda_node": 0.7, "lambda_edge": lam_e,
                                         "num_steps": T})
    torch.manual_seed(0)
    model = StarsVAE(cfg, [DatasetSpec.from_info(info, T)])
    model.set_attr_scaler("hand" if variant == "he" else None, [0.1, -0.2, 0.3], [1.5, 0.5, 2.0])
    batch = make_batch(windows, info)
    model.train()  # sampled z and a non-trivial logvar
    out = model(batch, torch.Generator().manual_seed(1))
    got = model.loss(out, batch, beta=0.3)
    want = by_hand(model, out, batch, 0.3, 0.7, lam_e)
    assert set(got) == set(want)
    assert {"edge/robot->bystander", "edge/bystander->robot", "edge/bystander->bystander"} <= set(got)
    for k, v in want.items():
        assert float(got[k].detach()) == pytest.approx(v, rel=1e-5, abs=1e-7), k


@pytest.mark.parametrize("variant", ["ho", "he"])
def test_paper_objective_is_additive_over_graphs(variant):
    """Normalised per graph: a batch's loss is the mean of its graphs' losses (eval: z = mu)."""
    info, windows = hand_batch()
    cfg = get_config(f"tiny-{variant}", {"objective": "paper", "num_steps": T})
    torch.manual_seed(0)
    model = StarsVAE(cfg, [DatasetSpec.from_info(info, T)]).eval()
    with torch.no_grad():
        both = make_batch(windows, info)
        whole = model.loss(model(both), both, 0.5)
        parts = []
        for w in windows:
            one = make_batch([w], info)
            parts.append(model.loss(model(one), one, 0.5))
    for k in ("total", "node", "edge", "kl"):
        torch.testing.assert_close(whole[k], (parts[0][k] + parts[1][k]) / 2, rtol=1e-5, atol=1e-7)


def test_paper_presets_default_to_the_paper_objective_small_ones_to_means():
    assert get_config("paper-ho").objective == get_config("paper-he").objective == "paper"
    for name in ("cpu-ho", "cpu-he", "tiny-ho", "tiny-he"):
        assert get_config(name).objective == "mean"


def test_unknown_objective_is_a_user_error():
    from stars.errors import UserError

    with pytest.raises(UserError, match="objective"):
        get_config("tiny-he", {"objective": "sum"})
