"""Errors of this package that must reach the user verbatim."""


class PSGConfigError(Exception):
    """A setting that cannot work, raised while a config is built. Deliberately not a ValueError: draccus (LeRobot's
    CLI parser) replaces a ValueError or TypeError raised there with a generic "Couldn't instantiate class", which
    would hide the message that names the problem and the fix."""


class NotAPolicyError(RuntimeError):
    """The pretraining stage was asked to act (select_action, lerobot-eval): it is a world model, not a policy."""
