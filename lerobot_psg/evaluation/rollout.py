"""Level 2: open-loop latent rollout error of the predictor, on segments of logged trajectories.

From C observed context latents, the predictor is unrolled on the logged action chunks without teacher forcing;
the error at horizon h is the MSE between the h-th predicted latent and the encoder's latent of that frame.
"""

from __future__ import annotations

import numpy as np
import torch

from lerobot_psg.evaluation.action_chunks import action_chunks
from lerobot_psg.world_model.window import frame_offsets, window_span


def segment_starts(episode: np.ndarray, span: int, num_segments: int, seed: int = 0) -> np.ndarray:
    """Seeded start positions t whose frames t .. t+span stay inside one episode (frames in episode order).

    Without replacement; fewer than `num_segments` when the episodes hold fewer windows."""
    t = np.arange(max(0, len(episode) - span))
    valid = t[episode[t] == episode[t + span]]
    if len(valid) == 0:
        raise ValueError(f"no episode is longer than {span} frames, which a rollout of this horizon needs "
                         "((context + horizon - 1) * frameskip). Lower --horizons or record longer episodes.")
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(valid, size=min(num_segments, len(valid)), replace=False))


def segment_frames(starts: np.ndarray, num_frames: int, frameskip: int) -> np.ndarray:
    """(B, num_frames) positions of the model frames of each segment (f env steps apart)."""
    return np.asarray(starts)[:, None] + np.asarray(frame_offsets(num_frames, frameskip))[None]


@torch.no_grad()
def rollout_mse(model, latents: torch.Tensor, actions: torch.Tensor, context: int) -> torch.Tensor:
    """latents (B, C+H, D) encoded frames, actions (B, C+H-1, chunk) -> (H,) latent MSE at horizons 1..H.

    `model` needs `rollout(latents (B, C, D), actions) -> (B, H, D)` (WorldModel.rollout)."""
    pred = model.rollout(latents[:, :context], actions)
    target = latents[:, context:]
    if pred.shape != target.shape:
        raise ValueError(f"rollout returned {tuple(pred.shape)}, expected {tuple(target.shape)}")
    return ((pred - target) ** 2).mean(dim=(0, 2))


def prepare_segments(episode: np.ndarray, actions_norm: np.ndarray, context: int, horizon: int, frameskip: int,
                     num_segments: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(starts (B,), frame positions (B, C+H), action chunks (B, C+H-1, f*A)): windows of C+H frames in the world
    model's layout (world_model/window.py), each inside one episode."""
    steps = context + horizon
    starts = segment_starts(episode, window_span(steps, frameskip), num_segments, seed)
    frames = segment_frames(starts, steps, frameskip)
    chunks = action_chunks(actions_norm, starts, steps - 1, frameskip)
    return starts, frames, chunks
