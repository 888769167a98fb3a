"""Causal action-conditioned predictor (LeWM's ARPredictor) and the action encoder.

One token per frame; token t attends to tokens <= t only, so the prediction of z_{t+1} depends on z_{<=t} and
a_{<=t}. Actions enter every block through AdaLN-zero: the modulation layer is zero-initialized, so at
initialization each block is the identity and conditioning is learned from there (DiT). As in LeWM, the attention
and MLP sub-layers carry their own affine LayerNorm after the modulation; with the `lewm` size preset the model
has exactly LeWM's 18,034,478 parameters (2-D actions).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from lerobot_psg.world_model.config import WorldModelConfig
from lerobot_psg.world_model.encoder import Projector


def modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    return x * (1 + scale) + shift


class CausalSelfAttention(nn.Module):
    def __init__(self, dim: int, heads: int, dim_head: int, dropout: float):
        super().__init__()
        self.heads = heads
        inner = heads * dim_head
        self.norm = nn.LayerNorm(dim)  # LeWM's sub-layers normalize their (already modulated) input once more
        self.qkv = nn.Linear(dim, 3 * inner, bias=False)
        self.out = nn.Linear(inner, dim)
        self.dropout = dropout

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, t, _ = x.shape
        q, k, v = self.qkv(self.norm(x)).view(b, t, 3, self.heads, -1).permute(2, 0, 3, 1, 4)
        y = F.scaled_dot_product_attention(q, k, v, is_causal=True, dropout_p=self.dropout if self.training else 0.0)
        return self.out(y.transpose(1, 2).reshape(b, t, -1))


class AdaLNZeroBlock(nn.Module):
    def __init__(self, dim: int, heads: int, dim_head: int, mlp_dim: int, dropout: float):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.attn = CausalSelfAttention(dim, heads, dim_head, dropout)
        self.norm2 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.mlp = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, mlp_dim), nn.GELU(), nn.Dropout(dropout), nn.Linear(mlp_dim, dim))
        self.modulation = nn.Sequential(nn.SiLU(), nn.Linear(dim, 6 * dim))
        nn.init.zeros_(self.modulation[1].weight)
        nn.init.zeros_(self.modulation[1].bias)

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        shift1, scale1, gate1, shift2, scale2, gate2 = self.modulation(cond).chunk(6, dim=-1)
        x = x + gate1 * self.attn(modulate(self.norm1(x), shift1, scale1))
        return x + gate2 * self.mlp(modulate(self.norm2(x), shift2, scale2))


class ActionEncoder(nn.Module):
    """LeWM's Embedder: one model step's chunk of `frameskip` raw actions -> one D-dim conditioning vector."""

    def __init__(self, chunk_dim: int, dim: int, smoothed_dim: int):
        super().__init__()
        self.smooth = nn.Conv1d(chunk_dim, smoothed_dim, kernel_size=1)
        self.mlp = nn.Sequential(nn.Linear(smoothed_dim, 4 * dim), nn.SiLU(), nn.Linear(4 * dim, dim))

    def forward(self, actions: torch.Tensor) -> torch.Tensor:
        """(B, T, frameskip * action_dim) -> (B, T, D)."""
        return self.mlp(self.smooth(actions.transpose(1, 2)).transpose(1, 2))


class Predictor(nn.Module):
    def __init__(self, cfg: WorldModelConfig):
        super().__init__()
        dim = cfg.embed_dim
        self.max_frames = cfg.context_frames
        self.pos_emb = nn.Parameter(torch.randn(1, self.max_frames, dim) * 0.02)
        self.blocks = nn.ModuleList(
            AdaLNZeroBlock(dim, cfg.predictor_heads, cfg.predictor_dim_head, cfg.predictor_mlp_dim,
                           cfg.predictor_dropout)
            for _ in range(cfg.predictor_depth)
        )
        self.norm = nn.LayerNorm(dim)
        self.pred_proj = Projector(dim, cfg.projector_hidden)

    def forward(self, latents: torch.Tensor, action_emb: torch.Tensor) -> torch.Tensor:
        """latents (B, t, D) and action embeddings (B, t, D), t <= context_frames -> predicted next latents (B, t, D)."""
        t = latents.shape[1]
        if t > self.max_frames:
            raise ValueError(f"predictor context is at most {self.max_frames} frames, got {t}")
        x = latents + self.pos_emb[:, :t]
        for block in self.blocks:
            x = block(x, action_emb)
        return self.pred_proj(self.norm(x))
