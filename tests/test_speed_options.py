"""Training-speed options: the exact ones equal the paper path, the others do what they say."""

import copy

import numpy as np
import pytest
import torch
from torch import nn

from stars.config import get_config
from stars.model import DatasetSpec, StarsVAE
from stars.model.common import FastDropout
from stars.model.edge_encoder import TemporalEdgeEncoder, encoder_layer
from stars.model.sparsity import knn_pair_index
from stars.model.testing import make_batch, random_scenarios, synthetic_info

torch.set_num_threads(1)


def gappy(e=40, t=12, seed=2):
    """Edge sequences with spans, gaps inside them and some empty ones."""
    gen = torch.Generator().manual_seed(seed)
    x = torch.randn(e, t, 8, generator=gen)
    start = torch.randint(0, t, (e,), generator=gen)
    stop = torch.clamp(start + torch.randint(0, t, (e,), generator=gen), max=t)
    ar = torch.arange(t)
    mask = (ar >= start[:, None]) & (ar < stop[:, None]) & (torch.rand(e, t, generator=gen) > 0.3)
    return x, mask


@pytest.mark.parametrize("patch", [1, 2])
def test_packed_edge_encoder_equals_one_unbucketed_pass(patch):
    torch.manual_seed(0)
    ref = TemporalEdgeEncoder(max_steps=12, d_hidden=16, layers=2, heads=2, ff=32, patch=patch, buckets=1)
    packed = copy.deepcopy(ref)
    packed.pack, packed.buckets = True, 5
    x, mask = gappy()
    outs, grads = [], []
    for enc in (ref, packed):
        enc.train()  # dropout 0: training mode, gradients through every path
        y = enc(x, mask)
        (y * torch.linspace(-1, 1, y.shape[1])).sum().backward()
        outs.append(y.detach())
        grads.append({k: p.grad.clone() for k, p in enc.named_parameters()})
    torch.testing.assert_close(outs[1], outs[0], rtol=1e-5, atol=1e-6)
    assert (outs[1][~mask.any(1)] == 0).all()
    for k in grads[0]:
        torch.testing.assert_close(grads[1][k], grads[0][k], rtol=1e-4, atol=1e-6, msg=k)


def test_layer_by_hand_equals_torch_encoder_layer():
    torch.manual_seed(0)
    layer = nn.TransformerEncoderLayer(16, 2, dim_feedforward=32, dropout=0.0, activation="gelu",
                                       batch_first=True)
    h = torch.randn(7, 9, 16)
    pad = torch.rand(7, 9) > 0.6
    pad[:, 0] = False
    for mode in (layer.train, layer.eval):
        mode()
        torch.testing.assert_close(encoder_layer(layer, h, pad, nn.Identity()),
                                   layer(h, src_key_padding_mask=pad), rtol=1e-5, atol=1e-6)


def test_fast_dropout_keeps_the_rate_is_seeded_and_backpropagates():
    d = FastDropout(0.2).train()
    x = torch.ones(200_000, requires_grad=True)
    torch.manual_seed(5)
    y = d(x)
    kept = y != 0
    assert abs(kept.float().mean().item() - 0.8) < 0.005
    assert torch.allclose(y[kept], torch.full_like(y[kept], 65536 / (65536 - round(0.2 * 65536))))
    assert abs(y.mean().item() - 1.0) < 0.01  # unbiased
    torch.manual_seed(5)
    assert torch.equal(d(x), y)  # the torch seed fixes the mask
    y.sum().backward()
    assert torch.equal(x.grad, y.detach())  # gradient = mask * scale
    assert torch.equal(d.eval()(x), x)


@pytest.mark.parametrize("variant", ["ho", "he"])
def test_fast_dropout_model_is_the_same_model(variant):
    info = synthetic_info(d_v=3, robot_attrs=True)
    torch.manual_seed(0)
    cfg = get_config(f"tiny-{variant}", {"num_steps": 6, "dropout": 0.2})
    plain = StarsVAE(cfg, [DatasetSpec.from_info(info, 6)])
    fast = StarsVAE(cfg.replace(fast_dropout=True), [DatasetSpec.from_info(info, 6)])
    fast.load_state_dict(plain.state_dict())  # same parameters, same names
    assert not any(type(m) is nn.Dropout for m in fast.modules())
    batch = make_batch(random_scenarios(3, info, 6, seed=4, partial=0.5), info)
    with torch.no_grad():
        a, b = plain.eval()(batch), fast.eval()(batch)
    torch.testing.assert_close(b["mu"], a["mu"], rtol=1e-5, atol=1e-6)
    fast.train()
    out = fast(batch, torch.Generator().manual_seed(1))
    assert torch.isfinite(fast.loss(out, batch, 0.1)["total"])


