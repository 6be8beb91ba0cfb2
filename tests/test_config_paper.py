"""The paper presets against Appendix C.3 of the paper, and one training step at paper width."""

import copy

import pytest
import torch

from stars.config import get_config
from stars.model import DatasetSpec, StarsVAE, count_parameters
from stars.model.testing import make_batch, random_scenarios, synthetic_info

# Appendix C.3 ("Hyperparameter Search"), typed from the paper: Ho: batch 32, dropout 0.1, weight
# decay 1e-4, max mixing 0.75, beta_max 0.1, hidden 256, latent 128, three Transformer layers,
# lr 1e-3. He: hidden 256, latent 128, batch 32, two HEAT layers, edge Transformer depth 3 and 4
# heads, lr 1.156e-4, KL warmup 25, dropout 0.2, adaptive warmup 20, ramp 100, max mixing 0.75,
# beta_max 0.9. Both: AdamW, weight decay 1e-4, clipping 20.0, early stopping patience 20.
APPENDIX_C3 = {
    "paper-ho": dict(variant="ho", batch_size=32, dropout=0.1, weight_decay=1e-4, sampler_max_mix=0.75,
                     beta_max=0.1, d_hidden=256, d_latent=128, edge_layers=3, lr=1e-3,
                     grad_clip=20.0, patience=20),
    "paper-he": dict(variant="he", d_hidden=256, d_latent=128, batch_size=32, mp_layers=2, edge_layers=3,
                     edge_heads=4, lr=1.156e-4, kl_warmup_epochs=25, dropout=0.2, sampler_warmup=20,
                     sampler_ramp=100, sampler_max_mix=0.75, beta_max=0.9, weight_decay=1e-4,
                     grad_clip=20.0, patience=20),
}
# Appendix D, "Model Capacity" (SEAN-T + SNS)
PAPER_PARAMS = {"paper-ho": 2_936_848, "paper-he": 6_420_810}


def sean_sns_specs(variant: str):
    """The paper's layout: SEAN-T (robot with 592 attributes, 40 steps) and SNS (no attributes,
    20 steps in He; Ho resamples every dataset to 40)."""
    sean = synthetic_info("sean_t", d_v=592, robot_attrs=True, window_steps=40)
    sns = synthetic_info("sns", d_v=0, robot_attrs=False, window_steps=20)
    return [DatasetSpec.from_info(sean, 40), DatasetSpec.from_info(sns, 40 if variant == "ho" else 20)]


@pytest.mark.parametrize("name", ["paper-ho", "paper-he"])
def test_paper_presets_hold_appendix_c3(name):
    cfg = get_config(name)
    for field, value in APPENDIX_C3[name].items():
        assert getattr(cfg, field) == value, field
    assert cfg.patch == 1  # one token per step, as the paper
    assert cfg.sampler == "adaptive"


@pytest.mark.parametrize("name", ["paper-ho", "paper-he"])
def test_paper_parameter_count_near_the_published_one(name):
    """The paper leaves some widths unstated (docs/model.md explains the gap); the count must stay
    within 20% of the published capacity."""
    cfg = get_config(name)
    n = count_parameters(StarsVAE(cfg, sean_sns_specs(cfg.variant)))
    assert abs(n - PAPER_PARAMS[name]) / PAPER_PARAMS[name] < 0.2, n


@pytest.mark.parametrize("name", ["paper-ho", "paper-he"])
def test_one_paper_size_training_step_recomputes_exactly(name):
    """A training step of the full-width model runs, and the paper presets' recomputation of the
    edge Transformer (edge_checkpoint) gives the same loss and gradients as storing everything."""
    torch.manual_seed(0)
    cfg = get_config(name)
    assert cfg.edge_checkpoint
    info = synthetic_info("sean_t", d_v=592, robot_attrs=True, window_steps=40)
    model = StarsVAE(cfg, [DatasetSpec.from_info(info, 40)])
    stored = copy.deepcopy(model)
    for enc in stored.edge_encoders.values():
        enc.checkpoint = False
    batch = make_batch(random_scenarios(2, info, 40, n_range=(3, 4), seed=1, partial=0.5), info)
    grads = []
    for m in (model, stored):
        m.train()
        torch.manual_seed(3)
        out = m(batch, torch.Generator().manual_seed(4))
        loss = m.loss(out, batch, 0.1)["total"]
        loss.backward()
        assert torch.isfinite(loss)
        grads.append((loss.detach(), {k: p.grad for k, p in m.named_parameters() if p.grad is not None}))
    assert torch.equal(grads[0][0], grads[1][0])
    assert grads[0][1].keys() == grads[1][1].keys()
    for k, g in grads[0][1].items():
        assert torch.equal(g, grads[1][1][k]), k
