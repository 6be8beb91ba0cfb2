"""The batched probe against independently trained per-probe references."""

import numpy as np
import pytest
import torch
from sklearn.linear_model import LogisticRegression
from sklearn.preprocessing import StandardScaler

from evaluation.metrics import macro_f1
from evaluation.probe import ProbeConfig, fit_probes
from evaluation.subsets import entry_levels

torch.set_num_threads(1)


def _data(seed=0, n=300, d=6, c=3):
    rng = np.random.default_rng(seed)
    y = rng.choice(c, size=n, p=np.arange(1, c + 1) / np.arange(1, c + 1).sum())
    centers = rng.normal(size=(c, d)) * 1.5
    x = (centers[y] + rng.normal(size=(n, d))) * rng.uniform(0.5, 4, d) + rng.normal(size=d) * 3
    return x.astype(np.float32), y


def _reference(x, y, idx, xv, yv, c, binary, cfg: ProbeConfig):
    """One probe the plain way: explicit standardisation, nn.Linear at zero, autograd, AdamW."""
    xs = torch.tensor(x[idx], dtype=torch.float64)
    mean, sd = xs.mean(0), xs.std(0, unbiased=False)
    sd = torch.where(sd > 0, sd, torch.ones_like(sd))
    xs = ((xs - mean) / sd).float()
    xvs = ((torch.tensor(xv, dtype=torch.float64) - mean) / sd).float()
    lin = torch.nn.Linear(x.shape[1], 1 if binary else c)
    torch.nn.init.zeros_(lin.weight)
    torch.nn.init.zeros_(lin.bias)
    opt = torch.optim.AdamW(lin.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    yt, yvt = torch.tensor(y[idx]), torch.tensor(yv)
    k = 2 if binary else c
    if cfg.class_weight:
        cnt = torch.bincount(yt, minlength=k).double()
        w = torch.where(cnt > 0, cnt.sum() / ((cnt > 0).sum() * cnt.clamp(min=1)), 0.0).float()
    else:
        w = torch.ones(k)

    def loss(z, t):
        if binary:
            per = torch.nn.functional.binary_cross_entropy_with_logits(z[:, 0], t.float(), reduction="none")
        else:
            per = torch.nn.functional.cross_entropy(z, t, reduction="none")
        return (per * w[t]).sum() / w[t].sum()

    best, best_state, wait = float("inf"), None, 0
    for _ in range(cfg.max_epochs):
        opt.zero_grad()
        loss(lin(xs), yt).backward()
        opt.step()
        with torch.no_grad():
            vl = float(loss(lin(xvs), yvt))
        if vl < best * (1 - cfg.min_delta):
            best, wait = vl, 0
            best_state = (lin.weight.detach().clone(), lin.bias.detach().clone())
        else:
            wait += 1
            if wait >= cfg.patience:
                break

    def predict(xt):
        z = ((torch.tensor(xt, dtype=torch.float64) - mean) / sd).float() @ best_state[0].T + best_state[1]
        return (z[:, 0] > 0).long().numpy() if binary else z.argmax(1).numpy()

    return predict, best


@pytest.mark.parametrize("binary,class_weight", [(False, False), (True, False), (False, True)])
def test_batched_equals_independent_probes(binary, class_weight):
    c = 2 if binary else 3
    x, y = _data(1, c=c)
    tr, va, te = np.arange(200), np.arange(200, 250), np.arange(250, 300)
    fractions = (0.1, 0.5, 1.0)
    seeds = [0, 1]
    levels = entry_levels(y[tr], fractions, seeds)
    cfg = ProbeConfig(lr=0.02, max_epochs=80, patience=20, class_weight=class_weight)
    fit = fit_probes(x[tr], y[tr], levels, len(fractions), x[va], y[va], c, binary, cfg)
    pred = fit.predict(x[te])
    for s in range(len(seeds)):
        for f in range(len(fractions)):
            idx = np.flatnonzero(levels[s] <= f)
            ref_pred, ref_best = _reference(x[tr], y[tr], idx, x[va], y[va], c, binary, cfg)
            # Balanced weights make the bias gradient exactly zero at the start, where Adam's
            # first step follows the sign of rounding noise: agree to 1% there, 1e-4 otherwise.
            rel = 1e-2 if class_weight else 1e-4
            assert fit.best_val_loss[s, f] == pytest.approx(ref_best, rel=rel, abs=1e-5)
            assert (pred[s, f] != ref_pred(x[te])).mean() <= 0.04


def test_probe_recovers_gaussian_clusters_like_sklearn():
    x, y = _data(2, n=900, d=10, c=4)
    tr, va, te = np.arange(600), np.arange(600, 700), np.arange(700, 900)
    levels = entry_levels(y[tr], (1.0,), [0])
    fit = fit_probes(x[tr], y[tr], levels, 1, x[va], y[va], 4, False, ProbeConfig())
    ours = macro_f1(y[te], fit.predict(x[te])[0, 0], 4)
    sc = StandardScaler().fit(x[tr])
    ref = LogisticRegression(max_iter=2000).fit(sc.transform(x[tr]), y[tr]).predict(sc.transform(x[te]))
    assert ours == pytest.approx(macro_f1(y[te], ref, 4), abs=0.03)
    assert ours > 0.6


def test_constant_feature_is_harmless():
    x, y = _data(3)
    x[:, 2] = 5.0
    levels = entry_levels(y[:200], (0.5, 1.0), [0])
    fit = fit_probes(x[:200], y[:200], levels, 2, x[200:250], y[200:250], 3, False, ProbeConfig(max_epochs=30))
    assert np.isfinite(fit.weight.numpy()).all()
