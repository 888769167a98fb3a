"""Training-only grounding heads (paper Sec. 3.2-3.3 and the ActionIDM baseline). Dropped after pretraining."""

from __future__ import annotations

import torch
from torch import nn


def _mlp(in_dim: int, hidden: int, out_dim: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(in_dim, hidden), nn.GELU(), nn.Linear(hidden, hidden), nn.GELU(),
                         nn.Linear(hidden, out_dim))


class StateHead(nn.Module):
    """H_s: z_t -> s_t (normalized proprioceptive state)."""

    def __init__(self, latent_dim: int, state_dim: int, hidden: int):
        super().__init__()
        self.net = _mlp(latent_dim, hidden, state_dim)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.net(z)


class PairHead(nn.Module):
    """A readout of an ordered latent pair: the transition head (z_t, z_{t+k}) -> Delta q, and the ActionIDM
    head (z_t, z_{t+1}) -> a_t. One head is shared across horizons, as in the paper."""

    def __init__(self, latent_dim: int, out_dim: int, hidden: int):
        super().__init__()
        self.net = _mlp(2 * latent_dim, hidden, out_dim)

    def forward(self, z_start: torch.Tensor, z_end: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([z_start, z_end], dim=-1))
