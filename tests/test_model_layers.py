"""Model layers against independent references: PyG's TransformerConv, a per-edge loop of the
paper's HEAT equations, and the properties any correct masked graph encoder must have."""

import copy

import numpy as np
import pytest
import torch

from stars.config import get_config
from stars.model import DatasetSpec, EdgeTransformerConv, HeatLayer, StarsVAE, TemporalEdgeEncoder
from stars.model.testing import make_batch, random_scenarios, synthetic_info
from stars.record import Scenario

torch.set_num_threads(1)


def random_pairs(bsz, n, p_valid, gen):
    """Random packed pairs (b, i, j), i != j, about ``p_valid`` of all, varying N per graph."""
    keep = torch.rand(bsz, n, n, generator=gen) < p_valid
    keep &= ~torch.eye(n, dtype=torch.bool)
    keep[:, n - 1, :] = False  # last node: a destination without incoming edges
    return torch.nonzero(keep)


@pytest.mark.parametrize("heads,concat,beta,root_weight", [
    (1, True, False, True), (3, True, False, True), (2, False, False, True),
    (2, True, True, True), (2, True, False, False),
])
def test_edge_transformer_conv_equals_pyg(heads, concat, beta, root_weight):
    pyg = pytest.importorskip("torch_geometric.nn")
    gen = torch.Generator().manual_seed(heads * 10 + int(concat) + 2 * int(beta))
    bsz, n, f_in, f_out, f_e = 3, 5, 6, 4, 7
    ref = pyg.TransformerConv(f_in, f_out, heads=heads, concat=concat, beta=beta,
                              edge_dim=f_e, root_weight=root_weight).eval()
    ours = EdgeTransformerConv(f_in, f_out, heads=heads, concat=concat, beta=beta,
                               edge_dim=f_e, root_weight=root_weight).eval()
    ours.load_state_dict(ref.state_dict())  # same parameter names and shapes
    x = torch.randn(bsz, n, f_in, generator=gen)
    pairs = random_pairs(bsz, n, 0.7, gen)
    e = torch.randn(len(pairs), f_e, generator=gen)
    b, i, j = pairs.unbind(-1)
    edge_index = torch.stack([b * n + j, b * n + i])  # PyG: row 0 source, row 1 target
    with torch.no_grad():
        want, (_, alpha_ref) = ref(x.view(bsz * n, f_in), edge_index, e, return_attention_weights=True)
        got, alpha = ours(x, pairs, e)
    torch.testing.assert_close(got.view(bsz * n, -1), want, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(alpha[b, i, j], alpha_ref, rtol=1e-5, atol=1e-6)


def heat_loop(layer: HeatLayer, h, e, t, pairs):
    """Appendix B.2 written out edge by edge for one graph (b = 0)."""
    n = h.shape[1]
    edges = {(int(i), int(j)): k for k, (_, i, j) in enumerate(pairs)}
    s, m = {}, {}
    for (i, j), k in edges.items():
        u = torch.cat([h[0, j], h[0, i], e[k], t[k]])
        s[i, j] = layer.f_attn(u)[0]
        m[i, j] = layer.f_msg(u)
    h_new, alpha = h.clone(), torch.zeros(n, n)
    for i in range(n):
        incoming = [j for j in range(n) if (i, j) in edges]
        denom = sum(torch.exp(s[i, j]) for j in incoming) if incoming else None
        m_bar = torch.zeros(h.shape[-1])
        for j in incoming:
            alpha[i, j] = torch.exp(s[i, j]) / denom
            m_bar = m_bar + alpha[i, j] * m[i, j]
        h_new[0, i] = layer.norm(h[0, i] + layer.f_upd(torch.cat([h[0, i], m_bar])))
    e_new = torch.stack([layer.edge_norm(e[k] + m[i, j]) for (i, j), k in edges.items()])
    return h_new, e_new, alpha


def test_heat_layer_equals_per_edge_loop():
    gen = torch.Generator().manual_seed(3)
    torch.manual_seed(3)
    d, d_t = 6, 3
    layer = HeatLayer(d, d_t, mlp_hidden=10).eval()
    pairs = torch.tensor([[0, i, j] for i in range(4) for j in range(4) if i != j and (i, j) != (2, 3)])
    h = torch.randn(1, 4, d, generator=gen)
    e = torch.randn(len(pairs), d, generator=gen)
    t = torch.randn(len(pairs), d_t, generator=gen)
    with torch.no_grad():
        h1, e1, a1 = layer(h, e, t, pairs)
        h2, e2, a2 = heat_loop(layer, h, e, t, pairs)
    torch.testing.assert_close(h1, h2, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(e1, e2, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(a1[0], a2, rtol=1e-5, atol=1e-6)


def build(variant, d_v=5, seed=0):
    cfg = get_config(f"tiny-{variant}")
    info = synthetic_info(d_v=d_v, robot_attrs=d_v > 0)
    steps = cfg.num_steps if variant == "ho" else 7
    torch.manual_seed(seed)
    model = StarsVAE(cfg, [DatasetSpec.from_info(info, steps)]).eval()
    return model, info, steps


@pytest.mark.parametrize("variant", ["ho", "he"])
def test_attention_sums_to_one_per_destination(variant):
    model, info, steps = build(variant)
    batch = make_batch(random_scenarios(5, info, steps, seed=1, dropout_steps=0.3), info, pad_to=8)
    with torch.no_grad():
        out = model(batch)
    has_in = torch.zeros(batch.node_mask.shape, dtype=torch.bool)
    has_in[batch.pair_index[:, 0], batch.pair_index[:, 1]] = True
    assert len(out["attention"]) == model.config.mp_layers
    for a in out["attention"]:
        assert a.shape == (5, 8, 8)
        sums = a.sum(-1)
        torch.testing.assert_close(sums[has_in], torch.ones(int(has_in.sum())))
        assert (sums[~has_in] == 0).all()
        assert (a >= 0).all()


def permute(sc: Scenario, order) -> Scenario:
    return Scenario(tau=sc.tau[order], tracks=sc.tracks[order], valid=sc.valid[order],
                    node_attrs=sc.node_attrs[order],
                    node_labels={k: v[order] for k, v in sc.node_labels.items()}, rate=sc.rate)


@pytest.mark.parametrize("variant", ["ho", "he"])
def test_permuting_bystanders_permutes_latents(variant):
    model, info, steps = build(variant)
    sc = random_scenarios(1, info, steps, n_range=(6, 6), seed=4)[0]
    order = np.array([0, 4, 2, 5, 1, 3])  # robot stays first, bystanders shuffled
    with torch.no_grad():
        a = model(make_batch([sc], info))
        b = model(make_batch([permute(sc, order)], info))
    torch.testing.assert_close(b["mu"][0], a["mu"][0, order], rtol=1e-5, atol=1e-5)
    for x, y in zip(a["attention"], b["attention"], strict=True):
        torch.testing.assert_close(y[0], x[0][order][:, order], rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("variant", ["ho", "he"])
def test_padding_and_invalid_steps_change_nothing(variant):
    model, info, steps = build(variant)
    small = random_scenarios(1, info, steps, n_range=(3, 3), seed=5, dropout_steps=0.3)
    big = random_scenarios(2, info, steps, n_range=(7, 7), seed=6)
    with torch.no_grad():
        alone = model(make_batch(small, info))
        padded_batch = make_batch(big[:1] + small + big[1:], info, pad_to=9)
        # garbage at invalid steps and padded nodes must not leak in
        gen = torch.Generator().manual_seed(0)
        noise = torch.randn(padded_batch.edge_feats.shape, generator=gen) * 100
        padded_batch.edge_feats = torch.where(padded_batch.edge_mask[..., None],
                                              padded_batch.edge_feats, noise)
        padded = model(padded_batch)
    torch.testing.assert_close(padded["mu"][1, :3], alone["mu"][0], rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(padded["attention"][-1][1, :3, :3], alone["attention"][-1][0],
                               rtol=1e-4, atol=1e-6)
    assert torch.isfinite(padded["mu"]).all()


@pytest.mark.parametrize("patch", [1, 3])
def test_edge_encoder_masking_and_empty_sequences(patch):
    torch.manual_seed(0)
    enc = TemporalEdgeEncoder(max_steps=10, d_hidden=8, layers=2, heads=2, ff=16, patch=patch).eval()
    gen = torch.Generator().manual_seed(1)
    x = torch.randn(4, 10, 8, generator=gen)
    mask = torch.ones(4, 10, dtype=torch.bool)
    mask[1, 6:] = False
    mask[2] = False  # no valid step at all
    mask[3, :3] = False
    mask[:, 9] = False  # the last step is observed by no pair
    with torch.no_grad():
        out = enc(x, mask)
        # trailing steps that are invalid everywhere, and garbage at invalid steps: no change
        x2 = torch.where(mask[..., None], x, torch.randn(x.shape, generator=gen))
        out2 = enc(x2[:, :9], mask[:, :9])
    assert torch.isfinite(out).all()
    assert (out[2] == 0).all()
    torch.testing.assert_close(out[[0, 1, 3]], out2[[0, 1, 3]], rtol=1e-5, atol=1e-5)
    # the feed-forward width is the configured one, not PyTorch's default 2048
    assert enc.transformer.layers[0].linear1.out_features == 16


def test_gradients_finite_with_isolated_node():
    model, info, steps = build("he")
    model.train()
    sc = random_scenarios(2, info, steps, n_range=(4, 4), seed=8)
    sc[0].valid[3] = False  # an agent never observed: no pairs at all
    sc[0].tracks[3] = 0
    batch = make_batch(sc, info)
    out = model(batch, torch.Generator().manual_seed(0))
    model.loss(out, batch, beta=0.5)["total"].backward()
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)


@pytest.mark.parametrize("variant", ["ho", "he"])
def test_packed_equals_padded_reference_when_all_pairs_valid(variant):
    model, info, steps = build(variant)
    windows = random_scenarios(3, info, steps, n_range=(5, 5), seed=9, dropout_steps=0.0)
    batch = make_batch(windows, info)
    with torch.no_grad():
        packed = model(batch)
        model.packed = False
        full = model(batch)
    assert len(full["pair_index"]) == 3 * 5 * 4 == len(packed["pair_index"])
    torch.testing.assert_close(packed["mu"], full["mu"], rtol=1e-5, atol=1e-6)


def test_he_keeps_per_dataset_modules_and_shares_the_core():
    cfg = get_config("tiny-he")
    a = synthetic_info("a", d_v=5, robot_attrs=True)
    b = synthetic_info("b")
    torch.manual_seed(0)
    model = StarsVAE(cfg, [DatasetSpec.from_info(a, 8), DatasetSpec.from_info(b, 5)]).eval()
    assert set(model.edge_encoders) == {"a", "b"} and set(model.edge_decoders) == {"a", "b"}
    assert set(model.node_decoders) == {"a"}  # only the dataset with attributes
    assert model.edge_encoders["a"].max_steps == 8 and model.edge_encoders["b"].max_steps == 5
    assert set(model.core.inputs) == {"a/robot", "a/human", "b/robot", "b/human"}
    with torch.no_grad():
        oa = model(make_batch(random_scenarios(2, a, 8, seed=1), a))
        ob = model(make_batch(random_scenarios(2, b, 5, seed=2), b))
    assert oa["edge_recon"].shape[1:] == (8, 8) and ob["edge_recon"].shape[1:] == (5, 8)
    assert oa["node_recon"] is not None and ob["node_recon"] is None
    mixed = make_batch(random_scenarios(1, a, 5, seed=3) + random_scenarios(1, b, 5, seed=4), [a, b])
    with pytest.raises(ValueError, match="one dataset"):
        model(mixed)


def test_edge_encoder_buckets_are_exact():
    torch.manual_seed(0)
    enc = TemporalEdgeEncoder(max_steps=12, d_hidden=8, layers=1, heads=2, ff=16, buckets=1).eval()
    gen = torch.Generator().manual_seed(2)
    x = torch.randn(30, 12, 8, generator=gen)
    start = torch.randint(0, 12, (30,), generator=gen)
    stop = torch.clamp(start + torch.randint(0, 12, (30,), generator=gen), max=12)
    ar = torch.arange(12)
    mask = (ar >= start[:, None]) & (ar < stop[:, None])  # spans, some empty
    with torch.no_grad():
        one = enc(x, mask)
        enc.buckets = 5
        five = enc(x, mask)
    torch.testing.assert_close(five, one, rtol=1e-5, atol=1e-6)
    assert (one[~mask.any(1)] == 0).all()


def _saved_bytes(module, *inputs) -> int:
    """Bytes autograd keeps for backward (parameters excluded)."""
    seen = {}

    def pack(t):
        seen[t.untyped_storage().data_ptr()] = t.untyped_storage().nbytes()
        return t

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        module(*inputs)
    params = {p.untyped_storage().data_ptr() for p in module.parameters()}
    return sum(v for k, v in seen.items() if k not in params)


def test_edge_encoder_checkpointing_gives_identical_outputs_and_gradients_with_less_saved():
    torch.manual_seed(0)
    plain = TemporalEdgeEncoder(max_steps=12, d_hidden=16, layers=2, heads=2, ff=32, dropout=0.3, buckets=3)
    ckpt = copy.deepcopy(plain)
    ckpt.checkpoint = True
    gen = torch.Generator().manual_seed(2)
    x = torch.randn(30, 12, 8, generator=gen)
    mask = torch.rand(30, 12, generator=gen) > 0.3
    results = []
    for enc in (plain, ckpt):
        enc.train()
        torch.manual_seed(5)  # the same dropout draws: recomputation must replay them
        y = enc(x, mask)
        (y ** 2).sum().backward()
        results.append((y.detach(), [p.grad for p in enc.parameters()]))
    assert torch.equal(results[0][0], results[1][0])
    for a, b in zip(results[0][1], results[1][1], strict=True):
        assert torch.equal(a, b)
    # only the two layers' inputs are kept: far below the full activations
    assert _saved_bytes(ckpt, x, mask) * 5 < _saved_bytes(plain, x, mask)
    with torch.no_grad():  # inference never recomputes
        ckpt.eval()
        plain.eval()
        assert torch.equal(ckpt(x, mask), plain(x, mask))


def test_loss_matches_hand_computation_and_sampling_is_seeded():
    cfg = get_config("tiny-he", {"lambda_edge": {"robot->bystander": 3.0}, "lambda_node": 0.5,
                                 "kl_reduction": "sum"})
    info = synthetic_info(d_v=5, robot_attrs=True)
    torch.manual_seed(0)
    model = StarsVAE(cfg, [DatasetSpec.from_info(info, 7)])
    batch = make_batch(random_scenarios(3, info, 7, seed=2, dropout_steps=0.3), info, pad_to=7)
    model.train()
    out = model(batch, torch.Generator().manual_seed(5))
    again = model(batch, torch.Generator().manual_seed(5))
    torch.testing.assert_close(out["z"], again["z"])
    assert not torch.equal(out["z"], out["mu"])
    loss = model.loss(out, batch, beta=0.25)
    # by hand: per relation, squared errors over valid steps x channels / their count
    rec, x, m = out["edge_recon"].detach(), out["edge_seq"], out["edge_seq_mask"]
    edge, names = 0.0, model.relation_names
    for r in out["relation"].unique():
        sel = out["relation"] == r
        err = ((rec[sel] - x[sel]) ** 2)[m[sel]]  # [valid steps, 8]
        term = err.sum() / err.numel()
        torch.testing.assert_close(loss[f"edge/{names[r]}"].detach(), term)
        edge += cfg.lambda_edge.get(names[r], 1.0) * term
    node_sel = batch.has_attrs & batch.node_mask
    node = ((out["node_recon"].detach() - out["node_target"]) ** 2)[node_sel].mean()
    mu, lv = out["mu"].detach(), out["logvar"].detach()
    kl = (0.5 * (mu**2 + lv.exp() - 1 - lv).sum(-1))[batch.node_mask].mean()
    torch.testing.assert_close(loss["total"].detach(), 0.5 * node + edge + 0.25 * kl)
    model.eval()
    ev = model(batch)
    torch.testing.assert_close(ev["z"], ev["mu"])


def test_extra_node_type_gets_its_own_relations():
    cfg = get_config("tiny-he", {"extra_node_types": ("follower",)})
    info = synthetic_info("sean", agent_types=("robot", "human", "follower"))
    model = StarsVAE(cfg, [DatasetSpec.from_info(info, 6)]).eval()
    assert model.node_types == ("robot", "bystander", "follower")
    assert "follower->robot" in model.relation_names and model.core.edge_type_emb.num_embeddings == 9
    sc = random_scenarios(1, info, 6, n_range=(4, 4), seed=1)[0]
    sc.tau[3] = 2  # a follower
    batch = make_batch([sc], info)
    with torch.no_grad():
        out = model(batch)
    names = [model.relation_names[r] for r in out["relation"]]
    assert "robot->follower" in names and "follower->bystander" in names
    assert out["node_type"][0].tolist() == [0, 1, 1, 2]


def test_kl_reduction_mean_is_sum_over_latent_width():
    info = synthetic_info(d_v=5, robot_attrs=True)
    batch = make_batch(random_scenarios(2, info, 6, seed=3), info)
    kls = {}
    for red in ("mean", "sum"):
        torch.manual_seed(0)
        model = StarsVAE(get_config("tiny-he", {"kl_reduction": red}), [DatasetSpec.from_info(info, 6)]).eval()
        with torch.no_grad():
            kls[red] = model.loss(model(batch), batch, 1.0)["kl"]
    torch.testing.assert_close(kls["mean"] * 8, kls["sum"])
