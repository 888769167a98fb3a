"""Level 1: fit linear and MLP probes from frozen latents to every target, on held-out episodes."""

from __future__ import annotations

import numpy as np
from tqdm import tqdm

from lerobot_psg.evaluation.metrics import pearson_r, r2_score
from lerobot_psg.evaluation.probes import MLPProbe, RidgeProbe
from lerobot_psg.evaluation.targets import Target, pair_positions, pair_target_values


def probe_one(x: np.ndarray, y: np.ndarray, groups: np.ndarray, train_ids, test_ids, mlp_steps: int,
              mlp_hidden: int, seed: int) -> dict:
    tr, te = np.isin(groups, train_ids), np.isin(groups, test_ids)
    if not tr.any() or not te.any():
        raise ValueError("empty train or test split: every episode is too short for this target")
    result = {"n_train": int(tr.sum()), "n_test": int(te.sum())}
    ridge = RidgeProbe(seed=seed).fit(x[tr], y[tr], groups[tr])
    pred = ridge.predict(x[te])
    result["linear"] = {"r": pearson_r(pred, y[te]), "r2": r2_score(pred, y[te]), "alpha": ridge.alpha_}
    mlp = MLPProbe(hidden=mlp_hidden, steps=mlp_steps, seed=seed).fit(x[tr], y[tr])
    pred = mlp.predict(x[te])
    result["mlp"] = {"r": pearson_r(pred, y[te]), "r2": r2_score(pred, y[te])}
    return result


def run_probes(latents: dict[str, np.ndarray], table, single: list[Target], pair: list[Target], train_ids,
               test_ids, pair_stride: int = 1, mlp_steps: int = 2000, mlp_hidden: int = 256, seed: int = 0) -> dict:
    """results[kind][target][encoder] = {"linear": {r, r2, alpha}, "mlp": {r, r2}, n_train, n_test}."""
    results: dict = {"single": {}, "pair": {}}
    jobs = [("single", t) for t in single] + [("pair", t) for t in pair]
    positions = pair_positions(table.episode, pair_stride) if pair else None
    with tqdm(total=len(jobs) * len(latents), desc="fitting probes", unit="probe") as bar:
        for kind, target in jobs:
            if kind == "single":
                y, groups = target.values(table), table.episode
            else:
                y, groups = pair_target_values(target, table, positions, pair_stride), table.episode[positions]
            for label, z in latents.items():
                x = z if kind == "single" else np.concatenate([z[positions], z[positions + pair_stride]], axis=1)
                results[kind].setdefault(target.name, {})[label] = probe_one(
                    x, y, groups, train_ids, test_ids, mlp_steps, mlp_hidden, seed)
                bar.update(1)
    return results
