"""Scripted bimanual waypoint experts for the ALOHA tasks, and the two-pass demo generator.

Pass 1 runs the expert in the end-effector (mocap) env without rendering; the arm joint angles reached after each
step become the joint-space targets; pass 2 replays them in the joint-space env (the stock task classes) with
rendering. Only pass 2 is recorded, so recorded actions are exactly what a joint-space policy has to output.

Waypoints are (time step, tool-point xyz, mocap quaternion wxyz, normalised gripper 0=closed/1=open), linearly
interpolated (quaternions by nlerp). Times are divided by ``speed``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lerobot_psg.sim import aloha as A


def quat_axis_angle(axis, degrees: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    half = np.deg2rad(degrees) / 2
    return np.array([np.cos(half), *(np.sin(half) * axis)])


@dataclass
class Waypoint:
    t: float
    xyz: np.ndarray
    quat: np.ndarray
    gripper: float


class WaypointTrajectory:
    def __init__(self, waypoints: list[Waypoint]):
        self.wps = sorted(waypoints, key=lambda w: w.t)

    def __call__(self, t: float):
        wps = self.wps
        if t <= wps[0].t:
            w = wps[0]
            return w.xyz, w.quat, w.gripper
        for a, b in zip(wps[:-1], wps[1:]):
            if t <= b.t:
                f = 0.0 if b.t == a.t else (t - a.t) / (b.t - a.t)
                xyz = (1 - f) * a.xyz + f * b.xyz
                qb = b.quat if np.dot(a.quat, b.quat) >= 0 else -b.quat
                q = (1 - f) * a.quat + f * qb
                q = q / np.linalg.norm(q)
                g = (1 - f) * a.gripper + f * b.gripper
                return xyz, q, g
        w = wps[-1]
        return w.xyz, w.quat, w.gripper


@dataclass
class ExpertParams:
    speed: float = 1.25
    tilt_deg: float = 60.0  # transfer cube: right gripper pitch below horizontal
    meet: tuple[float, float, float] = (0.0, 0.5, 0.25)
    dz: float = 0.002  # insertion: peg tool z minus socket tool z when aligned

    @staticmethod
    def randomized(rng: np.random.Generator) -> "ExpertParams":
        return ExpertParams(
            speed=float(rng.uniform(1.15, 1.3)),
            tilt_deg=float(rng.uniform(52, 68)),
            meet=(float(rng.uniform(-0.02, 0.02)), float(rng.uniform(0.48, 0.52)), float(rng.uniform(0.23, 0.27))),
        )


def _wp(t, xyz, quat, g, speed):
    return Waypoint(t / speed, np.asarray(xyz, dtype=np.float64), np.asarray(quat, dtype=np.float64), float(g))


def transfer_cube_policy(init_left, init_right, box_pose, p: ExpertParams):
    """Right arm picks the cube with a gripper pitched ``tilt`` down, lifts it to ``meet``; the left arm, horizontal
    and rolled 90 deg (fingers closing vertically), takes it from the side; then both retreat."""
    s = p.speed
    box = np.asarray(box_pose[:3], dtype=np.float64).copy()
    box[2] = 0.02  # the cube falls from z=0.05 onto the table (half size 0.02)
    meet = np.asarray(p.meet)
    q_right = quat_axis_angle([0, 1, 0], -p.tilt_deg)  # right gripper points -x; negative pitch tilts it down
    q_left = quat_axis_angle([1, 0, 0], 90)
    fwd = np.array([-np.cos(np.deg2rad(p.tilt_deg)), 0, -np.sin(np.deg2rad(p.tilt_deg))])  # right tool direction
    cube_in_hand = meet + 0.034 * np.array([0, 0, -1]) + np.array([-0.015, 0, 0])
    g0 = A.GRIPPER_START
    right = WaypointTrajectory(
        [
            _wp(0, init_right[:3], init_right[3:], g0, s),
            _wp(90, box - 0.08 * fwd, q_right, 1, s),
            _wp(130, box + 0.005 * fwd, q_right, 1, s),
            _wp(165, box + 0.005 * fwd, q_right, 0, s),
            _wp(200, box + np.array([0, 0, 0.1]), q_right, 0, s),
            _wp(240, meet, q_right, 0, s),
            _wp(330, meet, q_right, 0, s),
            _wp(345, meet, q_right, 1, s),
            _wp(390, meet + np.array([0.1, 0, 0.02]), q_right, 1, s),
        ]
    )
    left = WaypointTrajectory(
        [
            _wp(0, init_left[:3], init_left[3:], g0, s),
            _wp(120, cube_in_hand + np.array([-0.12, 0, 0]), q_left, 1, s),
            _wp(240, cube_in_hand + np.array([-0.12, 0, 0]), q_left, 1, s),
            _wp(290, cube_in_hand, q_left, 1, s),
            _wp(310, cube_in_hand, q_left, 0, s),
            _wp(345, cube_in_hand, q_left, 0, s),
            _wp(390, cube_in_hand + np.array([-0.1, 0, 0.02]), q_left, 0, s),
        ]
    )
    return left, right


def insertion_policy(init_left, init_right, poses, p: ExpertParams):
    """Both grippers point straight down; the right grasps the peg, the left the socket; both lift, the socket goes
    to a fixed point, the peg is aligned with it along x and pushed in until it touches the pin."""
    s = p.speed
    peg = np.asarray(poses[:3], dtype=np.float64).copy()
    sock = np.asarray(poses[7:10], dtype=np.float64).copy()
    q_left = quat_axis_angle([0, 1, 0], 90)
    q_right = quat_axis_angle([0, 1, 0], -90)
    up = np.array([0, 0, 1.0])
    peg_g = np.array([peg[0], peg[1], 0.02])
    sock_g = np.array([sock[0], sock[1], 0.03])
    sock_meet = np.array([-0.08, 0.5, 0.15])
    peg_meet = sock_meet + np.array([0.0, 0.0, p.dz])
    g0 = A.GRIPPER_START
    left = WaypointTrajectory(
        [
            _wp(0, init_left[:3], init_left[3:], g0, s),
            _wp(90, sock_g + 0.08 * up, q_left, 1, s),
            _wp(130, sock_g, q_left, 1, s),
            _wp(165, sock_g, q_left, 0, s),
            _wp(220, sock_meet, q_left, 0, s),
            _wp(400, sock_meet, q_left, 0, s),
        ]
    )
    right = WaypointTrajectory(
        [
            _wp(0, init_right[:3], init_right[3:], g0, s),
            _wp(90, peg_g + 0.08 * up, q_right, 1, s),
            _wp(130, peg_g, q_right, 1, s),
            _wp(165, peg_g, q_right, 0, s),
            _wp(220, peg_meet + np.array([0.15, 0, 0]), q_right, 0, s),
            _wp(260, peg_meet + np.array([0.15, 0, 0]), q_right, 0, s),
            _wp(330, peg_meet + np.array([0.085, 0, 0]), q_right, 0, s),
            _wp(400, peg_meet + np.array([0.085, 0, 0]), q_right, 0, s),
        ]
    )
    return left, right


def ee_pass(task: str, seed: int, episode_length: int, params: ExpertParams | None = None, env=None):
    """Run the expert in the EE env (no rendering). Returns (joint actions (T, 14), max reward, rewards)."""
    params = params or ExpertParams()
    env = env or A.make_ee_env(task)
    pose = A.object_pose(task, seed)
    env.task.object_pose_value = pose
    ts = env.reset()
    init_l, init_r = ts.observation["mocap_pose_left"].copy(), ts.observation["mocap_pose_right"].copy()
    policy = transfer_cube_policy if task == "transfer_cube" else insertion_policy
    left, right = policy(init_l, init_r, pose, params)
    actions = np.zeros((episode_length, 14))
    rewards = np.zeros(episode_length)
    for t in range(episode_length):
        lx, lq, lg = left(t + 1)
        rx, rq, rg = right(t + 1)
        ts = env.step(np.concatenate([lx, lq, [lg], rx, rq, [rg]]))
        q = ts.observation["qpos"]
        actions[t] = q
        actions[t, 6], actions[t, 13] = lg, rg
        rewards[t] = ts.reward
    return actions, float(rewards.max()), rewards


def replay(actions: np.ndarray, env: "A.FastAlohaEnv", seed: int, on_frame=None):
    """Replay joint actions in the joint env. ``on_frame(obs, info, action)`` is called before each step with the
    observation the action is taken from. Returns (max reward, first success step or -1, rewards)."""
    obs, info = env.reset(seed=seed)
    rewards = np.zeros(len(actions))
    first = -1
    for t, a in enumerate(actions):
        if on_frame is not None:
            on_frame(obs, info, a)
        obs, r, term, _, info = env.step(a)
        rewards[t] = r
        if term and first < 0:
            first = t
    return float(rewards.max()), first, rewards


_CACHE: dict = {}


def _cached(key, fn):
    if key not in _CACHE:
        _CACHE[key] = fn()
    return _CACHE[key]


def record_episode(
    task: str,
    seed: int,
    cameras=("top",),
    image_hw=(96, 96),
    cheap_shading: bool = True,
    episode_length: int = 300,
    randomize: bool = False,
    render_hw=None,
) -> dict:
    """One scripted demo: EE pass (no rendering), then the rendered joint-space replay (cameras rendered at
    ``render_hw`` and area-averaged to ``image_hw`` when given).

    Returns ``{"frames": {key: (T, ...) array}, "success": bool, "first_success": int, "max_reward": float}``.
    """
    ee = _cached(("ee", task), lambda: A.make_ee_env(task))
    env = _cached(
        ("joint", task, tuple(cameras), tuple(image_hw), cheap_shading, render_hw and tuple(render_hw)),
        lambda: A.FastAlohaEnv(task, cameras=cameras, image_size=image_hw, cheap_shading=cheap_shading,
                               render_size=render_hw),
    )
    params = ExpertParams.randomized(np.random.default_rng(seed)) if randomize else ExpertParams()
    actions, _, _ = ee_pass(task, seed, episode_length, params, env=ee)
    cols: dict[str, list] = {f"observation.images.{c}": [] for c in cameras}
    cols.update({"observation.state": [], "observation.environment_state": [], "action": []})
    cols.update({f"observation.{k}": [] for k in A.PROPRIO_SHAPES})

    def on_frame(obs, info, a):
        for c in cameras:
            cols[f"observation.images.{c}"].append(obs["pixels"][c])
        cols["observation.state"].append(obs["agent_pos"].astype(np.float32))
        cols["observation.environment_state"].append(info["env_state"])
        cols["action"].append(np.asarray(a, dtype=np.float32))
        for k, v in info["proprio"].items():
            cols[f"observation.{k}"].append(v)

    max_r, first, _ = replay(actions, env, seed, on_frame)
    frames = {k: np.stack(v) for k, v in cols.items()}
    return {"frames": frames, "success": max_r == 4, "first_success": first, "max_reward": max_r}
