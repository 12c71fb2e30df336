"""Low-rigidity arm grasping objects by visual feedback (the paper's MyCobot experiment).

The paper's section "Visual Feedback of Low-Rigidity Robot Considering Temporal Body Change".

The robot (MJCF in `assets/arm.xml`): a 6-joint arm on a table, about 1.4 times a MyCobot 280 (shoulder 0.16 m
up, upper arm 0.20 m, forearm 0.18 m, 0.13 m from the wrist pitch axis to the grasp point), with a parallel
gripper whose two coupled fingers open 52 mm. Joints (`JOINTS`): base yaw, shoulder, elbow and wrist pitch, wrist
tilt, tool roll. Every joint is a position servo of low stiffness (20, 60, 2.5, 4, 2, 2 N m/rad), the elbow the
softest, as a plastic arm's are: the arm sags under gravity and under what it holds, so the same joint targets
put the gripper somewhere else than a rigid model says. A fixed camera in front of the table looks down at the
workspace (64x64 RGB by default, `size`): the table, the arm, the gripper and the object, an orange box.

Signals, as the paper's: s = z, the camera's frame (observation `"camera"`, `(H, W, 3)` uint8, which an
autoencoder turns into the image latent z) and no numeric state (observation `"state"`, length 0); u = theta_ref
(action, 7 values, float32): the six joint targets (rad, `THETA_LOW`..`THETA_HIGH`, clipped inside) and the
gripper, 0 = open, 1 = closed (closed from `GRIPPER_CLOSED` up). One step is one control period of 1 s (the
paper's 1 Hz): 250 physics steps of 4 ms, the servos' set points moving to the new targets over the first 0.5 s.

The sag (measured, c2-j0): the rigid inverse kinematics' joint targets (`inverse_kinematics`) for a point 0.10 m
over the table leave the grasp point 63-73 mm short of it, towards the base, 0.17-0.33 m out (2.0-2.5 mm more
holding the 54 g L-25), the tool tilted 14-19 degrees. The trial's script knows how far the arm drops, not how far
it falls short (`GRASP_SAG`): at its grasp the grasp point is 33-71 mm short, 7-19 degrees tilted.

Objects (`OBJECTS`, reset option `object`, drawn if absent): the paper's L-25, L-15, S-25 and S-15, boxes 110 mm
(L) or 65 mm (S) long and 35 or 21 mm wide (the paper's 25 and 15 mm scaled by 1.4), 35 mm high.

Conditions, `c<camera>-j<joints>` (`CONDITIONS`: c1, c2, c3 with j0, j1). j1 offsets every joint's calibration
by `JOINT_OFFSET` = 3 degrees (the servo holds theta_ref + offset, signs `OFFSET_SIGNS`): the same commands put the
gripper 20-24 mm elsewhere over the table at a grasp (and 8-9 mm higher). The cameras c1, c2, c3 sit
`CAMERA_SHIFT` = 25 mm apart along x (c2 where the CAD model puts it): an object moves by 2.5-3.8 pixels in a 64x64
frame from one to the next. The paper used 2 degrees and 10 mm on a real MyCobot; here both are large enough to
decide a grasp (below). Unseen: c2-j0.5 (half j1's offsets) and c4-j0 (the camera 25 mm beyond c3). c2-j0 is the
calibrated robot (`NOMINAL_CONDITION`).

Phenomenon. A compliant arm does not grasp an object by reaching where it sees it, but the joint targets that put
an object down reach it again, and the paper collects its data so, without a person (scenario `place`, the
default). At reset the robot holds the object at home, takes it to a spot drawn from the safe set `TARGET_RANGE`
(`placement_commands`), puts it down and goes home; the recorded trial then reaches for it with the same joint
targets, grasps it and brings it home: `trial_commands(target)`, `EPISODE_STEPS` = 17 steps, in `info["plan"]` at
reset. `collection_policy(seed)` is that trial as a `policy(s, k) -> u` for the episode that `reset(seed=seed)`
starts (`episode_target(seed)` is its spot), so a recorder that seeds episode i with `seed + i` can drive it:
`collect(..., lambda i: arm.collection_policy(seed + i), seed=seed)`. Measured: all of 120 such trials grasp (5 per
object and condition; the object's long axis turns by at most 3 degrees). The rigid baseline (`rigid_target`: the
object located in the frame with the nominal camera model, `locate_object`, 1 mm off in c2; then the same trial for
that spot) falls short by the sag: in c2-j0 none of 16 grasp, and in 7 of them the fingers never touch the
object; in c1-j0, whose camera makes the object look 25 mm further out, 8 of 16 grasp; in the other four
conditions none. The offsets decide a grasp too: c2-j1's trials miss in c2-j0 (14 of 16 fail), and
`oracle_target` (a perfect model of a condition) grasps every object in c2-j0 believing c2-j0, none believing
c3-j1 (the paper's Wrong PB). A grasp that falls short is forgiven more than one that overshoots: a finger landing
on the object lets the arm rest on it, and the arm, no longer sagging, springs out over it; so c2-j0's trials still
grasp in c2-j1 (14 of 16), and a belief of c1-j0 in c2-j0 grasps 7 of 8.

Scenarios (`options["scenario"]`): `place` (default; `options["target"]`, a `Grasp` or (x, y, psi), is the spot,
drawn if absent), `given` (the object put straight onto the table at `options["object_pose"]` = (x, y, yaw), the
arm at home: objects at chosen spots, as in the paper's evaluation) and `hold` (the arm at home holding the
object). Bad options raise `ValueError` naming the known ones.

`info` holds `condition`, `object`, `time` (s since the first observation), `theta` (the joints' true angles,
rad), `gripper_closed`, `grasp_pos` (the grasp point between the fingers, world, m), `object_pos`, `object_quat`,
`object_yaw` (the object's pose; yaw of its width axis, rad), `object_start` (x, y, yaw at the first observation),
`target` (the placement spot, place only), `camera_pos`, and the grasp's ground truth, read at the end of a trial:
`touched` (the gripper touched the object since the first observation), `held` (the closed fingers both touch it
and its underside is `LIFTED` above the table), `rotation` (degrees its long axis turned against the gripper since
the fingers began to close) and `outcome`: `succeeded` (held), `rotated` (held, turned more than `ROTATED_DEG`)
or `failed`, as the paper counts them. At reset, `plan` is the trial's commands `(17, 7)` (place only).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from typing import Any, ClassVar, NamedTuple

import gymnasium
import mujoco
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding

from dpmpb.errors import ConfigError
from dpmpb.tasks._mujoco import Rendering

CONTROL_PERIOD = 1.0
"""Seconds per env step (the paper's 1 Hz)."""
RAMP = 0.5
"""Seconds over which the servos move their set points from the last command to the new one (a speed limit, as a
MyCobot's `send_angles` has): a step's joint command is reached smoothly and the arm rests by the step's end."""

JOINTS = ("j1", "j2", "j3", "j4", "j5", "j6")
"""Arm joints, base to tool: base yaw, shoulder, elbow, wrist pitch, wrist tilt, tool roll."""

THETA_LOW = np.array([-1.0, -0.6, 0.3, 0.0, -0.5, -1.2, 0.0])
THETA_HIGH = np.array([1.0, 1.4, 2.5, 2.2, 0.5, 1.2, 1.0])
"""Range of the command theta_ref (6 joint targets in rad, then the gripper 0 = open .. 1 = closed)."""

GRIPPER_CLOSED = 0.5
"""A gripper command at or above this closes the gripper; below it opens (the data only holds 0 and 1)."""

# Nominal (rigid, CAD) geometry of the arm, as in assets/arm.xml: shoulder height above the table, upper arm and
# forearm lengths, and the distance from the wrist pitch axis to the grasp point (between the fingers, 15 mm above
# their tips) along the tool axis.
SHOULDER_Z = 0.16
UPPER_ARM = 0.20
FOREARM = 0.18
TOOL = 0.13


@dataclass(frozen=True)
class Block:
    """A graspable box: its long side `length` along its local y, its `width` (across the grasp) along x, m, kg."""

    length: float
    width: float
    height: float
    mass: float


_SCALE = 1.4  # the paper's MyCobot objects scaled to this arm (about 1.4 times a MyCobot 280)
_HEIGHT = 0.035
_DENSITY = 400.0  # kg/m^3, light wood


def _block(length: float, width: float) -> Block:
    return Block(length, width, _HEIGHT, _DENSITY * length * width * _HEIGHT)


OBJECTS = {
    "L-25": _block(0.11, 0.025 * _SCALE),
    "L-15": _block(0.11, 0.015 * _SCALE),
    "S-25": _block(0.065, 0.025 * _SCALE),
    "S-15": _block(0.065, 0.015 * _SCALE),
}
"""The paper's four objects: long (L) or short (S), 25 or 15 mm wide (scaled by 1.4 to this arm)."""


class Grasp(NamedTuple):
    """Where a top-down grasp aims.

    The grasp point's (x, y) on the table (m) and `psi`, the closing axis's angle from the radial direction (rad,
    counter-clockwise seen from above).
    """

    x: float
    y: float
    psi: float


def inverse_kinematics(x: float, y: float, z: float, psi: float = 0.0) -> np.ndarray:
    """Joint angles `(6,)` of the NOMINAL rigid arm that put the grasp point at (x, y, z) (m).

    The tool points straight down, its closing axis at `psi` from the radial direction, the elbow up. A point out
    of reach raises `ValueError`.
    """
    r = math.hypot(x, y)
    wx, wz = r, z + TOOL - SHOULDER_Z  # the wrist pitch axis, relative to the shoulder, in the arm's plane
    dd = wx * wx + wz * wz
    c3 = (dd - UPPER_ARM**2 - FOREARM**2) / (2 * UPPER_ARM * FOREARM)
    if not -1.0 <= c3 <= 1.0:
        raise ValueError(f"arm: ({x:.3f}, {y:.3f}, {z:.3f}) is out of reach")
    j3 = math.acos(c3)
    j2 = math.atan2(wx, wz) - math.acos((UPPER_ARM**2 + dd - FOREARM**2) / (2 * UPPER_ARM * math.sqrt(dd)))
    # The pitch joints sum to pi for a tool pointing down; the tool axis then points down, so a positive j6 turns
    # the closing axis clockwise seen from above.
    return np.array([math.atan2(y, x), j2, j3, math.pi - j2 - j3, 0.0, -psi])


# -- conditions ------------------------------------------------------------------------------------------------
JOINT_OFFSET = math.radians(3.0)
"""Calibration offset of every joint in `j1` (rad): the servo holds theta_ref + offset where j0 holds theta_ref.
The same commands then put the gripper 20-24 mm elsewhere over the table at a grasp."""
OFFSET_SIGNS = np.array([1.0, -1.0, 1.0, 1.0, -1.0, 1.0])
"""Direction of each joint's offset (the offset is JOINT_OFFSET times these). The shoulder's and the wrist tilt's
are reversed so that the six add up to a displacement of the gripper over the table: with the shoulder's forward,
the offset would mostly push the gripper down, where the table would stop it and take its weight, and a compliant
arm so supported springs back towards where it was aimed, which hides the offset at the grasp."""
CAMERA_SHIFT = 0.025
"""Distance (m) between camera positions c1, c2, c3, along the world x axis (away from the base): an object moves
by 2.5-3.8 pixels in a 64x64 frame."""
JOINT_CONDITIONS = {"j0": 0.0, "j0.5": JOINT_OFFSET / 2, "j1": JOINT_OFFSET}
"""Joint offset (rad, times `OFFSET_SIGNS`) of each joint state."""
CAMERA_CONDITIONS = {"c1": -CAMERA_SHIFT, "c2": 0.0, "c3": CAMERA_SHIFT, "c4": 2 * CAMERA_SHIFT}
"""Camera shift along x (m) from where the CAD model puts it, of each camera position."""
CONDITIONS = tuple(f"{c}-{j}" for c in ("c1", "c2", "c3") for j in ("j0", "j1"))
UNSEEN = ("c2-j0.5", "c4-j0")
DEFAULT_CONDITION = "c2-j0"
NOMINAL_CONDITION = "c2-j0"
"""The calibrated robot: its camera where the CAD model puts it, no joint offsets (what a rigid model assumes)."""


def parse_condition(name: str) -> tuple[float, float]:
    """(camera shift along x in m, joint offset in rad) of the condition `name`; ConfigError naming the known ones."""
    camera, _, joints = name.partition("-") if isinstance(name, str) else ("", "", "")
    if camera not in CAMERA_CONDITIONS or joints not in JOINT_CONDITIONS:
        known = ", ".join(CONDITIONS + UNSEEN)
        raise ConfigError(f"unknown arm condition {name!r}; conditions are {known}")
    return CAMERA_CONDITIONS[camera], JOINT_CONDITIONS[joints]


# -- the script: reach, grasp, return ---------------------------------------------------------------------------
GRASP_REST = 0.022
"""Height (m) of the grasp point over the table where the fingers close: their tips 7 mm above the table, so that
the tool, tilted 7-19 degrees by the sag, keeps them (nearly) clear of it."""
GRASP_SAG = (0.0134, 0.198, 0.89)
"""How far the empty arm sags at the grasp (m): c0 + c1 d + c2 d^2 with d the grasp's distance from the base less
0.2 m. The script commands the grasp point that much above `GRASP_REST`, so that it comes to rest there (fitted on
the unloaded arm in the nominal condition, 0.17-0.33 m from the base). It is all the script knows of the sag: it
leaves the horizontal part, which is larger, alone."""
LIFT = 0.06
"""Height (m) of the commanded grasp point above the grasp's, before and after the grasp: the open fingers pass
over the object on the way down, and a held object is lifted clear of the table."""
HOME = inverse_kinematics(0.12, 0.0, 0.20)
"""Joint targets of the home pose: the gripper high above the base, out of the way of the camera."""
EPISODE_STEPS = 17
"""Steps of a reach-grasp-return trial (the paper's about 17 at 1 Hz)."""


def _waypoints(target: Grasp) -> tuple[np.ndarray, np.ndarray]:
    """Joint targets `(6,)` above the grasp and at the grasp for `target`, in the nominal model."""
    r = math.hypot(target.x, target.y)
    sag = GRASP_SAG[0] + GRASP_SAG[1] * (r - 0.2) + GRASP_SAG[2] * (r - 0.2) ** 2
    above = inverse_kinematics(target.x, target.y, GRASP_REST + sag + LIFT, target.psi)
    at = inverse_kinematics(target.x, target.y, GRASP_REST + sag, target.psi)
    return above, at


def _ramp(a: np.ndarray, b: np.ndarray, n: int) -> list[np.ndarray]:
    return [a + (b - a) * (i + 1) / n for i in range(n)]


def trial_commands(target: Grasp) -> np.ndarray:
    """The reach-grasp-return trial for `target`: theta_ref `(EPISODE_STEPS, 7)`, one row per 1 s step.

    From home: 3 steps to above the target, 1 to rest there, 2 down to the grasp, 1 to rest open, 2 with the gripper
    closed, 2 up, 4 back home and 2 at home, closed. Rows are joint targets (rad) and the gripper (0 open, 1 closed).
    """
    above, at = _waypoints(target)
    joints = _ramp(HOME, above, 3) + [above] + _ramp(above, at, 2) + [at] * 3
    grip = [0.0] * 7 + [1.0] * 10
    joints += _ramp(at, above, 2) + _ramp(above, HOME, 4) + [HOME] * 2
    return np.column_stack([np.array(joints), grip])


def placement_commands(target: Grasp) -> np.ndarray:
    """How the robot puts down the object it holds at `target` (before a recorded trial): theta_ref `(9, 7)`.

    The same joint targets as `trial_commands` at the grasp, reached by the same way down, gripper closed until the
    object rests on the table; then it opens and the arm goes back home.
    """
    above, at = _waypoints(target)
    joints = _ramp(HOME, above, 2) + _ramp(above, at, 2) + [at, at] + [above] + _ramp(above, HOME, 2)
    grip = [1.0] * 5 + [0.0] * 4
    return np.column_stack([np.array(joints), grip])


TARGET_RANGE = {"yaw": (-0.5, 0.5), "r": (0.25, 0.33), "psi": (-0.35, 0.35)}
"""The safe set of placements: base yaw atan2(y, x) (rad), distance from the base (m) and closing-axis angle psi
(rad); any target in it keeps the object on the table, in the camera's view and clear of the base."""


def draw_target(rng: np.random.Generator) -> Grasp:
    """A placement drawn uniformly from `TARGET_RANGE`."""
    yaw = rng.uniform(*TARGET_RANGE["yaw"])
    r = rng.uniform(*TARGET_RANGE["r"])
    psi = rng.uniform(*TARGET_RANGE["psi"])
    return Grasp(r * math.cos(yaw), r * math.sin(yaw), psi)


# -- the simulation ---------------------------------------------------------------------------------------------
ROTATED_DEG = 10.0
"""A grasp whose object's long axis turned by more than this (degrees) against the gripper since the fingers began
to close counts as `rotated`: a finger hit the object's edge or end and swung it. (The data collection's grasps
turn it by at most 3 degrees; a closing axis 17 degrees off the object's turns it by 17-18.)"""
LIFTED = 0.01
"""Height (m) of the object's underside over the table above which a held object counts as lifted."""

OUTCOMES = ("succeeded", "rotated", "failed")
"""Grasp outcomes, as the paper counts them (`info["outcome"]`)."""
RESET_OPTIONS = ("object", "scenario", "target", "object_pose")
SCENARIOS = ("place", "given", "hold")
SETTLE = 1.5
"""Seconds the arm settles at home at reset before anything else happens."""
TABLE = ((-0.12, 0.46), (-0.3, 0.3))
"""Where an object can lie on the table: x and y ranges (m), clear of its edges."""


def build_model() -> mujoco.MjModel:
    """The compiled arm, table, camera and one box object (resized per episode by `ArmEnv.reset`)."""
    xml = resources.files("dpmpb.tasks").joinpath("assets", "arm.xml").read_text()
    spec = mujoco.MjSpec.from_string(xml)
    body = spec.worldbody.add_body(name="object", pos=[0.25, 0.0, _HEIGHT / 2])
    body.add_freejoint(name="object")
    block = OBJECTS["L-25"]
    body.add_geom(
        name="object",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[block.width / 2, block.length / 2, block.height / 2],
        mass=block.mass,
        rgba=[0.95, 0.35, 0.08, 1.0],
        condim=4,
        friction=[1.0, 0.005, 0.0001],
        contype=1,
        conaffinity=3,
    )
    return spec.compile()


def _fold(angle: float) -> float:
    """`angle` (rad) folded into [-pi/2, pi/2): a gripper's closing axis, or a box, is the same turned by pi."""
    return (angle + math.pi / 2) % math.pi - math.pi / 2


def _quat_yaw(quat: np.ndarray) -> float:
    w, x, y, z = quat
    return float(math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


class ArmEnv(Rendering, gymnasium.Env):
    """The low-rigidity arm as a Gymnasium environment; see the module docstring for signals and conditions.

    Args:
        condition: one of `CONDITIONS` or `UNSEEN` (any of `CAMERA_CONDITIONS` with any of `JOINT_CONDITIONS`).
        render_mode: `None` or `"rgb_array"`; the camera is rendered for the observation either way (headless
            machines need `MUJOCO_GL=egl`).
        size: (height, width) of the camera frame.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 1}

    def __init__(
        self, condition: str = DEFAULT_CONDITION, render_mode: str | None = None, size: tuple[int, int] = (64, 64)
    ):
        shift, offset = parse_condition(condition)
        self.condition = condition
        self.render_mode = render_mode
        self.RENDER_SIZE = (int(size[0]), int(size[1]))
        self.dt = CONTROL_PERIOD
        self.model = build_model()
        m = self.model
        # The offscreen buffer is the frame's size: a larger one costs rendering time for pixels nobody reads.
        m.vis.global_.offheight, m.vis.global_.offwidth = self.RENDER_SIZE
        self.data = mujoco.MjData(m)
        self._camera_id = m.camera("camera").id
        m.cam_pos[self._camera_id, 0] += shift
        self.offset = offset * OFFSET_SIGNS
        self._qpos = np.array([m.joint(j).qposadr[0] for j in JOINTS])
        self._act = np.array([m.actuator(j).id for j in JOINTS])
        self._gripper = m.actuator("gripper").id
        self._grip_open, self._grip_closed = m.actuator_ctrlrange[self._gripper]
        self._object_body = m.body("object").id
        self._object_geom = m.geom("object").id
        self._object_qpos = m.joint("object").qposadr[0]
        self._object_dof = m.joint("object").dofadr[0]
        self._fingers = ({m.geom(n).id for n in ("finger_l", "pad_l")}, {m.geom(n).id for n in ("finger_r", "pad_r")})
        self._gripper_geoms = self._fingers[0] | self._fingers[1]
        self._site = m.site("grasp").id
        self._n_sub = round(CONTROL_PERIOD / m.opt.timestep)
        self._n_ramp = round(RAMP / m.opt.timestep)
        self.object = "L-25"
        self.block = OBJECTS[self.object]
        self._set = HOME + self.offset
        self._closed = False
        self._touched = False
        self._close_pose: tuple[np.ndarray, np.ndarray] | None = None
        self._start = np.zeros(3)
        self.target: Grasp | None = None
        self.plan: np.ndarray | None = None
        h, w = self.RENDER_SIZE
        self.observation_space = spaces.Dict(
            {
                "state": spaces.Box(0.0, 0.0, shape=(0,), dtype=np.float32),
                "camera": spaces.Box(0, 255, shape=(h, w, 3), dtype=np.uint8),
            }
        )
        self.action_space = spaces.Box(THETA_LOW.astype(np.float32), THETA_HIGH.astype(np.float32), dtype=np.float32)

    # -- physics -----------------------------------------------------------------------------------------------
    def _set_object(self, name: str) -> None:
        """Give the object geom the size and mass of `name` (one model serves every object)."""
        m, block = self.model, OBJECTS[name]
        self.object, self.block = name, block
        half = np.array([block.width, block.length, block.height]) / 2
        m.geom_size[self._object_geom] = half
        m.geom_rbound[self._object_geom] = float(np.linalg.norm(half))
        m.geom_aabb[self._object_geom] = np.concatenate([np.zeros(3), half])
        m.body_mass[self._object_body] = block.mass
        m.body_inertia[self._object_body] = block.mass / 3.0 * (half[[1, 0, 0]] ** 2 + half[[2, 2, 1]] ** 2)
        mujoco.mj_setConst(m, self.data)

    def _contacts(self) -> tuple[bool, bool, bool]:
        """(object touches the gripper, touches the left finger, touches the right finger)."""
        d, obj = self.data, self._object_geom
        any_, left, right = False, False, False
        for i in range(d.ncon):
            g1, g2 = d.contact[i].geom1, d.contact[i].geom2
            if obj not in (g1, g2):
                continue
            other = g2 if g1 == obj else g1
            any_ |= other in self._gripper_geoms
            left |= other in self._fingers[0]
            right |= other in self._fingers[1]
        return any_, left, right

    def _simulate(self, u: np.ndarray) -> None:
        """One control period holding the command `u` `(7,)` (clipped), the set points ramped over RAMP."""
        u = np.clip(np.asarray(u, dtype=float), THETA_LOW, THETA_HIGH)
        closed = bool(u[6] >= GRIPPER_CLOSED)
        d = self.data
        if closed and not self._closed:
            self._close_pose = (
                d.site_xmat[self._site].reshape(3, 3).copy(),
                d.xmat[self._object_body].reshape(3, 3).copy(),
            )
        self._closed = closed
        d.ctrl[self._gripper] = self._grip_closed if closed else self._grip_open
        start, goal = self._set, u[:6] + self.offset
        chunk = 5
        for k in range(0, self._n_sub, chunk):
            d.ctrl[self._act] = start + (goal - start) * min(1.0, (k + chunk) / self._n_ramp)
            mujoco.mj_step(self.model, d, nstep=chunk)
            if not self._touched:  # a contact lasts many substeps: looking every 20 ms misses none that matter
                self._touched = self._contacts()[0]
        self._set = goal

    def _settle(self, seconds: float) -> None:
        mujoco.mj_step(self.model, self.data, nstep=round(seconds / self.model.opt.timestep))

    def _object_pose(self) -> tuple[np.ndarray, np.ndarray]:
        q = self.data.qpos[self._object_qpos : self._object_qpos + 7]
        return q[:3].copy(), q[3:].copy()

    def _put_object(self, pos, quat) -> None:
        self.data.qpos[self._object_qpos : self._object_qpos + 3] = pos
        self.data.qpos[self._object_qpos + 3 : self._object_qpos + 7] = quat
        self.data.qvel[self._object_dof : self._object_dof + 6] = 0.0
        mujoco.mj_forward(self.model, self.data)

    # -- outcome -----------------------------------------------------------------------------------------------
    def grasp_state(self) -> dict[str, Any]:
        """The grasp as it stands: `held`, `rotation` (degrees) and `outcome` (one of `OUTCOMES`).

        Held: the gripper is closed, both fingers touch the object and its underside is LIFTED above the table.
        Rotation: the angle between the object's long axis and where it would point had the object moved with the
        gripper, unturned, since the fingers began to close (0 before they ever closed).
        """
        d = self.data
        _, left, right = self._contacts()
        rot = d.xmat[self._object_body].reshape(3, 3)
        half = self.model.geom_size[self._object_geom]
        lowest = d.xpos[self._object_body, 2] - float(np.abs(rot[2]) @ half)
        held = self._closed and left and right and lowest > LIFTED
        rotation = 0.0
        if self._close_pose is not None:
            # Only the long axis counts: closing fingers also turn the object about it, to lie flat against pads that
            # the sagging arm holds tilted by up to 19 degrees; that is a grasp, not an object swung by its edge.
            grip0, obj0 = self._close_pose
            expected = d.site_xmat[self._site].reshape(3, 3) @ grip0.T @ obj0[:, 1]
            rotation = float(np.degrees(math.acos(np.clip(expected @ rot[:, 1], -1.0, 1.0))))
        outcome = ("rotated" if rotation > ROTATED_DEG else "succeeded") if held else "failed"
        return {"held": bool(held), "rotation": rotation, "outcome": outcome}

    def _info(self) -> dict[str, Any]:
        d = self.data
        pos, quat = self._object_pose()
        return {
            "condition": self.condition,
            "object": self.object,
            "time": float(d.time),
            "theta": d.qpos[self._qpos].copy(),
            "gripper_closed": self._closed,
            "grasp_pos": d.site_xpos[self._site].copy(),
            "object_pos": pos,
            "object_quat": quat,
            "object_yaw": _quat_yaw(quat),
            "object_start": self._start.copy(),
            "target": None if self.target is None else np.array(self.target),
            "touched": self._touched,
            "camera_pos": self.model.cam_pos[self._camera_id].copy(),
            **self.grasp_state(),
        }

    def _obs(self) -> dict[str, np.ndarray]:
        return {"state": np.zeros(0, dtype=np.float32), "camera": self.frame()}

    # -- Gymnasium API -----------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start a trial at home, the gripper open and the object on the table (or held, scenario `hold`).

        Options (see the module docstring): `object`, `scenario` (`place`, `given`, `hold`), `target` (place) and
        `object_pose` (given). The episode's object and target are the first two draws of `np_random`, whatever
        the options, so `episode_target(seed)` knows the target that `reset(seed=seed)` draws.
        """
        super().reset(seed=seed)
        info = self._begin(options)
        return self._obs(), info

    def _begin(self, options: dict[str, Any] | None) -> dict[str, Any]:
        """Everything `reset` does but the camera frame (which costs as much as the physics): its info."""
        options = dict(options or {})
        unknown = sorted(set(options) - set(RESET_OPTIONS))
        if unknown:
            raise ValueError(
                f"arm reset: unknown option(s) {', '.join(unknown)}; options are {', '.join(RESET_OPTIONS)}"
            )
        drawn_object = tuple(OBJECTS)[int(self.np_random.integers(len(OBJECTS)))]
        drawn_target = draw_target(self.np_random)
        name = options.get("object", drawn_object)
        if name not in OBJECTS:
            raise ValueError(f"arm reset: unknown object {name!r}; objects are {', '.join(OBJECTS)}")
        scenario = options.get("scenario", "place")
        if scenario not in SCENARIOS:
            raise ValueError(f"arm reset: unknown scenario {scenario!r}; scenarios are {', '.join(SCENARIOS)}")
        if scenario == "given" and "object_pose" not in options:
            raise ValueError("arm reset: scenario 'given' needs the option object_pose = (x, y, yaw)")
        for key, wanted in (("target", "place"), ("object_pose", "given")):
            if key in options and scenario != wanted:
                raise ValueError(f"arm reset: option {key} belongs to scenario {wanted!r}, not {scenario!r}")
        target = _grasp(options.get("target", drawn_target), "target") if scenario == "place" else None
        pose = _table_pose(options["object_pose"]) if scenario == "given" else None
        self._set_object(name)
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        self._set = HOME + self.offset
        d.qpos[self._qpos] = self._set
        d.ctrl[self._act] = self._set
        d.ctrl[self._gripper] = self._grip_open
        self._closed = False
        self.target, self.plan = target, None if target is None else trial_commands(target)
        if pose is None:
            self._take_object()
            if target is not None:
                for u in placement_commands(target):
                    self._simulate(u)
        else:
            x, y, yaw = pose
            self._put_object((x, y, self.block.height / 2), (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)))
            self._settle(SETTLE)
        pos, quat = self._object_pose()
        self._start = np.array([pos[0], pos[1], _quat_yaw(quat)])
        self._touched, self._close_pose = False, None
        d.time = 0.0
        info = self._info()
        info["plan"] = None if self.plan is None else self.plan.copy()
        return info

    def _take_object(self) -> None:
        """Settle at home, the object put between the open fingers (its width across them), and close them."""
        d = self.data
        self._put_object((0.4, 0.3, self.block.height / 2), (1.0, 0.0, 0.0, 0.0))  # out of the way while settling
        self._settle(SETTLE)
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, d.site_xmat[self._site])
        self._put_object(d.site_xpos[self._site].copy(), quat)
        self._closed = True
        d.ctrl[self._gripper] = self._grip_closed
        self._settle(1.0)

    def step(self, action):
        """Hold the command `action` = theta_ref `(7,)` (clipped) for one control period.

        The reward is 0 (a trial is scored by `info["outcome"]`); an episode never ends by itself.
        """
        u = np.asarray(action, dtype=float).reshape(7)
        if not np.all(np.isfinite(u)):
            raise ValueError(f"arm: theta_ref must be finite, got {u}")
        self._simulate(u)
        return self._obs(), 0.0, False, False, self._info()

    def _camera(self) -> str:
        return "camera"


