"""LIBERO-Goal demos for the recorder (``lerobot-psg-record --env=libero_goal``): the scripted experts of
:mod:`lerobot_psg.sim.libero_experts` driving LeRobot's own ``LiberoEnv``, each frame stored as lerobot-eval hands
it to a policy.

lerobot-eval gives a policy ``LiberoProcessorStep(preprocess_observation(obs))``: both cameras turned by 180 deg
(height and width flipped) and an 8-D ``observation.state`` (the end effector's position and axis-angle, the two
finger joints). The recorder stores exactly that, so a policy trained on the demos sees at eval what it trained on.

Demo seed ``s`` over the tasks ``t_0..t_{n-1}`` is task ``t_{s mod n}`` from its init state ``s div n`` (round-robin;
with one task, seed = init state), and ``LiberoEnv.reset(seed=s)`` seeds LIBERO's numpy RNG, which places the
fixtures: a seed gives the same episode again. lerobot-eval's episode k of a task starts from init state k (its
seeds start at 1000), so demos from seed 0 share init states with an eval; docs/libero_offline.md says how to keep
them apart.
"""

from __future__ import annotations

from functools import cache
from typing import Any

import numpy as np

INIT_STATES_PER_TASK = 50  # hf-libero ships 50 per LIBERO-Goal task (tests/test_libero.py checks)
# LeRobot's camera_name_mapping: the dataset's camera name -> robosuite's camera observation
RAW_CAMERAS = {"image": "agentview_image", "image2": "robot0_eye_in_hand_image"}


@cache  # read once a process: every episode looks its task up
def task_names() -> tuple[str, ...]:
    """The 10 LIBERO-Goal task names in the benchmark's order (the index is LeRobot's task id)."""
    from lerobot_psg.sim.libero_experts import goal_suite

    return tuple(t.name for t in goal_suite().tasks)


def resolve_tasks(task: str | None) -> tuple[str, ...]:
    """``--task``: a task name (or its instruction), its id, a comma-separated list of them, or ``all``."""
    from lerobot_psg.sim.libero_offline import setup_libero_offline

    setup_libero_offline()  # without the libero extra: the error naming the fix (every time; the names are cached)
    names = task_names()
    listed = "; ".join(f"{i}: {n}" for i, n in enumerate(names))
    if task is None or not str(task).strip():
        raise ValueError(f"libero_goal needs --task: a task name or id, a comma-separated list, or all (the 10 "
                         f"LIBERO-Goal tasks, round-robin). The tasks: {listed}")
    if str(task).strip() == "all":
        return tuple(names)
    picked: list[str] = []
    for item in str(task).split(","):
        item = item.strip().replace(" ", "_")
        name = names[int(item)] if item.isdigit() and int(item) < len(names) else item
        if name not in names:
            raise ValueError(f"unknown LIBERO-Goal task {item!r}; give a name or id of: {listed}; or all")
        if name not in picked:
            picked.append(name)
    return tuple(picked)


def seed_task(tasks: tuple[str, ...], seed: int) -> tuple[str, int]:
    """The task and init state of demo seed ``seed`` (round-robin over ``tasks``)."""
    return tasks[seed % len(tasks)], seed // len(tasks)


def last_seed(tasks: tuple[str, ...]) -> int:
    """The last demo seed that still has an init state of its task."""
    return INIT_STATES_PER_TASK * len(tasks) - 1


# The env of the task recorded last in this process: a LiberoEnv holds about 0.65 GB (its MuJoCo model and EGL
# renderer), so the ten of an all-task recording are not kept together; a new task's env costs a fresh build.
_ENV: dict[tuple, Any] = {}


def _close_envs() -> None:
    for vec, _ in _ENV.values():
        vec.close()
    _ENV.clear()


def _env_for(task_id: int, cameras: tuple[str, ...], image_hw: tuple[int, int], episode_length: int):
    from lerobot_psg.sim.libero_experts import make_lerobot_goal_env

    key = (task_id, cameras, tuple(image_hw), episode_length)
    if key not in _ENV:
        _close_envs()
        _ENV[key] = make_lerobot_goal_env(task_id, image_hw, episode_length,
                                          ",".join(RAW_CAMERAS[c] for c in cameras))
    return _ENV[key]


