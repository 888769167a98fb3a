"""What psg_jepa's head reads of the encoder per frame (`--policy.readout.type`), in one place: each readout's name,
what it takes of the encoder for a frame (`encode`: what `PSGJEPA.encode` returns and a `lerobot-psg-encode` dataset
stores), its size, and the visual features the head reads of it (`decode`). The config validates the name here, the
model encodes and decodes through it, and the encoded dataset's writer and readers take their shapes from it.

- "cls": the world model's latent z (the projected CLS token).
- "patches": the ViT's tokens. The head reads z (projected from the CLS token) and a spatial attention readout of the
  patch tokens (`SpatialAttentionPool`: `queries` learned queries, each giving a value and the image position it
  attends to, trained with the head). The world model's latent is unchanged; the policy only reads more of the
  encoder.
- "cls_pixels": z followed by the frame itself, area-averaged to `thumbnail_size` x `thumbnail_size` and normalized
  like the encoder's input: a 32x32 thumbnail places the ALOHA cube to 1 cm, the 64 px latent to 1.5-2 cm
  (docs/history.md section 10), so an env-state estimator may read both; the cube knowledge then no longer comes
  from the encoder alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor, nn

from lerobot_psg.errors import PSGConfigError
from lerobot_psg.policy.head import SpatialAttentionPool


@dataclass(frozen=True)
class Readout:
    """The "cls" readout, and what every readout offers. `encoder` is the policy's `ImageEncoder`."""

    name: ClassVar[str] = "cls"
    output: ClassVar[str] = "latent"  # what an encoded dataset's meta/psg_encoded.json says it stores per frame

    def encode(self, encoder, images: Tensor) -> Tensor:
        """(..., C, H, W) frames -> (..., *frame_shape): what this readout takes of the encoder, before anything
        trainable of the policy (so, for a frozen encoder, fixed per frame)."""
        return encoder(images)

    def frame_shape(self, encoder) -> tuple[int, ...]:
        return (encoder.latent_dim,)

    def pool(self, encoder) -> nn.Module | None:
        """The readout's trainable part (trained with the head), or None."""
        return None

    def features_per_frame(self, encoder, pool: nn.Module | None) -> int:
        """Visual features the head gets per camera and frame from `decode`."""
        return math.prod(self.frame_shape(encoder))

    def decode(self, encoder, pool: nn.Module | None, visual: Tensor, train_encoder: bool) -> Tensor:
        """`encode`'s outputs of a query, (B, cameras, 2, *frame_shape) -> (B, features): what the head reads."""
        return visual.flatten(1)

    @classmethod
    def with_settings(cls, thumbnail_size: int, queries: int, value_dim: int) -> Readout:
        """This readout with the settings it takes of the policy's (the others are ignored)."""
        return cls()

    def stored(self) -> dict:
        """What meta/psg_encoded.json records of the readout."""
        return {"visual_readout": self.name, "output": self.output, "thumbnail_size": None}

    def check_stored(self, meta: dict, source: str) -> None:
        """Refuse an encoded dataset written for another readout (or thumbnail size)."""
        if meta["visual_readout"] != self.name:
            raise PSGConfigError(f"{source} was encoded for --policy.readout.type={meta['visual_readout']}, not "
                                 f"{self.name}: pass that readout, or re-encode")


