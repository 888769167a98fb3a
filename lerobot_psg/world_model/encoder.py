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


class GlobalBatchNorm1d(nn.BatchNorm1d):
    """nn.BatchNorm1d (same parameters, buffers and state_dict) that, after `use_process_group`, normalizes a
    training batch with the moments of the global batch of all ranks, like nn.SyncBatchNorm, which refuses CPU
    tensors. Without a process group, and in eval mode, it is nn.BatchNorm1d itself.

    The moments go through differentiable all-reduces (sums) whose backward sums the gradients over ranks, so each
    rank's inputs get world_size x their share of the global gradient, which DDP's gradient averaging divides back
    out (as for SIGReg, see sigreg.py). The running statistics are updated with the global moments, identical on
    every rank."""

    # None: local (nn.BatchNorm1d). `use_process_group` sets it to a differentiable all-reduce (sum) over the ranks
    # (a function, like SIGReg's hooks, so that no process group object sits among the module's attributes).
    reduce_sum = None

    def use_process_group(self, group=None) -> None:
        import torch.distributed as dist
        from torch.distributed.nn.functional import all_reduce

        group = dist.group.WORLD if group is None else group
        self.reduce_sum = lambda t: all_reduce(t, op=dist.ReduceOp.SUM, group=group)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.reduce_sum is None or not self.training:
            return super().forward(x)
        self._check_input_dim(x)
        dims = [0, *range(2, x.ndim)]
        shape = [1, -1] + [1] * (x.ndim - 2)
        xf = x.to(torch.promote_types(x.dtype, torch.float32))  # moments in at least float32 (autocast)
        # One collective for the sums and the sample count (ranks may hold different numbers of samples).
        packed = torch.cat([xf.sum(dims), xf.new_full((1,), x.numel() // x.shape[1])])
        packed = self.reduce_sum(packed)
        total = packed[-1]
        mean = packed[:-1] / total
        centered = xf - mean.view(shape)
        var = self.reduce_sum((centered * centered).sum(dims)) / total  # biased: what normalizes, as in torch
        y = centered * torch.rsqrt(var + self.eps).view(shape)
        if self.affine:
            y = y * self.weight.view(shape) + self.bias.view(shape)
        if self.track_running_stats:
            with torch.no_grad():
                self.num_batches_tracked.add_(1)
                f = 1.0 / float(self.num_batches_tracked) if self.momentum is None else self.momentum
                unbiased = var * total / (total - 1).clamp_min(1.0)  # the running variance is unbiased, as in torch
                self.running_mean.mul_(1 - f).add_(mean.to(self.running_mean.dtype), alpha=f)
                self.running_var.mul_(1 - f).add_(unbiased.to(self.running_var.dtype), alpha=f)
        return y.to(x.dtype)


class Projector(nn.Module):
    """Linear -> BatchNorm1d -> GELU -> Linear. The ViT ends in LayerNorm, which would keep SIGReg from shaping
    the batch distribution of the latent; the BatchNorm here is what lets it (LeWM). Under multi-process training
    it normalizes with the global batch's moments (GlobalBatchNorm1d)."""

    def __init__(self, dim: int, hidden: int, out_dim: int | None = None):
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(dim, hidden), GlobalBatchNorm1d(hidden), nn.GELU(), nn.Linear(hidden, out_dim or dim)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        lead = x.shape[:-1]
        return self.net(x.reshape(-1, x.shape[-1])).reshape(*lead, -1)


IMAGE_RANGE_SLACK = 1e-3  # float rounding of an image decoded or resized in [0, 1]


def check_image_range(x: torch.Tensor, key: str = "") -> None:
    """Float frames are in [0, 1]: one in 0..255 (converted without scaling) or already normalized would be
    encoded as something else entirely, without an error."""
    low, high = torch.stack(torch.aminmax(x.detach())).tolist()  # one sync; NaN passes (callers name its key)
    if low < -IMAGE_RANGE_SLACK or high > 1 + IMAGE_RANGE_SLACK:
        raise ValueError(
            f"float images{f' ({key})' if key else ''} must lie in [0, 1] (LeRobot's convention), got values in "
            f"[{low:.3g}, {high:.3g}]. Pass uint8 frames (0..255) as they are, or divide float ones by 255; do not "
            "normalize them (the encoder applies its own saved mean and std).")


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
        if images.dtype == torch.uint8:
            x = images.float() / 255.0
        else:
            x = images.to(self.image_mean.dtype)
            check_image_range(x)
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