def _policy_frame(obs: dict, language: str, env_preprocessor, cameras: tuple[str, ...]) -> dict[str, np.ndarray]:
    """One frame as lerobot-eval's rollout gives it to a policy (preprocess_observation, the task, then the env's
    processor), stored as uint8 HxWx3 images and a float32 state. The images go back to uint8 exactly: the
    processor only flips the env's uint8 frames, divided by 255."""
    import torch
    from lerobot.envs.utils import preprocess_observation

    batch = preprocess_observation(obs)
    batch["task"] = [language]
    batch = env_preprocessor(batch)
    frame = {"observation.state": batch["observation.state"][0].numpy().astype(np.float32)}
    for cam in cameras:
        img = batch[f"observation.images.{cam}"][0]
        frame[f"observation.images.{cam}"] = (img * 255).round().to(torch.uint8).permute(1, 2, 0).numpy()
    return frame


def record_episode(tasks: tuple[str, ...], seed: int, cameras: tuple[str, ...] = ("image", "image2"),
                   image_hw: tuple[int, int] = (128, 128), episode_length: int = 300) -> dict[str, Any]:
    """Demo seed ``seed`` in memory: ``{"frames": {key: (T, ...)}, "success", "task"}``; it ends at the step at
    which LIBERO's success check holds (where LeRobot's env ends an episode), or after ``episode_length`` steps."""
    from lerobot_psg.sim.libero_experts import EXPERTS
    from lerobot_psg.sim.renderer_cache import free_before_exit

    task, init_state = seed_task(tasks, seed)
    vec, cfg = _env_for(task_names().index(task), cameras, image_hw, episode_length)
    env_preprocessor, _ = cfg.get_env_processors()
    env = vec.envs[0]
    env.init_state_id = init_state  # LiberoEnv's next reset starts from it (each reset moves on to the next)
    obs, _ = vec.reset(seed=seed)
    # Closed at exit before robosuite's exit hook (registered at its first render context) ends the EGL display:
    # a context freed after that raises EGLError at interpreter exit.
    free_before_exit(close=_close_envs)
    language = env.task_description
    expert = EXPERTS[task]()
    expert.reset(env)
    cols: dict[str, list] = {}
    success = False
    for _ in range(episode_length):
        frame = _policy_frame(obs, language, env_preprocessor, cameras)
        frame["action"] = expert.act(env)
        for k, v in frame.items():
            cols.setdefault(k, []).append(v)
        obs, _, terminated, _, info = vec.step(frame["action"][None])
        success = bool(info["is_success"][0])
        if terminated[0]:
            break
    return {"frames": {k: np.stack(v) for k, v in cols.items()}, "success": success, "task": language}


def recording_meta(tasks: tuple[str, ...], seeds_written: list[int], seeds_failed: list[int]) -> dict:
    """What meta/psg_recording.json adds for LIBERO-Goal: per task its id, instruction, the init states of its
    written and failed episodes, and the expert's successes over its attempts."""
    from lerobot_psg.sim.libero_experts import goal_suite

    suite = goal_suite()
    names = [t.name for t in suite.tasks]
    attempts = sorted(set(seeds_written) | set(seeds_failed))
    per_task = {}
    for name in tasks:
        mine = [s for s in attempts if seed_task(tasks, s)[0] == name]
        failed = [s for s in mine if s in seeds_failed]
        per_task[name] = {
            "task_id": names.index(name),
            "language": suite.get_task(names.index(name)).language,
            "init_states": [seed_task(tasks, s)[1] for s in seeds_written if s in mine],
            "failed_init_states": [seed_task(tasks, s)[1] for s in failed],
            "expert_success": f"{len(mine) - len(failed)}/{len(mine)}",
        }
    return {
        "suite": "libero_goal",
        "task_ids": [names.index(n) for n in tasks],
        "seed_to_task": "task = tasks[seed % len(tasks)], init state = seed // len(tasks); reset(seed=seed)",
        "tasks": per_task,
    }
