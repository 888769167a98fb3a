"""`--policy.preload_encoded=true`: every frame of a `lerobot-psg-encode` dataset in memory, and the training windows
lerobot-train would have queried built from it by frame index (`head_batch`: the earlier frame, the action chunk
and its padding)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_STATE

from lerobot_psg.policy.checks import check_finite
from lerobot_psg.policy.configuration_psg_jepa import PSGJEPAConfig
from lerobot_psg.policy.encoded_format import encoded_key, read_encoded_meta
from lerobot_psg.policy.processor_psg_jepa import make_psg_jepa_pre_post_processors
from lerobot_psg.pretrain.statistics import episode_bounds, read_columns


@dataclass
class CachedInputs:
    """Every frame of the selected episodes, in dataset order: the encoder's output per camera (N, cameras, ...)
    or None, the normalized state / env state / action, and each frame's episode index."""

    visual: Tensor | None
    state: Tensor | None
    env_state: Tensor | None
    action: Tensor
    episode: np.ndarray

    def __len__(self) -> int:
        return len(self.action)


_UNREAD_OBSERVATION = "observation.psg_unread"


def normalized_columns(cfg: PSGJEPAConfig, preprocessor, table) -> dict:
    """The state, env state (each only if the policy of config `cfg` reads it) and action of every frame,
    normalized by the policy's preprocessor (LeRobot's own normalization step, with the dataset's statistics)."""
    columns = {ACTION: torch.as_tensor(table.column(ACTION), dtype=torch.float32)}
    if cfg.uses_proprio:
        columns[OBS_STATE] = torch.as_tensor(table.column(OBS_STATE), dtype=torch.float32)
    if cfg.trains_on_env_state:
        columns[OBS_ENV_STATE] = torch.as_tensor(table.column(OBS_ENV_STATE), dtype=torch.float32)
    if len(columns) == 1:
        # LeRobot's pipeline refuses a transition without an observation (its batch-dimension step); a policy on
        # images alone (--policy.use_proprio=false) normalizes only the action, so give it an observation that no
        # step reads: it has no statistics (the normalizer skips it) and already has its batch axis.
        columns[_UNREAD_OBSERVATION] = torch.zeros(len(columns[ACTION]), 1)
    normalized = preprocessor(columns)
    return {"state": normalized.get(OBS_STATE), "env_state": normalized.get(OBS_ENV_STATE),
            "action": normalized[ACTION], "episode": np.asarray(table.episode)}


def head_batch(cache: CachedInputs, bounds: tuple[Tensor, Tensor], t: Tensor, frame_gap: int, chunk_size: int):
    """What lerobot-train feeds psg_jepa for frames t, from the cache: the (earlier, current) encoder outputs with
    the earlier frame clamped at the episode start (LeRobot's padded window), the current state and env state,
    the action chunk and its padding mask (past the episode's end).

    This is psg_jepa's window (PSGJEPAConfig's delta indices: frames -frame_gap and 0, actions 0..chunk_size-1, one
    env step each), not the world model's (lerobot_psg/world_model/window.py: T frames frameskip apart, actions
    grouped per model step); the two share no offsets, so each is stated where its model is."""
    first, last = bounds
    earlier = torch.maximum(t - frame_gap, first[t])
    visual = None
    if cache.visual is not None:
        visual = torch.stack([cache.visual[earlier], cache.visual[t]], dim=2).float()
    future = t[:, None] + torch.arange(chunk_size)
    is_pad = future > last[t][:, None]
    future = torch.minimum(future, last[t][:, None])
    state = cache.state[t] if cache.state is not None else None
    env_state = cache.env_state[t] if cache.env_state is not None else None
    return visual, state, env_state, cache.action[future], is_pad


class PreloadedEncodedDataset:
    """`--policy.preload_encoded=true`: every frame of a `lerobot-psg-encode` dataset in memory (its encoder outputs
    and the normalized state, env state and actions), so that lerobot-train's batches only need to name their frames
    (`batch["index"]`) and `windows` builds what LeRobot's delta-timestamp queries would have returned."""

    def __init__(self, config: PSGJEPAConfig, root, dataset_stats):
        meta = read_encoded_meta(root)
        if not meta:
            raise ValueError(
                f"--policy.preload_encoded=true needs a dataset written by lerobot-psg-encode; {root} has no "
                "meta/psg_encoded.json. Encode it first (lerobot-psg-encode --encoder=<encoder> --dataset.root=... "
                "--output_root=<encoded>) and train on the encoded dataset, or drop --policy.preload_encoded.")
        keys = [encoded_key(c) for c in config.cameras]
        numeric = [ACTION] + ([OBS_STATE] if config.uses_proprio else []) + \
                  ([OBS_ENV_STATE] if config.trains_on_env_state else [])
        columns = read_columns(root, [*keys, *numeric, "episode_index", "index"])
        visual = None
        if keys:
            shape = tuple(meta["output_shape"])
            visual = torch.stack([torch.from_numpy(columns[k]).float().reshape(-1, *shape) for k in keys], dim=1)
        preprocessor, _ = make_psg_jepa_pre_post_processors(config, dataset_stats)
        table = _Columns(columns, columns["episode_index"])
        self.cache = CachedInputs(visual=visual, **normalized_columns(config, preprocessor, table))
        if self.cache.visual is not None:
            self.cache.visual = self.cache.visual.to(self.cache.action.device)
        self.bounds = tuple(b.to(self.cache.action.device) for b in episode_bounds(self.cache.episode))
        self.index = torch.as_tensor(columns["index"], device=self.cache.action.device)
        # Once here, not at every training step: the table never changes.
        for name, x in (("encoder outputs", self.cache.visual), (OBS_STATE, self.cache.state),
                        (OBS_ENV_STATE, self.cache.env_state), (ACTION, self.cache.action)):
            if x is not None:
                check_finite(x, f"the encoded dataset's {name}", self.index)

    def __len__(self) -> int:
        return len(self.cache)

    def windows(self, index: Tensor, frame_gap: int, chunk_size: int):
        """`head_batch` for the frames whose dataset `index` (LeRobot's absolute frame index) the batch holds."""
        index = index.to(self.index.device).long().reshape(-1)
        t = torch.searchsorted(self.index, index).clamp_max(len(self.index) - 1)
        if not torch.equal(self.index[t], index):
            raise ValueError("the batch names frames that the preloaded encoded dataset does not hold: train on the "
                             "same dataset the policy was built with")
        return head_batch(self.cache, self.bounds, t, frame_gap, chunk_size)


@dataclass
class _Columns:
    """Raw columns in the shape `normalized_columns` reads (what `evaluation.dataset.FrameTable` offers)."""

    columns: dict
    episode: np.ndarray

    def column(self, key: str) -> np.ndarray:
        return self.columns[key]
