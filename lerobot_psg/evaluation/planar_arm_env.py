"""The planar 2-link arm of the test datasets (evaluation/planar_arm_data.py) as a goal-reaching env.

It lets the closed-loop planning check run on tiny data without a physics simulator: same drawing, same servo
dynamics (q <- q + 0.5 (target - q)), so a planner trained on the recorded frames sees the same images here.
The test datasets, the goal-directed demos included, are drawn with this very function by evaluation/planar_arm_data.py.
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
