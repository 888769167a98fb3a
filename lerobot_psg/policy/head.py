"""The OFT-style action-chunk head and the small input projectors (plain PyTorch)."""

from __future__ import annotations

import torch
from torch import nn


class ResidualBlock(nn.Module):
    """Pre-norm x + Dropout(ReLU(Linear(LayerNorm(x)))), as in OpenVLA-OFT's MLPResNet."""

    def __init__(self, dim: int, dropout: float = 0.0):
        super().__init__()
        self.norm = nn.LayerNorm(dim)
        self.linear = nn.Linear(dim, dim)
        self.act = nn.ReLU()
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.dropout(self.act(self.linear(self.norm(x))))


# RunningStandardizer's floor on a dimension's standard deviation. A cls_pixels thumbnail is normalized by the
# encoder's image std (about 0.23), so this is about half a gray level of a pixel; a latent dimension varies ~100x more.
MIN_STD = 1e-2


class RunningStandardizer(nn.Module):
    """Per-dimension z-score, (x - mean) / max(std, min_std), by the moments of every sample seen in training.

    In train mode each batch first updates the running moments (Chan et al.'s parallel merge, as the observation
    normalizers of RL libraries do) and is then normalized by them; outside training the moments are fixed. They are
    buffers, so a checkpoint (and an exact resume) carries them. `min_std` keeps a dimension that barely changes in
    the demos (a background pixel) from being blown up to the scale of one that does. Before any training sample it
    passes its input through. Under accelerate's DDP the buffers are broadcast from the main process at every
    forward, so the moments are those of the main process's batches (a sample of the same data)."""

    def __init__(self, dim: int, min_std: float = MIN_STD):
        super().__init__()
        self.min_std = min_std
        self.register_buffer("count", torch.zeros(()))
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("m2", torch.zeros(dim))  # the sum of squared deviations from `mean`

    @torch.no_grad()
    def _update(self, x: torch.Tensor) -> None:
        x = x.detach().float()
        n, batch_mean = float(x.shape[0]), x.mean(dim=0)
        batch_m2 = ((x - batch_mean) ** 2).sum(dim=0)
        total = self.count + n
        delta = batch_mean - self.mean
        self.mean += delta * (n / total)
        self.m2 += batch_m2 + delta ** 2 * (self.count * n / total)
        self.count.copy_(total)

    @property
    def std(self) -> torch.Tensor:
        return (self.m2 / self.count.clamp_min(1)).sqrt().clamp_min(self.min_std)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.training:
            self._update(x)
        if self.count == 0:
            return x
        return (x - self.mean.to(x.dtype)) / self.std.to(x.dtype)


class ActionChunkHead(nn.Module):
    """(B, in_dim) features -> (B, chunk_size, action_dim) continuous actions in one forward pass.

    LayerNorm -> Linear(in, hidden) -> ReLU -> `num_blocks` residual blocks -> LayerNorm -> Linear(hidden,
    chunk*action_dim). Predicting the chunk jointly (not autoregressively) is OFT's "parallel decoding"."""

    def __init__(self, in_dim: int, chunk_size: int, action_dim: int, hidden_dim: int = 1024, num_blocks: int = 4,
                 dropout: float = 0.0):
        super().__init__()
        self.chunk_size = chunk_size
        self.action_dim = action_dim
        self.input = nn.Sequential(nn.LayerNorm(in_dim), nn.Linear(in_dim, hidden_dim), nn.ReLU())
        self.blocks = nn.Sequential(*(ResidualBlock(hidden_dim, dropout) for _ in range(num_blocks)))
        self.output = nn.Sequential(nn.LayerNorm(hidden_dim), nn.Linear(hidden_dim, chunk_size * action_dim))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        out = self.output(self.blocks(self.input(features)))
        return out.view(features.shape[0], self.chunk_size, self.action_dim)


class ProprioProjector(nn.Module):
    """Normalized robot state -> a feature vector of the head's input (OFT: Linear, GELU, Linear)."""

    def __init__(self, state_dim: int, hidden_dim: int):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(state_dim, hidden_dim), nn.GELU(), nn.Linear(hidden_dim, hidden_dim))

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return self.net(state)


class SpatialAttentionPool(nn.Module):
    """Patch tokens -> `num_queries` attention readouts, each with the image position it attends to.

    Each learned query scores every patch (keys: the normalized token plus a learned position embedding) and reads
    out a softmax-weighted value and the weighted mean of the patches' (x, y) grid coordinates in [-1, 1]. The
    coordinates are a spatial soft-argmax: they locate a small object (the ALOHA cube is one or two pixels of the
    encoder's input) more finely than the patch grid, which a CLS latent averaged over the image cannot."""

    def __init__(self, dim: int, grid: tuple[int, int], num_queries: int = 16, value_dim: int = 64):
        super().__init__()
        rows, cols = grid
        self.num_queries, self.value_dim = num_queries, value_dim
        self.norm = nn.LayerNorm(dim)
        self.position = nn.Parameter(torch.zeros(rows * cols, dim))
        nn.init.trunc_normal_(self.position, std=0.02)
        self.queries = nn.Parameter(torch.randn(num_queries, dim) * dim ** -0.5)
        self.key = nn.Linear(dim, dim)
        self.value = nn.Linear(dim, value_dim)
        ys, xs = torch.meshgrid(torch.linspace(-1, 1, rows), torch.linspace(-1, 1, cols), indexing="ij")
        self.register_buffer("coords", torch.stack([xs, ys], dim=-1).view(rows * cols, 2), persistent=False)

    @property
    def out_dim(self) -> int:
        return self.num_queries * (self.value_dim + 2)

    def forward(self, patches: torch.Tensor) -> torch.Tensor:
        """(B, P, dim) patch tokens (no CLS) -> (B, num_queries * (value_dim + 2))."""
        x = self.norm(patches)
        keys = self.key(x + self.position)
        weights = torch.softmax(torch.einsum("qd,bpd->bqp", self.queries, keys) * keys.shape[-1] ** -0.5, dim=-1)
        values = torch.einsum("bqp,bpv->bqv", weights, self.value(x))
        where = torch.einsum("bqp,pc->bqc", weights, self.coords)
        return torch.cat([values, where], dim=-1).flatten(1)


class EnvStateEstimator(nn.Module):
    """Visual features of a query (every camera, both frames) -> the normalized env state (object poses).

    LayerNorm -> Linear -> GELU -> Linear -> GELU -> Linear: a probe of what the features say about the objects,
    trained on the recorded poses and read by the head in their place at eval."""

    def __init__(self, in_dim: int, env_state_dim: int, hidden_dim: int = 256):
        super().__init__()
        self.net = nn.Sequential(nn.LayerNorm(in_dim), nn.Linear(in_dim, hidden_dim), nn.GELU(),
                                 nn.Linear(hidden_dim, hidden_dim), nn.GELU(), nn.Linear(hidden_dim, env_state_dim))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.net(features)