@dataclass(frozen=True)
class PatchesReadout(Readout):
    name: ClassVar[str] = "patches"
    output: ClassVar[str] = "tokens"
    queries: int = 16
    value_dim: int = 64

    @classmethod
    def with_settings(cls, thumbnail_size: int, queries: int, value_dim: int) -> Readout:
        return cls(queries=queries, value_dim=value_dim)

    def encode(self, encoder, images: Tensor) -> Tensor:
        return encoder.tokens(images)

    def frame_shape(self, encoder) -> tuple[int, ...]:
        return (1 + encoder.num_patches, encoder.vit.embed_dim)

    def pool(self, encoder) -> nn.Module:
        return SpatialAttentionPool(encoder.vit.embed_dim, encoder.patch_grid, self.queries, self.value_dim)

    def features_per_frame(self, encoder, pool: nn.Module) -> int:
        return encoder.latent_dim + pool.out_dim

    def decode(self, encoder, pool: nn.Module, visual: Tensor, train_encoder: bool) -> Tensor:
        with torch.set_grad_enabled(torch.is_grad_enabled() and train_encoder):
            latents = encoder.latent(visual).flatten(1)
        pooled = pool(visual[..., 1:, :].flatten(0, -3))
        return torch.cat([latents, pooled.view(visual.shape[0], -1)], dim=-1)


@dataclass(frozen=True)
class PixelsReadout(Readout):
    name: ClassVar[str] = "cls_pixels"
    output: ClassVar[str] = "latent+pixels"
    thumbnail_size: int = 32

    def __post_init__(self):
        if self.thumbnail_size < 1:
            raise PSGConfigError(f"thumbnail_size must be >= 1 for the cls_pixels readout, got {self.thumbnail_size}: "
                                 "pass --policy.readout.thumbnail_size=N (lerobot-psg-encode: --thumbnail_size=N)")

    @classmethod
    def with_settings(cls, thumbnail_size: int, queries: int, value_dim: int) -> Readout:
        return cls(thumbnail_size=thumbnail_size)

    def encode(self, encoder, images: Tensor) -> Tensor:
        return torch.cat([encoder(images), thumbnail(encoder, images, self.thumbnail_size)], dim=-1)

    def frame_shape(self, encoder) -> tuple[int, ...]:
        return (encoder.latent_dim + self.thumbnail_values(encoder.in_channels),)

    def thumbnail_values(self, channels: int) -> int:
        """How many values of a frame's encoding are its thumbnail: the last ones, after the latent."""
        return channels * self.thumbnail_size ** 2

    def stored(self) -> dict:
        return {**super().stored(), "thumbnail_size": self.thumbnail_size}

    def check_stored(self, meta: dict, source: str) -> None:
        super().check_stored(meta, source)
        stored = meta.get("thumbnail_size")
        if self.thumbnail_size != stored:
            raise PSGConfigError(f"{source} holds {stored}x{stored} thumbnails, not --policy.readout.thumbnail_size="
                                 f"{self.thumbnail_size}: pass that size, or re-encode with lerobot-psg-encode "
                                 f"--thumbnail_size={self.thumbnail_size}")


READOUTS = {r.name: r for r in (Readout, PatchesReadout, PixelsReadout)}


def make_readout(name: str, thumbnail_size: int = 32, queries: int = 16, value_dim: int = 64,
                 flag: str = "visual_readout") -> Readout:
    """The readout called `name`, with the settings it takes (the others are ignored). `flag`: what the caller's user
    set the name with, for the error on an unknown one (lerobot-psg-encode's --visual_readout by default)."""
    if name not in READOUTS:
        raise PSGConfigError(f"unknown {flag} {name!r}; choose one of {', '.join(READOUTS)}")
    return READOUTS[name].with_settings(thumbnail_size, queries, value_dim)


def thumbnail(encoder, images: Tensor, side: int) -> Tensor:
    """(..., C, H, W) uint8 or [0, 1] frames -> (..., C * side * side): each frame area-averaged to side x side (the
    aspect is not kept, as the encoder's resize does not keep it), normalized by the encoder's mean and std."""
    lead, chw = images.shape[:-3], images.shape[-3:]
    x = images.reshape(-1, *chw)
    x = x.float() / 255.0 if x.dtype == torch.uint8 else x.to(encoder.image_mean.dtype)
    x = (F.interpolate(x, size=(side, side), mode="area") - encoder.image_mean) / encoder.image_std
    return x.reshape(*lead, -1)
