"""Errors of this package that must reach the user verbatim."""


class PSGConfigError(Exception):
    """A setting that cannot work, raised while a config is built. Deliberately not a ValueError: draccus (LeRobot's
    CLI parser) replaces a ValueError or TypeError raised there with a generic "Couldn't instantiate class", which
    would hide the message that names the problem and the fix."""


class NotAPolicyError(RuntimeError):
    """The pretraining stage was asked to act (select_action, lerobot-eval): it is a world model, not a policy."""


class CheckpointError(ValueError):
    """A checkpoint that cannot be used as given: config.json or model.safetensors unreadable (truncated, corrupted),
    a checkpoint of another policy type, or weights that do not fit the config saved beside them. A ValueError, so
    that the evaluation commands, lerobot-psg-encode and lerobot-psg-record print it as one line."""


class CheckpointNotFoundError(CheckpointError, FileNotFoundError):
    """Nothing to load where the user pointed: a folder without the checkpoint files, or a Hub repo id that cannot be
    fetched (not in the local HF cache while HF_HUB_OFFLINE=1, or unknown to the Hub)."""
