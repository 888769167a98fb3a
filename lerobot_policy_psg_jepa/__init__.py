"""Discovery shim: LeRobot imports this module by its distribution name. Importing the real package registers the
policy types psg_world_model and psg_jepa and the env types aloha_fast and ogbench_cube."""

from lerobot_psg import __version__  # noqa: F401
from lerobot_psg.policy.configuration_psg_jepa import PSGJEPAConfig  # noqa: F401
from lerobot_psg.pretrain.configuration_psg_world_model import PSGWorldModelConfig  # noqa: F401
