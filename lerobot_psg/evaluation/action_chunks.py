"""The world model's action layout, reproduced from `PSGWorldModelPolicy._tensors` for evaluation code.

lerobot-train feeds `action` normalized with the dataset's MEAN_STD statistics ((a - mean) / (std + 1e-8)),
sampled at env steps t, t+1, ..., t+(C*f)-1, and reshapes (C*f, A) -> (C, f*A): model step i sees the f raw
actions a_{t+i*f} .. a_{t+i*f+f-1}, concatenated in time order. Observation frames are f env steps apart.
"""

from __future__ import annotations

import numpy as np

LEROBOT_NORM_EPS = 1e-8  # lerobot.processor.normalize_processor's epsilon for MEAN_STD


def normalize(actions: np.ndarray, mean: np.ndarray, std: np.ndarray) -> np.ndarray:
    return (actions - mean) / (std + LEROBOT_NORM_EPS)


def unnormalize(actions: np.ndarray, mean: np.ndarray, std: np.ndarray) -> np.ndarray:
    return actions * (std + LEROBOT_NORM_EPS) + mean


def action_chunks(actions: np.ndarray, starts: np.ndarray, num_chunks: int, frameskip: int) -> np.ndarray:
    """(N, A) per-frame actions, (B,) start positions -> (B, num_chunks, frameskip * A)."""
    starts = np.asarray(starts)
    steps = starts[:, None] + np.arange(num_chunks * frameskip)[None]  # (B, num_chunks * f)
    return actions[steps].reshape(len(starts), num_chunks, frameskip * actions.shape[1])


def split_chunk(chunk: np.ndarray, frameskip: int) -> np.ndarray:
    """(frameskip * A,) -> (frameskip, A): the env-step actions of one model step, in execution order."""
    return chunk.reshape(frameskip, -1)
