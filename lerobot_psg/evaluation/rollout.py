"""Level 2: open-loop latent rollout error of the predictor, on segments of logged trajectories.

From C observed context latents, the predictor is unrolled on the logged action chunks without teacher forcing;
the error at horizon h is the MSE between the h-th predicted latent and the encoder's latent of that frame.

That error is in each encoder's own latent space, so two encoders compare only after a normalization (the study
divides by the latent variance), and an encoder whose latent holds more fast-changing state has more to predict.
`state_readout` measures the rollout in the state's units instead: a linear probe fit on encoded latents reads
the physical state from the *predicted* latents, beside the same probe on the encoder's latents of those frames.
"""

from __future__ import annotations

import numpy as np
import torch

from lerobot_psg.evaluation.action_chunks import action_chunks
from lerobot_psg.evaluation.metrics import pearson_r
from lerobot_psg.evaluation.probes import RidgeProbe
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
def predicted_latents(model, latents: torch.Tensor, actions: torch.Tensor, context: int) -> torch.Tensor:
    """latents (B, C+H, D) encoded frames, actions (B, C+H-1, chunk) -> (B, H, D), the predictor unrolled from the
    first C latents. `model` needs `rollout(latents (B, C, D), actions) -> (B, H, D)` (WorldModel.rollout)."""
    pred = model.rollout(latents[:, :context], actions)
    expected = latents[:, context:].shape
    if pred.shape != expected:
        raise ValueError(f"rollout returned {tuple(pred.shape)}, expected {tuple(expected)}")
    return pred


def horizon_mse(predicted: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """(B, H, D) predicted and encoded latents -> (H,) MSE over segments and latent dimensions, in float64."""
    return ((predicted.double() - target.double()) ** 2).mean(dim=(0, 2))


def rollout_mse(model, latents: torch.Tensor, actions: torch.Tensor, context: int) -> torch.Tensor:
    """(H,) latent MSE at horizons 1..H (arguments as `predicted_latents`)."""
    return horizon_mse(predicted_latents(model, latents, actions, context), latents[:, context:])


def state_readout(encoded: np.ndarray, predicted: np.ndarray, truth: np.ndarray, frames: np.ndarray,
                  episode: np.ndarray, fit_episodes, seed: int = 0) -> dict:
    """Pearson r of the state read from the rollout, per horizon: comparable across encoders, unlike latent MSE.

    encoded (B, C+H, D): the encoder's latents of each segment's frames; predicted (B, H, D): the rollout's;
    truth (B, C+H, k): the target at those frames; frames (B, C+H): their positions (a frame shared by overlapping
    segments fits once); episode (B,): each segment's episode. A ridge probe (episode-level cross-validated, as
    the probes') is fit on the encoded latents of the segments of `fit_episodes`, and scored on the other segments:
    read from the predicted latent at h ("predicted") and from the encoder's latent of the same frame ("encoded",
    the most a perfect predictor could give)."""
    fit = np.isin(episode, np.asarray(fit_episodes))
    if fit.all() or not fit.any():
        raise ValueError("state_readout needs segments both in and out of fit_episodes "
                         f"({int(fit.sum())} of {len(fit)} are in): roll out on more episodes")
    context = encoded.shape[1] - predicted.shape[1]
    positions, first = np.unique(frames[fit].ravel(), return_index=True)
    frame_episode = np.repeat(episode[fit], frames.shape[1])[first]
    probe = RidgeProbe(seed=seed).fit(encoded[fit].reshape(-1, encoded.shape[-1])[first],
                                      truth[fit].reshape(-1, truth.shape[-1])[first], frame_episode)
    test = ~fit
    r_pred, r_enc = [], []
    for h in range(predicted.shape[1]):
        target = truth[test, context + h]
        r_pred.append(pearson_r(probe.predict(predicted[test, h]), target))
        r_enc.append(pearson_r(probe.predict(encoded[test, context + h]), target))
    return {"predicted": r_pred, "encoded": r_enc, "fit_frames": int(len(positions)),
            "scored_segments": int(test.sum()), "alpha": probe.alpha_}


def prepare_segments(episode: np.ndarray, actions_norm: np.ndarray, context: int, horizon: int, frameskip: int,
                     num_segments: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(starts (B,), frame positions (B, C+H), action chunks (B, C+H-1, f*A)): windows of C+H frames in the world
    model's layout (world_model/window.py), each inside one episode."""
    steps = context + horizon
    starts = segment_starts(episode, window_span(steps, frameskip), num_segments, seed)
    frames = segment_frames(starts, steps, frameskip)
    chunks = action_chunks(actions_norm, starts, steps - 1, frameskip)
    return starts, frames, chunks
