"""A tiny LeRobotDataset the tests generate themselves: a planar 2-link arm drawn on small RGB frames (the same
drawing and servo as the planar-arm goal env of lerobot_psg.evaluation, so planners trained on it can be closed-loop
tested there).

The state is the two joint angles plus the end-effector position, actions are the next joint targets, so the
images really carry the state (a grounded encoder can recover it) and the actions really drive the dynamics."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lerobot_psg.evaluation.planar_arm_env import SERVO_GAIN, render_planar_arm


def make_synthetic_dataset(root: Path, num_episodes: int = 4, length: int = 40, hw: tuple[int, int] = (24, 32),
                           repo_id: str = "local/synthetic_arm", seed: int = 0, camera: str = "top",
                           with_state: bool = True, use_videos: bool = False,
                           tasks: tuple[str, ...] = ("move the arm",), extra_cameras: tuple[str, ...] = ()):
    """Episode i gets task tasks[i % len(tasks)] (a multi-task dataset when several are given). Each extra camera
    sees the same arm mirrored left-right (another view of the same scene)."""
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
    ds = LeRobotDataset.create(repo_id=repo_id, fps=10, features=features, root=root, robot_type="synthetic_arm",
                               use_videos=use_videos)
    rng = np.random.default_rng(seed)
    for episode in range(num_episodes):
        q = rng.uniform(-np.pi, np.pi, size=2)
        for _t in range(length):
            target = q + rng.normal(0.0, 0.25, size=2)
            image = render_planar_arm(q, h, w)
            frame = {f"observation.images.{camera}": image, "action": target.astype(np.float32),
                     "task": tasks[episode % len(tasks)]}
            for cam in extra_cameras:
                frame[f"observation.images.{cam}"] = np.ascontiguousarray(image[:, ::-1])
            if with_state:
                frame["observation.state"] = q.astype(np.float32)
                frame["observation.ee_pos"] = np.array(
                    [np.cos(q[0]) * 0.6 + np.cos(q.sum()) * 0.4, np.sin(q[0]) * 0.6 + np.sin(q.sum()) * 0.4],
                    dtype=np.float32)
            ds.add_frame(frame)
            q = q + SERVO_GAIN * (target - q)  # first-order servo towards the commanded target
        ds.save_episode()
    ds.finalize()
    return ds
