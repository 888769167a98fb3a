"""The planar 2-link arm of the test datasets (tests/synthetic_data.py) as a goal-reaching env.

It lets the closed-loop planning check run on tiny data without a physics simulator: same drawing, same servo
dynamics (q <- q + 0.5 (target - q)), so a planner trained on the recorded frames sees the same images here.
The test datasets are drawn with this very function (tests/synthetic_data.py imports it).
"""

from __future__ import annotations

import numpy as np

SERVO_GAIN = 0.5


def render_planar_arm(q: np.ndarray, h: int, w: int) -> np.ndarray:
    img = np.full((h, w, 3), 235, dtype=np.uint8)
    base = np.array([w / 2, h / 2])
    l1, l2 = 0.3 * min(h, w), 0.2 * min(h, w)
    elbow = base + l1 * np.array([np.cos(q[0]), np.sin(q[0])])
    tip = elbow + l2 * np.array([np.cos(q[0] + q[1]), np.sin(q[0] + q[1])])
    yy, xx = np.mgrid[0:h, 0:w]
    # Each link is a chain of 12 discs of radius^2 2.5 px; the first link red, the second blue.
    for p0, p1, color in ((base, elbow, (200, 40, 40)), (elbow, tip, (40, 40, 200))):
        for s in np.linspace(0, 1, 12):
            c = p0 + s * (p1 - p0)
            img[(xx - c[0]) ** 2 + (yy - c[1]) ** 2 <= 2.5] = color
    return img


def wrapped_angle_error(q: np.ndarray, q_goal: np.ndarray) -> float:
    """Largest joint-angle error, modulo 2 pi (the drawing, hence the encoder, cannot tell q from q + 2 pi)."""
    d = np.angle(np.exp(1j * (np.asarray(q) - np.asarray(q_goal))))
    return float(np.abs(d).max())


class PlanarArmGoalEnv:
    """Start state and goal state given per episode; success when every joint is within `tolerance` rad."""

    def __init__(self, image_hw: tuple[int, int], tolerance: float = 0.3):
        self.h, self.w = image_hw
        self.tolerance = tolerance
        self.q = None
        self.q_goal = None

    def reset(self, q0: np.ndarray, q_goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.q, self.q_goal = np.asarray(q0, np.float64).copy(), np.asarray(q_goal, np.float64)
        return self.observe(), render_planar_arm(self.q_goal, self.h, self.w)

    def observe(self) -> np.ndarray:
        return render_planar_arm(self.q, self.h, self.w)

    def success(self) -> bool:
        return wrapped_angle_error(self.q, self.q_goal) < self.tolerance

    def step(self, action: np.ndarray) -> tuple[np.ndarray, bool]:
        self.q = self.q + SERVO_GAIN * (np.asarray(action, np.float64) - self.q)
        return self.observe(), self.success()


JOINT_RANGE = 1.2  # |q_i| <= 1.2 keeps both links' absolute angles inside (-pi, pi): one image, one state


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


def record_planar_arm_dataset(root, num_episodes: int = 20, length: int = 40, hw: tuple[int, int] = (24, 32),
                              repo_id: str = "local/planar_arm_goals", seed: int = 0):
    """A LeRobotDataset of goal-directed planar-arm demos, laid out like the test datasets (top camera,
    observation.state = q, observation.ee_pos, action = commanded joint targets): tiny data for the planner."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    h, w = hw
    features = {
        "observation.images.top": {"dtype": "image", "shape": (h, w, 3), "names": ["height", "width", "channels"]},
        "observation.state": {"dtype": "float32", "shape": (2,), "names": ["q1", "q2"]},
        "observation.ee_pos": {"dtype": "float32", "shape": (2,), "names": ["x", "y"]},
        "action": {"dtype": "float32", "shape": (2,), "names": ["q1", "q2"]},
    }
    ds = LeRobotDataset.create(repo_id=repo_id, fps=10, features=features, root=root, robot_type="planar_arm",
                               use_videos=False)
    rng = np.random.default_rng(seed)
    for _ in range(num_episodes):
        qs, actions = goal_directed_demo(rng, length)
        for q, a in zip(qs, actions):
            ee = [np.cos(q[0]) * 0.6 + np.cos(q.sum()) * 0.4, np.sin(q[0]) * 0.6 + np.sin(q.sum()) * 0.4]
            ds.add_frame({"observation.images.top": render_planar_arm(q, h, w),
                          "observation.state": q.astype(np.float32), "observation.ee_pos": np.array(ee, np.float32),
                          "action": a.astype(np.float32), "task": "reach the goal pose"})
        ds.save_episode()
    ds.finalize()
    return ds
