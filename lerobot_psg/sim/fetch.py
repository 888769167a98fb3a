"""A single-arm source: gymnasium-robotics ``FetchPickAndPlace-v4`` (mujoco 3.x) with a scripted expert.

The env's observation has no joint angles; they are read from the simulator (``data.qpos`` of the 7 arm joints and
the two finger slides). Camera ``front`` is the env's own default view; the model's named cameras are also available.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lerobot_psg.sim.renderer_cache import apply_cheap_shading, free_before_exit

ARM_JOINTS = [
    "robot0:shoulder_pan_joint",
    "robot0:shoulder_lift_joint",
    "robot0:upperarm_roll_joint",
    "robot0:elbow_flex_joint",
    "robot0:forearm_roll_joint",
    "robot0:wrist_flex_joint",
    "robot0:wrist_roll_joint",
]
FINGER_JOINTS = ["robot0:r_gripper_finger_joint", "robot0:l_gripper_finger_joint"]
GYM_ID = "FetchPickAndPlace-v4"


class FetchRecorderEnv:
    def __init__(self, image_hw=(64, 64), cheap_shading=True, max_episode_steps=50):
        import gymnasium as gym
        import gymnasium_robotics
        import mujoco

        gym.register_envs(gymnasium_robotics)
        h, w = image_hw
        self.env = gym.make(GYM_ID, max_episode_steps=max_episode_steps)
        self.u = self.env.unwrapped
        self.model, self.data = self.u.model, self.u.data
        if cheap_shading:  # before the first render
            apply_cheap_shading(self.model)
        self.hw = (h, w)
        self._renderer = None
        self._mujoco = mujoco
        m = self.model
        self.qadr = [m.joint(j).qposadr[0] for j in ARM_JOINTS + FINGER_JOINTS]
        self.vadr = [m.joint(j).dofadr[0] for j in ARM_JOINTS + FINGER_JOINTS]

    def render(self, camera: str) -> np.ndarray:
        """Render with our own ``mujoco.Renderer`` (the env's renderer double-frees its EGL context at exit).
        ``front`` reproduces the env's default free camera; the goal site is placed as ``env.render()`` does."""
        mj = self._mujoco
        if self._renderer is None:
            self._renderer = mj.Renderer(self.model, height=self.hw[0], width=self.hw[1])
            free_before_exit(cache=_CACHE)  # after the renderer made its context (and mujoco.egl its exit hook)
            from gymnasium_robotics.envs.fetch.fetch_env import DEFAULT_CAMERA_CONFIG

            cam = mj.MjvCamera()
            mj.mjv_defaultFreeCamera(self.model, cam)
            cam.distance = DEFAULT_CAMERA_CONFIG["distance"]
            cam.azimuth = DEFAULT_CAMERA_CONFIG["azimuth"]
            cam.elevation = DEFAULT_CAMERA_CONFIG["elevation"]
            cam.lookat[:] = DEFAULT_CAMERA_CONFIG["lookat"]
            self._front = cam
        self.u._render_callback()
        self._renderer.update_scene(self.data, camera=self._front if camera == "front" else camera)
        return self._renderer.render()

    def proprio(self, obs) -> dict[str, np.ndarray]:
        q = self.data.qpos[self.qadr].astype(np.float32)
        v = self.data.qvel[self.vadr].astype(np.float32)
        o = obs["observation"]
        return {
            "observation.state": q,
            "observation.joint_vel": v[:7],
            "observation.ee_pos": o[0:3].astype(np.float32),
            "observation.gripper": np.array([q[7] + q[8]], dtype=np.float32),
            "observation.gripper_vel": np.array([v[7] + v[8]], dtype=np.float32),
            "observation.object_pos": o[3:6].astype(np.float32),
            "observation.goal_pos": obs["desired_goal"].astype(np.float32),
        }


class FetchPickPlaceExpert:
    """Above the object -> down -> close -> carry to the goal -> hold."""

    def __init__(self, gain: float = 15.0):
        self.gain = gain
        self.phase = 0
        self.t_close = 0

    def __call__(self, obs) -> np.ndarray:
        o = obs["observation"]
        grip, obj, goal = o[0:3], o[3:6], obs["desired_goal"]
        a = np.zeros(4)
        if self.phase == 0:
            target, g = obj + np.array([0, 0, 0.05]), 1.0
            if np.linalg.norm(grip[:2] - obj[:2]) < 0.01 and abs(grip[2] - target[2]) < 0.02:
                self.phase = 1
        elif self.phase == 1:
            target, g = obj + np.array([0, 0, -0.005]), 1.0
            if np.linalg.norm(grip - obj) < 0.012:
                self.phase = 2
        elif self.phase == 2:
            target, g = obj, -1.0
            self.t_close += 1
            if self.t_close >= 4:
                self.phase = 3
        else:
            target, g = goal, -1.0
        a[:3] = np.clip(self.gain * (target - grip), -1, 1)
        a[3] = g
        return a


_CACHE: dict = {}


def record_episode(seed: int, cameras=("front",), image_hw=(64, 64), cheap_shading=True, episode_length=50,
                   render: bool = True) -> dict[str, Any]:
    key = (tuple(image_hw), cheap_shading, episode_length)
    if key not in _CACHE:
        _CACHE[key] = FetchRecorderEnv(image_hw, cheap_shading, episode_length)
    rec = _CACHE[key]
    obs, info = rec.env.reset(seed=seed)
    expert = FetchPickPlaceExpert()
    cols: dict[str, list] = {}
    success = False
    for _ in range(episode_length):
        a = expert(obs).astype(np.float32)
        frame = {**rec.proprio(obs), "action": a}
        if render:
            frame.update({f"observation.images.{c}": rec.render(c) for c in cameras})
        for k, v in frame.items():
            cols.setdefault(k, []).append(v)
        obs, _, term, trunc, info = rec.env.step(a)
        success = bool(info.get("is_success", False))
        if term or trunc:
            break
    return {"frames": {k: np.stack(v) for k, v in cols.items()}, "success": success}
