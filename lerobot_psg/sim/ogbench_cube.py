"""OGBench ``visual-cube-single`` (UR5e + Robotiq, 20 Hz, 5-D relative EE action) with the arm visible.

- :func:`record_episode` ``mode="play"``: OGBench's plan oracle in data-collection mode, a new random pick-and-place
  target whenever the oracle finishes (play data, as in OGBench's ``-play`` datasets).
- :func:`record_episode` ``mode="task"``: single-task goal reaching on the five evaluation tasks (task id
  ``1 + seed % 5``), the plan oracle given the task's goal, stopped shortly after success.
- :class:`OGBenchCubeGoalEnv`: the gym env behind ``--env.type=ogbench_cube`` (goal-conditioned evaluation).
- Every recorded frame also stores the full simulator state (``sim.qpos``, ``sim.qvel``: MuJoCo's qpos and qvel of
  the arm, gripper and cube), so that :func:`set_sim_state` can put the env back at any recorded frame (the
  planning evaluation's replay protocol, lerobot_psg/evaluation/goal_envs.py). No policy reads them (LeRobot maps only
  ``observation.*`` keys to policy inputs).

Cheap shading (no shadows, no MSAA) is applied after the first (warm-up) reset, before anything is recorded.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from lerobot_psg.sim.renderer_cache import apply_cheap_shading, free_before_exit

CAMERA = "front"  # our name for OGBench's pixel camera ("front_pixels")
N_TASKS = 5


def make_cube_env(mode: str, image_size: int, cheap_shading: bool = True, terminate_at_goal: bool = False):
    from ogbench.manipspace.envs.cube_env import CubeEnv

    env = CubeEnv(
        env_type="single",
        ob_type="pixels",
        width=image_size,
        height=image_size,
        visualize_info=False,
        pixel_transparent_arm=False,
        mode=mode,
        terminate_at_goal=terminate_at_goal,
    )
    # Warm-up reset compiles the model; then switch shading and rebuild the renderer.
    env.reset(seed=0, options={"task_id": 1} if mode == "task" else None)
    if cheap_shading:
        apply_cheap_shading(env._model)
        if env._renderer is not None:
            env._renderer.close()
            env._renderer = None
    return env


def proprio(info: dict) -> dict[str, np.ndarray]:
    yaw = float(info["proprio/effector_yaw"][0])
    return {
        "observation.state": np.concatenate(
            [info["proprio/joint_pos"], info["proprio/gripper_opening"]]
        ).astype(np.float32),
        "observation.joint_vel": info["proprio/joint_vel"].astype(np.float32),
        "observation.ee_pos": info["proprio/effector_pos"].astype(np.float32),
        "observation.ee_yaw": np.array([yaw], dtype=np.float32),
        "observation.ee_yaw_cs": np.array([np.cos(yaw), np.sin(yaw)], dtype=np.float32),
        "observation.gripper": info["proprio/gripper_opening"].astype(np.float32),
        "observation.gripper_vel": info["proprio/gripper_vel"].astype(np.float32),
        "observation.gripper_contact": info["proprio/gripper_contact"].astype(np.float32),
        "observation.object_pos": info["privileged/block_0_pos"].astype(np.float32),
    }


def sim_state(info: dict) -> dict[str, np.ndarray]:
    """The frame's full simulator state, for set_sim_state (not a policy input)."""
    return {"sim.qpos": info["qpos"].astype(np.float32), "sim.qvel": info["qvel"].astype(np.float32)}


def _task_target_info(env, info: dict) -> dict:
    """Task mode lacks the privileged target keys the oracle reads; add them from the task's goal."""
    return with_target(info, env.cur_task_info["goal_xyzs"][0], 0.0)


def with_target(info: dict, target_pos, target_yaw: float) -> dict:
    """`info` with the privileged target keys OGBench's oracles read (target cube 0 at `target_pos`, `target_yaw`)."""
    info = dict(info)
    info["privileged/target_task"] = "cube"
    info["privileged/target_block"] = 0
    info["privileged/target_block_pos"] = np.asarray(target_pos, dtype=np.float64)
    info["privileged/target_block_yaw"] = np.array([float(target_yaw)])
    return info