def _triple(value: Any, name: str) -> tuple[float, float, float]:
    try:
        arr = np.asarray(value, dtype=float).ravel()
    except (TypeError, ValueError):
        arr = np.zeros(0)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"arm reset: {name} must be three finite numbers, got {value!r}")
    return float(arr[0]), float(arr[1]), float(arr[2])


def _table_pose(value: Any) -> tuple[float, float, float]:
    x, y, yaw = _triple(value, "object_pose")
    if not (TABLE[0][0] <= x <= TABLE[0][1] and TABLE[1][0] <= y <= TABLE[1][1]):
        raise ValueError(f"arm reset: object_pose ({x}, {y}) is off the table, x in {TABLE[0]} and y in {TABLE[1]}")
    return x, y, yaw


def _grasp(value: Any, name: str) -> Grasp:
    target = Grasp(*_triple(value, name))
    try:
        _waypoints(target)
    except ValueError:
        raise ValueError(f"arm reset: {name} {tuple(target)} is out of the arm's reach") from None
    return target


def episode_target(seed: int) -> Grasp:
    """The placement that `reset(seed=seed)` draws when no `target` option is given."""
    rng, _ = seeding.np_random(seed)
    rng.integers(len(OBJECTS))
    return draw_target(rng)


def trial_policy(commands: np.ndarray) -> Callable[[np.ndarray, int], np.ndarray]:
    """`policy(s, k) -> u`: row k of `commands` `(T, 7)` (the last row after the end), whatever s says."""
    commands = np.asarray(commands, dtype=float)
    return lambda s, k: commands[min(int(k), len(commands) - 1)].copy()


