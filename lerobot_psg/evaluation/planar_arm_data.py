"""Tiny LeRobotDatasets the tests generate themselves: a planar 2-link arm drawn on small RGB frames (the same
drawing and servo as the planar-arm goal env of lerobot_psg.evaluation, so planners trained on it can be closed-loop
tested there).

The state is the two joint angles plus the end-effector position, actions are the next joint targets, so the
images really carry the state (a grounded encoder can recover it) and the actions really drive the dynamics.
`make_synthetic_dataset` writes random servo motion; `record_planar_arm_dataset` writes goal-directed demos (the
tiny data for the planner, docs/history.md section 4)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lerobot_psg.evaluation.planar_arm_env import SERVO_GAIN, render_planar_arm

JOINT_RANGE = 1.2  # |q_i| <= 1.2 keeps both links' absolute angles inside (-pi, pi): one image, one state


def random_servo_demo(rng: np.random.Generator, length: int) -> tuple[np.ndarray, np.ndarray]:
    """(q (T, 2), actions (T, 2)): from a random pose, each target is the current pose plus Gaussian noise."""
    q = rng.uniform(-np.pi, np.pi, size=2)
    qs, actions = [], []
    for _ in range(length):
        target = q + rng.normal(0.0, 0.25, size=2)
        qs.append(q.copy())
        actions.append(target)
        q = q + SERVO_GAIN * (target - q)  # first-order servo towards the commanded target
    return np.array(qs), np.array(actions)


def goal_directed_demo(rng: np.random.Generator, length: int, max_step: float = 0.35,
                       noise: float = 0.03) -> tuple[np.ndarray, np.ndarray]:
    """(q (T, 2), actions (T, 2)): the arm servoes to a random waypoint, then to the next one, ..."""
    q = rng.uniform(-JOINT_RANGE, JOINT_RANGE, size=2)
    waypoint = rng.uniform(-JOINT_RANGE, JOINT_RANGE, size=2)
    qs, actions = [], []
    for _ in range(length):
        if np.abs(waypoint - q).max() < 0.05:
            waypoint = rng.uniform(-JOINT_RANGE, JOINT_RANGE, size=2)
        target = q + np.clip(waypoint - q, -max_step, max_step) + rng.normal(0.0, noise, size=2)
        qs.append(q.copy())
        actions.append(target)
        q = q + SERVO_GAIN * (target - q)
    return np.array(qs), np.array(actions)


def make_synthetic_dataset(root: Path, num_episodes: int = 4, length: int = 40, hw: tuple[int, int] = (24, 32),
                           repo_id: str = "local/synthetic_arm", seed: int = 0, camera: str = "top",
                           with_state: bool = True, use_videos: bool = False,
                           tasks: tuple[str, ...] = ("move the arm",), extra_cameras: tuple[str, ...] = (),
                           demo=random_servo_demo, robot_type: str = "synthetic_arm", env_state: bool = False):
    """Episode i gets task tasks[i % len(tasks)] (a multi-task dataset when several are given) and the motion
    `demo(rng, length)`. Each extra camera sees the same arm mirrored left-right (another view of the same scene).
    `env_state`: also record observation.environment_state, the arm tip's (x, y) (a stand-in for an object pose)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    h, w = hw
    features = {
        f"observation.images.{camera}": {"dtype": "video" if use_videos else "image", "shape": (h, w, 3),
                                         "names": ["height", "width", "channels"]},
        "action": {"dtype": "float32", "shape": (2,), "names": ["q1", "q2"]},
    }
    for cam in extra_cameras:
        features[f"observation.images.{cam}"] = dict(features[f"observation.images.{camera}"])
    if with_state:
        features["observation.state"] = {"dtype": "float32", "shape": (2,), "names": ["q1", "q2"]}
        features["observation.ee_pos"] = {"dtype": "float32", "shape": (2,), "names": ["x", "y"]}
    if env_state:
        features["observation.environment_state"] = {"dtype": "float32", "shape": (2,), "names": ["x", "y"]}
    ds = LeRobotDataset.create(repo_id=repo_id, fps=10, features=features, root=root, robot_type=robot_type,
                               use_videos=use_videos)
    rng = np.random.default_rng(seed)
    for episode in range(num_episodes):
        for q, target in zip(*demo(rng, length)):
            image = render_planar_arm(q, h, w)
            frame = {f"observation.images.{camera}": image, "action": target.astype(np.float32),
                     "task": tasks[episode % len(tasks)]}
            for cam in extra_cameras:
                frame[f"observation.images.{cam}"] = np.ascontiguousarray(image[:, ::-1])
            tip = np.array([np.cos(q[0]) * 0.6 + np.cos(q.sum()) * 0.4, np.sin(q[0]) * 0.6 + np.sin(q.sum()) * 0.4],
                           dtype=np.float32)
            if with_state:
                frame["observation.state"] = q.astype(np.float32)
                frame["observation.ee_pos"] = tip
            if env_state:
                frame["observation.environment_state"] = tip
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    return ds


def record_planar_arm_dataset(root, num_episodes: int = 20, length: int = 40, hw: tuple[int, int] = (24, 32),
                              repo_id: str = "local/planar_arm_goals", seed: int = 0):
    """A LeRobotDataset of goal-directed planar-arm demos, laid out like the test datasets (top camera,
    observation.state = q, observation.ee_pos, action = commanded joint targets): tiny data for the planner."""
    return make_synthetic_dataset(root, num_episodes, length, hw, repo_id, seed, tasks=("reach the goal pose",),
                                  demo=goal_directed_demo, robot_type="planar_arm")
