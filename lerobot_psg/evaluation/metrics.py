"""Per-dimension Pearson r and R^2, averaged over the target's dimensions that vary on the test set."""

from __future__ import annotations

import numpy as np


def _varying(y: np.ndarray) -> np.ndarray:
    # A constant test dimension (e.g. a joint that never moves) has no defined correlation; leave it out.
    return y.std(0) > 1e-12


def pearson_r(pred: np.ndarray, target: np.ndarray) -> float:
    pred, target = np.asarray(pred, np.float64).reshape(len(pred), -1), np.asarray(target, np.float64).reshape(len(target), -1)
    keep = _varying(target)
    if not keep.any():
        return float("nan")
    p, t = pred[:, keep] - pred[:, keep].mean(0), target[:, keep] - target[:, keep].mean(0)
    denom = np.sqrt((p ** 2).sum(0) * (t ** 2).sum(0))
    r = np.where(denom > 0, (p * t).sum(0) / np.where(denom > 0, denom, 1.0), 0.0)
    return float(r.mean())


def r2_score(pred: np.ndarray, target: np.ndarray) -> float:
    pred, target = np.asarray(pred, np.float64).reshape(len(pred), -1), np.asarray(target, np.float64).reshape(len(target), -1)
    keep = _varying(target)
    if not keep.any():
        return float("nan")
    ss_res = ((target[:, keep] - pred[:, keep]) ** 2).sum(0)
    ss_tot = ((target[:, keep] - target[:, keep].mean(0)) ** 2).sum(0)
    return float((1.0 - ss_res / ss_tot).mean())
