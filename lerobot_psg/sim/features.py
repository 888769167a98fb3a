"""Dataset feature layout of every recordable env, and the probe targets the evaluation reads.

Light module (numpy-free): safe to import anywhere.
"""

from __future__ import annotations

from dataclasses import dataclass, field

_ALOHA_JOINTS = ["waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate", "gripper"]
ALOHA_STATE_NAMES = [f"{side}_arm_{j}" for side in ("left", "right") for j in _ALOHA_JOINTS]
# The same entries as the Hub's lerobot/aloha_sim_* datasets name them (their info.json: {"motors": [...]}).
ALOHA_HUB_NAMES = [f"{side}_{j}" for side in ("left", "right") for j in _ALOHA_JOINTS]
ALOHA_ARM_JOINT_IDX = [0, 1, 2, 3, 4, 5, 7, 8, 9, 10, 11, 12]
# Frames per episode of the Hub's lerobot/aloha_sim_* datasets (50 episodes of 400 at 50 fps; gym-aloha's episode
# length), the length a --hub_layout recording takes unless told otherwise.
ALOHA_HUB_EPISODE_LENGTH = 400
ALOHA_CAMERAS = ("top", "angle", "front_close", "left_wrist", "right_wrist", "left_pillar", "right_pillar")

ENV_STATE_KEY = "observation.environment_state"  # LeRobot's OBS_ENV_STATE

OGBENCH_JOINTS = [
    "shoulder_pan",
    "shoulder_lift",
    "elbow",
    "wrist_1",
    "wrist_2",
    "wrist_3",
]
OGBENCH_CAMERAS = ("front",)  # OGBench's own pixel camera ("front_pixels")
# MuJoCo's full state of visual-cube-single (UR5e 6 joints, Robotiq 2F-85 8 joints, the cube's free joint), recorded
# beside every frame as sim.qpos / sim.qvel so that an evaluation can set the env to that frame (no policy input:
# LeRobot maps only observation.* keys to policy features).
_ROBOTIQ_JOINTS = [f"{side}_{j}" for side in ("right", "left") for j in ("driver", "coupler", "spring_link",
                                                                        "follower")]
OGBENCH_QPOS_NAMES = ([f"{j}_pos" for j in OGBENCH_JOINTS] + [f"{j}_pos" for j in _ROBOTIQ_JOINTS]
                      + [f"cube_{a}" for a in "xyz"] + [f"cube_q{a}" for a in "wxyz"])
OGBENCH_QVEL_NAMES = ([f"{j}_vel" for j in OGBENCH_JOINTS] + [f"{j}_vel" for j in _ROBOTIQ_JOINTS]
                      + [f"cube_v{a}" for a in "xyz"] + [f"cube_w{a}" for a in "xyz"])
SIM_STATE_FEATURES = {"sim.qpos": OGBENCH_QPOS_NAMES, "sim.qvel": OGBENCH_QVEL_NAMES}
# The Robotiq two-finger gripper looks the same after half a turn about its axis, so an image fixes its yaw only
# modulo pi: the orientation an image can show is (cos 2 yaw, sin 2 yaw) (docs/results.md, the study's reading).
OGBENCH_GRIPPER_YAW_SYMMETRY = 2

FETCH_ARM_JOINTS = [
    "shoulder_pan",
    "shoulder_lift",
    "upperarm_roll",
    "elbow_flex",
    "forearm_roll",
    "wrist_flex",
    "wrist_roll",
]
FETCH_CAMERAS = ("front", "external_camera_0", "head_camera_rgb", "gripper_camera_rgb")

# LeRobot's LIBERO layout (lerobot.envs.libero and its LiberoProcessorStep): observation.state is the end effector's
# position and axis-angle orientation and the Panda gripper's two finger joints; the action robosuite's OSC_POSE delta
# and the gripper command; the cameras agentview ("image") and wrist ("image2"), LeRobot's camera_name_mapping.
LIBERO_STATE_NAMES = ["eef_x", "eef_y", "eef_z", "eef_axis_angle_x", "eef_axis_angle_y", "eef_axis_angle_z",
                      "finger_joint1", "finger_joint2"]
LIBERO_ACTION_NAMES = ["dx", "dy", "dz", "dax", "day", "daz", "gripper"]
LIBERO_CAMERAS = ("image", "image2")


