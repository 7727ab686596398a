"""Cross-validation splits over the trials of one object (shared by the GSP and SG evaluations).

- :func:`kfold_splits`: k contiguous folds in the given (sorted) order, the first
  ``n mod k`` folds one item larger — scikit-learn's ``KFold(shuffle=False)``; with 4 trials
  and k = 4 this is the paper's "train on three, test on the remaining one".
- :func:`combination_splits`: every choice of ``n_train`` items for training, the rest for
  testing (the adaptability protocol), in lexicographic order; ``max_splits`` keeps a seeded
  random subset when there are more.
"""

from __future__ import annotations

from itertools import combinations
from math import comb

import numpy as np

Split = tuple[np.ndarray, np.ndarray]


def kfold_splits(n_items: int, n_folds: int = 4) -> list[Split]:
    """(train, test) index arrays for k-fold CV without shuffling."""
    if n_folds < 2:
        raise ValueError(f"n_folds must be at least 2, got {n_folds}")
    if n_items < n_folds:
        raise ValueError(f"{n_folds}-fold cross-validation needs at least {n_folds} trials, "
                         f"got {n_items}")
    sizes = np.full(n_folds, n_items // n_folds)
    sizes[: n_items % n_folds] += 1
    bounds = np.r_[0, np.cumsum(sizes)]
    idx = np.arange(n_items)
    return [(np.r_[idx[: bounds[k]], idx[bounds[k + 1]:]], idx[bounds[k]: bounds[k + 1]])
            for k in range(n_folds)]


def combination_splits(n_items: int, n_train: int, max_splits: int | None = None,
                       seed: int = 0) -> list[Split]:
    """(train, test) for every ``n_train``-subset (needs at least one test item)."""
    if not 1 <= n_train < n_items:
        raise ValueError(f"n_train must be in 1..{n_items - 1} for {n_items} trials, "
                         f"got {n_train}")
    idx = np.arange(n_items)
    chosen = list(combinations(range(n_items), n_train))
    if max_splits is not None and comb(n_items, n_train) > max_splits:
        rng = np.random.default_rng(seed)
        keep = np.sort(rng.choice(len(chosen), size=max_splits, replace=False))
        chosen = [chosen[i] for i in keep]
    return [(np.array(c), np.setdiff1d(idx, c)) for c in chosen]
