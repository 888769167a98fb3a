"""Image encoder: a timm ViT read out at its CLS token, then LeWM's BatchNorm projector.

The encoder owns its image preprocessing (scale to [0, 1], resize, normalize), so whoever consumes a checkpoint
feeds raw camera frames of any size and dtype and gets exactly what the model was trained on.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from timm.models.vision_transformer import VisionTransformer
from torch import nn

from lerobot_psg.world_model.config import WorldModelConfig


class Projector(nn.Module):
    """Linear -> BatchNorm1d -> GELU -> Linear. The ViT ends in LayerNorm, which would keep SIGReg from shaping
    the batch distribution of the latent; the BatchNorm here is what lets it (LeWM)."""

    def __init__(self, dim: int, hidden: int, out_dim: int | None = None):
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(dim, hidden), nn.BatchNorm1d(hidden), nn.GELU(), nn.Linear(hidden, out_dim or dim)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        lead = x.shape[:-1]
        return self.net(x.reshape(-1, x.shape[-1])).reshape(*lead, -1)


class ImageEncoder(nn.Module):
    def __init__(self, cfg: WorldModelConfig):
        super().__init__()
        self.image_size = cfg.image_size
        self.in_channels = cfg.in_channels
        self.vit = VisionTransformer(
            img_size=cfg.image_size,
            patch_size=cfg.patch_size,
            in_chans=cfg.in_channels,
            embed_dim=cfg.embed_dim,
            depth=cfg.encoder_depth,
            num_heads=cfg.encoder_heads,
            num_classes=0,  # no classifier: forward returns the pooled token
            global_pool="token",  # CLS token of the last block, after the final LayerNorm (as HF ViT in LeWM)
            class_token=True,
        )
        self.projector = Projector(cfg.embed_dim, cfg.projector_hidden)
        self.register_buffer("image_mean", torch.tensor(cfg.image_mean).view(1, -1, 1, 1), persistent=False)
        self.register_buffer("image_std", torch.tensor(cfg.image_std).view(1, -1, 1, 1), persistent=False)

    @property
    def latent_dim(self) -> int:
        return self.projector.net[-1].out_features

    def preprocess(self, images: torch.Tensor) -> torch.Tensor:
        """(N, C, H, W) uint8 in [0, 255] or float in [0, 1], any H, W -> normalized (N, C, S, S) float."""
        if images.ndim != 4:
            raise ValueError(f"expected (N, C, H, W) images, got shape {tuple(images.shape)}")
        if images.shape[1] != self.in_channels:
            raise ValueError(
                f"encoder expects {self.in_channels}-channel images, got {images.shape[1]} channels "
                f"(shape {tuple(images.shape)}); images must be channel-first (C, H, W)"
            )
        x = images.float() / 255.0 if images.dtype == torch.uint8 else images.to(self.image_mean.dtype)
        if x.shape[-2:] != (self.image_size, self.image_size):
            x = F.interpolate(x, size=(self.image_size, self.image_size), mode="bilinear", antialias=True,
                              align_corners=False)
        return (x - self.image_mean) / self.image_std

    @property
    def num_patches(self) -> int:
        return self.vit.patch_embed.num_patches

    @property
    def patch_grid(self) -> tuple[int, int]:
        return tuple(self.vit.patch_embed.grid_size)

    def tokens(self, images: torch.Tensor) -> torch.Tensor:
        """The ViT's last-block tokens after its final LayerNorm: (B, C, H, W) -> (B, 1 + P, embed_dim), CLS first,
        then the patches in row-major order; (B, T, C, H, W) -> (B, T, 1 + P, embed_dim). `latent(tokens)` is
        `forward(images)`. A policy may read the patches for where things are, which the CLS latent blurs."""
        if images.ndim == 5:
            b, t = images.shape[:2]
            out = self.tokens(images.flatten(0, 1))
            return out.view(b, t, *out.shape[1:])
        return self.vit.forward_features(self.preprocess(images))

    def latent(self, tokens: torch.Tensor) -> torch.Tensor:
        """(..., 1 + P, embed_dim) tokens -> (..., D) latent z: the projected CLS token."""
        return self.projector(tokens[..., 0, :])

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) -> (B, D) or (B, T, C, H, W) -> (B, T, D)."""
        if images.ndim == 5:
            b, t = images.shape[:2]
            return self.forward(images.flatten(0, 1)).view(b, t, -1)
        return self.projector(self.vit(self.preprocess(images)))