SUCCESS_RADIUS = 0.04  # OGBench's cube criterion (CubeEnv._compute_successes): within 4 cm of the target


def cube_slices(env) -> tuple[slice, slice]:
    """(position, quaternion wxyz) of cube 0 in MuJoCo's qpos vector."""
    adr = int(env.unwrapped._model.joint("object_joint_0").qposadr[0])
    return slice(adr, adr + 3), slice(adr + 3, adr + 7)


def cube_yaw(quat_wxyz) -> float:
    from ogbench.manipspace import lie

    q = np.asarray(quat_wxyz, dtype=np.float64)
    return float(lie.SO3(wxyz=q / np.linalg.norm(q)).compute_yaw_radians())


def set_sim_state(env, qpos, qvel, target_pos=None, target_quat=None) -> None:
    """Put the cube env at a recorded state: MuJoCo's qpos / qvel as recorded (``sim.qpos``, ``sim.qvel``), every other
    simulator quantity reset (so the result does not depend on what ran before), and, when given, the cube's target
    (the mocap body OGBench's success criterion measures against) at `target_pos` / `target_quat`."""
    import mujoco

    u = env.unwrapped
    model, data = u._model, u._data
    qpos, qvel = np.asarray(qpos, dtype=np.float64), np.asarray(qvel, dtype=np.float64)
    if qpos.shape != (model.nq,) or qvel.shape != (model.nv,):
        raise ValueError(f"the recorded simulator state has qpos {qpos.shape} / qvel {qvel.shape}, this cube env "
                         f"needs ({model.nq},) / ({model.nv},): record the dataset with the same OGBench env")
    mocap_pos, mocap_quat = data.mocap_pos.copy(), data.mocap_quat.copy()
    mujoco.mj_resetData(model, data)
    data.mocap_pos[:], data.mocap_quat[:] = mocap_pos, mocap_quat
    _, quat = cube_slices(env)
    qpos = qpos.copy()
    qpos[quat] /= np.linalg.norm(qpos[quat])  # stored as float32
    data.qpos[:], data.qvel[:] = qpos, qvel
    mocap = u._cube_target_mocap_ids[0]
    if target_pos is not None:
        data.mocap_pos[mocap] = np.asarray(target_pos, dtype=np.float64)
    if target_quat is not None:
        q = np.asarray(target_quat, dtype=np.float64)
        data.mocap_quat[mocap] = q / np.linalg.norm(q)
    mujoco.mj_forward(model, data)
    mujoco.mj_rnePostConstraint(model, data)  # contact forces (the gripper_contact the oracle reads), as env.step
    u.pre_step()  # the previous-state fields compute_ob_info reads
    u.post_step()  # the success flag, against the target just set
    u._reset_next_step = False


_CACHE: dict = {}