def collection_policy(seed: int) -> Callable[[np.ndarray, int], np.ndarray]:
    """The data-collection trial of the episode that `reset(seed=seed)` starts (reach where it put the object)."""
    return trial_policy(trial_commands(episode_target(seed)))


# -- the rigid baseline ----------------------------------------------------------------------------------------
class CameraModel(NamedTuple):
    """A pinhole camera as MuJoCo renders it.

    Position `(3,)`, axes `(3, 3)` (columns: image right, image up, backwards; world frame) and the vertical field
    of view (degrees).
    """

    pos: np.ndarray
    axes: np.ndarray
    fovy: float


@functools.cache
def nominal_camera() -> CameraModel:
    """The camera where the CAD model (assets/arm.xml, condition c2) puts it."""
    model = build_model()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    cam = model.camera("camera").id
    return CameraModel(data.cam_xpos[cam].copy(), data.cam_xmat[cam].reshape(3, 3).copy(), float(model.cam_fovy[cam]))


def object_mask(frame: np.ndarray, top: bool = False) -> np.ndarray:
    """Pixels `(H, W)` bool of the object's colour (orange: red well above green and blue) in `frame` `(H, W, 3)`.

    `top`: only its top face, the brightest part (lit from above; the sides the camera sees are half as bright).
    """
    rgb = np.asarray(frame, dtype=np.int16)
    orange = rgb[..., 0] - np.maximum(rgb[..., 1], rgb[..., 2]) > 60
    return orange & (rgb[..., 0] > (190 if top else 100))


