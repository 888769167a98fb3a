"""Scripted LIBERO-Goal experts: privileged sim state in, the env's own OSC controller's 7-D delta actions out.

They are demonstrators, not policies: they read object poses and joint angles from the MuJoCo sim. An action is what
LeRobot's ``LiberoEnv`` and LIBERO's envs take: ``[dx, dy, dz, dax, day, daz, gripper]`` in [-1, 1], where robosuite's
OSC_POSE scales 1 to 5 cm and 0.5 rad of goal offset (world frame) and the gripper is -1 open, +1 closed.

``python -m lerobot_psg.sim.libero_experts --episodes 5`` measures an expert's success over the task's init states.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, field

import numpy as np

POS_SCALE = 0.05  # OSC_POSE output_max for position (m per unit action)
ROT_SCALE = 0.5  # and for rotation (rad per unit action)
OPEN, CLOSED = -1.0, 1.0


def _axis_angle(rot: np.ndarray) -> np.ndarray:
    """Rotation vector of a 3x3 rotation matrix (small-angle safe)."""
    cos = np.clip((np.trace(rot) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    vec = np.array([rot[2, 1] - rot[1, 2], rot[0, 2] - rot[2, 0], rot[1, 0] - rot[0, 1]])
    if angle < 1e-6:
        return vec / 2.0
    return vec * angle / (2.0 * np.sin(angle))


def _rot_z(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _inner(env):
    """The robosuite env under LeRobot's LiberoEnv (``._env``) or LIBERO's ControlEnv (``.env``)."""
    env = getattr(env, "_env", None) or env
    return getattr(env, "env", env)


@dataclass
class TurnOnStoveExpert:
    """LIBERO-Goal "turn on the stove": grasp the stove knob's fin on the knob's axis, turn the wrist about +z.

    The flat stove's knob is a hinge about world z (``flat_stove_1_button``, range -0.005..2.1 rad); LIBERO calls the
    stove on at >= 0.5 rad. The gripper's fingers close along world y, across the fin (2.4 cm thick along y).
    """

    task: str = "turn_on_the_stove"
    knob_body: str = "flat_stove_1_button"
    knob_joint: str = "flat_stove_1_button"
    grasp_height: float = 0.032  # above the knob body's origin: the fin spans 0.002-0.050 (flat_stove.xml)
    approach_height: float = 0.12
    target_angle: float = 0.9  # rad of knob turn commanded (success from 0.5)
    turn_rate: float = 0.06  # rad of wrist turn per step
    phase: str = field(default="approach", init=False)
    t_phase: int = field(default=0, init=False)

    def reset(self, env) -> None:
        e = _inner(env)
        self.phase, self.t_phase = "approach", 0
        self._r0 = np.array(e.robots[0].controller.ee_ori_mat).copy()  # hold the start orientation (pointing down)
        self._turned = 0.0

    def _knob(self, e) -> tuple[np.ndarray, float]:
        sim = e.sim
        pos = np.array(sim.data.body_xpos[sim.model.body_name2id(self.knob_body)])
        return pos, float(sim.data.get_joint_qpos(self.knob_joint))

    def _next(self, phase: str) -> None:
        self.phase, self.t_phase = phase, 0

    def act(self, env) -> np.ndarray:
        e = _inner(env)
        robot = e.robots[0]
        eef = np.array(e.sim.data.site_xpos[robot.eef_site_id])
        knob, angle = self._knob(e)
        grasp = knob + np.array([0.0, 0.0, self.grasp_height])
        above = grasp + np.array([0.0, 0.0, self.approach_height])
        gripper, goal_rot = OPEN, self._r0
        self.t_phase += 1
        if self.phase == "approach":  # above the knob, gripper open
            target = above
            if np.linalg.norm(eef - above) < 0.01 or self.t_phase > 80:
                self._next("descend")
        elif self.phase == "descend":
            target = grasp
            if np.linalg.norm(eef - grasp) < 0.006 or self.t_phase > 60:
                self._next("close")
        elif self.phase == "close":
            target, gripper = grasp, CLOSED
            if self.t_phase >= 12:
                self._next("turn")
        elif self.phase == "turn":  # turn the wrist about the knob's axis; the grasp carries the knob
            target, gripper = grasp, CLOSED
            self._turned = min(self._turned + self.turn_rate, self.target_angle)
            goal_rot = _rot_z(self._turned) @ self._r0
            if angle >= self.target_angle - 0.1 or self.t_phase > 60:
                self._next("release")
        elif self.phase == "release":
            target, gripper = grasp, OPEN
            goal_rot = _rot_z(self._turned) @ self._r0
            if self.t_phase >= 8:
                self._next("retreat")
        else:  # retreat: straight up
            target = above
            goal_rot = _rot_z(self._turned) @ self._r0
        cur_rot = np.array(robot.controller.ee_ori_mat)
        dpos = np.clip((target - eef) / POS_SCALE, -1.0, 1.0)
        drot = np.clip(_axis_angle(goal_rot @ cur_rot.T) / ROT_SCALE, -1.0, 1.0)
        return np.concatenate([dpos, drot, [gripper]]).astype(np.float32)


EXPERTS = {"turn_on_the_stove": TurnOnStoveExpert}


def make_goal_env(task: str, cameras: bool = False, image_size: int = 128):
    """LIBERO's own env of a LIBERO-Goal task (hf-libero's benchmark API), and the task's init states."""
    import os

    from lerobot_psg.sim.libero_offline import setup_libero_offline

    setup_libero_offline()
    from libero.libero import benchmark, get_libero_path
    from libero.libero.envs import OffScreenRenderEnv
    from libero.libero.envs.env_wrapper import ControlEnv

    from lerobot.envs.libero import get_task_init_states  # torch .pruned_init files (weights_only=False)

    suite = benchmark.get_benchmark_dict()["libero_goal"]()
    task_id = [t.name for t in suite.tasks].index(task)
    t = suite.get_task(task_id)
    bddl = os.path.join(get_libero_path("bddl_files"), t.problem_folder, t.bddl_file)
    if cameras:  # what LeRobot's LiberoEnv builds: both cameras
        env = OffScreenRenderEnv(bddl_file_name=bddl, camera_heights=image_size, camera_widths=image_size)
    else:  # physics and controller only: about 0.02 CPU-s a step instead of 0.25-0.5 with both cameras
        env = ControlEnv(bddl_file_name=bddl, use_camera_obs=False, has_offscreen_renderer=False,
                         has_renderer=False)
    return env, get_task_init_states(suite, task_id), t.language


