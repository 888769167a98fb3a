"""The PSG-JEPA objective, assembled in one place (paper Eq. 1-6).

    L = L_fwd + 0.09 * SIGReg + 0.1 * (L_static + L_dynamic)          (+ 0.1 * L_idm for the ActionIDM baseline)

A variant (lewm, no_state, adjacent, ...) only switches terms on or off through `ObjectiveConfig`.
Every term is returned, also the ones a variant does not train with (as `None`), so logs show what was on.
"""

from __future__ import annotations

import torch

from lerobot_psg.world_model.config import ObjectiveConfig
from lerobot_psg.world_model.grounding import PairHead, StateHead
from lerobot_psg.world_model.sigreg import SIGReg

TERMS = ("fwd", "sigreg", "static", "dynamic", "idm")


def masked_mse(pred: torch.Tensor, target: torch.Tensor, valid: torch.Tensor | None) -> torch.Tensor:
    """Mean squared error over every element of the samples where `valid` (shape = pred.shape[:-1]) is true."""
    sq = (pred - target) ** 2
    if valid is None:
        return sq.mean()
    w = valid.to(sq.dtype).unsqueeze(-1).expand_as(sq)
    return (sq * w).sum() / w.sum().clamp_min(1.0)


def forward_loss(pred: torch.Tensor, latents: torch.Tensor, valid: torch.Tensor | None) -> torch.Tensor:
    """pred[:, i] is the prediction of latents[:, i + 1]. Targets are not detached (LeWM: SIGReg prevents collapse)."""
    pair_valid = None if valid is None else valid[:, :-1] & valid[:, 1:]
    return masked_mse(pred, latents[:, 1:], pair_valid)


def static_loss(state_head: StateHead, latents: torch.Tensor, state: torch.Tensor,
                valid: torch.Tensor | None) -> torch.Tensor:
    return masked_mse(state_head(latents), state, valid)


def dynamic_loss(transition_head: PairHead, latents: torch.Tensor, joints: torch.Tensor, horizons: list[int],
                 dq_mean: torch.Tensor, dq_scale: torch.Tensor, valid: torch.Tensor | None) -> torch.Tensor:
    """Mean over valid starts within each horizon k, then mean over horizons: every horizon weighs the same, so the
    T-1 adjacent pairs do not outvote the single endpoint pair. Delta q is standardized per horizon and joint by
    its own spread over the dataset (dq_mean/dq_scale[k-1]); in state-std units a few-step change is so small
    that the term would vanish.

    All pairs of all horizons go through the head in one call (on a CPU, per-horizon calls cost more than the
    arithmetic)."""
    t = latents.shape[1]
    device = latents.device
    starts = torch.cat([torch.arange(t - k, device=device) for k in horizons])  # every valid start i of every k
    ks = torch.cat([torch.full((t - k,), k, device=device) for k in horizons])
    ends = starts + ks
    pred = transition_head(latents[:, starts], latents[:, ends])  # (B, P, Q)
    target = (joints[:, ends] - joints[:, starts] - dq_mean[ks - 1]) / dq_scale[ks - 1]
    sq = ((pred - target) ** 2).mean(dim=-1)  # (B, P)
    w = torch.ones_like(sq) if valid is None else (valid[:, starts] & valid[:, ends]).to(sq.dtype)
    per_pair = (sq * w).sum(dim=0) / w.sum(dim=0).clamp_min(1.0)  # mean over the batch, per (i, k)
    # (horizon x pair) averaging matrix: row h averages the pairs of horizon h.
    member = (ks.unsqueeze(0) == torch.tensor(horizons, device=device).unsqueeze(1)).to(sq.dtype)
    per_horizon = (member @ per_pair) / member.sum(dim=1)
    return per_horizon.mean()


def idm_loss(idm_head: PairHead, latents: torch.Tensor, actions: torch.Tensor,
             valid: torch.Tensor | None) -> torch.Tensor:
    """ActionIDM baseline: (z_t, z_{t+1}) -> the action chunk a_t that led from one to the other."""
    pair_valid = None if valid is None else valid[:, :-1] & valid[:, 1:]
    return masked_mse(idm_head(latents[:, :-1], latents[:, 1:]), actions, pair_valid)


def world_model_loss(
    objective: ObjectiveConfig,
    latents: torch.Tensor,
    pred: torch.Tensor,
    sigreg: SIGReg,
    *,
    actions: torch.Tensor,
    state: torch.Tensor | None = None,
    joints: torch.Tensor | None = None,
    valid: torch.Tensor | None = None,
    state_head: StateHead | None = None,
    transition_head: PairHead | None = None,
    idm_head: PairHead | None = None,
    dq_mean: torch.Tensor | None = None,
    dq_scale: torch.Tensor | None = None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor | None]]:
    """latents (B, T, D), pred (B, T-1, D), actions (B, T-1, frameskip*A), state (B, T, S), joints (B, T, Q)."""
    terms: dict[str, torch.Tensor | None] = dict.fromkeys(TERMS)
    terms["fwd"] = forward_loss(pred, latents, valid)
    # SIGReg on the projector outputs of all T frames, per time step over the batch: (T, B, D).
    terms["sigreg"] = sigreg(latents.transpose(0, 1))
    total = terms["fwd"] + objective.sigreg_weight * terms["sigreg"]
    grounding = []
    if objective.use_state:
        terms["static"] = static_loss(state_head, latents, state, valid)
        grounding.append(terms["static"])
    if objective.horizons:
        terms["dynamic"] = dynamic_loss(transition_head, latents, joints, objective.horizons, dq_mean, dq_scale, valid)
        grounding.append(terms["dynamic"])
    if objective.use_idm:
        terms["idm"] = idm_loss(idm_head, latents, actions, valid)
        grounding.append(terms["idm"])
    if grounding:
        total = total + objective.grounding_weight * torch.stack(grounding).sum()
    return total, terms
