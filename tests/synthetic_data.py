"""A tiny LeRobotDataset the tests generate themselves: a planar 2-link arm drawn on small RGB frames.

The state is the two joint angles plus the end-effector position, actions are the next joint targets, so the
images really carry the state (a grounded encoder can recover it) and the actions really drive the dynamics."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def render_arm(q: np.ndarray, h: int, w: int) -> np.ndarray:
    img = np.full((h, w, 3), 235, dtype=np.uint8)
    base = np.array([w / 2, h / 2])
    l1, l2 = 0.3 * min(h, w), 0.2 * min(h, w)
    elbow = base + l1 * np.array([np.cos(q[0]), np.sin(q[0])])
    ee = elbow + l2 * np.array([np.cos(q[0] + q[1]), np.sin(q[0] + q[1])])
    yy, xx = np.mgrid[0:h, 0:w]
    for p0, p1, color in ((base, elbow, (200, 40, 40)), (elbow, ee, (40, 40, 200))):
        for s in np.linspace(0, 1, 12):
            c = p0 + s * (p1 - p0)
            img[(xx - c[0]) ** 2 + (yy - c[1]) ** 2 <= 2.5] = color
    return img


def make_synthetic_dataset(root: Path, num_episodes: int = 4, length: int = 40, hw: tuple[int, int] = (24, 32),
                           repo_id: str = "local/synthetic_arm", seed: int = 0, camera: str = "top",
                           with_state: bool = True, use_videos: bool = False):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    h, w = hw
    features = {
        f"observation.images.{camera}": {"dtype": "video" if use_videos else "image", "shape": (h, w, 3),
                                         "names": ["height", "width", "channels"]},
        "action": {"dtype": "float32", "shape": (2,), "names": ["q1", "q2"]},
    }
    if with_state:
        features["observation.state"] = {"dtype": "float32", "shape": (2,), "names": ["q1", "q2"]}
        features["observation.ee_pos"] = {"dtype": "float32", "shape": (2,), "names": ["x", "y"]}
    ds = LeRobotDataset.create(repo_id=repo_id, fps=10, features=features, root=root, robot_type="synthetic_arm",
                               use_videos=use_videos)
    rng = np.random.default_rng(seed)
    for _ in range(num_episodes):
        q = rng.uniform(-np.pi, np.pi, size=2)
        for _t in range(length):
            target = q + rng.normal(0.0, 0.25, size=2)
            frame = {f"observation.images.{camera}": render_arm(q, h, w), "action": target.astype(np.float32),
                     "task": "move the arm"}
            if with_state:
                frame["observation.state"] = q.astype(np.float32)
                frame["observation.ee_pos"] = np.array(
                    [np.cos(q[0]) * 0.6 + np.cos(q.sum()) * 0.4, np.sin(q[0]) * 0.6 + np.sin(q.sum()) * 0.4],
                    dtype=np.float32)
            ds.add_frame(frame)
            q = q + 0.5 * (target - q)  # first-order servo towards the commanded target
        ds.save_episode()
    ds.finalize()
    return ds
