"""Gym ids of the plugin's envs (string entry points, so nothing heavy is imported here)."""

from __future__ import annotations

import gymnasium as gym

GYM_NAMESPACE = "lerobot_psg"
ALOHA_GYM_TASKS = {"AlohaTransferCube-v0": "transfer_cube", "AlohaInsertion-v0": "insertion"}
OGBENCH_GYM_TASK = "VisualCubeSingle-v0"


def register_gym_envs() -> None:
    for name, task in ALOHA_GYM_TASKS.items():
        gym_id = f"{GYM_NAMESPACE}/{name}"
        if gym_id not in gym.registry:
            gym.register(
                id=gym_id,
                entry_point="lerobot_psg.sim.aloha:FastAlohaEnv",
                max_episode_steps=400,
                nondeterministic=True,
                kwargs={"task": task},
            )
    gym_id = f"{GYM_NAMESPACE}/{OGBENCH_GYM_TASK}"
    if gym_id not in gym.registry:
        gym.register(
            id=gym_id,
            entry_point="lerobot_psg.sim.ogbench_cube:OGBenchCubeGoalEnv",
            max_episode_steps=200,
            nondeterministic=True,
        )