def back_project(rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int], camera: CameraModel, z: float):
    """World (x, y) `(N, 2)` where the rays through pixel centres meet the plane at height `z` (m).

    `rows`, `cols`: `(N,)` pixel indices into an image of `shape` (height, width).
    """
    h, w = shape
    f = (h / 2) / math.tan(math.radians(camera.fovy) / 2)
    rays = np.stack([(cols + 0.5 - w / 2) / f, -(rows + 0.5 - h / 2) / f, -np.ones(len(rows))], axis=1) @ camera.axes.T
    t = (z - camera.pos[2]) / rays[:, 2]
    return camera.pos[:2] + t[:, None] * rays[:, :2]


def locate_object(frame: np.ndarray, camera: CameraModel | None = None) -> tuple[float, float, float] | None:
    """The object's (x, y, long-axis angle) on the table (m, rad), seen in `frame` `(H, W, 3)`; None if not seen.

    The pixels of its top face (`object_mask`) back-projected with `camera` (default `nominal_camera()`) to the
    plane of that face: their centroid and principal axis.
    """
    rows, cols = np.nonzero(object_mask(frame, top=True))
    if len(rows) < 3:  # the top hidden (under the gripper): what can be seen of the rest
        rows, cols = np.nonzero(object_mask(frame))
    if len(rows) < 3:
        return None
    points = back_project(rows, cols, frame.shape[:2], camera or nominal_camera(), _HEIGHT)
    centre = points.mean(axis=0)
    _, vectors = np.linalg.eigh(np.cov((points - centre).T))
    major = vectors[:, -1]
    return float(centre[0]), float(centre[1]), float(math.atan2(major[1], major[0]))


