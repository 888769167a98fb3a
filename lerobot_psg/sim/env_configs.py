"""LeRobot ``EnvConfig`` subclasses of the plugin, registered when ``lerobot_psg`` is imported.

- ``--env.type=aloha_fast``: the fast gym-aloha env (:class:`lerobot_psg.sim.aloha.FastAlohaEnv`), e.g.
  ``--env.task=AlohaTransferCube-v0 --env.image_size=96 --env.cheap_shading=true``.
- ``--env.type=ogbench_cube``: OGBench visual-cube-single, goal-conditioned, one LeRobot task per OGBench task id.

Light on purpose: no gym_aloha / mujoco / ogbench import here (every LeRobot CLI imports the plugin at start-up).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gymnasium as gym
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig

from lerobot_psg.sim.features import ENV_SPECS, ENV_STATE_KEY
from lerobot_psg.sim.registration import ALOHA_GYM_TASKS, GYM_NAMESPACE, OGBENCH_GYM_TASK, register_gym_envs

_ALOHA_PROPRIO = {"joint_vel": 14, "ee_pos": 6, "ee_rot6d": 12, "gripper": 2, "gripper_vel": 2}


def _cameras(cameras: str | list[str]) -> list[str]:
    if isinstance(cameras, str):
        return [c for c in cameras.split(",") if c]
    return list(cameras)


@EnvConfig.register_subclass("aloha_fast")
@dataclass
class AlohaFastEnvConfig(EnvConfig):
    task: str | None = "AlohaTransferCube-v0"
    fps: int = 50
    episode_length: int = 400
    obs_type: str = "pixels_agent_pos"
    render_mode: str = "rgb_array"
    # Square images of this size unless observation_height/width are given.
    image_size: int = 96
    observation_height: int | None = None
    observation_width: int | None = None
    cameras: str = "top"  # comma-separated
    cheap_shading: bool = True
    # Render the cameras at render_height x render_width and area-average them down to the image size (e.g. 480 x 640
    # with cheap_shading=false: the stock env's frames as a psg_jepa policy sees them). Unset: render at the image size.
    render_height: int | None = None
    render_width: int | None = None
    # Also return joint_vel, ee_pos, ee_rot6d, gripper, gripper_vel (LeRobot maps them to observation.<key>).
    include_proprio: bool = False
    # Also return the object pose(s) as observation.environment_state (for policies trained on true state).
    include_env_state: bool = False
    visualization_height: int = 240
    visualization_width: int = 320
    features: dict[str, PolicyFeature] = field(
        default_factory=lambda: {"action": PolicyFeature(type=FeatureType.ACTION, shape=(14,))}
    )
    features_map: dict[str, str] = field(default_factory=lambda: {"action": "action", "agent_pos": "observation.state"})

    def __post_init__(self):
        if self.task not in ALOHA_GYM_TASKS:
            raise ValueError(f"aloha_fast task must be one of {list(ALOHA_GYM_TASKS)}, got {self.task!r}")
        _ = self.render_hw  # both render sides or neither, told at parse time
        h, w = self.image_hw
        for cam in _cameras(self.cameras):
            if self.obs_type == "pixels":
                self.features[cam] = PolicyFeature(type=FeatureType.VISUAL, shape=(h, w, 3))
                self.features_map[cam] = f"observation.images.{cam}"
            else:
                self.features[f"pixels/{cam}"] = PolicyFeature(type=FeatureType.VISUAL, shape=(h, w, 3))
                self.features_map[f"pixels/{cam}"] = f"observation.images.{cam}"
        if self.obs_type == "pixels_agent_pos":
            self.features["agent_pos"] = PolicyFeature(type=FeatureType.STATE, shape=(14,))
        if self.include_proprio:
            for k, n in _ALOHA_PROPRIO.items():
                self.features[k] = PolicyFeature(type=FeatureType.STATE, shape=(n,))
                self.features_map[k] = f"observation.{k}"
        if self.include_env_state:
            n = len(ENV_SPECS[f"aloha_{ALOHA_GYM_TASKS[self.task]}"].env_state_names)
            self.features["environment_state"] = PolicyFeature(type=FeatureType.ENV, shape=(n,))
            self.features_map["environment_state"] = ENV_STATE_KEY

    @property
    def image_hw(self) -> tuple[int, int]:
        return (self.observation_height or self.image_size, self.observation_width or self.image_size)

    @property
    def render_hw(self) -> tuple[int, int] | None:
        if self.render_height is None and self.render_width is None:
            return None
        if self.render_height is None or self.render_width is None:
            raise ValueError("give both --env.render_height and --env.render_width (e.g. 480 and 640), or neither")
        return (self.render_height, self.render_width)

    @property
    def package_name(self) -> str:
        return "lerobot_psg.sim"

    @property
    def gym_id(self) -> str:
        return f"{GYM_NAMESPACE}/{self.task}"

    @property
    def gym_kwargs(self) -> dict:
        return {
            "obs_type": self.obs_type,
            "render_mode": self.render_mode,
            "max_episode_steps": self.episode_length,
            "cameras": tuple(_cameras(self.cameras)),
            "image_size": self.image_hw,
            "cheap_shading": self.cheap_shading,
            "include_proprio": self.include_proprio,
            "include_env_state": self.include_env_state,
            "visualization_size": (self.visualization_height, self.visualization_width),
            "render_size": self.render_hw,
        }

    def create_envs(self, n_envs: int, use_async_envs: bool = False):
        register_gym_envs()
        return super().create_envs(n_envs, use_async_envs)


@EnvConfig.register_subclass("ogbench_cube")
@dataclass
class OGBenchCubeEnvConfig(EnvConfig):
    """OGBench visual-cube-single with the arm visible. Observations: ``pixels/front`` (current view),
    ``pixels/goal`` (rendering of the goal state; disable with ``goal_image=false``), ``agent_pos`` (6 joint angles
    + gripper opening, like ``observation.state`` of the ``ogbench_cube`` datasets). Success = OGBench's success."""

    task: str | None = OGBENCH_GYM_TASK
    fps: int = 20
    episode_length: int = 200
    task_ids: str = "1,2,3,4,5"  # comma-separated OGBench task ids; one LeRobot task each
    image_size: int = 64
    cheap_shading: bool = True
    goal_image: bool = True
    include_proprio: bool = False
    features: dict[str, PolicyFeature] = field(
        default_factory=lambda: {"action": PolicyFeature(type=FeatureType.ACTION, shape=(5,))}
    )
    features_map: dict[str, str] = field(default_factory=lambda: {"action": "action", "agent_pos": "observation.state"})

    def __post_init__(self):
        s = self.image_size
        self.features["pixels/front"] = PolicyFeature(type=FeatureType.VISUAL, shape=(s, s, 3))
        self.features_map["pixels/front"] = "observation.images.front"
        if self.goal_image:
            self.features["pixels/goal"] = PolicyFeature(type=FeatureType.VISUAL, shape=(s, s, 3))
            self.features_map["pixels/goal"] = "observation.images.goal"
        self.features["agent_pos"] = PolicyFeature(type=FeatureType.STATE, shape=(7,))

    @property
    def package_name(self) -> str:
        return "lerobot_psg.sim"

    @property
    def gym_id(self) -> str:
        return f"{GYM_NAMESPACE}/{self.task}"

    def _kwargs(self, task_id: int) -> dict:
        return {
            "task_id": task_id,
            "max_episode_steps": self.episode_length,
            "image_size": self.image_size,
            "cheap_shading": self.cheap_shading,
            "goal_image": self.goal_image,
            "include_proprio": self.include_proprio,
        }

    @property
    def gym_kwargs(self) -> dict:
        return self._kwargs(int(_cameras(self.task_ids)[0]))

    def create_envs(self, n_envs: int, use_async_envs: bool = False):
        register_gym_envs()
        env_cls = gym.vector.AsyncVectorEnv if (use_async_envs and n_envs > 1) else gym.vector.SyncVectorEnv
        out = {}
        for tid in [int(t) for t in _cameras(self.task_ids)]:
            kw = self._kwargs(tid)

            def _make_one(kw=kw):
                return gym.make(self.gym_id, disable_env_checker=True, **kw)

            extra = {"context": "forkserver"} if env_cls is gym.vector.AsyncVectorEnv else {}
            try:
                from gymnasium.vector import AutoresetMode

                extra["autoreset_mode"] = AutoresetMode.SAME_STEP
            except ImportError:
                pass
            out[tid - 1] = env_cls([_make_one for _ in range(n_envs)], **extra)
        return {self.type: out}
