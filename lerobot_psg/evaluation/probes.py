"""Linear ridge and shallow MLP probes from frozen features to a physical target.

Both standardize features and targets with training statistics only, so the test episodes never inform a fit.
The ridge strength is chosen by episode-level cross-validation inside the training episodes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from lerobot_psg.evaluation.metrics import pearson_r
from lerobot_psg.evaluation.split import kfold_episodes

DEFAULT_ALPHAS = (1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0, 1e3, 1e4)


class Standardizer:
    def __init__(self, x: np.ndarray):
        self.mean = x.mean(0)
        self.std = np.where(x.std(0) > 1e-8, x.std(0), 1.0)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return (x - self.mean) / self.std

    def inverse(self, x: np.ndarray) -> np.ndarray:
        return x * self.std + self.mean


def _ridge_fit_many(x: np.ndarray, y: np.ndarray, alphas) -> list[np.ndarray]:
    """Weights (d, k) for each alpha, on already standardized x and y, via one SVD."""
    u, s, vt = np.linalg.svd(x, full_matrices=False)
    uty = u.T @ y
    return [vt.T @ ((s / (s ** 2 + a))[:, None] * uty) for a in alphas]


@dataclass
class RidgeProbe:
    alphas: tuple[float, ...] = DEFAULT_ALPHAS
    folds: int = 5
    seed: int = 0
    alpha_: float | None = field(default=None, init=False)

    def fit(self, x: np.ndarray, y: np.ndarray, groups: np.ndarray) -> "RidgeProbe":
        self.sx, self.sy = Standardizer(x), Standardizer(y)
        xs, ys = self.sx(x), self.sy(y)
        scores = np.zeros(len(self.alphas))
        splits = kfold_episodes(groups, self.folds, self.seed)
        for tr_ids, va_ids in splits:
            tr, va = np.isin(groups, tr_ids), np.isin(groups, va_ids)
            for i, w in enumerate(_ridge_fit_many(xs[tr], ys[tr], self.alphas)):
                score = pearson_r(xs[va] @ w, ys[va])
                scores[i] += 0.0 if np.isnan(score) else score
        # Without at least two training episodes there is nothing to cross-validate on: fall back to alpha = 1.
        self.alpha_ = float(self.alphas[int(np.argmax(scores))]) if splits else 1.0
        self.w = _ridge_fit_many(xs, ys, [self.alpha_])[0]
        return self

    def predict(self, x: np.ndarray) -> np.ndarray:
        return self.sy.inverse(self.sx(x) @ self.w)


@dataclass
class MLPProbe:
    """One hidden layer (ReLU), AdamW, minibatches; seeded so a run is reproducible."""

    hidden: int = 256
    steps: int = 2000
    batch_size: int = 256
    lr: float = 1e-3
    weight_decay: float = 1e-4
    seed: int = 0

    def fit(self, x: np.ndarray, y: np.ndarray, groups: np.ndarray | None = None) -> "MLPProbe":
        self.sx, self.sy = Standardizer(x), Standardizer(y)
        gen = torch.Generator().manual_seed(self.seed)
        torch.manual_seed(self.seed)
        xt = torch.as_tensor(self.sx(x), dtype=torch.float32)
        yt = torch.as_tensor(self.sy(y), dtype=torch.float32)
        self.net = nn.Sequential(nn.Linear(x.shape[1], self.hidden), nn.ReLU(), nn.Linear(self.hidden, y.shape[1]))
        opt = torch.optim.AdamW(self.net.parameters(), lr=self.lr, weight_decay=self.weight_decay)
        for _ in range(self.steps):
            idx = torch.randint(0, len(xt), (min(self.batch_size, len(xt)),), generator=gen)
            loss = nn.functional.mse_loss(self.net(xt[idx]), yt[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
        self.net.eval()
        return self

    @torch.no_grad()
    def predict(self, x: np.ndarray) -> np.ndarray:
        out = self.net(torch.as_tensor(self.sx(x), dtype=torch.float32)).numpy()
        return self.sy.inverse(out.astype(np.float64))
