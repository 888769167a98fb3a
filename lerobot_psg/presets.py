"""LeRobot presets shared by both policy types (psg_world_model and psg_jepa): how inputs are normalized, and the
optimizer and schedule built from a config's optimizer_* / scheduler_* fields. Light: config classes only."""

from __future__ import annotations

from lerobot.configs.types import NormalizationMode
from lerobot.optim.optimizers import AdamWConfig
from lerobot.optim.schedulers import CosineDecayWithWarmupSchedulerConfig


def encoder_normalization_mapping() -> dict[str, NormalizationMode]:
    """LeRobot normalization for anything that feeds the encoder (the pretraining stage and the psg_jepa policy alike).

    The encoder resizes and normalizes images with its own saved statistics, so LeRobot passes them through as
    [0, 1]; ImageNet or dataset statistics here would normalize twice. State, environment state (object poses)
    and action are z-scored."""
    return {"VISUAL": NormalizationMode.IDENTITY, "STATE": NormalizationMode.MEAN_STD,
            "ENV": NormalizationMode.MEAN_STD, "ACTION": NormalizationMode.MEAN_STD}


def adamw_preset(cfg) -> AdamWConfig:
    """AdamW from a config's optimizer_lr / optimizer_weight_decay / optimizer_grad_clip_norm (both policy types)."""
    return AdamWConfig(lr=cfg.optimizer_lr, weight_decay=cfg.optimizer_weight_decay,
                       grad_clip_norm=cfg.optimizer_grad_clip_norm)


def cosine_warmup_preset(cfg) -> CosineDecayWithWarmupSchedulerConfig:
    """Linear warmup, then cosine to 1% of the peak, stepped per optimizer step (LeRobot shrinks it to --steps)."""
    return CosineDecayWithWarmupSchedulerConfig(
        num_warmup_steps=cfg.scheduler_warmup_steps, num_decay_steps=cfg.scheduler_decay_steps,
        peak_lr=cfg.optimizer_lr, decay_lr=cfg.optimizer_lr * 1e-2,
    )
