"""Baselines on the probes' splits, subsets and seeds.

Every function here takes the same inputs as :func:`evaluation.probe.fit_probes` (training
features and labels, the entry levels of :mod:`evaluation.subsets`, validation and test data)
and returns predictions ``[S, F, n_test]``, so all methods are scored by the same code.

- :func:`weighted_random`: samples each test prediction from the class distribution of the
  labelled training subset (a label-aware lower bound).
- :func:`mlp_sweep`: a fully connected network (one hidden ReLU layer by default) on
  standardised raw inputs, AdamW, minibatches, early stopping on validation loss.
- :func:`random_forest_sweep`: scikit-learn's Random Forest (graph-level tasks).
- :class:`AutoEncoder` / :func:`train_autoencoder`: an MLP autoencoder of the raw per-node
  vectors (:mod:`evaluation.raw`), no graph, pretrained on the pretraining pool; its frozen
  codes go through the same readouts and linear probes as STARS latents.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

STREAM_RANDOM = 0x7A1D
STREAM_MLP = 0x31F
STREAM_RF = 0x2F0
STREAM_AE = 0xAE


def _subset_index(levels_row: np.ndarray, f: int) -> np.ndarray:
    return np.flatnonzero(levels_row <= f)


def weighted_random(y_train: np.ndarray, levels: np.ndarray, num_fractions: int, n_test: int,
                    num_classes: int, seeds) -> np.ndarray:
    """``[S, F, n_test]`` predictions drawn from each subset's training-label distribution."""
    S = levels.shape[0]
    out = np.zeros((S, num_fractions, n_test), np.int64)
    for s in range(S):
        rng = np.random.default_rng(np.random.SeedSequence([int(seeds[s]), STREAM_RANDOM]))
        for f in range(num_fractions):
            idx = _subset_index(levels[s], f)
            p = np.bincount(y_train[idx], minlength=num_classes).astype(np.float64)
            out[s, f] = rng.choice(num_classes, size=n_test, p=p / p.sum())
    return out


@dataclass
class MLPConfig:
    """The MLP baseline's hyper-parameters (not stated in the paper; chosen, documented)."""

    hidden: int = 128
    """Width of the hidden layer."""
    layers: int = 1
    """Hidden layers."""
    lr: float = 1e-3
    """AdamW learning rate."""
    weight_decay: float = 1e-4
    """AdamW weight decay."""
    batch_size: int = 128
    """Minibatch size."""
    max_epochs: int = 200
    """Upper bound on epochs."""
    patience: int = 20
    """Early-stopping patience on the validation loss (as the probes)."""
    class_weight: bool = False
    """Balanced class weights in the loss."""


class _StackedMLP(nn.Module):
    """``S`` independent MLPs evaluated with batched matrix products: ``x [S, n, D] -> [S, n, C]``."""

    def __init__(self, S: int, d_in: int, hidden: int, layers: int, d_out: int, gen: torch.Generator):
        super().__init__()
        dims = [d_in] + [hidden] * layers + [d_out]
        self.w = nn.ParameterList()
        self.b = nn.ParameterList()
        for a, b in zip(dims[:-1], dims[1:], strict=True):
            bound = 1.0 / np.sqrt(a)
            self.w.append(nn.Parameter((torch.rand(S, a, b, generator=gen) * 2 - 1) * bound))
            self.b.append(nn.Parameter((torch.rand(S, 1, b, generator=gen) * 2 - 1) * bound))

    def forward(self, x):
        for k, (w, b) in enumerate(zip(self.w, self.b, strict=True)):
            x = torch.baddbmm(b, x, w)
            if k < len(self.w) - 1:
                x = torch.relu(x)
        return x


def _loss_per_item(z, y, binary):
    if binary:
        z = z[..., 0]
        return nn.functional.softplus(z) - y.to(z.dtype) * z
    return -torch.gather(torch.log_softmax(z, -1), -1, y.unsqueeze(-1))[..., 0]


