"""Linear probes, all seeds and label fractions of one task trained at once.

One probe is a single linear layer on standardised readouts (mean and standard deviation from
that probe's labelled training subset only), trained full-batch with AdamW on the
(optionally class-weighted) cross-entropy, early-stopped on the validation split with a
patience of 20 epochs, its best-validation weights kept. Binary tasks use one logit and the
logistic loss (the paper's ``3 x (256 + 1)`` parameters for three binary heads); multi-class
tasks one softmax head over all classes.

Why batched: a sweep is ``S`` seeds x ``F`` fractions probes of the same shape. They are held as
one parameter tensor ``W [S, F, d, C]``; the summed loss has independent gradients per probe
and AdamW is element-wise, so one optimiser over the stack is exactly ``S x F`` independent
optimisers. Because the subsets are nested (:mod:`evaluation.subsets`), the training items of a
seed are split into blocks by entry level; block ``b`` is multiplied once with the weights of
the fractions ``>= b``, so each item is visited once per seed rather than once per fraction.
Standardisation is folded into the weights (``W / sd``, ``b - (m / sd) W``), which is the same
function and the same gradient in the standardised parameters, without materialising ``S x F``
standardised copies of the data.

Initial weights are zero (the problem is convex) and the training is full-batch, so a probe
has no randomness of its own: its result depends on the data and its subset only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch


@dataclass
class ProbeConfig:
    """Hyper-parameters of the linear probe (paper Appendix C: AdamW, wd 1e-4, patience 20)."""

    lr: float = 0.02
    """AdamW learning rate (full-batch steps)."""
    weight_decay: float = 1e-4
    """AdamW decoupled weight decay (paper: probe weight decay 1e-4)."""
    max_epochs: int = 600
    """Upper bound on full-batch epochs."""
    patience: int = 20
    """Epochs without a validation-loss improvement before a probe stops (paper: 20)."""
    class_weight: bool = False
    """Weight classes inversely to their frequency in the probe's training subset ("balanced")."""


@dataclass
class ProbeFit:
    """Trained probes in input space: ``logits = x @ weight + bias``."""

    weight: torch.Tensor
    """``[S, F, d, C]`` best-validation weights with standardisation folded in."""
    bias: torch.Tensor
    """``[S, F, C]``."""
    best_epoch: np.ndarray
    """``[S, F]`` epoch (1-based) of the best validation loss."""
    best_val_loss: np.ndarray
    """``[S, F]``."""
    binary: bool

    def logits(self, x: np.ndarray | torch.Tensor) -> torch.Tensor:
        """``[S, F, n, C]`` for inputs ``x [n, d]``."""
        x = torch.as_tensor(np.asarray(x, dtype=np.float32))
        s, f, d, c = self.weight.shape
        out = x @ self.weight.permute(2, 0, 1, 3).reshape(d, s * f * c)
        return out.reshape(-1, s, f, c).permute(1, 2, 0, 3) + self.bias[:, :, None, :]

    def predict(self, x) -> np.ndarray:
        """``[S, F, n]`` class indices."""
        z = self.logits(x)
        if self.binary:
            return (z[..., 0] > 0).long().numpy()
        return z.argmax(dim=-1).numpy()


def _loss(z: torch.Tensor, y: torch.Tensor, binary: bool) -> torch.Tensor:
    """Per-item loss; ``z [..., n, C]``, ``y`` broadcastable to ``[..., n]``."""
    if binary:
        z = z[..., 0]
        return torch.nn.functional.softplus(z) - y.to(z.dtype) * z
    logp = torch.log_softmax(z, dim=-1)
    return -torch.gather(logp, -1, y.expand(z.shape[:-1]).unsqueeze(-1))[..., 0]


