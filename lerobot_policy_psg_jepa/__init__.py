"""Discovery shim: LeRobot imports this module by its distribution name; the real package registers everything."""

import lerobot_psg  # noqa: F401  (registers psg_world_model, psg_jepa and the env configs)

from lerobot_psg import *  # noqa: F401,F403
