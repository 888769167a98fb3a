"""Processors of the pretraining stage: LeRobot's default pipeline (rename, batch, device, normalize).

Images pass through unnormalized (VISUAL = IDENTITY): the encoder applies its own saved normalization."""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline, make_default_pre_post_processors

from lerobot_psg.pretrain.configuration_psg_world_model import PSGWorldModelConfig


def make_psg_world_model_pre_post_processors(
    config: PSGWorldModelConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[PolicyProcessorPipeline[dict[str, Any], dict[str, Any]], PolicyProcessorPipeline[PolicyAction, PolicyAction]]:
    return make_default_pre_post_processors(config, dataset_stats, normalizer_device=config.device)