@dataclass(frozen=True)
class EnvSpec:
    name: str
    family: str  # "aloha" | "ogbench" | "fetch" | "libero"
    fps: int
    robot_type: str
    task: str  # language task string written to the dataset
    state_names: list[str]
    action_names: list[str]
    extra: dict[str, list[str]]  # extra proprio key (without "observation.") -> names
    cameras: tuple[str, ...]
    episode_length: int  # default recorded length (LIBERO: the most steps; an episode ends at success)
    joint_indices: list[int] = field(default_factory=list)
    # Object pose(s) written as observation.environment_state (LeRobot's key for what is not the robot).
    env_state_names: list[str] = field(default_factory=list)
    image_size: int = 96  # default recorded image side (--image_size)


def _xyz(prefix):
    return [f"{prefix}_{a}" for a in "xyz"]


def _pose(prefix):
    """A free joint's qpos: position xyz, then orientation quaternion wxyz."""
    return _xyz(prefix) + [f"{prefix}_q{a}" for a in "wxyz"]


_ALOHA_EXTRA = {
    "joint_vel": [f"{n}_vel" for n in ALOHA_STATE_NAMES],
    "ee_pos": _xyz("left_tool") + _xyz("right_tool"),
    "ee_rot6d": [f"{side}_r{r}{c}" for side in ("left", "right") for c in (0, 1) for r in range(3)],
    "gripper": ["left_gripper", "right_gripper"],
    "gripper_vel": ["left_gripper_vel", "right_gripper_vel"],
}

ENV_SPECS: dict[str, EnvSpec] = {
    "aloha_transfer_cube": EnvSpec(
        name="aloha_transfer_cube",
        family="aloha",
        fps=50,
        robot_type="aloha",
        task="pick up the cube with the right arm and transfer it to the left arm",
        state_names=ALOHA_STATE_NAMES,
        action_names=ALOHA_STATE_NAMES,
        extra=_ALOHA_EXTRA,
        cameras=ALOHA_CAMERAS,
        episode_length=300,
        joint_indices=ALOHA_ARM_JOINT_IDX,
        env_state_names=_pose("cube"),
    ),
    "aloha_insertion": EnvSpec(
        name="aloha_insertion",
        family="aloha",
        fps=50,
        robot_type="aloha",
        task="pick up the socket and the peg and insert the peg into the socket",
        state_names=ALOHA_STATE_NAMES,
        action_names=ALOHA_STATE_NAMES,
        extra=_ALOHA_EXTRA,
        cameras=ALOHA_CAMERAS,
        episode_length=300,
        joint_indices=ALOHA_ARM_JOINT_IDX,
        env_state_names=_pose("peg") + _pose("socket"),
    ),
    "ogbench_cube": EnvSpec(
        name="ogbench_cube",
        family="ogbench",
        fps=20,
        robot_type="ur5e_robotiq",
        task="pick up the cube and place it at the target",
        state_names=[f"{j}_pos" for j in OGBENCH_JOINTS] + ["gripper_opening"],
        action_names=["dx", "dy", "dz", "dyaw", "dgripper"],
        extra={
            "joint_vel": [f"{j}_vel" for j in OGBENCH_JOINTS],
            "ee_pos": _xyz("ee"),
            "ee_yaw": ["ee_yaw"],
            "ee_yaw_cs": ["cos_yaw", "sin_yaw"],
            "gripper": ["gripper_opening"],
            "gripper_vel": ["gripper_vel"],
            "gripper_contact": ["gripper_contact"],
            "object_pos": _xyz("cube"),
        },
        cameras=OGBENCH_CAMERAS,
        episode_length=200,
        joint_indices=list(range(6)),
    ),
    "fetch_pick_place": EnvSpec(
        name="fetch_pick_place",
        family="fetch",
        fps=25,
        robot_type="fetch",
        task="pick up the block and place it at the red target",
        state_names=[f"{j}_pos" for j in FETCH_ARM_JOINTS] + ["r_finger", "l_finger"],
        action_names=["dx", "dy", "dz", "gripper"],
        extra={
            "joint_vel": [f"{j}_vel" for j in FETCH_ARM_JOINTS],
            "ee_pos": _xyz("grip"),
            "gripper": ["gripper_width"],
            "gripper_vel": ["gripper_width_vel"],
            "object_pos": _xyz("object"),
            "goal_pos": _xyz("goal"),
        },
        cameras=FETCH_CAMERAS,
        episode_length=50,
        joint_indices=list(range(7)),
    ),
    # The 10 LIBERO-Goal tasks in LeRobot's own LiberoEnv (the libero extra); the task per episode is the task's
    # instruction.
    "libero_goal": EnvSpec(
        name="libero_goal",
        family="libero",
        fps=20,  # LeRobot's LiberoEnv config: robosuite's control frequency
        robot_type="panda",
        task="",  # each episode's own: its LIBERO-Goal task's instruction
        state_names=LIBERO_STATE_NAMES,
        action_names=LIBERO_ACTION_NAMES,
        extra={},  # nothing beyond LeRobot's layout: a stock policy would read any other observation.* key
        cameras=LIBERO_CAMERAS,
        episode_length=300,  # LeRobot's libero_goal episode length (TASK_SUITE_MAX_STEPS)
        # The pretraining grounds the encoder in the robot's proprioceptive state, as the paper does: its Delta q is
        # the change of that state. LeRobot's LIBERO state has no arm joint angles; it is the proprioception itself
        # (end-effector position and axis-angle, the two finger joints), so all 8 entries are the target. The
        # axis-angle is continuous along a demo (its angle stays inside (0, 2 pi): 1.7-3.2 rad, and the largest
        # one-step change of an entry is 0.10 rad over the 1293 frames of the 10-task recording), so no entry wraps.
        joint_indices=list(range(len(LIBERO_STATE_NAMES))),
        image_size=128,  # LiberoEnv renders 360 by default; rendering costs about the same, encoding less
    ),
}
# The single-task (goal-reaching) OGBench episodes share the layout of the play data.
ENV_SPECS["ogbench_cube_task"] = EnvSpec(
    **{**ENV_SPECS["ogbench_cube"].__dict__, "name": "ogbench_cube_task", "episode_length": 120}
)

