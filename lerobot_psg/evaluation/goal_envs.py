"""Goal-reaching episodes for the closed-loop planning check, one adapter per environment.

Each adapter yields episodes with `reset() -> (image, goal_image)` and `step(action) -> (image, success)` on raw
(unnormalized) actions and HxWx3 uint8 images of the camera the planner was trained on.
  planar_arm           the test datasets' arm; start and goal states from held-out recorded episodes
  aloha_transfer_cube  lerobot_psg/AlohaTransferCube-v0; goal = last frame of the scripted demo of the same seed,
                       success = reward 4; seeds from `seed_start` (>= 1000, disjoint from demo seeds 0..999)
  aloha_insertion      same protocol, lerobot_psg/AlohaInsertion-v0
  ogbench_cube         lerobot_psg/VisualCubeSingle-v0 with its goal rendering; success = OGBench's criterion;
                       goal instances cycle over task ids 1..5 with seeds from `seed_start`
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator

import numpy as np

from lerobot_psg.evaluation.closed_loop import EpisodeAborted
from lerobot_psg.evaluation.planar_arm_env import PlanarArmGoalEnv

ENV_CHOICES = ("planar_arm", "aloha_transfer_cube", "aloha_insertion", "ogbench_cube", "none")


@dataclass
class GoalEpisode:
    name: str
    reset: callable
    step: callable


def detect_env(repo_id: str, root: str, features: dict) -> str:
    from lerobot_psg.recording_meta import recorded_env

    env = recorded_env(root, repo_id, ("aloha_transfer_cube", "aloha_insertion", "ogbench_cube"))
    if env is not None:
        return env
    text = f"{repo_id} {root}".lower()
    if "synthetic_arm" in text or set(features) >= {"observation.state", "observation.ee_pos", "action"} and \
            features["action"]["shape"][0] == 2:
        return "planar_arm"
    raise ValueError(f"cannot tell which env dataset {repo_id!r} ({root}) was recorded in; pass --env=<one of "
                     f"{', '.join(ENV_CHOICES)}> (none: offline planner metrics only)")


def planar_arm_episodes(table, test_ids, num_episodes: int, goal_offset: int | None, tolerance: float,
                        seed: int, min_goal_distance: float = 0.0) -> Iterator[GoalEpisode]:
    """Start = a frame of a held-out episode, goal = `goal_offset` frames later (None: its last frame). Pairs
    closer than max(tolerance, min_goal_distance) rad are skipped, so a success is never free or nearly free."""
    from lerobot_psg.evaluation.planar_arm_env import wrapped_angle_error

    q = table.column("observation.state")
    h, w = table.features[table.camera_key]["shape"][:2]
    rng = np.random.default_rng(seed)
    candidates = []
    for e in test_ids:
        pos = np.flatnonzero(table.episode == e)
        for t in pos:
            g = pos[-1] if goal_offset is None else t + goal_offset
            if g <= pos[-1] and g > t and wrapped_angle_error(q[t], q[g]) >= max(tolerance, min_goal_distance):
                candidates.append((t, g))
    if not candidates:
        raise ValueError("no held-out start/goal pair is farther apart than the tolerance / min_goal_distance; "
                         "raise --goal_offset, lower --min_goal_distance, or record longer episodes")
    picks = rng.choice(len(candidates), size=min(num_episodes, len(candidates)), replace=False)
    env = PlanarArmGoalEnv((h, w), tolerance)
    for k in picks:
        t, g = candidates[k]
        yield GoalEpisode(f"ep{int(table.episode[t])}_t{int(t)}_g{int(g)}",
                          lambda t=t, g=g: env.reset(q[t], q[g]), env.step)


def _guarded_step(env, action):
    """env.step, with a simulator blow-up turned into a failed episode instead of a crashed evaluation."""
    from dm_control.rl.control import PhysicsError

    try:
        return env.step(action)
    except PhysicsError as e:
        raise EpisodeAborted(f"physics diverged: {e}") from e


def _camera_name(camera_key: str) -> str:
    return camera_key.removeprefix("observation.images.")


def aloha_episodes(task: str, camera_key: str, image_hw, num_episodes: int, seed_start: int) -> Iterator[GoalEpisode]:
    import gymnasium as gym

    from lerobot_psg.sim import register_gym_envs, scripted

    register_gym_envs()
    cam = _camera_name(camera_key)
    gym_id = {"transfer_cube": "lerobot_psg/AlohaTransferCube-v0", "insertion": "lerobot_psg/AlohaInsertion-v0"}[task]
    env = gym.make(gym_id, cameras=(cam,), image_size=tuple(image_hw), disable_env_checker=True)
    for seed in range(seed_start, seed_start + num_episodes):
        demo = scripted.record_episode(task, seed, (cam,), tuple(image_hw))
        goal = demo["frames"][f"observation.images.{cam}"][-1]

        def reset(seed=seed, goal=goal):
            obs, _ = env.reset(seed=seed)
            return obs["pixels"][cam], goal

        def step(action):
            obs, reward, terminated, truncated, info = _guarded_step(env, action)
            return obs["pixels"][cam], bool(info.get("is_success", reward == 4))

        yield GoalEpisode(f"seed{seed}", reset, step)


def ogbench_episodes(camera_key: str, image_hw, num_episodes: int, seed_start: int) -> Iterator[GoalEpisode]:
    import gymnasium as gym

    from lerobot_psg.sim import register_gym_envs

    register_gym_envs()
    cam = _camera_name(camera_key)
    envs = {}
    for k in range(num_episodes):
        task_id, seed = 1 + k % 5, seed_start + k
        if task_id not in envs:
            envs[task_id] = gym.make("lerobot_psg/VisualCubeSingle-v0", task_id=task_id, image_size=int(image_hw[0]),
                                     goal_image=True, disable_env_checker=True)
        env = envs[task_id]

        def reset(env=env, seed=seed):
            obs, _ = env.reset(seed=seed)
            return obs["pixels"][cam], obs["pixels"]["goal"]

        def step(action, env=env):
            obs, reward, terminated, truncated, info = _guarded_step(env, action)
            return obs["pixels"][cam], bool(info.get("is_success", info.get("success", False)))

        yield GoalEpisode(f"task{task_id}_seed{seed}", reset, step)
