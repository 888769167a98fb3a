"""Offline robot data: a fast gym-aloha env, scripted experts, OGBench cube, Fetch, and a LeRobotDataset recorder.

Importing this package is light: it only registers gym ids (string entry points); the simulators are imported
when an env is built.
"""

from lerobot_psg.sim.registration import register_gym_envs

register_gym_envs()