ENV_NAMES = tuple(ENV_SPECS)

# Which observation.state entries the pretraining's Delta q target reads: the arm joint angles where the state has
# them, LIBERO's whole proprioceptive state (above).
JOINT_INDICES: dict[str, list[int]] = {k: list(v.joint_indices) for k, v in ENV_SPECS.items() if v.joint_indices}

# probe group -> (dataset key, indices or None = all[, m: read the angles as cos/sin of m times each]).
# Single-frame targets.
PROBE_TARGETS: dict[str, dict[str, tuple]] = {
    "aloha_transfer_cube": {
        "joint_pos": ("observation.state", ALOHA_ARM_JOINT_IDX),
        "ee_pos": ("observation.ee_pos", None),
        "ee_rot": ("observation.ee_rot6d", None),
        "gripper": ("observation.gripper", None),
        "object_pos": (ENV_STATE_KEY, [0, 1, 2]),
    },
    "ogbench_cube": {
        "joint_pos": ("observation.state", list(range(6))),
        "ee_pos": ("observation.ee_pos", None),
        "ee_yaw": ("observation.ee_yaw", None),
        "ee_rot": ("observation.ee_yaw_cs", None),
        "ee_rot_mod_half_turn": ("observation.ee_yaw", None, OGBENCH_GRIPPER_YAW_SYMMETRY),
        "gripper": ("observation.gripper", None),
        "object_pos": ("observation.object_pos", None),
    },
    "fetch_pick_place": {
        "joint_pos": ("observation.state", list(range(7))),
        "ee_pos": ("observation.ee_pos", None),
        "gripper": ("observation.gripper", None),
        "object_pos": ("observation.object_pos", None),
    },
}
PROBE_TARGETS["aloha_insertion"] = {**PROBE_TARGETS["aloha_transfer_cube"],
                                    "object_pos": (ENV_STATE_KEY, [0, 1, 2, 7, 8, 9])}  # peg, socket
PROBE_TARGETS["ogbench_cube_task"] = dict(PROBE_TARGETS["ogbench_cube"])

