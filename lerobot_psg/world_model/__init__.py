"""The PSG-JEPA world model in plain PyTorch (no LeRobot import)."""

from lerobot_psg.world_model.config import SIZE_PRESETS, ObjectiveConfig, WorldModelConfig, load_variant, variant_names
from lerobot_psg.world_model.encoder import ImageEncoder
from lerobot_psg.world_model.model import WorldModel
from lerobot_psg.world_model.sigreg import SIGReg

__all__ = ["SIZE_PRESETS", "ImageEncoder", "ObjectiveConfig", "SIGReg", "WorldModel", "WorldModelConfig",
           "load_variant", "variant_names"]
