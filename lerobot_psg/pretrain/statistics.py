"""Dataset statistics the objective needs beyond LeRobot's per-feature stats: the spread of Delta q per horizon."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from lerobot_psg.world_model.window import frame_offsets


def read_columns(root: Path, columns: list[str]) -> dict[str, np.ndarray]:
    """Read columns of a LeRobotDataset v3 (all data/chunk-*/file-*.parquet files) into arrays, in frame order."""
    files = sorted(Path(root, "data").glob("chunk-*/file-*.parquet"))
    if not files:
        info = Path(root, "meta", "info.json")
        if info.is_file() and json.loads(info.read_text()).get("total_episodes", 0) == 0:
            raise ValueError(f"the dataset {root} has no episodes (meta/info.json: total_episodes 0); nothing to "
                             "train or evaluate on. Record episodes into it first (lerobot-psg-record refuses to "
                             "leave an empty dataset behind).")
        raise FileNotFoundError(f"no data/chunk-*/file-*.parquet under {root}: not a LeRobotDataset v3 root")
    tables = [pq.read_table(f, columns=list(dict.fromkeys([*columns, "index"]))) for f in files]
    out = {}
    order = np.argsort(np.concatenate([t.column("index").to_numpy() for t in tables]))
    for c in columns:
        parts = []
        for t in tables:
            col = t.column(c).combine_chunks()
            if pa.types.is_list(col.type) or pa.types.is_fixed_size_list(col.type):
                parts.append(col.flatten().to_numpy().reshape(len(col), -1))
            else:
                parts.append(col.to_numpy())
        out[c] = np.concatenate(parts)[order]
    return out


def episode_lengths(root: Path) -> np.ndarray:
    ep = read_columns(root, ["episode_index"])["episode_index"]
    return np.bincount(ep)[np.unique(ep)]


def delta_q_statistics(root: Path, state_key: str, joint_indices: list[int] | None, frameskip: int,
                       num_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std of q_{t+k*f} - q_t over every start t inside an episode, for k = 1..T-1.

    Returns two (T-1, Q) arrays in the state's raw units. A joint that never moves gets std 1 (its target is then
    identically zero and the loss still well defined)."""
    cols = read_columns(root, [state_key, "episode_index", "index"])
    q = cols[state_key].astype(np.float64)
    check_finite_column(q, state_key, cols["index"], cols["episode_index"], root)
    if joint_indices is not None:
        q = q[:, joint_indices]
    episodes = cols["episode_index"]
    means, stds = [], []
    for k, gap in enumerate(frame_offsets(num_frames, frameskip)[1:], start=1):  # frame k of the window vs frame 0
        deltas = [q[episodes == e][gap:] - q[episodes == e][:-gap] for e in np.unique(episodes)
                  if (episodes == e).sum() > gap]
        if not deltas:
            raise ValueError(f"no episode is longer than {gap} frames: cannot form Delta q at horizon {k}")
        d = np.concatenate(deltas)
        means.append(d.mean(0))
        std = d.std(0)
        stds.append(np.where(std > 1e-8, std, 1.0))
    return np.stack(means), np.stack(stds)


def check_finite_column(values: np.ndarray, key: str, index: np.ndarray, episodes: np.ndarray, root,
                        fix: str = "Fix those frames, or write the dataset without their episodes.") -> None:
    """A numeric column with NaN or inf would make every statistic, target and loss built on it NaN."""
    bad = ~np.isfinite(values.reshape(len(values), -1)).all(axis=1)
    if bad.any():
        raise ValueError(
            f"{key} holds NaN or inf in {int(bad.sum())} frame(s) of the dataset {root} (frames "
            f"{index[bad][:8].tolist()}, episodes {np.unique(episodes[bad])[:8].tolist()}). {fix}")
