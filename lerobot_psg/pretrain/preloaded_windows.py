"""The world model's state and action windows, built from an in-memory copy of the dataset's low-dim columns.

LeRobot windows a key by querying its HF dataset once per key and sample (`_query_hf_dataset`), and each query costs
about 2-3.5 ms on a 2-core machine (`datasets` copies the table's features at every `hf_dataset[key]`; measured in
docs/scaling.md), against 1.6 ms for decoding the window's four video frames. With `preload_state_actions` (the
default) LeRobot windows only the camera (`PSGWorldModelConfig.windowed_keys`), each batch names its frames by
LeRobot's `index`, and this module returns what LeRobot's queries would have: the state and the action at the
window's offsets (lerobot_psg/world_model/window.py), clamped to the sample's episode, with the same padding flags,
normalized by the same processor step with the same statistics. `tests/test_preloaded_windows.py` checks both
against LeRobot's own windows, tensor for tensor, and a lerobot-train run with and without it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from lerobot.utils.constants import ACTION

from lerobot_psg.pretrain.statistics import episode_bounds, read_columns
from lerobot_psg.world_model.window import action_offsets, frame_offsets


class PreloadedWindows:
    """Every frame's state keys and action, normalized, with its episode's first and last frame. The pretraining
    stage reads the dataset's local parquet files already (Delta q statistics), so they are there."""

    def __init__(self, state_keys: list[str], root, normalize, num_frames: int, frameskip: int):
        """`normalize`: the policy's preprocessor (LeRobot's normalizer step with the dataset's statistics), applied
        to whole columns; frames are windowed after it, as LeRobot's batches are normalized after windowing (an
        elementwise step, so the same numbers)."""
        columns = read_columns(Path(root), [*state_keys, ACTION, "episode_index", "index"])
        raw = {k: torch.as_tensor(np.asarray(columns[k], dtype=np.float32)).reshape(len(columns["index"]), -1)
               for k in [*state_keys, ACTION]}
        normalized = normalize(raw)
        self.state_keys = list(state_keys)
        self.columns = {k: normalized[k].cpu() for k in [*state_keys, ACTION]}  # indexed on the CPU, moved per batch
        self.index = torch.as_tensor(columns["index"], dtype=torch.long)
        self.first, self.last = episode_bounds(np.asarray(columns["episode_index"]))
        self.frames = torch.as_tensor(frame_offsets(num_frames, frameskip))
        self.actions = torch.as_tensor(action_offsets(num_frames, frameskip))

    def __len__(self) -> int:
        return len(self.index)

    def positions(self, index: Tensor) -> Tensor:
        """Rows of the frames whose LeRobot `index` a batch holds."""
        index = index.reshape(-1).long().cpu()
        rows = torch.searchsorted(self.index, index).clamp_max(len(self.index) - 1)
        if not torch.equal(self.index[rows], index):
            raise ValueError("the batch names frames that the preloaded dataset does not hold: train on the dataset "
                             "the policy was built with, or pass --policy.preload_state_actions=false")
        return rows

    def _window(self, rows: Tensor, offsets: Tensor) -> tuple[Tensor, Tensor]:
        """Rows of each window's frames, clamped to their episode, and LeRobot's `_is_pad` flags."""
        wanted = rows[:, None] + offsets
        first, last = self.first[rows][:, None], self.last[rows][:, None]
        return torch.maximum(torch.minimum(wanted, last), first), (wanted < first) | (wanted > last)

    def windows(self, index: Tensor, device) -> dict[str, Tensor]:
        """{state key: (B, T, D), action: (B, (T-1) f, A), `<state key>_is_pad`: (B, T)} for the batch's frames."""
        rows = self.positions(index)
        frames, frame_pad = self._window(rows, self.frames)
        steps, _ = self._window(rows, self.actions)
        out = {k: self.columns[k][frames].to(device) for k in self.state_keys}
        out.update({f"{k}_is_pad": frame_pad.to(device) for k in self.state_keys})
        out[ACTION] = self.columns[ACTION][steps].to(device)
        return out
