"""Actions as lerobot-train feeds them to the world model, rebuilt from a dataset's columns for evaluation code.

lerobot-train normalizes `action` with the dataset's MEAN_STD statistics ((a - mean) / (std + 1e-8)) and groups
a window's env-step actions into one chunk per model step; the window's layout has its one home in
`lerobot_psg.world_model.window`.
"""

from __future__ import annotations

import numpy as np

from lerobot_psg.world_model.window import action_offsets, chunk_actions

LEROBOT_NORM_EPS = 1e-8  # lerobot.processor.normalize_processor's epsilon for MEAN_STD


def normalize(actions: np.ndarray, mean: np.ndarray, std: np.ndarray) -> np.ndarray:
    return (actions - mean) / (std + LEROBOT_NORM_EPS)


def unnormalize(actions: np.ndarray, mean: np.ndarray, std: np.ndarray) -> np.ndarray:
    return actions * (std + LEROBOT_NORM_EPS) + mean


def action_chunks(actions: np.ndarray, starts: np.ndarray, num_chunks: int, frameskip: int) -> np.ndarray:
    """(N, A) per-frame actions, (B,) window starts -> (B, num_chunks, frameskip * A): the action chunks of windows
    of num_chunks + 1 frames starting there."""
    steps = np.asarray(starts)[:, None] + np.asarray(action_offsets(num_chunks + 1, frameskip))[None]
    return chunk_actions(actions[steps], frameskip)


def split_chunk(chunk: np.ndarray, steps: int) -> np.ndarray:
    """(steps * A,) -> (steps, A): a flat chunk of env-step actions (a GC-IDM planner's output), in execution
    order."""
    return chunk.reshape(steps, -1)