def record_episode(
    mode: str,
    seed: int,
    cameras=(CAMERA,),
    image_hw=(64, 64),
    cheap_shading: bool = True,
    episode_length: int = 200,
    tail: int = 5,
) -> dict[str, Any]:
    from ogbench.manipspace.oracles.plan.cube_plan import CubePlanOracle

    if tuple(cameras) != (CAMERA,):
        raise ValueError(f"ogbench_cube has one camera: {CAMERA!r}")
    h, w = image_hw
    if h != w:
        raise ValueError("OGBench renders square images; use a single --image_size")
    key = (mode, h, cheap_shading)
    if key not in _CACHE:
        _CACHE[key] = make_cube_env("data_collection" if mode == "play" else "task", h, cheap_shading)
        free_before_exit(cache=_CACHE)
    env = _CACHE[key]
    np.random.seed(seed)  # the oracle's noise uses the global numpy RNG
    if mode == "play":
        ob, info = env.reset(seed=seed)
    else:
        task_id = 1 + seed % N_TASKS
        ob, info = env.reset(seed=seed, options={"task_id": task_id})
        info = _task_target_info(env, info)
    ob = env.render()  # the reset frame, rendered with the current shading
    agent = CubePlanOracle(env=env, segment_dt=0.4, noise=0.1, noise_smoothing=0.5)
    agent.reset(ob, info)
    cols: dict[str, list] = {}
    n_sub, n_sub_ok, first_success, t_stop = 0, 0, -1, episode_length
    for t in range(episode_length):
        if mode == "play" and agent.done:
            n_sub += 1
            n_sub_ok += int(bool(env._success))
            ob, info = env.set_new_target()
            agent.reset(ob, info)
        action = np.clip(agent.select_action(ob, info), -1, 1)
        for k, v in {f"observation.images.{CAMERA}": ob, **proprio(info), **sim_state(info),
                     "action": action.astype(np.float32)}.items():
            cols.setdefault(k, []).append(v)
        ob, _, _, _, info = env.step(action)
        if mode == "task":
            info = _task_target_info(env, info)
            if info["success"] and first_success < 0:
                first_success = t
                t_stop = min(episode_length, t + 1 + tail)
            if t + 1 >= t_stop:
                break
    if mode == "play":
        success = n_sub_ok >= 1 or bool(env._success)
        task = "pick up the cube and place it at the target"
    else:
        success = first_success >= 0
        task = f"move the cube to the goal ({env.cur_task_info['task_name']})"
    frames = {k: np.stack(v) for k, v in cols.items()}
    return {"frames": frames, "success": success, "first_success": first_success, "task": task,
            "subtasks": n_sub, "subtasks_ok": n_sub_ok}


class OGBenchCubeGoalEnv(gym.Env):
    """Goal-conditioned visual-cube-single task ``task_id`` (1..5) for lerobot-eval."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, task_id: int = 1, image_size: int = 64, cheap_shading: bool = True, goal_image: bool = True,
                 include_proprio: bool = False, render_mode: str = "rgb_array"):
        super().__init__()
        self.task_id = int(task_id)
        self.render_mode = render_mode
        self.goal_image = goal_image
        self.include_proprio = include_proprio
        self._env = make_cube_env("task", image_size, cheap_shading, terminate_at_goal=True)
        img = spaces.Box(0, 255, shape=(image_size, image_size, 3), dtype=np.uint8)
        pix = {CAMERA: img, **({"goal": img} if goal_image else {})}
        sp: dict[str, spaces.Space] = {"pixels": spaces.Dict(pix),
                                       "agent_pos": spaces.Box(-10, 10, shape=(7,), dtype=np.float32)}
        if include_proprio:
            for k in ("joint_vel", "ee_pos", "ee_yaw", "gripper", "gripper_vel"):
                n = {"joint_vel": 6, "ee_pos": 3}.get(k, 1)
                sp[k] = spaces.Box(-100, 100, shape=(n,), dtype=np.float32)
        self.observation_space = spaces.Dict(sp)
        self.action_space = spaces.Box(-1, 1, shape=(5,), dtype=np.float32)
        self.task_description = f"move the cube to the goal ({self._env.task_infos[self.task_id - 1]['task_name']})"
        self._goal = None

    def _obs(self, ob, info):
        p = proprio(info)
        out: dict[str, Any] = {"pixels": {CAMERA: ob}, "agent_pos": p["observation.state"]}
        if self.goal_image:
            out["pixels"]["goal"] = self._goal
        if self.include_proprio:
            for k in ("joint_vel", "ee_pos", "ee_yaw", "gripper", "gripper_vel"):
                out[k] = p[f"observation.{k}"]
        return out

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        ob, info = self._env.reset(seed=seed, options={"task_id": self.task_id, "render_goal": self.goal_image})
        self._goal = info.get("goal_rendered")
        ob = self._env.render()
        return self._obs(ob, info), {"is_success": False}

    def step(self, action):
        ob, reward, terminated, truncated, info = self._env.step(np.asarray(action, dtype=np.float64))
        success = bool(info["success"])
        return self._obs(ob, info), float(reward), bool(terminated or success), bool(truncated), {"is_success": success}

    def render(self):
        return self._env.render()

    def close(self):
        pass
