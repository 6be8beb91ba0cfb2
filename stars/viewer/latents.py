"""Latent trajectories: encode each window of an episode, project with a PCA, log as a 2-D view.

The model's window slides along an episode by taking the windows stored for that group in
time order. Each agent's latent ``mu`` at window ``w`` is placed on the timeline at the
window's end (``t0 + T / rate``): the latent an online system would have after seeing that
window. The projection is a PCA (numpy SVD) fitted on the latents of a seeded sample of the
store's windows, so that the axes are the dataset's main directions of variation, not the
episode's.

Agents are matched across windows of one episode by ``Scenario.meta["agents"]`` or
``meta["ids"]`` (ids written by the importers) and, where a window has none, by their index
in the window.

Entities: ``latent/agents`` (points, class id = agent type), ``latent/labels/<name>`` (halos
by node label, like the scene) and ``latent/trails`` (each agent's last
:data:`LATENT_TRAIL_WINDOWS` positions).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stars.record import DatasetInfo, Scenario
from stars.viewer import style
from stars.viewer.scene import episode_of, trails

LATENT_TRAIL_WINDOWS = 8
"""How many past window positions a latent trail shows."""


@dataclass
class PCA:
    """A linear projection ``(x - mean) @ components.T``; ``components [k, d]`` orthonormal rows."""

    mean: np.ndarray
    """``[d]`` mean of the fitted latents."""
    components: np.ndarray
    """``[k, d]`` principal directions, largest variance first (sign: largest |loading| positive)."""
    explained: np.ndarray
    """``[k]`` fraction of the total variance along each component."""
    scale: float
    """Standard deviation of the fitted data along the first component (sets drawn sizes)."""

    def transform(self, x: np.ndarray) -> np.ndarray:
        return (np.asarray(x, np.float64) - self.mean) @ self.components.T


def fit_pca(x: np.ndarray, k: int = 2, max_rows: int = 50_000, seed: int = 0) -> PCA:
    """PCA of ``x [M, d]`` by SVD of the centred data (a seeded sample of ``max_rows`` rows)."""
    x = np.asarray(x, np.float64)
    if x.ndim != 2 or x.shape[0] < 2:
        raise ValueError(f"PCA needs [M >= 2, d] latents, got shape {x.shape}")
    if x.shape[0] > max_rows:
        rows = np.random.default_rng(seed).choice(x.shape[0], max_rows, replace=False)
        x = x[np.sort(rows)]
    mean = x.mean(axis=0)
    _, s, vt = np.linalg.svd(x - mean, full_matrices=False)
    k = min(k, vt.shape[0])
    comps = vt[:k]
    # Fix each component's sign so the same data give the same picture.
    flip = np.sign(comps[np.arange(k), np.abs(comps).argmax(axis=1)])
    comps = comps * flip[:, None]
    var = s**2
    explained = var[:k] / max(var.sum(), 1e-12)
    scale = float(s[0] / np.sqrt(max(x.shape[0] - 1, 1))) if s.size else 1.0
    if k < 2:  # a 1-D latent: pad a zero axis so the 2-D view still works
        comps = np.vstack([comps, np.zeros((2 - k, x.shape[1]))])
        explained = np.concatenate([explained, np.zeros(2 - k)])
    return PCA(mean=mean, components=comps, explained=explained, scale=scale or 1.0)


def agent_keys(sc: Scenario) -> list[str]:
    """Ids matching a window's agents to those of other windows of the same episode.

    ``meta["agents"]`` (or ``meta["ids"]``, ETH/UCY) where the producer wrote the agents' ids,
    else the index in the window;
    prefixed by the episode (:func:`stars.viewer.scene.episode_of`) so trails never join two
    episodes.
    """
    ep = episode_of(sc)
    for name in ("agents", "ids"):
        ids = sc.meta.get(name)
        if isinstance(ids, list) and len(ids) == sc.num_agents:
            return [f"{ep}/{i}" for i in ids]
    return [f"{ep}/#{i}" for i in range(sc.num_agents)]


@dataclass
class LatentTracks:
    """Projected latents of a sequence of windows, laid out per agent over window positions."""

    times: np.ndarray
    """``[W]`` seconds: the end of each window."""
    xy: np.ndarray
    """``[A, W, 2]`` projected latent of agent ``a`` at window ``w`` (0 where absent)."""
    present: np.ndarray
    """``[A, W]`` bool: agent ``a`` is in window ``w``."""
    tau: np.ndarray
    """``[A, W]`` agent type (``-1`` where absent)."""
    labels: dict[str, np.ndarray]
    """``{name: [A, W]}`` node labels (``-1`` where none or absent)."""
    keys: list[str]
    """``[A]`` agent ids."""


def latent_tracks(windows: list[Scenario], projected: list[np.ndarray]) -> LatentTracks:
    """Scatter per-window ``projected [N_w, 2]`` latents onto an agent x window grid."""
    keys_w = [agent_keys(sc) for sc in windows]
    keys, inverse = np.unique(np.concatenate(keys_w), return_inverse=True)
    win = np.repeat(np.arange(len(windows)), [len(k) for k in keys_w])
    a, w = len(keys), len(windows)
    xy = np.zeros((a, w, 2))
    present = np.zeros((a, w), bool)
    tau = np.full((a, w), -1, np.int64)
    xy[inverse, win] = np.concatenate(projected)[:, :2]
    present[inverse, win] = True
    tau[inverse, win] = np.concatenate([sc.tau for sc in windows])
    names = sorted(set().union(*(sc.node_labels for sc in windows)))
    labels = {}
    for name in names:
        lab = np.full((a, w), -1, np.int64)
        lab[inverse, win] = np.concatenate(
            [sc.node_labels.get(name, np.full(sc.num_agents, -1, np.int64)) for sc in windows])
        labels[name] = lab
    times = np.array([sc.t0 + sc.num_steps / sc.rate for sc in windows], np.float64)
    return LatentTracks(times=times, xy=xy, present=present, tau=tau, labels=labels, keys=[str(k) for k in keys])


def log_latents(rec, info: DatasetInfo, lt: LatentTracks, pca: PCA) -> None:
    """Send ``latent/agents``, ``latent/labels/<name>`` and ``latent/trails`` in bulk."""
    import rerun as rr

    rec.log(f"{style.LATENT}/agents", style.annotation_context(style.agent_type_classes(info.agent_types)),
            static=True)
    for name, vocab in info.node_label_vocabs.items():
        rec.log(f"{style.LATENT}/labels/{name}", style.annotation_context(style.label_classes(vocab)), static=True)
    style.log_draw_orders(rec, list(info.node_label_vocabs), root=style.LATENT)
    order = np.argsort(lt.times, kind="stable")
    times = lt.times[order]
    xy, present, tau = lt.xy[:, order], lt.present[:, order], lt.tau[:, order]
    shown_t = present.T  # [W, A]
    lengths = shown_t.sum(axis=1)
    pos = style.to_view(xy.transpose(1, 0, 2)[shown_t])  # PC1 right, PC2 up
    r = 0.04 * pca.scale
    index = [rr.TimeColumn(style.TIMELINE, duration=times)]
    short = np.asarray([k.rsplit("/", 1)[-1] for k in lt.keys])
    key_of = np.broadcast_to(short[None, :], shown_t.shape)[shown_t]
    rec.send_columns(f"{style.LATENT}/agents", indexes=index, columns=rr.Points2D.columns(
        positions=pos, radii=np.full(len(pos), r, np.float32), class_ids=tau.T[shown_t].astype(np.uint16),
        labels=key_of,
    ).partition(lengths))
    names = list(info.node_label_vocabs)
    step_of = np.repeat(np.arange(len(times)), lengths)
    for depth, name in enumerate(names):
        lab = lt.labels.get(name)
        if lab is None:
            continue
        lab = lab[:, order].T[shown_t]
        has = lab >= 0
        rec.send_columns(f"{style.LATENT}/labels/{name}", indexes=index, columns=rr.Points2D.columns(
            positions=pos[has], radii=np.full(int(has.sum()), r * (1.0 + 0.5 * (len(names) - depth)), np.float32),
            class_ids=lab[has].astype(np.uint16),
        ).partition(np.bincount(step_of[has], minlength=len(times))))
    tr = style.to_view(trails(xy.astype(np.float32), present, LATENT_TRAIL_WINDOWS).transpose(1, 0, 2, 3)[shown_t])
    robot = tau.T[shown_t] == info.robot_code
    colors = np.where(robot[:, None], np.array(style.ROBOT_COLOR + (150,), np.uint8),
                      np.array((120, 120, 120, 150), np.uint8)).astype(np.uint8)
    rec.send_columns(style.LATENT_TRAILS, indexes=index, columns=rr.LineStrips2D.columns(
        strips=tr, radii=np.full(len(tr), 0.3 * r, np.float32), colors=colors,
    ).partition(lengths))


# --------------------------------------------------------------------------- encoding with a run

@dataclass
class Encoded:
    """Per-window model outputs for the windows of one recording."""

    mu: list[np.ndarray]
    """Per window ``[N_w, d_z]``: the latent mean of every node."""
    attention: list[np.ndarray]
    """Per window ``[N_w, N_w]`` (destination, source): attention averaged over layers."""


def encode_windows(model, get_batch, indices, batch_size: int = 32, progress: bool = False) -> Encoded:
    """Run ``model`` (eval mode, no grad) on windows ``indices``, ``batch_size`` at a time.

    ``get_batch(list of indices) -> Batch`` builds the padded batch (``stars.batch.collate`` of
    a ``WindowDataset``'s items in ``stars view``). Returns ``mu`` and the layer-mean attention
    of each window, cropped to its own ``N`` (uniform attention if the model reports none).
    """
    import torch

    from stars.progress import progress as progress_bar

    mus, atts = [], []
    model.eval()
    indices = [int(i) for i in indices]
    starts = range(0, len(indices), batch_size)
    with torch.no_grad():
        for s in progress_bar(starts, desc="encode", unit="batch", enabled=progress):
            batch = get_batch(indices[s:s + batch_size])
            out = model(batch)
            mu = out["mu"].detach().float().cpu().numpy()
            layers = out.get("attention") or []
            att = (torch.stack([a.detach().float() for a in layers]).mean(0).cpu().numpy()
                   if len(layers) else None)
            for b, n in enumerate(batch.node_mask.sum(dim=1).tolist()):
                n = int(n)
                mus.append(mu[b, :n])
                atts.append(att[b, :n, :n] if att is not None else np.full((n, n), 1.0 / max(n - 1, 1)))
    return Encoded(mu=mus, attention=atts)


def pca_sample(num_windows: int, max_windows: int, seed: int = 0) -> np.ndarray:
    """Sorted indices of the (seeded) sample of windows the PCA is fitted on."""
    if num_windows <= max_windows:
        return np.arange(num_windows)
    return np.sort(np.random.default_rng(seed).choice(num_windows, max_windows, replace=False))
