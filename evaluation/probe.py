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
    min_delta: float = 1e-4
    """Relative validation-loss decrease that counts as an improvement for early stopping."""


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

    A fraction whose subset is every training item (100%) is the same probe for every seed (a
    probe has no randomness of its own), so it is trained once and shared.
    """
    levels = np.asarray(levels, dtype=np.int64)
    S, F = levels.shape[0], int(num_fractions)
    full = [f for f in range(F) if (levels <= f).all()]
    if S > 1 and full:
        f0 = full[0]
        parts = []
        if f0 > 0:
            parts.append(_fit_stack(x_train, y_train, np.minimum(levels, f0), f0, x_val, y_val,
                                    num_classes, binary, config, progress))
        one = _fit_stack(x_train, y_train, np.zeros((1, levels.shape[1]), np.int64), 1, x_val, y_val,
                         num_classes, binary, config, progress if f0 == 0 else None)
        rep = F - f0
        parts.append(ProbeFit(one.weight.expand(S, rep, -1, -1).clone(), one.bias.expand(S, rep, -1).clone(),
                              np.broadcast_to(one.best_epoch, (S, rep)).copy(),
                              np.broadcast_to(one.best_val_loss, (S, rep)).copy(), binary))
        return ProbeFit(torch.cat([p.weight for p in parts], 1), torch.cat([p.bias for p in parts], 1),
                        np.concatenate([p.best_epoch for p in parts], 1),
                        np.concatenate([p.best_val_loss for p in parts], 1), binary)
    return _fit_stack(x_train, y_train, levels, F, x_val, y_val, num_classes, binary, config, progress)


def _fit_stack(x_train, y_train, levels, num_fractions, x_val, y_val, num_classes, binary,
               config, progress) -> ProbeFit:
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
    xb, xbt, yb = [], [], []
    for b in range(F):
        idx = order[:, bounds[b]:bounds[b + 1]]  # [S, n_b]
        xb.append(torch.from_numpy(x_train[idx]))  # [S, n_b, d]
        xbt.append(xb[-1].transpose(1, 2).contiguous())  # [S, d, n_b] for the weight gradient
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

    W = torch.zeros(S, F, d, C)
    B = torch.zeros(S, F, C)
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

    # Per-item class weight / probe normaliser, per block: [S, n_b, F-b].
    item_w = [torch.gather(cw[:, b:].unsqueeze(1).expand(-1, yb[b].shape[1], -1, -1), -1,
                           yb[b][:, :, None, None].expand(-1, -1, F - b, 1))[..., 0]
              / norm[:, None, b:] for b in range(F)]
    onehot = [torch.nn.functional.one_hot(yb[b], K).float()[:, :, None, :C] if not binary
              else yb[b].float()[:, :, None, None] for b in range(F)]

    live = None  # seeds with an active probe; the block tensors are compacted to them

    for epoch in range(1, cfg.max_epochs + 1):
        # The gradient of the (weighted) cross-entropy is written out, (p - y) x / norm: it
        # avoids autograd's copies of the data and is what autograd would compute.
        with torch.no_grad():
            w_eff, b_eff = folded()
            g_w = torch.zeros(S, F, d, C)
            g_b = torch.zeros(S, F, C)
            act = (wait < cfg.patience).numpy()
            seeds_live = np.flatnonzero(act.any(1))
            if live is None or len(seeds_live) < len(live):
                # rare (at most S times): copy the live seeds' blocks once, not every epoch
                live = seeds_live
                sel = torch.from_numpy(live)
                cxb = [t[sel] for t in xb]
                cxbt = [t[sel] for t in xbt]
                con = [t[sel] for t in onehot]
                ciw = [t[sel] for t in item_w]
            sl = torch.from_numpy(live)
            L = len(live)
            # fractions below f_lo have stopped for every seed: their columns are skipped
            f_lo = int(np.flatnonzero(act[live].any(0))[0])
            we, be = w_eff[sl], b_eff[sl]
            gw = torch.zeros(L, F, d, C)
            gb = torch.zeros(L, F, C)
            for b in range(F):
                nb = cxb[b].shape[1]
                lo = max(b, f_lo)
                if nb == 0:
                    continue
                wb = we[:, lo:].permute(0, 2, 1, 3).reshape(L, d, (F - lo) * C)
                z = torch.bmm(cxb[b], wb).reshape(L, nb, F - lo, C) + be[:, None, lo:]
                if binary:
                    p = torch.sigmoid(z)
                else:  # torch.softmax is slow over a last axis of a few classes on CPU
                    p = (z - z.amax(-1, keepdim=True)).exp_()
                    p = p / p.sum(-1, keepdim=True)
                g = (p - con[b]) * ciw[b][:, :, lo - b:, None]  # [L, n_b, F-lo, C]
                gb[:, lo:] += g.sum(1)
                gw[:, lo:] += torch.bmm(cxbt[b], g.reshape(L, nb, (F - lo) * C)).reshape(
                    L, d, F - lo, C).permute(0, 2, 1, 3)
            g_w[sl], g_b[sl] = gw, gb
            # chain rule through the folded standardisation
            W.grad = g_w / sd[..., None] - (mean / sd)[..., None] * g_b[:, :, None, :]
            B.grad = g_b
        opt.step()

        with torch.no_grad():
            w_eff, b_eff = folded()
            # validation loss of the live seeds' columns >= f_lo only; others stay +inf (stopped)
            nf = F - f_lo
            wl = w_eff[sl, f_lo:]
            zv = (xv @ wl.permute(2, 0, 1, 3).reshape(d, L * nf * C)).reshape(-1, L, nf, C)
            zv = zv.permute(1, 2, 0, 3) + b_eff[sl, f_lo:, None, :]  # [L, nf, m, C]
            per = _loss(zv, yv, binary)  # [L, nf, m]
            wv = cw[sl, f_lo:][:, :, yv]  # [L, nf, m]
            vloss = torch.full((S, F), float("inf"))
            vloss[sl[:, None], torch.arange(f_lo, F)[None, :]] = (per * wv).sum(-1) / wv.sum(-1).clamp(min=1e-12)
            # a probe that has stopped stays stopped: later dips of its loss do not count
            better = (vloss < best_loss * (1 - cfg.min_delta)) & (wait < cfg.patience)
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
