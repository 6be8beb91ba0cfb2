"""The supervised comparison (paper Appendix D): the STARS architecture trained end to end.

The same encoder as a pretrained run (its configuration and dataset specs, fresh seeded
weights), followed by the probe's readout and one linear head, trained on the labels of each
seed's subset only (the nested subsets of every other method), AdamW at the configuration's
learning rate, early stopping on the validation items' loss. No reconstruction term: this is
what the paper calls the supervised GNN. Each seed and fraction is a full training run, so this
baseline is costly; it runs on the experiment's ``baseline_seeds`` and with a small epoch budget
(``supervised = {epochs = 20, patience = 5}`` by default; the paper's patience is 20).
"""

from __future__ import annotations

import numpy as np

STREAM_SUP = 0x5E9


def _pick_run(loaded, run_dirs, variant: str):
    for r, ld in zip(run_dirs, loaded, strict=True):
        if ld.config.variant == variant:
            return r, ld
    return (run_dirs[0], loaded[0]) if loaded else (None, None)


def supervised_sweep(exp, loaded, run_dirs, td, seeds, fractions):
    """``(preds [S, F, n_test] | None, method label, note)`` for one task."""
    import torch

    from stars.batch import Loader, WindowDataset
    from stars.store import Store
    from stars.train import build_model

    opts = dict(exp.supervised)
    variant = opts.get("variant", "he")
    run_dir, ld = _pick_run(loaded, run_dirs, variant)
    if ld is None:
        return None, "", "Supervised end-to-end: skipped (needs a pretrained run to copy the architecture from)."
    cfg, scaler, specs = ld.config, ld.scaler, ld.specs
    epochs = int(opts.get("epochs", 20))
    patience = int(opts.get("patience", 5))
    label = f"Supervised end-to-end ({cfg.variant.capitalize()})"
    note = (f"{label}: the {cfg.name} architecture trained on the labels only, {len(seeds)} seeds, "
            f"at most {epochs} epochs, patience {patience}.")
    items = td.items
    task = td.task
    C = 1 if task.binary else len(task.classes)
    store = Store(exp.data)
    robot = store.info.robot_code
    windows = WindowDataset.for_config(store, cfg, scaler=scaler, cache=True)
    # item lookup per window: list of (node, y, position in items)
    by_window: dict[int, list[tuple[int, int, int]]] = {}
    for k, (w, n, y) in enumerate(zip(items.window, items.node, items.y, strict=True)):
        by_window.setdefault(int(w), []).append((int(n), int(y), k))
    test_pos = {int(k): j for j, k in enumerate(td.test)}
    out = np.zeros((len(seeds), len(fractions), len(td.test)), np.int64)

    def targets(batch, allowed: np.ndarray):
        """``[B, N]`` (node) or ``[B]`` (graph) labels of allowed items, -1 elsewhere; item positions."""
        wins = batch.window_index.numpy()
        b, n = batch.node_mask.shape
        lab = np.full((b,) if task.level == "graph" else (b, n), -1, np.int64)
        pos = np.full(lab.shape, -1, np.int64)
        for i, w in enumerate(wins):
            for node, y, k in by_window.get(int(w), []):
                if allowed[k]:
                    if task.level == "graph":
                        lab[i], pos[i] = y, k
                    else:
                        lab[i, node], pos[i, node] = y, k
        return torch.from_numpy(lab), pos

    def readout(mu, batch):
        is_r = batch.tau == robot
        r_idx = torch.argmax(is_r.long(), dim=1)
        z_r = mu[torch.arange(mu.shape[0]), r_idx]  # [B, d]
        if task.level == "graph":
            h = (~is_r) & batch.node_mask.bool()
            zh = (mu * h[..., None]).sum(1) / h.sum(1, keepdim=True).clamp(min=1)
            return torch.cat([z_r, zh], -1)  # [B, 2d]
        return torch.cat([z_r[:, None].expand_as(mu), mu], -1)  # [B, N, 2d]

    def loss_of(z, y):
        sel = y >= 0
        if not bool(sel.any()):
            return None
        z, y = z[sel], y[sel]
        if task.binary:
            return torch.nn.functional.binary_cross_entropy_with_logits(z[:, 0], y.float())
        return torch.nn.functional.cross_entropy(z, y)

    def windows_of(positions):
        return np.unique(items.window[positions])

    val_allowed = np.zeros(len(items.y), bool)
    val_allowed[td.val] = True
    test_allowed = np.zeros(len(items.y), bool)
    test_allowed[td.test] = True
    for s, seed in enumerate(seeds):
        for f in range(len(fractions)):
            sub = td.train[td.levels[s] <= f]
            allowed = np.zeros(len(items.y), bool)
            allowed[sub] = True
            init = int(np.random.SeedSequence([int(seed), STREAM_SUP, f]).generate_state(1)[0]) % (2**31)
            model = build_model(cfg, specs, seed=init)
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(init)
                head = torch.nn.Linear(2 * cfg.d_latent, C)
            params = list(model.parameters()) + list(head.parameters())
            opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
            # positions of the store's dataset are its window indices
            data = Loader.for_config(windows.subset(windows_of(sub)), cfg, seed=init, rank=0, world_size=1)
            vdata = Loader.for_config(windows.subset(windows_of(td.val)), cfg, shuffle=False, rank=0, world_size=1)
            tdata = Loader.for_config(windows.subset(windows_of(td.test)), cfg, shuffle=False, rank=0, world_size=1)
            best, best_state, wait = float("inf"), None, 0
            gen = torch.Generator().manual_seed(init)
            for epoch in range(epochs):
                model.train()
                head.train()
                for batch in data.batches(epoch):
                    y, _ = targets(batch, allowed)
                    out_m = model(batch, generator=gen)
                    loss = loss_of(head(readout(out_m["mu"], batch)), y)
                    if loss is None:
                        continue
                    opt.zero_grad(set_to_none=True)
                    loss.backward()
                    torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
                    opt.step()
                model.eval()
                head.eval()
                tot, cnt = 0.0, 0
                with torch.no_grad():
                    for batch in vdata.batches(0):
                        y, _ = targets(batch, val_allowed)
                        lv = loss_of(head(readout(model(batch)["mu"], batch)), y)
                        if lv is not None:
                            k = int((y >= 0).sum())
                            tot, cnt = tot + float(lv) * k, cnt + k
                vl = tot / max(cnt, 1)
                if vl < best:
                    best, wait = vl, 0
                    best_state = ({k: v.clone() for k, v in model.state_dict().items()},
                                  {k: v.clone() for k, v in head.state_dict().items()})
                else:
                    wait += 1
                    if wait >= patience:
                        break
            model.load_state_dict(best_state[0])
            head.load_state_dict(best_state[1])
            model.eval()
            head.eval()
            with torch.no_grad():
                for batch in tdata.batches(0):
                    y, pos = targets(batch, test_allowed)
                    z = head(readout(model(batch)["mu"], batch))
                    pred = (z[..., 0] > 0).long() if task.binary else z.argmax(-1)
                    sel = pos >= 0
                    for k, p in zip(pos[sel], pred.numpy()[sel], strict=True):
                        out[s, f, test_pos[int(k)]] = int(p)
    store.close()
    return out, label, note
