"""lerobot_psg: PSG-JEPA world model and policy for LeRobot.

Importing this package registers, with LeRobot's draccus registries:
- the policy type ``psg_world_model`` (the world-model pretraining stage, trained by ``lerobot-train``),
- the policy type ``psg_jepa`` (grounded encoder + OFT-style action-chunk head),
- the env types of :mod:`lerobot_psg.sim` (fast ALOHA, OGBench cube).
Every CLI of LeRobot imports this module at start-up, so it stays light: no sim or model code is imported here.
"""

__version__ = "0.1.0"

from lerobot_psg.pretrain.configuration_psg_world_model import PSGWorldModelConfig  # noqa: E402,F401
from lerobot_psg.policy.configuration_psg_jepa import PSGJEPAConfig  # noqa: E402,F401
from lerobot_psg.sim import env_configs  # noqa: E402,F401
