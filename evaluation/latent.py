"""Latent space analysis: 2-D projections of node latents coloured by label, with numbers.

A picture alone can mislead, so each projection comes with two measurements in the full latent
space (not in 2-D): the silhouette score of the labels (scikit-learn, Euclidean) and the
accuracy of a k-nearest-neighbour classifier fitted on the training split's latents and scored
on the test split's. Points are subsampled (seeded) to keep t-SNE fast.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from stars.io import atomic_path


def separation(x: np.ndarray, y: np.ndarray, train: np.ndarray, test: np.ndarray, k: int = 5,
               seed: int = 0, max_points: int = 4000) -> dict[str, float]:
    """Silhouette score of ``y`` on (a seeded subsample of) ``x`` and kNN test accuracy."""
    from sklearn.metrics import silhouette_score
    from sklearn.neighbors import KNeighborsClassifier
    from sklearn.preprocessing import StandardScaler

    out = {"silhouette": float("nan"), "knn_accuracy": float("nan"), "k": k}
    sc = StandardScaler().fit(x[train])
    z = sc.transform(x)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x51]))
    if len(np.unique(y)) >= 2:
        sub = rng.permutation(len(z))[:max_points]
        if len(np.unique(y[sub])) >= 2:
            out["silhouette"] = float(silhouette_score(z[sub], y[sub]))
    if len(train) >= k and len(test):
        knn = KNeighborsClassifier(n_neighbors=k).fit(z[train], y[train])
        out["knn_accuracy"] = float((knn.predict(z[test]) == y[test]).mean())
    return out


def project(x: np.ndarray, method: str, seed: int = 0) -> np.ndarray:
    """``[n, 2]`` PCA or t-SNE (PCA initialisation, seeded) of standardised ``x``."""
    from sklearn.decomposition import PCA
    from sklearn.manifold import TSNE
    from sklearn.preprocessing import StandardScaler

    z = StandardScaler().fit_transform(x)
    if method == "pca":
        return PCA(n_components=2, random_state=seed).fit_transform(z)
    if method == "tsne":
        perplexity = float(min(30.0, max(2.0, (len(z) - 1) / 3.0)))
        return TSNE(n_components=2, init="pca", random_state=seed, perplexity=perplexity,
                    max_iter=500).fit_transform(z)
    raise ValueError(f"unknown projection {method!r}")


def plot_projections(x: np.ndarray, y: np.ndarray, classes, title: str, out: Path,
                     stats: dict[str, float], seed: int = 0, max_points: int = 2000) -> Path:
    """PCA and t-SNE side by side, coloured by class, the numbers in the title; PNG, atomic."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x7E]))
    sub = np.sort(rng.permutation(len(x))[:max_points])
    xs, ys = x[sub], y[sub]
    fig, axes = plt.subplots(1, 2, figsize=(11, 5))
    cmap = plt.get_cmap("tab10")
    for ax, method in zip(axes, ("pca", "tsne"), strict=True):
        p = project(xs, method, seed) if len(xs) > 3 else np.zeros((len(xs), 2))
        for c, name in enumerate(classes):
            m = ys == c
            if m.any():
                ax.scatter(p[m, 0], p[m, 1], s=6, alpha=0.7, color=cmap(c % 10), label=f"{name} ({int(m.sum())})")
        ax.set_title("PCA" if method == "pca" else "t-SNE")
        ax.set_xticks([])
        ax.set_yticks([])
    axes[0].legend(loc="best", fontsize=8, markerscale=2)
    fig.suptitle(f"{title}\nsilhouette {stats['silhouette']:.3f}, "
                 f"{stats['k']}-NN accuracy {stats['knn_accuracy']:.3f} (in the full latent space)")
    fig.tight_layout()
    out = Path(out)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return out
