"""LeRobot presets shared by both policy types (psg_world_model and psg_jepa): how inputs are normalized, and the
optimizer and schedule built from a config's optimizer_* / scheduler_* fields. Light: config classes only."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.configs.types import NormalizationMode
from lerobot.optim.optimizers import AdamWConfig, OptimizerConfig
from lerobot.optim.schedulers import CosineDecayWithWarmupSchedulerConfig


def encoder_normalization_mapping() -> dict[str, NormalizationMode]:
    """LeRobot normalization for anything that feeds the encoder (the pretraining stage and the psg_jepa policy alike).

    The encoder resizes and normalizes images with its own saved statistics, so LeRobot passes them through as
    [0, 1]; ImageNet or dataset statistics here would normalize twice. State, environment state (object poses)
    and action are z-scored."""
    return {"VISUAL": NormalizationMode.IDENTITY, "STATE": NormalizationMode.MEAN_STD,
            "ENV": NormalizationMode.MEAN_STD, "ACTION": NormalizationMode.MEAN_STD}


@OptimizerConfig.register_subclass("adamw_fused")
@dataclass
class FusedAdamWConfig(AdamWConfig):
    """LeRobot's AdamW with torch's fused kernel (`torch.optim.AdamW(fused=True)`, on CPU and CUDA alike): the same
    update in one kernel instead of LeRobot's default multi-tensor one. On the 2-core CPU the optimizer step of the
    psg_jepa head (11 M parameters) took 20 ms instead of 130-150 ms, and it was the largest part of a head step
    (benchmarks/head_throughput.py, docs/results.md). `fused=false` gives torch's default back."""

    fused: bool = True


def adamw_preset(cfg) -> FusedAdamWConfig:
    """AdamW from a config's optimizer_lr / optimizer_weight_decay / optimizer_grad_clip_norm (both policy types)."""
    return FusedAdamWConfig(lr=cfg.optimizer_lr, weight_decay=cfg.optimizer_weight_decay,
                            grad_clip_norm=cfg.optimizer_grad_clip_norm)


def cosine_warmup_preset(cfg) -> CosineDecayWithWarmupSchedulerConfig:
    """Linear warmup, then cosine to 1% of the peak, stepped per optimizer step (LeRobot shrinks it to --steps)."""
    return CosineDecayWithWarmupSchedulerConfig(
        num_warmup_steps=cfg.scheduler_warmup_steps, num_decay_steps=cfg.scheduler_decay_steps,
        peak_lr=cfg.optimizer_lr, decay_lr=cfg.optimizer_lr * 1e-2,
    )
