"""Frame-level access to a LeRobotDataset: every frame's image of one camera, plus numeric columns and stats.

Numeric columns come straight from the parquet files (`pretrain.statistics.read_columns`); images go through
`LeRobotDataset` so image- and video-backed datasets decode the same way the training stage saw them.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from lerobot_psg.pretrain.statistics import check_finite_column, read_columns


@dataclass
class DatasetArgs:
    repo_id: str = "local/synthetic_arm"
    root: str | None = None  # local dataset folder; None: the HF cache (or the Hub when online)
    camera_key: str | None = None  # None: the dataset's first camera
    episodes: list[int] | None = None  # restrict to these episode indices (None: all)


@dataclass
class FrameTable:
    """All frames of the (selected) episodes, in global frame order."""

    root: Path
    features: dict
    stats: dict
    camera_key: str
    episode: np.ndarray  # (N,) episode index of each frame
    frame_index: np.ndarray  # (N,) global dataset index of each frame
    columns: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.episode)

    def column(self, key: str) -> np.ndarray:
        """A numeric column (N, d), loaded on first use; unknown keys fail with the list of what exists."""
        if key not in self.columns:
            numeric = self.numeric_keys()
            if key not in numeric:
                raise KeyError(f"dataset {self.root} has no numeric key {key!r}. Numeric keys: {numeric}. "
                               "Pick one of them (e.g. --single='Name=observation.state[0:7]').")
            col = read_columns(self.root, [key])[key]
            col = col.reshape(len(col), -1).astype(np.float64)[self.frame_index]
            # NaN would give NaN probe scores or rollout errors without a word.
            check_finite_column(col, key, self.frame_index, self.episode, self.root,
                                "Fix those frames, or leave their episodes out with --dataset.episodes=[...].")
            self.columns[key] = col
        return self.columns[key]

    def numeric_keys(self) -> list[str]:
        return sorted(k for k, f in self.features.items() if f["dtype"] not in ("image", "video", "string"))

    def episode_ids(self) -> np.ndarray:
        return np.unique(self.episode)

    def action_mean_std(self, key: str = "action") -> tuple[np.ndarray, np.ndarray]:
        """LeRobot's MEAN_STD statistics of `key`, as the pretraining stage normalized it."""
        if key not in self.stats:
            raise KeyError(f"dataset {self.root} has no stats for {key!r} (meta/stats.json keys: {sorted(self.stats)})")
        return (np.asarray(self.stats[key]["mean"], dtype=np.float64).reshape(-1),
                np.asarray(self.stats[key]["std"], dtype=np.float64).reshape(-1))


def resolve_root(args: DatasetArgs) -> Path:
    if args.root is not None:
        root = Path(args.root).expanduser()
        if not (root / "meta" / "info.json").is_file():
            raise FileNotFoundError(f"{root} is not a LeRobotDataset root (no meta/info.json). Pass the folder "
                                    "that lerobot-psg-record or LeRobotDataset.create wrote.")
        return root
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    return Path(LeRobotDatasetMetadata(args.repo_id).root)


def load_frame_table(args: DatasetArgs) -> FrameTable:
    root = resolve_root(args)
    info = json.loads((root / "meta" / "info.json").read_text())
    features = info["features"]
    stats_path = root / "meta" / "stats.json"
    stats = json.loads(stats_path.read_text()) if stats_path.is_file() else {}
    cameras = [k for k, f in features.items() if f["dtype"] in ("image", "video")]
    if not cameras:
        raise ValueError(f"dataset {root} has no image or video feature; the encoders need a camera")
    camera = args.camera_key or cameras[0]
    if camera not in cameras:
        raise KeyError(f"camera {camera!r} is not in dataset {root}; cameras: {cameras}. "
                       "Pass --dataset.camera_key=<one of them>.")
    episode = read_columns(root, ["episode_index"])["episode_index"].astype(np.int64)
    keep = np.ones(len(episode), dtype=bool)
    if args.episodes is not None:
        missing = sorted(set(args.episodes) - set(np.unique(episode).tolist()))
        if missing:
            raise ValueError(f"episodes {missing} are not in dataset {root} (it has {len(np.unique(episode))})")
        keep = np.isin(episode, args.episodes)
    # read_columns returns frames in global-index order, so positions are the dataset indices.
    positions = np.flatnonzero(keep)
    return FrameTable(root=root, features=features, stats=stats, camera_key=camera, episode=episode[keep],
                      frame_index=positions)


class _Frames(torch.utils.data.Dataset):
    def __init__(self, dataset, camera_key: str, indices: np.ndarray):
        self.dataset, self.camera_key, self.indices = dataset, camera_key, indices

    def __len__(self):
        return len(self.indices)

    def __getitem__(self, i):
        return self.dataset[int(self.indices[i])][self.camera_key]


def open_lerobot_dataset(table: FrameTable, repo_id: str):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(repo_id, root=table.root)


def iterate_images(table: FrameTable, repo_id: str, indices: np.ndarray | None = None, batch_size: int = 64):
    """Yield (C, H, W) float [0, 1] image batches of the chosen camera for `indices` (positions in the table)."""
    dataset = open_lerobot_dataset(table, repo_id)
    positions = np.arange(len(table)) if indices is None else np.asarray(indices)
    frames = _Frames(dataset, table.camera_key, table.frame_index[positions])
    yield from torch.utils.data.DataLoader(frames, batch_size=batch_size, shuffle=False, num_workers=0)