def run_episode(env, expert, init_state, max_steps: int = 300, settle_steps: int = 10) -> tuple[bool, int]:
    """LeRobot's LiberoEnv reset (set the init state, then 10 no-op steps), then the expert until success."""
    env.reset()
    env.set_init_state(init_state)
    for _ in range(settle_steps):
        env.step([0, 0, 0, 0, 0, 0, -1])
    expert.reset(env)
    for step in range(1, max_steps + 1):
        env.step(expert.act(env))
        if env.check_success():
            return True, step
    return False, max_steps


def run_lerobot_episode(vec, expert, max_steps: int = 300) -> tuple[bool, int]:
    """The same through LeRobot's own env (a 1-env vector env from make_env), cameras rendered at every step."""
    vec.reset()  # LeRobot's LiberoEnv moves to the next init state at each reset
    inner = vec.envs[0]
    expert.reset(inner)
    for step in range(1, max_steps + 1):
        _, _, terminated, _, info = vec.step(expert.act(inner)[None])
        if info["is_success"][0]:
            return True, step
        if terminated[0]:
            break
    return False, step


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="turn_on_the_stove", choices=sorted(EXPERTS))
    parser.add_argument("--episodes", type=int, default=5, help="init states 0..N-1 of the task's 50")
    parser.add_argument("--max_steps", type=int, default=300)  # LeRobot's libero_goal episode length
    parser.add_argument("--lerobot_env", action="store_true",
                        help="run in LeRobot's LiberoEnv (make_env, both cameras) instead of LIBERO's physics-only env")
    parser.add_argument("--image_size", type=int, default=128)
    args = parser.parse_args(argv)
    expert = EXPERTS[args.task]()
    if args.lerobot_env:
        from lerobot_psg.sim.libero_offline import setup_libero_offline

        setup_libero_offline()
        from libero.libero import benchmark

        from lerobot.envs.configs import LiberoEnv
        from lerobot.envs.factory import make_env

        suite = benchmark.get_benchmark_dict()["libero_goal"]()
        task_id = [t.name for t in suite.tasks].index(args.task)
        language = suite.get_task(task_id).language
        cfg = LiberoEnv(task="libero_goal", task_ids=[task_id], observation_height=args.image_size,
                        observation_width=args.image_size, episode_length=args.max_steps)
        env = make_env(cfg, n_envs=1, use_async_envs=False)["libero_goal"][task_id]
    else:
        env, inits, language = make_goal_env(args.task)
    wins = 0
    for i in range(args.episodes):
        t0, c0 = time.time(), time.process_time()
        if args.lerobot_env:
            ok, steps = run_lerobot_episode(env, expert, args.max_steps)
        else:
            ok, steps = run_episode(env, expert, inits[i], args.max_steps)
        wins += ok
        print(f"{language} | init state {i}: {'success' if ok else 'failure'} at step {steps} "
              f"({time.process_time() - c0:.1f} CPU-s, {time.time() - t0:.1f} s)", flush=True)
    print(f"{args.task}: {wins}/{args.episodes} successes")
    env.close()


if __name__ == "__main__":
    main()