def mlp_sweep(x_train, y_train, levels, num_fractions, x_val, y_val, x_test, num_classes, binary,
              seeds, config: MLPConfig | None = None, progress=None) -> np.ndarray:
    """``[S, F, n_test]`` predictions of MLPs trained on each subset.

    For one fraction, the ``S`` seeds' subsets have equal sizes (stratified sizes depend on
    class counts only), so their networks train together as one stacked model; each seed keeps
    its best-validation weights and stops after ``patience`` epochs without improvement.
    Inputs are standardised with the statistics of the seed's subset.
    """
    cfg = config or MLPConfig()
    x_train = np.asarray(x_train, np.float32)
    y_train = np.asarray(y_train, np.int64)
    S = levels.shape[0]
    C = 1 if binary else num_classes
    K = 2 if binary else num_classes
    out = np.zeros((S, num_fractions, len(x_test)), np.int64)
    xv_all = torch.from_numpy(np.asarray(x_val, np.float32))
    xt_all = torch.from_numpy(np.asarray(x_test, np.float32))
    yv = torch.from_numpy(np.asarray(y_val, np.int64))
    for f in range(num_fractions):
        idx = np.stack([_subset_index(levels[s], f) for s in range(S)])  # [S, n_f]
        xs = torch.from_numpy(x_train[idx])  # [S, n_f, D]
        ys = torch.from_numpy(y_train[idx])
        mean = xs.mean(1, keepdim=True)
        sd = xs.std(1, keepdim=True, unbiased=False)
        sd = torch.where(sd > 1e-6, sd, torch.ones_like(sd))
        xs = (xs - mean) / sd
        xv = (xv_all[None] - mean) / sd
        xt = (xt_all[None] - mean) / sd
        counts = torch.nn.functional.one_hot(ys, K).sum(1).double()  # [S, K]
        if cfg.class_weight:
            cw = torch.where(counts > 0, counts.sum(-1, keepdim=True) / ((counts > 0).sum(-1, keepdim=True) * counts.clamp(min=1)), 0.0).float()
        else:
            cw = torch.ones(S, K)
        seed_gens = [np.random.default_rng(np.random.SeedSequence([int(seeds[s]), STREAM_MLP, f])) for s in range(S)]
        # one generator per seed for initial weights, so a seed's network does not depend on S
        model = _StackedMLP(S, xs.shape[2], cfg.hidden, cfg.layers, C, torch.Generator().manual_seed(0))
        with torch.no_grad():
            for s in range(S):
                g = torch.Generator().manual_seed(int(seed_gens[s].integers(2**62)))
                for w, b in zip(model.w, model.b, strict=True):
                    bound = 1.0 / np.sqrt(w.shape[1])
                    w[s] = (torch.rand(w.shape[1:], generator=g) * 2 - 1) * bound
                    b[s] = (torch.rand(b.shape[1:], generator=g) * 2 - 1) * bound
        opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        best = [p.detach().clone() for p in model.parameters()]
        best_loss = torch.full((S,), float("inf"))
        wait = torch.zeros(S, dtype=torch.long)
        n_f = xs.shape[1]
        bs = min(cfg.batch_size, n_f)
        for _epoch in range(cfg.max_epochs):
            perms = np.stack([g.permutation(n_f) for g in seed_gens])  # [S, n_f]
            model.train()
            for a in range(0, n_f, bs):
                sel = torch.from_numpy(perms[:, a:a + bs])
                xb = torch.gather(xs, 1, sel[..., None].expand(-1, -1, xs.shape[2]))
                yb = torch.gather(ys, 1, sel)
                wts = torch.gather(cw, 1, yb)
                loss = (_loss_per_item(model(xb), yb, binary) * wts).sum(1) / wts.sum(1).clamp(min=1e-12)
                opt.zero_grad(set_to_none=True)
                loss.sum().backward()
                opt.step()
            with torch.no_grad():
                z = model(xv)
                wv = cw[:, yv]
                vl = (_loss_per_item(z, yv[None].expand(S, -1), binary) * wv).sum(1) / wv.sum(1).clamp(min=1e-12)
                better = vl < best_loss
                best_loss = torch.where(better, vl, best_loss)
                for p, q in zip(model.parameters(), best, strict=True):
                    q.copy_(torch.where(better.view(-1, *[1] * (p.dim() - 1)), p, q))
                wait = torch.where(better, torch.zeros_like(wait), wait + 1)
            if progress is not None:
                progress(f, _epoch)
            if bool((wait >= cfg.patience).all()):
                break
        with torch.no_grad():
            for p, q in zip(model.parameters(), best, strict=True):
                p.copy_(q)
            z = model(xt)
            out[:, f] = ((z[..., 0] > 0).long() if binary else z.argmax(-1)).numpy()
    return out


