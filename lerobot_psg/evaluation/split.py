"""Seeded episode-level splits: a test episode never contributes a single frame to training."""

from __future__ import annotations

import numpy as np


def split_episodes(episode_ids, test_fraction: float = 0.2, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(train_ids, test_ids), disjoint, both non-empty, chosen by a seeded permutation of the episode ids."""
    ids = np.unique(np.asarray(episode_ids))
    if len(ids) < 2:
        raise ValueError(f"an episode-level split needs at least 2 episodes, the dataset has {len(ids)}. "
                         "Record more episodes.")
    if not 0.0 < test_fraction < 1.0:
        raise ValueError(f"test_fraction must be in (0, 1), got {test_fraction}")
    perm = np.random.default_rng(seed).permutation(ids)
    n_test = min(len(ids) - 1, max(1, int(round(test_fraction * len(ids)))))
    return np.sort(perm[n_test:]), np.sort(perm[:n_test])


def subsample_episodes(episode_ids, fraction: float, seed: int = 0) -> np.ndarray:
    """A seeded subset holding `fraction` of the episodes (at least one), for data-fraction sweeps."""
    ids = np.unique(np.asarray(episode_ids))
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"data fraction must be in (0, 1], got {fraction}")
    n = max(1, int(round(fraction * len(ids))))
    return np.sort(np.random.default_rng(seed).permutation(ids)[:n])


def kfold_episodes(episode_ids, folds: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """Episode-level K-fold (train, validation) pairs inside the training episodes (for choosing ridge lambda)."""
    ids = np.random.default_rng(seed).permutation(np.unique(np.asarray(episode_ids)))
    folds = min(folds, len(ids))
    if folds < 2:
        return []
    chunks = np.array_split(ids, folds)
    return [(np.sort(np.concatenate(chunks[:k] + chunks[k + 1:])), np.sort(chunks[k])) for k in range(folds)]
