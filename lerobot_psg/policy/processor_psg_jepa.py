"""Processors of the psg_jepa policy: LeRobot's default pipeline (rename, batch, device, normalize / unnormalize).

Images pass through as [0, 1] (VISUAL = IDENTITY): the encoder resizes and normalizes them with the statistics
it was pretrained with, at whatever resolution the dataset or env delivers them."""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline, make_default_pre_post_processors

from lerobot_psg.policy.configuration_psg_jepa import PSGJEPAConfig


def make_psg_jepa_pre_post_processors(
    config: PSGJEPAConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    return make_default_pre_post_processors(config, dataset_stats, normalizer_device=config.device)
