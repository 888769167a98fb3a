"""Goal-reaching episodes for the closed-loop planning check, one adapter per environment.

Each adapter yields episodes with `reset() -> (image, goal_image)` and `step(action) -> (image, success)` on raw
(unnormalized) actions and HxWx3 uint8 images of the camera the planner was trained on.
  planar_arm           the test datasets' arm; start and goal states from held-out recorded episodes
  aloha_transfer_cube  lerobot_psg/AlohaTransferCube-v0; goal = last frame of the scripted demo of the same seed,
                       success = reward 4; seeds from `seed_start` (>= 1000, disjoint from demo seeds 0..999)
  aloha_insertion      same protocol, lerobot_psg/AlohaInsertion-v0
  ogbench_cube         two protocols, success = OGBench's criterion (every cube within 0.04 m of its target):
    replay (default)   LeWM's and the paper's: the env is set to the recorded simulator state of frame t of a
                       held-out demonstration (sim.qpos / sim.qvel), the goal is the same demonstration's frame
                       t + k (its rendering, and its cube pose as the target); `ogbench_replay_episodes`
    full_task          lerobot_psg/VisualCubeSingle-v0 with its goal rendering: a whole OGBench task from a random
                       arm pose; instances cycle over task ids 1..5 with seeds from `seed_start`

An episode may also carry the simulator (`env`), its privileged state (`state() -> info dict` with OGBench's target
keys) and `meta` (JSON-able facts about the instance): what the oracles (evaluation/oracles.py) read.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass, field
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
    env: object = None  # the simulator (OGBench's CubeEnv), for the scripted expert
    state: callable = None  # () -> the simulator's privileged state, OGBench's info dict with the target keys
    meta: dict = field(default_factory=dict)  # facts about the instance (JSON-able), written into plan.json
    demo_actions: np.ndarray | None = None  # replay: the demonstration's raw actions from the start to the goal
    set_rendering: callable = None  # (bool) -> None: render observations or not (`without_images`)


@contextmanager
def without_images(episodes):
    """Run policies that never look at the image (the oracles, the random floor) without rendering it: rendering is
    most of an OGBench env step's time on a CPU. Episodes that cannot skip it (set_rendering None) still render; the
    others return None for every image meanwhile."""
    setters = [ep.set_rendering for ep in episodes if ep.set_rendering is not None]
    for s in setters:
        s(False)
    try:
        yield
    finally:
        for s in setters:
            s(True)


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

        cube_env = env.unwrapped._env
        _free_at_exit(cube_env)
        yield GoalEpisode(f"task{task_id}_seed{seed}", reset, step, env=cube_env,
                          state=lambda e=cube_env: _task_target_info(e, e.compute_ob_info()),
                          meta={"task_id": task_id, "seed": seed})


_RENDERING_ENVS: dict = {}  # the cube envs made here, whose renderers are closed before EGL goes away at exit


def _free_at_exit(cube_env) -> None:
    from lerobot_psg.sim.renderer_cache import free_before_exit

    _RENDERING_ENVS[id(cube_env)] = cube_env
    free_before_exit(cache=_RENDERING_ENVS)


def _task_target_info(cube_env, info):
    from lerobot_psg.sim.ogbench_cube import _task_target_info as add_target

    return add_target(cube_env, info)


REPLAY_GOAL_OFFSET = 25  # LeWM's goal_offset_steps for cube: the goal is the demonstration's frame t + 25
SIM_STATE_KEYS = ("sim.qpos", "sim.qvel")


def replay_instances(episode: np.ndarray, test_ids, goal_offset: int, num: int, seed: int,
                     cube_pos: np.ndarray | None = None, min_cube_move: float = 0.0) -> list[tuple[int, int]]:
    """Seeded (start, goal) table positions: the start is a frame t of a held-out episode (`test_ids`), the goal is
    frame t + goal_offset of the same episode. Drawn uniformly without replacement over every such pair (all of them
    when there are fewer than `num`), in the drawn order. With `cube_pos` (N, 3), pairs whose cube moves less than
    `min_cube_move` m between start and goal are left out first."""
    if goal_offset < 1:
        raise ValueError(f"--goal_offset={goal_offset}: the goal must lie at least 1 env step after the start")
    t = np.arange(max(0, len(episode) - goal_offset))
    ok = np.isin(episode[t], np.asarray(test_ids)) & (episode[t] == episode[t + goal_offset])
    if cube_pos is not None and min_cube_move > 0:
        ok &= np.linalg.norm(cube_pos[t + goal_offset] - cube_pos[t], axis=1) >= min_cube_move
    starts = t[ok]
    if len(starts) == 0:
        raise ValueError(f"no held-out episode has a frame with a goal {goal_offset} env steps later"
                         + (f" that moves the cube at least {min_cube_move} m" if min_cube_move > 0 else "")
                         + ": lower --goal_offset (or --min_cube_move), or record longer / more episodes")
    rng = np.random.default_rng(seed)
    picks = rng.choice(len(starts), size=min(num, len(starts)), replace=False)
    return [(int(starts[k]), int(starts[k]) + goal_offset) for k in picks]


def check_sim_state(table) -> None:
    missing = [k for k in SIM_STATE_KEYS if k not in table.features]
    if missing:
        raise ValueError(f"dataset {table.root} has no recorded simulator state ({', '.join(missing)}), which the "
                         "replay protocol needs to put the env at a demonstration's frame. Record it again with this "
                         "version of lerobot-psg-record (--env=ogbench_cube or ogbench_cube_task store sim.qpos / "
                         "sim.qvel), or evaluate whole tasks with --protocol=full_task.")


def ogbench_replay_episodes(table, test_ids, num_episodes: int, goal_offset: int, seed: int,
                            min_cube_move: float = 0.0, cheap_shading: bool = True) -> Iterator[GoalEpisode]:
    """LeWM's replay protocol on OGBench cube: start = the recorded simulator state of frame t of a held-out
    demonstration, goal = its frame t + goal_offset. reset() sets the env to the goal state and renders it (the goal
    image), then to the start state with the goal's cube pose as the cube's target, and renders that; success is
    OGBench's criterion against that target."""
    from lerobot_psg.sim.ogbench_cube import (SUCCESS_RADIUS, cube_slices, cube_yaw, make_cube_env, set_sim_state,
                                              with_target)

    check_sim_state(table)
    h, w = table.features[table.camera_key]["shape"][:2]
    if h != w:
        raise ValueError(f"OGBench renders square images; camera {table.camera_key} is {h}x{w}")
    qpos, qvel = table.column("sim.qpos"), table.column("sim.qvel")
    actions = table.column("action")
    frame_in_episode = table.column("frame_index")[:, 0].astype(np.int64)
    env = make_cube_env("task", int(h), cheap_shading, terminate_at_goal=False)
    _free_at_exit(env)
    pos_sl, quat_sl = cube_slices(env)
    cube = qpos[:, pos_sl]
    pairs = replay_instances(table.episode, test_ids, goal_offset, num_episodes, seed, cube, min_cube_move)
    flags = {"render": True}
    for t, g in pairs:
        move = float(np.linalg.norm(cube[g] - cube[t]))
        meta = {"episode": int(table.episode[t]), "start_frame": int(frame_in_episode[t]),
                "goal_frame": int(frame_in_episode[g]), "start_row": t, "goal_row": g, "cube_move_m": round(move, 4),
                "solved_at_start": move <= SUCCESS_RADIUS}
        target_yaw = cube_yaw(qpos[g, quat_sl])

        def reset(t=t, g=g):
            set_sim_state(env, qpos[g], qvel[g])
            goal_image = env.render() if flags["render"] else None
            set_sim_state(env, qpos[t], qvel[t], target_pos=cube[g], target_quat=qpos[g, quat_sl])
            return (env.render() if flags["render"] else None), goal_image

        def step(action):
            u = env.unwrapped
            u._ob_type = "pixels" if flags["render"] else "states"  # what CubeEnv.step returns as its observation
            try:
                ob, reward, terminated, truncated, info = _guarded_step(env, np.asarray(action, dtype=np.float64))
            finally:
                u._ob_type = "pixels"
            return (ob if flags["render"] else None), bool(info["success"])

        yield GoalEpisode(f"ep{meta['episode']}_t{meta['start_frame']}_g{meta['goal_frame']}", reset, step, env=env,
                          state=lambda g=g, yaw=target_yaw: with_target(env.compute_ob_info(), cube[g], yaw),
                          meta=meta, demo_actions=actions[t:g].copy(),
                          set_rendering=lambda on: flags.__setitem__("render", bool(on)))
