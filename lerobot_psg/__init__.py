"""lerobot_psg: PSG-JEPA world model and policy for LeRobot.

Importing this package registers, with LeRobot's draccus registries:
- the policy type ``psg_world_model`` (the world-model pretraining stage, trained by ``lerobot-train``),
- the policy type ``psg_jepa`` (grounded encoder + OFT-style action-chunk head),
- the env types of :mod:`lerobot_psg.sim` (fast ALOHA, OGBench cube).
Every CLI of LeRobot imports this module at start-up, so it stays light: only config classes are imported here.
The world model (:mod:`lerobot_psg.world_model`) is plain PyTorch and also works where LeRobot is not installed.
"""

__version__ = "0.1.0"

try:
    import lerobot  # noqa: F401
except ImportError:  # plain-PyTorch use of lerobot_psg.world_model
    pass
else:
    from lerobot_psg import quiet

    quiet.install()
    from lerobot_psg.pretrain.configuration_psg_world_model import PSGWorldModelConfig  # noqa: F401
    from lerobot_psg.policy.configuration_psg_jepa import PSGJEPAConfig  # noqa: F401
    from lerobot_psg.sim import env_configs  # noqa: F401
    import importlib.util

    if importlib.util.find_spec("libero") is not None:  # the libero extra: LIBERO's assets offline, before any env
        from lerobot_psg.sim.libero_offline import setup_libero_offline

        setup_libero_offline(strict=False)