# Targets defined on a pair of consecutive frames (t, t+1): velocities and the action taken at t.
PAIR_TARGETS: dict[str, dict[str, tuple[str, list[int] | None]]] = {
    "aloha_transfer_cube": {
        "joint_vel": ("observation.joint_vel", ALOHA_ARM_JOINT_IDX),
        "gripper_vel": ("observation.gripper_vel", None),
        "action": ("action", None),
    },
    "ogbench_cube": {
        "joint_vel": ("observation.joint_vel", None),
        "gripper_vel": ("observation.gripper_vel", None),
        "action": ("action", None),
    },
    "fetch_pick_place": {
        "joint_vel": ("observation.joint_vel", None),
        "gripper_vel": ("observation.gripper_vel", None),
        "action": ("action", None),
    },
}
PAIR_TARGETS["aloha_insertion"] = dict(PAIR_TARGETS["aloha_transfer_cube"])
PAIR_TARGETS["ogbench_cube_task"] = dict(PAIR_TARGETS["ogbench_cube"])


def render_size_for(render_hw: tuple[int, int] | None, image_hw: tuple[int, int]) -> tuple[int, int] | None:
    """The size to render the cameras at before area-averaging them to `image_hw` (the recorder's --render_size and
    aloha_fast's render_height/width): None when unset or equal to the image size; refused when smaller."""
    if render_hw is None or tuple(render_hw) == tuple(image_hw):
        return None
    if render_hw[0] < image_hw[0] or render_hw[1] < image_hw[1]:
        raise ValueError(f"render_size {render_hw[0]}x{render_hw[1]} is smaller than image_size "
                         f"{image_hw[0]}x{image_hw[1]}: frames are rendered at render_size and averaged down to "
                         "image_size, so give a larger one (the stock ALOHA env renders 480x640) or none")
    return tuple(render_hw)


def dataset_features(env: str, image_hw: tuple[int, int], cameras: tuple[str, ...],
                     env_state: bool = False, video: bool = True) -> dict[str, dict]:
    """LeRobotDataset ``features`` for ``env``: images as (lossy) video, or as lossless PNG images with
    ``video=False`` (the frames a policy trains on are then the env's frames exactly). ``env_state`` adds the object pose(s) as
    observation.environment_state; it is off by default because stock LeRobot policies (ACT, Diffusion) read that
    key whenever a dataset has it, and a policy trained on the true object pose cannot run from pixels."""
    spec = ENV_SPECS[env]
    h, w = image_hw
    feats: dict[str, dict] = {}
    for cam in cameras:
        feats[f"observation.images.{cam}"] = {
            "dtype": "video" if video else "image",
            "shape": (h, w, 3),
            "names": ["height", "width", "channels"],
        }
    feats["observation.state"] = {"dtype": "float32", "shape": (len(spec.state_names),), "names": spec.state_names}
    for key, names in spec.extra.items():
        feats[f"observation.{key}"] = {"dtype": "float32", "shape": (len(names),), "names": names}
    if env_state and spec.env_state_names:
        feats[ENV_STATE_KEY] = {"dtype": "float32", "shape": (len(spec.env_state_names),),
                                "names": spec.env_state_names}
    if spec.family == "ogbench":  # the simulator state, to reset the env to any recorded frame
        for key, names in SIM_STATE_FEATURES.items():
            feats[key] = {"dtype": "float32", "shape": (len(names),), "names": names}
    feats["action"] = {"dtype": "float32", "shape": (len(spec.action_names),), "names": spec.action_names}
    return feats


def hub_layout_features(env: str, image_hw: tuple[int, int], cameras: tuple[str, ...],
                        video: bool = True) -> dict[str, dict]:
    """LeRobotDataset ``features`` of an ALOHA env laid out as the Hub's lerobot/aloha_sim_* datasets are: the
    cameras, a 14-D observation.state and action named {"motors": ["left_waist", ...]}, and next.done; none of this
    project's extra proprio keys or object pose (lerobot-psg-record --hub_layout)."""
    if ENV_SPECS[env].family != "aloha":
        aloha = ", ".join(name for name, spec in ENV_SPECS.items() if spec.family == "aloha")
        raise ValueError(f"the Hub layout is that of the ALOHA datasets ({aloha}), not {env}'s")
    h, w = image_hw
    feats = {f"observation.images.{cam}": {"dtype": "video" if video else "image", "shape": (h, w, 3),
                                           "names": ["height", "width", "channel"]} for cam in cameras}
    motors = {"motors": list(ALOHA_HUB_NAMES)}
    feats["observation.state"] = {"dtype": "float32", "shape": (14,), "names": motors}
    feats["action"] = {"dtype": "float32", "shape": (14,), "names": motors}
    feats["next.done"] = {"dtype": "bool", "shape": (1,), "names": None}
    return feats
