"""Scripted LIBERO-Goal experts: privileged sim state in, the env's own OSC controller's 7-D delta actions out.

They are demonstrators, not policies: they read object poses and joint angles from the MuJoCo sim. An action is what
LeRobot's ``LiberoEnv`` and LIBERO's envs take: ``[dx, dy, dz, dax, day, daz, gripper]`` in [-1, 1], where robosuite's
OSC_POSE scales 1 to 5 cm and 0.5 rad of goal offset (world frame) and the gripper is -1 open, +1 closed.

``EXPERTS`` maps each of the 10 LIBERO-Goal task names to its expert class (``EXPERTS[name]()``, then ``reset(env)``
and ``act(env)`` once a step; ``env`` is LeRobot's ``LiberoEnv`` or LIBERO's own env).
``python -m lerobot_psg.sim.libero_experts --task <name> --episodes 10`` measures an expert's success over the task's
init states (docs/libero_offline.md has the numbers).
"""

from __future__ import annotations

import argparse
from abc import ABC, abstractmethod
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


# ---------------------------------------------------------------------------------------------------------------
# The other LIBERO-Goal tasks: a small scripted engine (one generator per task) and shared pick-and-place,
# open-the-drawer and push structures. Geometry below is LIBERO-Goal's scene (the same BDDL regions in all 10 tasks;
# the init states move the objects by about +-1.5 cm, never their yaw).

# The gripper pointing down, fingers closing along world y (the eef frame's x axis is world y, its z axis world -z).
R_DOWN = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
PAD_BACK = 0.004  # the finger pads' centre sits this far behind the eef site (grip_site), along the pointing axis