@pytest.mark.parametrize("variant", ["ho", "he"])
def test_packed_model_step_equals_the_unpacked_one(variant):
    info = synthetic_info(d_v=3, robot_attrs=True)
    torch.manual_seed(0)
    cfg = get_config(f"tiny-{variant}", {"num_steps": 8, "patch": 2})
    ref = StarsVAE(cfg.replace(edge_buckets=1), [DatasetSpec.from_info(info, 8)]).train()
    packed = StarsVAE(cfg.replace(edge_pack=True, edge_buckets=6), [DatasetSpec.from_info(info, 8)]).train()
    packed.load_state_dict(ref.state_dict())
    batch = make_batch(random_scenarios(4, info, 8, seed=2, partial=0.6, dropout_steps=0.2), info)
    losses = []
    for m in (ref, packed):
        loss = m.loss(m(batch, torch.Generator().manual_seed(3)), batch, 0.2)["total"]
        loss.backward()
        losses.append(loss.detach())
    torch.testing.assert_close(losses[1], losses[0], rtol=1e-5, atol=1e-6)
    g_ref = dict(ref.named_parameters())
    for k, p in packed.named_parameters():
        if p.grad is not None:
            torch.testing.assert_close(p.grad, g_ref[k].grad, rtol=1e-4, atol=1e-6, msg=k)


def test_knn_edge_set_by_hand():
    # one window, 4 agents on a line at x = 0 (robot), 1, 3, 7; agent 3 seen at one step only
    t = 3
    pos = np.array([0.0, 1.0, 3.0, 7.0])
    feats = np.zeros((1, 4, 4, t, 8), np.float32)
    feats[0, :, :, :, 0] = (pos[None, :] - pos[:, None])[..., None]
    mask = np.ones((1, 4, 4, t), bool)
    mask[0, np.arange(4), np.arange(4)] = False
    mask[0, 3, :, :2] = mask[0, :, 3, :2] = False
    is_robot = np.array([[True, False, False, False]])
    got = {tuple(p) for p in knn_pair_index(feats, mask, is_robot, 1)}
    want = {(0, 0, 1), (0, 0, 2), (0, 0, 3),  # the robot keeps everyone (robot pairs)
            (0, 1, 0), (0, 2, 0), (0, 3, 0),  # everyone keeps the robot
            (0, 2, 1),  # 2's nearest non-robot source is 1
            (0, 3, 2)}  # 3's nearest is 2 (4 m; the robot is 7 m away but kept anyway)
    assert got == want
    complete = knn_pair_index(feats, mask, is_robot, 0)
    np.testing.assert_array_equal(complete, np.argwhere(mask.any(-1)))
    np.testing.assert_array_equal(knn_pair_index(feats, mask, is_robot, 3), complete)


def test_knn_caps_the_sources_of_every_observer():
    info = synthetic_info()
    batch = make_batch(random_scenarios(5, info, 10, n_range=(8, 12), seed=3, partial=0.3), info)
    p = knn_pair_index(batch.edge_feats, batch.edge_mask, batch.is_robot, 3)
    assert isinstance(p, torch.Tensor) and p.dtype == torch.int64
    robot = batch.is_robot
    for b in range(5):
        for i in range(batch.tau.shape[1]):
            src = p[(p[:, 0] == b) & (p[:, 1] == i), 2]
            if robot[b, i]:
                assert len(src) == int(batch.edge_mask[b, i].any(-1).sum())
            else:
                assert len(src) <= 3 + 1  # k nearest, plus the robot when it is not among them
                assert bool(robot[b, src].any()) or not bool(batch.edge_mask[b, i, robot[b]].any())


def test_recomputation_replays_the_fast_dropout_masks():
    """edge_checkpoint with fast_dropout: the recomputed layers draw the same masks, so outputs
    and gradients equal storing every activation."""
    torch.manual_seed(0)
    plain = TemporalEdgeEncoder(max_steps=12, d_hidden=16, layers=2, heads=2, ff=32, dropout=0.3,
                                fast_dropout=True, pack=True)
    ckpt = copy.deepcopy(plain)
    ckpt.checkpoint = True
    x, mask = gappy()
    results = []
    for enc in (plain, ckpt):
        enc.train()
        torch.manual_seed(7)
        y = enc(x, mask)
        y.pow(2).sum().backward()
        results.append((y.detach(), [p.grad.clone() for p in enc.parameters()]))
    assert torch.equal(results[0][0], results[1][0])
    for a, b in zip(results[0][1], results[1][1], strict=True):
        assert torch.equal(a, b)