def random_forest_sweep(x_train, y_train, levels, num_fractions, x_test, seeds,
                        n_estimators: int = 100, progress=None) -> np.ndarray:
    """``[S, F, n_test]`` predictions of scikit-learn Random Forests (one per seed and subset)."""
    from sklearn.ensemble import RandomForestClassifier

    S = levels.shape[0]
    out = np.zeros((S, num_fractions, len(x_test)), np.int64)
    for s in range(S):
        for f in range(num_fractions):
            idx = _subset_index(levels[s], f)
            rs = int(np.random.SeedSequence([int(seeds[s]), STREAM_RF, f]).generate_state(1)[0])
            rf = RandomForestClassifier(n_estimators=n_estimators, random_state=rs, n_jobs=1)
            rf.fit(x_train[idx], y_train[idx])
            out[s, f] = rf.predict(x_test)
            if progress is not None:
                progress(1)
    return out


# --------------------------------------------------------------------------- autoencoder

@dataclass
class AEConfig:
    """The no-graph autoencoder baseline (hyper-parameters chosen, documented)."""

    d_latent: int = 32
    """Code width (use the STARS runs' ``d_z`` to compare like with like)."""
    hidden: int = 256
    """Hidden width of the encoder and decoder MLPs."""
    lr: float = 1e-3
    """AdamW learning rate."""
    weight_decay: float = 1e-4
    """AdamW weight decay."""
    batch_size: int = 256
    """Minibatch size."""
    max_epochs: int = 100
    """Upper bound on pretraining epochs."""
    patience: int = 20
    """Early-stopping patience on the validation reconstruction loss."""


class AutoEncoder(nn.Module):
    """``x [n, D] -> z [n, d_z] -> x_hat [n, D]`` on standardised inputs (mean/sd are buffers)."""

    def __init__(self, d_in: int, config: AEConfig):
        super().__init__()
        self.encoder = nn.Sequential(nn.Linear(d_in, config.hidden), nn.ReLU(),
                                     nn.Linear(config.hidden, config.d_latent))
        self.decoder = nn.Sequential(nn.Linear(config.d_latent, config.hidden), nn.ReLU(),
                                     nn.Linear(config.hidden, d_in))
        self.register_buffer("mean", torch.zeros(d_in))
        self.register_buffer("sd", torch.ones(d_in))

    def encode(self, x: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            xt = (torch.from_numpy(np.asarray(x, np.float32)) - self.mean) / self.sd
            return self.encoder(xt).numpy()


def train_autoencoder(x_train: np.ndarray, x_val: np.ndarray, config: AEConfig | None = None,
                      seed: int = 0, progress=None) -> tuple[AutoEncoder, list[float]]:
    """Fit the autoencoder by MSE with early stopping on the validation rows; returns it and val losses."""
    cfg = config or AEConfig()
    x_train = torch.from_numpy(np.asarray(x_train, np.float32))
    x_val = torch.from_numpy(np.asarray(x_val, np.float32))
    gen = torch.Generator().manual_seed(int(np.random.SeedSequence([seed, STREAM_AE]).generate_state(1)[0]))
    rng = np.random.default_rng(np.random.SeedSequence([seed, STREAM_AE, 1]))
    torch_state = torch.random.get_rng_state()
    try:  # nn.Linear draws its initial weights from the global generator: seed it, then restore
        torch.manual_seed(int(torch.randint(0, 2**62, (1,), generator=gen)))
        ae = AutoEncoder(x_train.shape[1], cfg)
    finally:
        torch.random.set_rng_state(torch_state)
    ae.mean.copy_(x_train.mean(0))
    sd = x_train.std(0, unbiased=False)
    ae.sd.copy_(torch.where(sd > 1e-6, sd, torch.ones_like(sd)))
    xs, xv = (x_train - ae.mean) / ae.sd, (x_val - ae.mean) / ae.sd
    opt = torch.optim.AdamW(ae.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    best, best_loss, wait, history = None, float("inf"), 0, []
    for epoch in range(cfg.max_epochs):
        perm = torch.from_numpy(rng.permutation(len(xs)))
        for a in range(0, len(xs), cfg.batch_size):
            xb = xs[perm[a:a + cfg.batch_size]]
            loss = ((ae.decoder(ae.encoder(xb)) - xb) ** 2).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        with torch.no_grad():
            vl = float(((ae.decoder(ae.encoder(xv)) - xv) ** 2).mean())
        history.append(vl)
        if progress is not None:
            progress(epoch, vl)
        if vl < best_loss:
            best_loss, wait = vl, 0
            best = {k: v.clone() for k, v in ae.state_dict().items()}
        else:
            wait += 1
            if wait >= cfg.patience:
                break
    ae.load_state_dict(best)
    ae.eval()
    return ae, history
