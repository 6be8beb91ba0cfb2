"""The chance level of a task's headline metric: what a predictor that ignores its input scores.

From the class counts of the scored items (shares ``p_c``):

- **macro F1** over the classes ``K`` (the task's subset): the better of
  - the best *constant* predictor: always class ``k`` has precision ``p_k`` and recall 1 on
    ``k`` (F1 ``2 p_k / (1 + p_k)``) and F1 0 on every other class, so its macro F1 is
    ``max_k 2 p_k / (1 + p_k) / |K|`` (``k`` in ``K``);
  - the *stratified* predictor, drawing class ``c`` with probability ``p_c`` whatever the input:
    its expected counts give F1 ``2 p_c q_c / (p_c + q_c) = p_c`` per class, so ``sum_K p_c / |K|``.
    Among label-independent random predictors (any ``q``) this is the best: the sum is concave
    in ``q`` and its gradient is equal in every coordinate at ``q = p``;
- **F1 of the positive class** (binary tasks): always predicting the positive class,
  ``2 p / (1 + p)`` (it beats the stratified ``p``);
- **average precision** (pair tasks): the positive share ``p`` (the AP of a constant score).
"""

from __future__ import annotations

import numpy as np


def chance_level(task, counts) -> float | None:
    """The chance level of ``task``'s headline metric on items of class ``counts [C]`` (``None``: no item)."""
    n = np.asarray(counts, np.float64)
    if n.sum() <= 0:
        return None
    p = n / n.sum()
    if task.headline == "ap":
        return float(p[1])
    if task.binary:
        return float(2 * p[1] / (1 + p[1]))
    sel = np.arange(len(p)) if task.subset is None else np.asarray(task.subset, np.int64)
    constant = float(np.max(2 * p[sel] / (1 + p[sel]))) / len(sel)
    stratified = float(p[sel].sum()) / len(sel)
    return max(constant, stratified)