def _rot_y(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _pointing(direction: np.ndarray) -> np.ndarray:
    """Gripper orientation pointing along ``direction`` (not vertical), fingers closing in the vertical plane that
    holds it (along world z for a horizontal direction)."""
    z = np.asarray(direction, float) / np.linalg.norm(direction)
    up = np.array([0.0, 0.0, 1.0])
    x = -(up - (up @ z) * z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


@dataclass
class ScriptedExpert(ABC):
    """Base: ``_script()`` is a generator of 7-D actions (one per env step), built from ``_move``/``_hold`` phases.

    A phase drives the end effector to a target (re-evaluated every step: targets may follow objects) with a
    P-controller through the env's OSC_POSE deltas, the orientation held at the last commanded one.
    """

    task: str = ""
    speed: float = 1.0  # max norm of the position part of an action (1 = 5 cm of OSC goal offset)
    phase: str = field(default="", init=False)
    t_phase: int = field(default=0, init=False)

    # -- the engine ----------------------------------------------------------------------------------------------
    def reset(self, env) -> None:
        self._e = _inner(env)
        self._rot = R_DOWN
        self._grip = OPEN
        self.phase, self.t_phase = "", 0
        self._gen = self._script()

    def act(self, env) -> np.ndarray:
        self._e = _inner(env)  # the robosuite env object stays; its sim is replaced at a hard reset
        try:
            return next(self._gen)
        except StopIteration:  # the script is over: hold still
            self.phase = "done"
            return np.array([0, 0, 0, 0, 0, 0, self._grip], dtype=np.float32)

    @abstractmethod
    def _script(self):
        """The expert's phases: a generator of actions (see _move, _pick, _place)."""

    @property
    def _sim(self):
        return self._e.sim

    def _eef(self) -> np.ndarray:
        return np.array(self._sim.data.site_xpos[self._e.robots[0].eef_site_id])

    def _ee_rot(self) -> np.ndarray:
        return np.array(self._e.robots[0].controller.ee_ori_mat)

    def _body(self, name: str) -> np.ndarray:
        return np.array(self._sim.data.body_xpos[self._e.obj_body_id[name]])

    def _site(self, name: str) -> np.ndarray:
        return np.array(self._sim.data.get_site_xpos(name))

    def _grasping(self, obj: str) -> bool:
        """Both fingers (pad or finger body) touch the object: robosuite's grasp check, which counts pads only, misses
        the bowl's slanted rim, pinched between one finger's pad and the other finger's side."""
        geoms = self._e.robots[0].gripper.important_geoms
        model = self._e.get_object(obj)
        return all(self._e.check_contact(geoms[f], model) for f in ("left_finger", "right_finger"))

    def _grip_to(self, level: float):
        """A gripper command holding the fingers part-open: robosuite's Panda gripper integrates the action's sign
        into its command (``current_action``, -1 open .. 1 closed, 0.25 a step), which the fingers then track;
        0 keeps it. Level 0 leaves a gap of about 4.2 cm (7.7 cm open, 0.8 cm closed)."""
        def command() -> float:
            cur = float(self._e.robots[0].gripper.current_action[1])  # [0] is its mirror image
            return CLOSED if cur < level - 0.125 else OPEN if cur > level + 0.125 else 0.0
        return command

    def _action(self, target: np.ndarray, rot: np.ndarray, gripper: float, speed: float) -> np.ndarray:
        dpos = (target - self._eef()) / POS_SCALE
        norm = np.linalg.norm(dpos)
        if norm > speed:
            dpos = dpos * (speed / norm)
        drot = np.clip(_axis_angle(rot @ self._ee_rot().T) / ROT_SCALE, -1.0, 1.0)
        return np.concatenate([dpos, drot, [gripper]]).astype(np.float32)

    def _move(self, name: str, target, gripper=None, rot=None, tol: float = 0.008, rot_tol: float = 0.08,
              min_steps: int = 0, max_steps: int = 80, speed: float | None = None, until=None, still: bool = False):
        """Drive to ``target`` (a point or a callable giving one); done when within ``tol`` (and ``rot_tol`` rad),
        or when ``until()`` holds, after ``min_steps``; gives up after ``max_steps``, or when the end effector has
        stalled (moved under 2 mm in 8 steps: blocked by contact, or at the arm's reach). ``still``: also wait until
        the end effector has come to rest (under 1.5 mm a step), so that the next phase starts without overshoot.
        Returns whether it got there."""
        self.phase, self.t_phase = name, 0
        if rot is not None:
            self._rot = rot
        if gripper is not None:
            self._grip = gripper
        trail = []
        for t in range(max_steps):
            goal = np.asarray(target() if callable(target) else target, float)
            eef = self._eef()
            trail.append(eef)
            if t >= min_steps:
                if until is not None and until():
                    return True
                rot_err = np.linalg.norm(_axis_angle(self._rot @ self._ee_rot().T))
                at_rest = not still or (len(trail) > 1 and np.linalg.norm(eef - trail[-2]) < 0.0015)
                if until is None and np.linalg.norm(goal - eef) < tol and rot_err < rot_tol and at_rest:
                    return True
                if tol > 0 and t >= min_steps + 8 and np.linalg.norm(eef - trail[-9]) < 0.002:
                    return False
            self.t_phase = t + 1
            g = self._grip() if callable(self._grip) else self._grip
            yield self._action(goal, self._rot, g, self.speed if speed is None else speed)
        return False

    def _hold(self, name: str, steps: int, gripper=None):
        """Stay where the end effector is (e.g. while the gripper opens or closes)."""
        here = self._eef()
        yield from self._move(name, here, gripper=gripper, min_steps=steps, max_steps=steps, tol=0.0)

    # -- shared pieces ---------------------------------------------------------------------------------------------
    def _pick(self, obj: str, offset: np.ndarray, rot: np.ndarray = R_DOWN, lift_z: float = 1.10,
              approach: float = 0.08, open_level: float | None = None, tries: int = 2,
              transit_z: float | None = None,
              back: np.ndarray = np.array([0.0, 0.0, 1.0])):
        """Grasp ``obj`` with the eef at ``obj origin + offset``, coming in along ``-back`` (top-down by default)
        from ``approach`` m away, then back out the same way and lift to ``lift_z``. ``transit_z``: first go over the
        approach point at that height. ``open_level``: come in part-open (``_grip_to``), not fully open. Returns
        whether the object is held (re-tries once where the grasp missed)."""
        grasp = lambda: self._body(obj) + offset
        pre = lambda: grasp() + approach * back
        if transit_z is not None:
            yield from self._move("transit", lambda: np.r_[pre()[:2], transit_z], OPEN, rot, tol=0.015,
                                  max_steps=80)
        for attempt in range(tries):
            pre_grip = OPEN if open_level is None else self._grip_to(open_level)
            yield from self._move("approach", pre, pre_grip, rot, tol=0.012, max_steps=100)
            yield from self._move("descend", grasp, None, tol=0.006, max_steps=50, speed=0.5)
            yield from self._hold("close", 10, CLOSED)
            if self._grasping(obj):
                break
            yield from self._move("regrasp", self._eef() + 0.03 * back, OPEN, tol=0.01, max_steps=15)
        if back[2] < 0.99:
            yield from self._move("withdraw", self._eef() + approach * back, CLOSED, tol=0.015, max_steps=30)
        yield from self._move("lift", lambda: np.r_[self._eef()[:2], lift_z], CLOSED, tol=0.02, max_steps=60)
        return self._grasping(obj)

    def _place(self, obj: str, target, lift_z: float, drop: float = 0.01, speed: float = 1.0):
        """Carry the held ``obj`` so that its origin reaches ``target()`` + ``drop`` m, open, and back off up.
        The object-to-gripper offset is measured once the object hangs in the grasp."""
        off = self._body(obj) - self._eef()
        above = lambda: np.r_[(target() - off)[:2], lift_z]
        yield from self._move("carry", above, CLOSED, tol=0.015, max_steps=120, speed=speed)
        off = self._body(obj) - self._eef()  # again, after the swing of the carry
        yield from self._move("lower", lambda: target() + [0, 0, drop] - off, CLOSED, tol=0.006, max_steps=80,
                              speed=0.5)
        yield from self._hold("release", 8, OPEN)
        yield from self._move("retreat", lambda: np.r_[self._eef()[:2], lift_z], OPEN, tol=0.02, max_steps=30)


# The bowl is grasped by its rim at the +y side (9.4-10.8 cm across: too wide for the 7.7 cm gripper): one finger
# inside, one outside, the pads at the rim's height (the bowl's origin is its bottom, the rim 5 cm above it).
BOWL_RIM_GRASP = np.array([0.0, 0.048, 0.032])
BOTTLE_NECK_GRASP = np.array([0.0, 0.0, 0.121])  # the bottle's origin is its bottom, its top 15.8 cm above


@dataclass
class PickPlaceExpert(ScriptedExpert):
    """Pick ``obj`` top-down, carry it at ``lift_z`` and set its origin down at ``_target()`` (+ ``drop``)."""

    obj: str = ""
    grasp_offset: tuple = (0.0, 0.0, 0.0)
    lift_z: float = 1.10
    drop: float = 0.01

    # where the object's origin is set down: a MuJoCo body or site of the scene ("body:plate_1", "site:..."), plus
    # `target_offset` (m, world frame)
    target: str = ""
    target_offset: tuple = (0.0, 0.0, 0.0)

    def _target(self) -> np.ndarray:
        kind, name = self.target.split(":", 1)
        return {"body": self._body, "site": self._site}[kind](name) + np.array(self.target_offset)

    def _script(self):
        yield from self._pick(self.obj, np.array(self.grasp_offset), lift_z=self.lift_z)
        yield from self._place(self.obj, self._target, self.lift_z, self.drop)


@dataclass
class BowlOnPlateExpert(PickPlaceExpert):
    """"put the bowl on the plate": LIBERO's On(bowl, plate) is the bowl's origin within 3 cm of the plate's (xy),
    not below it, the two in contact."""

    task: str = "put_the_bowl_on_the_plate"
    obj: str = "akita_black_bowl_1"
    grasp_offset: tuple = tuple(BOWL_RIM_GRASP)
    lift_z: float = 1.05
    target: str = "body:plate_1"
    target_offset: tuple = (0.0, 0.0, 0.005)


@dataclass
class BowlOnStoveExpert(PickPlaceExpert):
    """"put the bowl on the stove": On(bowl, flat_stove_1_cook_region) is the bowl's origin within the region's
    7.5 x 7.5 cm box over the burner (0-10 cm above its plate) and the bowl touching the stove."""

    task: str = "put_the_bowl_on_the_stove"
    obj: str = "akita_black_bowl_1"
    grasp_offset: tuple = tuple(BOWL_RIM_GRASP)
    lift_z: float = 1.06
    target: str = "site:flat_stove_1_cook_region"
    target_offset: tuple = (0.0, 0.0, 0.028)  # the burner's top is 2.5 cm above the region's site


@dataclass
class BowlOnCabinetExpert(PickPlaceExpert):
    """"put the bowl on top of the cabinet": On(bowl, wooden_cabinet_1_top_side) is the bowl's origin over the
    cabinet's top (12.5 x 9.4 cm half extents), up to 10 cm above it, the bowl touching the cabinet."""

    task: str = "put_the_bowl_on_top_of_the_cabinet"
    obj: str = "akita_black_bowl_1"
    grasp_offset: tuple = tuple(BOWL_RIM_GRASP)
    lift_z: float = 1.25
    target: str = "site:wooden_cabinet_1_top_side"
    target_offset: tuple = (0.0, 0.02, 0.003)


@dataclass
class CreamCheeseInBowlExpert(PickPlaceExpert):
    """"put the cream cheese in the bowl": On(cream_cheese, bowl) is the cheese's origin within 3 cm of the bowl's
    (xy), not below it, the two in contact. The 8.2 x 4.2 x 1.8 cm box is grasped across its 4.2 cm width."""

    task: str = "put_the_cream_cheese_in_the_bowl"
    obj: str = "cream_cheese_1"
    grasp_offset: tuple = (0.0, 0.0, -0.002)
    lift_z: float = 1.05
    drop: float = 0.03
    target: str = "body:akita_black_bowl_1"
    target_offset: tuple = (0.0, 0.0, 0.02)


@dataclass
class BottleOnCabinetExpert(PickPlaceExpert):
    """"put the wine bottle on top of the cabinet": the bottle's origin (its bottom) over the cabinet's top, up to
    10 cm above it, touching the cabinet. Grasped by the neck (1.4 cm across), carried upright."""

    task: str = "put_the_wine_bottle_on_top_of_the_cabinet"
    obj: str = "wine_bottle_1"
    grasp_offset: tuple = tuple(BOTTLE_NECK_GRASP)
    lift_z: float = 1.30
    target: str = "site:wooden_cabinet_1_top_side"
    target_offset: tuple = (0.0, 0.02, 0.003)


@dataclass
class OpenDrawerExpert(ScriptedExpert):
    """"open the <level> drawer of the cabinet": LIBERO's Open is the drawer's slide joint below -0.14 (its range
    -0.16..0.01). The handle bar (1.6 x 1.6 cm, 2 cm in front of the drawer face) is grasped from the front with the
    gripper pointing horizontally into the cabinet, fingers closing along z (a top-down grasp does not fit: the inner
    finger would need the 1.6 cm gap behind the bar), then pulled straight out along the slide."""

    task: str = "open_the_middle_drawer_of_the_cabinet"
    level: str = "middle"
    cabinet: str = "wooden_cabinet_1"
    pull: float = 0.175  # m of pull commanded (the drawer stops at 0.16)
    open_below: float = -0.15  # joint value at which the pull stops (LIBERO: open below -0.14)
    pitch: float = np.radians(10)  # the gripper's tilt below horizontal
    roll: float = np.radians(20)  # and its turn about its own pointing axis

    def _joint(self) -> str:
        return f"{self.cabinet}_{self.level}_level"

    def _drawer(self) -> tuple[np.ndarray, np.ndarray]:
        """The handle bar's centre and the drawer's opening direction (world), from the model."""
        m, d = self._sim.model, self._sim.data
        j = m.joint_name2id(self._joint())
        body = m.jnt_bodyid[j]
        axis = d.xmat[body].reshape(3, 3) @ m.jnt_axis[j]
        out = -axis / np.linalg.norm(axis)  # the joint opens towards negative values
        geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == body and m.geom_contype[g]]
        handle = max(geoms, key=lambda g: float(d.geom_xpos[g] @ out))  # the geom sticking out furthest
        return np.array(d.geom_xpos[handle]), out

    def _opening(self) -> float:
        return float(self._sim.data.get_joint_qpos(self._joint()))

    def _open_drawer(self):
        handle, out = self._drawer()
        # The hand is 20 cm long along the closing axis and ends 3 cm behind the fingertips' site: pointing into the
        # cabinet horizontally with fingers closing along z, it would touch the plate below the middle drawer's
        # handle and, tilted further down, the top drawer's handle above it. Pointing 10 deg down and rolled 20 deg
        # about the pointing axis it clears both by about 7 mm; the square bar still fits between the pads.
        point = -out * np.cos(self.pitch) + np.array([0.0, 0.0, -np.sin(self.pitch)])
        rot = _pointing(point) @ _rot_z(self.roll)
        grasp = lambda: self._drawer()[0] + PAD_BACK * point  # the pads' centre on the bar
        yield from self._move("to_handle", lambda: grasp() - 0.08 * point, self._grip_to(0.3), rot, tol=0.006,
                              rot_tol=0.05, max_steps=100, still=True)
        yield from self._move("insert", grasp, None, tol=0.005, max_steps=40, speed=0.4)
        yield from self._hold("grasp", 10, CLOSED)
        start = self._eef()
        yield from self._move("pull", start + self.pull * out, CLOSED, tol=0.005, max_steps=80, speed=0.5,
                              until=lambda: self._opening() < self.open_below)
        yield from self._hold("release", 8, OPEN)
        yield from self._move("back_off", self._eef() - 0.06 * point + [0, 0, 0.03], OPEN, tol=0.015,
                              max_steps=30)

    def _script(self):
        yield from self._open_drawer()


@dataclass
class TopDrawerBowlExpert(OpenDrawerExpert):
    """"open the top drawer and put the bowl inside": LIBERO's In(bowl, wooden_cabinet_1_top_region) is the bowl's
    origin inside the region's box (10.2 x 7.6 cm half extents, -4..+3 cm in z), which rides with the drawer. Open the
    top drawer as above, then pick the bowl by its rim and set it into the drawer's open part.

    The open drawer's corner hangs over the bowl (its floor 10 cm above the bowl's rim): a vertical gripper would hit
    it with its 20 cm hand on the way down or up. So the rim is grasped with the gripper pointing 45 deg down towards
    the bowl's centre (-y), coming in and backing out along that axis: the hand then leans away from the drawer."""

    task: str = "open_the_top_drawer_and_put_the_bowl_inside"
    level: str = "top"
    bowl: str = "akita_black_bowl_1"
    lift_z: float = 1.25  # carried with its bottom 4 cm or more over the open drawer's front wall (1.12)
    transit_z: float = 1.22
    drop: float = 0.01
    tilt: float = np.radians(45)
    rim_grasp: tuple = (0.0, 0.049, 0.037)

    def _target(self) -> np.ndarray:
        _, out = self._drawer()
        # The region's centre is the drawer's; 0.5 cm further in keeps the held rim's outer finger off the drawer's
        # front wall. The drawer's floor is 2.7 cm below the region's centre.
        return self._site(f"{self.cabinet}_{self.level}_region") - 0.005 * out + [0.0, 0.0, -0.022]

    def _script(self):
        yield from self._open_drawer()
        point = np.array([0.0, -np.sin(self.tilt), -np.cos(self.tilt)])
        rot = _pointing(point)
        yield from self._move("reorient", np.r_[self._eef()[:2] + [-0.03, 0.05], self.transit_z], OPEN, rot,
                              tol=0.02, rot_tol=0.1, max_steps=40)
        # Half open: fully open, the lower (outer) finger would reach the table before the pads reach the rim.
        yield from self._pick(self.bowl, np.array(self.rim_grasp), rot, lift_z=self.lift_z, transit_z=self.transit_z,
                              back=-point, open_level=0.0)
        yield from self._place(self.bowl, self._target, self.lift_z, self.drop)

@dataclass
class PushPlateExpert(ScriptedExpert):
    """"push the plate to the front of the stove": On(plate, main_table_stove_front_region) is the plate's origin
    within the region's 4 x 4 cm half extents (over the table, in contact with it).

    Pushed from inside: the closed fingers stand on the plate's floor and press outwards and down against the inner
    slope of its rim (22 deg) on the side facing the next waypoint; the plate slides along (from outside, the
    fingers ride over or under the rim's thin edge, and the wrist meets the cabinet's top handle behind the plate).
    The cream cheese sits just in front of the region, between it and the plate: the plate goes round it on its
    right (+x), up (+y), then left (-x)."""

    task: str = "push_the_plate_to_the_front_of_the_stove"
    plate: str = "plate_1"
    cheese: str = "cream_cheese_1"
    region: str = "main_table_stove_front_region"
    floor_z: float = 0.908  # the plate's floor (its top, at the centre)
    press_z: float = 0.908  # eef target height: fingertips 1 cm into the plate's floor, pressing down
    reach: float = 0.045  # how far from the plate's centre, towards the waypoint, the fingers are driven
    press_z_left: float = 0.909
    reach_left: float = 0.045
    facing: tuple = (-1.0, 0.0)  # where the pads face, all along (turning on the plate drags it)
    clearance: float = 0.012  # between the plate's rim and the cheese when going round it
    max_push_steps: int = 100
    drag_speed: float = 0.7

    def _waypoints(self) -> list[np.ndarray]:
        """Round the cheese: to its right, up to just past it (still inside the region's y range: the cheese's far
        edge is 1.7-3.9 cm short of the region's), then left to the region's centre."""
        region = self._site(self.region)[:2]
        cheese = self._body(self.cheese)[:2]
        rim = 0.067
        x_right = cheese[0] + 0.041 + rim + self.clearance  # the cheese is 8.2 x 4.2 cm, long side along x
        y_up = float(np.clip(cheese[1] + 0.021 + rim + self.clearance, region[1], region[1] + 0.035))
        x_a = max(self._body(self.plate)[0], x_right)
        return [np.array([x_a, cheese[1] - 0.021 - rim - self.clearance]), np.array([x_a, y_up]),
                np.array([region[0], y_up])]

    def _drag_rot(self, u: np.ndarray) -> np.ndarray:
        """Pointing down, the fingers' closing axis across ``u``: then the pads (friction 2, the fingers' bodies 1)
        face the rim. Of the two such yaws, the one nearer the current orientation."""
        yaw = np.arctan2(u[1], u[0])
        options = [_rot_z(yaw + k * np.pi) @ R_DOWN for k in (0, 1)]
        cur = self._ee_rot()
        return min(options, key=lambda r: np.linalg.norm(_axis_angle(r @ cur.T)))

    def _drag_to(self, name: str, waypoint: np.ndarray, tol: float, press_z: float, reach: float, facing=None,
                 fresh: bool = False):
        """Drag the plate's origin to ``waypoint`` (xy) within ``tol``, the fingers pressed down to ``press_z`` and
        driven ``reach`` m from the plate's centre towards the waypoint; returns whether it got there. ``facing``:
        the direction the pads face (default: towards the waypoint). ``fresh``: start from the plate's centre
        (lift the fingers out and set them down again): dragged across the floor to the other side of the rim, the
        fingers drag the plate along with them."""
        plate = lambda: self._body(self.plate)[:2]
        d0 = waypoint - plate()
        if np.linalg.norm(d0) < tol:
            return True
        rot = self._drag_rot(np.asarray(facing if facing is not None else d0 / np.linalg.norm(d0), float))
        for attempt in range(3):
            if np.linalg.norm(waypoint - plate()) < tol:
                return True
            inside = np.linalg.norm(self._eef()[:2] - plate()) < 0.03 and self._eef()[2] < press_z + 0.03
            if attempt or fresh or not inside:  # in from above, onto the plate's floor
                yield from self._move(f"{name}_above", lambda: np.r_[plate(), press_z + 0.035], CLOSED, rot,
                                      tol=0.01, rot_tol=0.1, max_steps=60, still=attempt == 0 and not fresh)
                yield from self._move(f"{name}_down", lambda: np.r_[plate(), press_z], CLOSED, tol=0.006,
                                      max_steps=30, speed=0.6)
            elif np.linalg.norm(_axis_angle(rot @ self._ee_rot().T)) > 0.1:  # turn on the spot, just off the floor
                yield from self._move(f"{name}_turn", lambda: np.r_[plate(), self.floor_z + 0.012], CLOSED, rot,
                                      tol=0.01, rot_tol=0.1, max_steps=40)
            gaps = []
            for t in range(self.max_push_steps):
                d = waypoint - plate()
                gaps.append(np.linalg.norm(d))
                if gaps[-1] < tol:
                    return True
                if np.linalg.norm(self._eef()[:2] - plate()) > 0.06:  # lost the plate: back in from above
                    break
                if t >= 10 and gaps[-11] - gaps[-1] < 0.006:  # the fingers climbed onto the rim: set them again
                    break
                self.phase, self.t_phase = name, t + 1
                u = d / np.linalg.norm(d)
                yield self._action(np.r_[plate() + u * reach, press_z], self._rot, CLOSED, self.drag_speed)
            else:
                return False
            yield from self._move(f"{name}_up", self._eef() + [0, 0, 0.03], CLOSED, tol=0.01, max_steps=15)
        return False

    def _script(self):
        right, up, left = self._waypoints()
        # Up (+y) the fingers drag best lightly pressed and deep in the rim's slope, left (-x) pressed harder and
        # nearer the slope's foot (else they climb the slope onto the rim). The pads face +y for both legs up.
        yield from self._drag_to("push0", right, 0.015, self.press_z, self.reach, facing=self.facing)
        yield from self._drag_to("push1", up, 0.006, self.press_z, self.reach, facing=self.facing)
        yield from self._move("lift", self._eef() + [0, 0, 0.03], CLOSED, tol=0.01, max_steps=10)
        yield from self._drag_to("push2", left, 0.01, self.press_z_left, self.reach_left, facing=self.facing,
                                 fresh=True)
        yield from self._move("up", self._eef() + [0, 0, 0.06], CLOSED, tol=0.01, max_steps=20)

def _rot_x(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


@dataclass
class BottleOnRackExpert(ScriptedExpert):
    """"put the wine bottle on the rack": On(wine_bottle, wine_rack_1_top_region) is the bottle's origin (its
    bottom) in the region's box on the rack's upper shelf, which slopes up 27 deg towards -y with a lip at its low
    edge: 0-10 cm upslope of the lip, within 2.2 cm of the shelf's plane, within 10 cm along x; the bottle touching
    the rack. That is the bottle lying along x on the shelf against the lip.

    Grasp the neck top-down, lift, turn the gripper to point along -x, back towards the robot (pointing away from
    it, +x, is past the wrist's joint range): the bottle then lies along x, its bottom towards the robot, and the
    hand is beyond the shelf's +x end. Rolled so that the fingers lie parallel to the sloping shelf, it lets the
    bottle go a few cm above the shelf, upslope of the lip: the bottle drops and rolls against the lip."""

    task: str = "put_the_wine_bottle_on_the_rack"
    bottle: str = "wine_bottle_1"
    region: str = "wine_rack_1_top_region"
    lift_z: float = 1.32
    release: tuple = (-0.01, -0.03, 0.05)  # the bottle's bottom at release, from the region's centre (world frame)

    def _script(self):
        yield from self._pick(self.bottle, BOTTLE_NECK_GRASP, lift_z=self.lift_z)
        shelf = np.array(self._sim.data.get_site_xmat(self.region))[:, 2]  # the shelf's upslope direction
        roll = np.arctan2(-shelf[2], -shelf[1])  # turn the hand's long axis (world y once pointing +x) along it
        rot = _rot_x(roll) @ _rot_y(np.pi / 2) @ R_DOWN
        yield from self._move("turn", lambda: np.r_[self._eef()[:2], self.lift_z], CLOSED, rot, tol=0.03,
                              rot_tol=0.08, max_steps=60)
        target = lambda: self._site(self.region) + np.array(self.release)
        off = self._body(self.bottle) - self._eef()
        yield from self._move("carry", lambda: target() - off + [0, 0, 0.06], CLOSED, tol=0.015, max_steps=80,
                              speed=0.6)
        off = self._body(self.bottle) - self._eef()
        yield from self._move("lower", lambda: target() - off, CLOSED, tol=0.008, max_steps=40, speed=0.3)
        yield from self._hold("release", 8, OPEN)
        yield from self._move("retreat", self._eef() + [0.08, 0.0, 0.06], OPEN, tol=0.02, max_steps=30)


def goal_suite():
    """hf-libero's LIBERO-Goal benchmark, set up offline first; a task's id is its index in ``.tasks``."""
    from lerobot_psg.sim.libero_offline import setup_libero_offline

    setup_libero_offline()
    from libero.libero import benchmark

    return benchmark.get_benchmark_dict()["libero_goal"]()


def make_goal_env(task: str, cameras: bool = False, image_size: int = 128):
    """LIBERO's own env of a LIBERO-Goal task (hf-libero's benchmark API), and the task's init states."""
    import os

    suite = goal_suite()
    from libero.libero import get_libero_path
    from libero.libero.envs import OffScreenRenderEnv
    from libero.libero.envs.env_wrapper import ControlEnv

    from lerobot.envs.libero import get_task_init_states  # torch .pruned_init files (weights_only=False)

    task_id = [t.name for t in suite.tasks].index(task)
    t = suite.get_task(task_id)
    bddl = os.path.join(get_libero_path("bddl_files"), t.problem_folder, t.bddl_file)
    if cameras:  # what LeRobot's LiberoEnv builds: both cameras
        env = OffScreenRenderEnv(bddl_file_name=bddl, camera_heights=image_size, camera_widths=image_size)
    else:  # physics and controller only: about 0.02 CPU-s a step instead of 0.25-0.5 with both cameras
        env = ControlEnv(bddl_file_name=bddl, use_camera_obs=False, has_offscreen_renderer=False,
                         has_renderer=False)
    return env, get_task_init_states(suite, task_id), t.language


EXPERTS = {
    "open_the_middle_drawer_of_the_cabinet": OpenDrawerExpert,
    "open_the_top_drawer_and_put_the_bowl_inside": TopDrawerBowlExpert,
    "push_the_plate_to_the_front_of_the_stove": PushPlateExpert,
    "turn_on_the_stove": TurnOnStoveExpert,
    "put_the_bowl_on_the_plate": BowlOnPlateExpert,
    "put_the_bowl_on_the_stove": BowlOnStoveExpert,
    "put_the_bowl_on_top_of_the_cabinet": BowlOnCabinetExpert,
    "put_the_cream_cheese_in_the_bowl": CreamCheeseInBowlExpert,
    "put_the_wine_bottle_on_top_of_the_cabinet": BottleOnCabinetExpert,
    "put_the_wine_bottle_on_the_rack": BottleOnRackExpert,
}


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


def make_lerobot_goal_env(task_id: int, image_hw: tuple[int, int] = (128, 128), episode_length: int = 300,
                          camera_name: str = "agentview_image,robot0_eye_in_hand_image"):
    """LeRobot's own env of LIBERO-Goal task ``task_id`` as lerobot-eval builds it (make_env: a 1-env SyncVectorEnv
    of ``lerobot.envs.libero.LiberoEnv``, both cameras by default), and its config, whose env processors turn the
    env's observations into what a policy gets."""
    from lerobot_psg.sim.libero_offline import setup_libero_offline

    setup_libero_offline()  # before LeRobot's libero module imports LIBERO
    from lerobot.envs.configs import LiberoEnv
    from lerobot.envs.factory import make_env

    cfg = LiberoEnv(task="libero_goal", task_ids=[task_id], observation_height=image_hw[0],
                    observation_width=image_hw[1], episode_length=episode_length, camera_name=camera_name)
    return make_env(cfg, n_envs=1, use_async_envs=False)["libero_goal"][task_id], cfg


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
        suite = goal_suite()
        task_id = [t.name for t in suite.tasks].index(args.task)
        language = suite.get_task(task_id).language
        env, _ = make_lerobot_goal_env(task_id, (args.image_size, args.image_size), args.max_steps)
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