def fit_probes(x_train: np.ndarray, y_train: np.ndarray, levels: np.ndarray, num_fractions: int,
               x_val: np.ndarray, y_val: np.ndarray, num_classes: int, binary: bool,
               config: ProbeConfig | None = None, progress=None) -> ProbeFit:
    """Train ``S x F`` linear probes at once.

    ``x_train [n, d]``, ``y_train [n]``; ``levels [S, n]`` from
    :func:`evaluation.subsets.entry_levels` (item ``k`` is in fraction ``f``'s subset of seed
    ``s`` iff ``levels[s, k] <= f``); ``x_val [m, d]``, ``y_val [m]`` the validation split,
    shared by all probes. ``progress`` is an optional callable ``(epoch, active)``.
    """
    cfg = config or ProbeConfig()
    x_train = np.asarray(x_train, dtype=np.float32)
    y_train = np.asarray(y_train, dtype=np.int64)
    levels = np.asarray(levels, dtype=np.int64)
    S, n = levels.shape
    F = int(num_fractions)
    d = x_train.shape[1]
    C = 1 if binary else int(num_classes)
    K = 2 if binary else int(num_classes)
    if x_val.shape[0] == 0:
        raise ValueError("the validation split is empty: early stopping needs it")

    # Blocks by entry level. Block sizes depend on class counts only, so they agree across seeds.
    order = np.argsort(levels, axis=1, kind="stable")
    counts = np.stack([(levels == b).sum(axis=1) for b in range(F)], axis=1)  # [S, F]
    if not (counts == counts[:1]).all():
        raise ValueError("subsets of different seeds have different block sizes")
    bounds = np.concatenate([[0], np.cumsum(counts[0])])
    xb, yb = [], []
    for b in range(F):
        idx = order[:, bounds[b]:bounds[b + 1]]  # [S, n_b]
        xb.append(torch.from_numpy(x_train[idx]))  # [S, n_b, d]
        yb.append(torch.from_numpy(y_train[idx]))  # [S, n_b]

    # Per-probe standardisation statistics from the probe's own subset (float64 sums).
    x64 = [t.double() for t in xb]
    sums = torch.stack([t.sum(1) for t in x64], 1).cumsum(1)  # [S, F, d]
    sq = torch.stack([(t * t).sum(1) for t in x64], 1).cumsum(1)
    cnt = torch.from_numpy(np.cumsum(counts, axis=1)).double()[..., None]  # [S, F, 1]
    mean = sums / cnt.clamp(min=1)
    var = (sq / cnt.clamp(min=1) - mean * mean).clamp(min=0)
    sd = var.sqrt()
    sd = torch.where(sd > 1e-8 * (1 + mean.abs()), sd, torch.ones_like(sd))
    mean, sd = mean.float(), sd.float()
    del x64

    # Class weights per probe (1 unless balanced weighting is asked for).
    onehot_counts = torch.stack(
        [torch.nn.functional.one_hot(t, K).sum(1) for t in yb], 1).cumsum(1).double()  # [S, F, K]
    if cfg.class_weight:
        present = (onehot_counts > 0).sum(-1, keepdim=True)
        cw = torch.where(onehot_counts > 0,
                         onehot_counts.sum(-1, keepdim=True) / (present * onehot_counts.clamp(min=1)),
                         torch.zeros_like(onehot_counts))
    else:
        cw = torch.ones_like(onehot_counts)
    norm = (cw * onehot_counts).sum(-1).float().clamp(min=1e-12)  # [S, F]
    cw = cw.float()

    W = torch.zeros(S, F, d, C, requires_grad=True)
    B = torch.zeros(S, F, C, requires_grad=True)
    opt = torch.optim.AdamW([W, B], lr=cfg.lr, weight_decay=cfg.weight_decay)
    xv = torch.from_numpy(np.asarray(x_val, dtype=np.float32))
    yv = torch.from_numpy(np.asarray(y_val, dtype=np.int64))
    best_w = torch.zeros(S, F, d, C)
    best_b = torch.zeros(S, F, C)
    best_loss = torch.full((S, F), float("inf"))
    best_epoch = torch.zeros(S, F, dtype=torch.long)
    wait = torch.zeros(S, F, dtype=torch.long)

    def folded():
        w_eff = W / sd[..., None]
        b_eff = B - torch.einsum("sfd,sfdc->sfc", mean / sd, W)
        return w_eff, b_eff

    for epoch in range(1, cfg.max_epochs + 1):
        opt.zero_grad(set_to_none=True)
        w_eff, b_eff = folded()
        total = torch.zeros(S, F)
        for b in range(F):
            if xb[b].shape[1] == 0:
                continue
            wb = w_eff[:, b:].permute(0, 2, 1, 3).reshape(S, d, (F - b) * C)
            z = torch.bmm(xb[b], wb).reshape(S, -1, F - b, C) + b_eff[:, None, b:]  # [S, n_b, F-b, C]
            y = yb[b][:, :, None].expand(-1, -1, F - b)  # [S, n_b, F-b]
            per = _loss(z, y, binary)
            wts = torch.gather(cw[:, b:].unsqueeze(1).expand(-1, y.shape[1], -1, -1), -1,
                               y.unsqueeze(-1))[..., 0]  # [S, n_b, F-b]
            total[:, b:] = total[:, b:] + (per * wts).sum(1)
        (total / norm).sum().backward()
        opt.step()

        with torch.no_grad():
            w_eff, b_eff = folded()
            zv = (xv @ w_eff.permute(2, 0, 1, 3).reshape(d, S * F * C)).reshape(-1, S, F, C)
            zv = zv.permute(1, 2, 0, 3) + b_eff[:, :, None, :]  # [S, F, m, C]
            per = _loss(zv, yv, binary)  # [S, F, m]
            wv = cw[:, :, yv]  # [S, F, m]
            vloss = (per * wv).sum(-1) / wv.sum(-1).clamp(min=1e-12)
            better = vloss < best_loss
            best_loss = torch.where(better, vloss, best_loss)
            best_epoch = torch.where(better, torch.full_like(best_epoch, epoch), best_epoch)
            best_w = torch.where(better[..., None, None], w_eff, best_w)
            best_b = torch.where(better[..., None], b_eff, best_b)
            wait = torch.where(better, torch.zeros_like(wait), wait + 1)
        active = int((wait < cfg.patience).sum())
        if progress is not None:
            progress(epoch, active)
        if active == 0:
            break
    return ProbeFit(weight=best_w, bias=best_b, best_epoch=best_epoch.numpy(),
                    best_val_loss=best_loss.numpy(), binary=binary)