def rigid_target(frame: np.ndarray, camera: CameraModel | None = None) -> Grasp | None:
    """The rigid baseline's grasp for the object seen in `frame`; None if it is not seen.

    The object located with the nominal camera model (or `camera`), the closing axis across its long axis (psi
    folded into [-pi/2, pi/2)). `trial_commands` of it is the baseline's trial.
    """
    seen = locate_object(frame, camera)
    if seen is None:
        return None
    x, y, long_axis = seen
    return Grasp(x, y, _fold(long_axis + math.pi / 2 - math.atan2(y, x)))


# -- what a perfect model would do -------------------------------------------------------------------------------
def oracle_target(
    pose: tuple[float, float, float],
    belief: str,
    truth: str | None = None,
    object: str = "L-25",
    tol: float = 0.001,
    iterations: int = 6,
) -> Grasp:
    """The trial target a perfect model of condition `belief` aims at for an object lying at `pose` in `truth`.

    Such a model knows where `belief`'s robot puts an object down for every target (the data collection's own
    relation); it sees the object in the frame of `truth`'s camera (default: `belief`'s) as lying where, seen from
    `belief`'s camera, the same picture puts it: `pose` moved by the difference of the two cameras' shifts. The
    target is found by putting the object down and correcting by the miss until it lands within `tol` (m) of that
    spot. `trial_commands` of it is the trial of a Correct PB (`truth == belief`) or a Wrong one, without the
    model's own errors: the best either can do.
    """
    shift_belief, _ = parse_condition(belief)
    shift_truth, _ = parse_condition(truth or belief)
    x, y, yaw = _table_pose(pose)
    x += shift_belief - shift_truth
    env = ArmEnv(belief)
    target = Grasp(x, y, _fold(yaw - math.atan2(y, x)))
    for _ in range(iterations):
        px, py, pyaw = env._begin({"object": object, "target": target})["object_start"]
        target = Grasp(target.x + x - px, target.y + y - py, _fold(target.psi + yaw - pyaw))
        if math.hypot(x - px, y - py) < tol:
            break
    return target


def make(condition: str = DEFAULT_CONDITION, **kwargs: Any) -> ArmEnv:
    """A new low-rigidity arm environment in `condition` (kwargs go to `ArmEnv`)."""
    return ArmEnv(condition, **kwargs)
