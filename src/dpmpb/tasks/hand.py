"""Flexible musculoskeletal hand grasping objects and tools (the paper's first experiment).

The robot (MJCF in `assets/hand.xml`): a fixed forearm, rolled 45 degrees so that gravity loads both wrist
joints; a 2-DOF wrist (pitch = flexion/extension, yaw = radial/ulnar deviation); two fingers and a thumb with
two joints each. Eight muscles move it: four wrist muscles at the corners of the wrist (FCR, FCU, ECR, ECU),
a finger flexor and extensor that drive both fingers through a differential (FDP, EDC), and a thumb flexor and
extensor (FPL, EPL); the finger muscles also cross the wrist. Each muscle is a series-elastic actuator: a spring
(3000 N/m at the wrist, 800 N/m at the fingers, with damping) between a motor's target length and the tendon; it
can only pull, so it goes slack when the tendon is shorter than its target. Nine touch sensors sit on the palm
(radial, centre, ulnar) and on each finger segment.

Signals, in observation order (27 values, float32):

- `l` (8, m): muscle (tendon) lengths relative to the straight posture, in the order FCR, FCU, ECR, ECU, FDP,
  EDC, FPL, EPL.
- `f` (8, N): muscle tensions, positive = pulling, 0 when slack (up to 200 N wrist, 100 N fingers).
- `theta` (2, rad): wrist pitch (positive = flexion, range [-1, 1]) and yaw (positive = radial deviation,
  range [-0.6, 0.4]).
- `F` (9, N): touch sensors (sum of contact normal forces) in `TOUCH` order: palm radial, centre, ulnar; index
  proximal, distal; ring proximal, distal; thumb proximal, distal.

Control (action, 8 values, float32): `dl_ref` (m per step), the change of each muscle's target length, within
`[-DL_MAX, DL_MAX]` (2 mm wrist, 3 mm fingers). The env keeps the targets, adds `dl_ref` every step and clips each
target to `TARGET_RANGE`. One step is one control period of 0.2 s (the paper's 5 Hz): 40 physics steps of 5 ms.

Conditions (the object in the hand, see `OBJECTS`): `none` (empty hand); `hammer` (a 14 mm handle and a heavy
head 0.15 m out on the radial side: 0.40 kg); `hammer_s` (smaller and lighter: 0.20 kg); `cylinder` (radius
18 mm, 0.15 kg); `gripper` (a tool with a thick handle, radius 28 mm, and jaws beyond its end: 0.45 kg); `ball`
(radius 32 mm, 0.08 kg). Unseen: `cylinder_l`, the cylinder's shape, length and mass with the gripper's
radius. The object is a child body of the palm held by a compliant 6-DOF coupling
(1000 N/m and 5 Nm/rad: the skin and the give of the grip) and by genuine contacts with the palm and the fingers,
which the touch sensors read.

Phenomenon: the same muscle commands give different responses in each condition. A heavier object (or one whose
mass sits further out) sags the wrist further into ulnar deviation; a thicker one stops the closing fingers
earlier, so the flexors stretch and the touch readings rise; a long tool's inertia slows the wrist and makes it
ring. With `none` every touch sensor reads exactly 0, so grasping anything surprises a model trained on the empty
hand (contact detection as an anomaly). `push(force, duration)` on the object (the palm for `none`) deflects the
wrist, shifts the touch readings and stretches the muscles; the muscles have the authority to bring the wrist back
within a few steps while the push lasts. `PUSH_FORCE` and `PUSH_DURATION` are the push of the grasp-keeping
experiment. `reset()` (or `options={"grasp": True}`) starts from a settled grasp, `options={"grasp": False}` from
an open hand (the object then rests on the grip's springs alone).
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from typing import Any, ClassVar

import gymnasium
import mujoco
import numpy as np
from gymnasium import spaces

from dpmpb.errors import ConfigError
from dpmpb.tasks._mujoco import Rendering

CONDITIONS = ("none", "hammer", "hammer_s", "cylinder", "gripper", "ball")
UNSEEN = ("cylinder_l",)
DEFAULT_CONDITION = "none"

MUSCLES = ("FCR", "FCU", "ECR", "ECU", "FDP", "EDC", "FPL", "EPL")
TOUCH = (
    "palm_radial",
    "palm_center",
    "palm_ulnar",
    "index_proximal",
    "index_distal",
    "ring_proximal",
    "ring_distal",
    "thumb_proximal",
    "thumb_distal",
)
WRIST = ("wrist_pitch", "wrist_yaw")

CONTROL_PERIOD = 0.2
"""Seconds per env step (the paper's 5 Hz)."""

DL_MAX = np.array([0.002] * 4 + [0.003] * 4)
"""Largest target-length change per step (m): 2 mm on the four wrist muscles in opposite senses turns the wrist
by 0.2 rad in one step; 3 mm on the finger muscles opens or closes the grip within a few steps."""

TARGET_RANGE = np.array(
    [
        [-0.030, 0.000],
        [-0.030, 0.000],
        [-0.030, 0.000],
        [-0.030, 0.000],
        [-0.070, 0.000],
        [-0.010, 0.050],
        [-0.045, 0.000],
        [-0.010, 0.035],
    ]
)
"""Target lengths per muscle (m, relative to the straight posture), [min, max]: wrist muscles from a 90 N pull to
slack in the straight posture, which keeps the wrist within its range for almost all target combinations; finger
muscles over their tendons' range of motion, from a firm fist to fully open."""

GRASP_TARGET = np.array([-0.015] * 4 + [-0.060, 0.035, -0.030, 0.022])
"""Targets of the settled grasp: co-contracted wrist muscles (about 45 N each), fingers and thumb closed on the
object by their flexors while the extensors stay nearly slack."""

OPEN_TARGET = np.array([-0.015] * 4 + [-0.003] * 4)
"""Targets of the open hand: the same wrist, fingers held straight by light co-contraction."""

PUSH_FORCE = (0.0, 0.0, -4.0)
"""Push of the grasp-keeping experiment (N, world frame): straight down on the object, like a tool pressed on a
desk. It deflects the wrist by 0.07 (none) to 0.23 rad (hammer) and changes the touch readings by up to 3 N."""
PUSH_DURATION = 4.0
"""Seconds of that push (20 control steps): a sustained load that a controller can counteract while it lasts."""

SETTLE_TIME = 1.5
"""Seconds simulated at reset so that the hand starts at rest on its targets."""


@dataclass(frozen=True)
class Part:
    """One geom of a grasped object, in the object's frame (the handle's axis is y, through the origin).

    Attributes:
        kind: `capsule` (lying along y), `box` or `sphere`.
        size: MuJoCo geom size (capsule: radius, half-length; box: half-sizes; sphere: radius), m.
        pos: position of the geom's centre, m.
        mass: kg.
    """

    kind: str
    size: tuple[float, ...]
    pos: tuple[float, float, float]
    mass: float


@dataclass(frozen=True)
class GraspedObject:
    """An object held in the palm: its geoms and the radius of the part that the hand wraps around (m)."""

    radius: float
    parts: tuple[Part, ...]

    @property
    def mass(self) -> float:
        """Total mass (kg)."""
        return sum(p.mass for p in self.parts)


def _handle(radius: float, y0: float, y1: float, mass: float) -> Part:
    return Part("capsule", (radius, (y1 - y0) / 2), (0.0, (y0 + y1) / 2, 0.0), mass)


OBJECTS: dict[str, GraspedObject | None] = {
    "none": None,
    # Held near the end of the handle: most of the mass is in the head, 0.15 m out on the radial side.
    "hammer": GraspedObject(
        0.014,
        (_handle(0.014, -0.05, 0.14, 0.10), Part("box", (0.016, 0.018, 0.045), (0.0, 0.15, 0.0), 0.30)),
    ),
    "hammer_s": GraspedObject(
        0.011,
        (_handle(0.011, -0.05, 0.14, 0.05), Part("box", (0.011, 0.012, 0.035), (0.0, 0.15, 0.0), 0.15)),
    ),
    "cylinder": GraspedObject(0.018, (_handle(0.018, -0.06, 0.06, 0.15),)),
    # A reacher/gripper tool: a thick handle and two jaws beyond its radial end.
    "gripper": GraspedObject(
        0.028,
        (
            _handle(0.028, -0.06, 0.08, 0.25),
            Part("box", (0.010, 0.03, 0.006), (0.0, 0.12, 0.02), 0.10),
            Part("box", (0.010, 0.03, 0.006), (0.0, 0.12, -0.02), 0.10),
        ),
    ),
    "ball": GraspedObject(0.032, (Part("sphere", (0.032,), (0.0, 0.0, 0.0), 0.08),)),
    # Unseen: the cylinder's shape, length and mass with the gripper's radius.
    "cylinder_l": GraspedObject(0.028, (_handle(0.028, -0.06, 0.06, 0.15),)),
}

# The object's seat in the palm frame: across the palm near the finger roots, where the fingers close on it from
# one side and the thumb from the other. The grip's springs rest 4 mm inside the palm, so they press the object on
# the palm with about 4 N (less its weight): the palm feels the object even while the fingers are open.
_SEAT_X = 0.068
_PALM_SURFACE_Z = -0.012
_PRELOAD = 0.004
# The grip's compliance: translational (N/m, Ns/m) and rotational (Nm/rad, Nms/rad) springs between palm and
# object. Joint springs give a stiffness in physical units (a soft weld's would be normalised by the object's mass,
# so every object would sag alike); they let the object shift and roll in the hand under a push or its own weight.
_GRIP_K, _GRIP_C = 1000.0, 8.0
_GRIP_KR, _GRIP_CR = 5.0, 0.05

_GEOM_TYPES = {
    "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
    "box": mujoco.mjtGeom.mjGEOM_BOX,
    "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
}
# MuJoCo capsules lie along their local z; a quarter turn about x lays them along y.
_ALONG_Y = (np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0, 0.0)


def build_model(condition: str) -> mujoco.MjModel:
    """The compiled hand holding the object of `condition` (see `OBJECTS`)."""
    if condition not in OBJECTS:
        known = ", ".join(CONDITIONS + UNSEEN)
        raise ConfigError(f"unknown hand condition {condition!r}; conditions are {known}")
    xml = resources.files("dpmpb.tasks").joinpath("assets", "hand.xml").read_text()
    spec = mujoco.MjSpec.from_string(xml)
    obj = OBJECTS[condition]
    if obj is not None:
        seat = (_SEAT_X, 0.0, _PALM_SURFACE_Z - obj.radius + _PRELOAD)
        body = spec.body("palm").add_body(name="object", pos=seat)
        for axis in ((1, 0, 0), (0, 1, 0), (0, 0, 1)):
            body.add_joint(type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis, stiffness=[_GRIP_K, 0, 0], damping=_GRIP_C)
        body.add_joint(type=mujoco.mjtJoint.mjJNT_BALL, stiffness=[_GRIP_KR, 0, 0], damping=_GRIP_CR)
        for part in obj.parts:
            size = list(part.size) + [0.0] * (3 - len(part.size))
            geom = body.add_geom(
                default=spec.find_default("object"),
                type=_GEOM_TYPES[part.kind],
                size=size,
                pos=part.pos,
                mass=part.mass,
            )
            if part.kind == "capsule":
                geom.quat = _ALONG_Y
    return spec.compile()


class FlexibleHandEnv(Rendering, gymnasium.Env):
    """The flexible hand as a Gymnasium environment; see the module docstring for signals and conditions.

    `info` holds `condition`, `time` (s), `l_ref` (the 8 clipped muscle targets, m, relative like `l`),
    `clipped` (which targets hit their range this step), `pushing` (a push is still active) and `object_offset`
    (the object's displacement in the grip, palm frame, m; zeros for `none`).

    Args:
        condition: the grasped object, one of `CONDITIONS` or `UNSEEN`.
        render_mode: `None` or `"rgb_array"` (needs an OpenGL backend, e.g. `MUJOCO_GL=egl`).
        target_jitter: half-width (m) of the uniform random offset added to every muscle target at reset, so that
            episodes start from slightly different grasps.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 5}

    def __init__(
        self, condition: str = DEFAULT_CONDITION, render_mode: str | None = None, target_jitter: float = 0.002
    ):
        self.model = build_model(condition)
        self.data = mujoco.MjData(self.model)
        self.condition = condition
        self.render_mode = render_mode
        self.target_jitter = float(target_jitter)
        self.dt = CONTROL_PERIOD
        m = self.model
        self._n_sub = round(CONTROL_PERIOD / m.opt.timestep)
        self._act = np.array([m.actuator(name).id for name in MUSCLES])
        self._tendon = m.actuator_trnid[self._act, 0]
        self._wrist_qpos = np.array([m.jnt_qposadr[m.joint(name).id] for name in WRIST])
        self._wrist_dof = np.array([m.jnt_dofadr[m.joint(name).id] for name in WRIST])
        self._touch = np.array([m.sensor_adr[m.sensor(name).id] for name in TOUCH])
        # The object's three slide joints come first among its joints: their qpos is its offset in the grip.
        self._object_qpos = int(m.jnt_qposadr[m.body("object").jntadr[0]]) if condition != "none" else None
        self._default_push_body = m.body("palm" if condition == "none" else "object").id
        # Lengths in the straight posture (qpos0): l and its targets are relative to them.
        mujoco.mj_forward(m, self.data)
        self._length0 = self.data.ten_length[self._tendon].copy()
        self._target = GRASP_TARGET.copy()
        self._push_body = self._default_push_body
        self._push_force = np.zeros(3)
        self._push_steps = 0
        # Physical bounds: tendon excursions stay within 0.1 m, tensions within the actuators' force ranges, the
        # wrist within its (soft) limits plus a margin; 1000 N is far above any contact force a grasp produces.
        wrist = m.jnt_range[[m.joint(name).id for name in WRIST]]
        low = np.concatenate([np.full(8, -0.1), np.zeros(8), wrist[:, 0] - 0.2, np.zeros(9)])
        high = np.concatenate(
            [np.full(8, 0.1), -m.actuator_forcerange[self._act, 0], wrist[:, 1] + 0.2, np.full(9, 1e3)]
        )
        self.observation_space = spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)
        self.action_space = spaces.Box(-DL_MAX.astype(np.float32), DL_MAX.astype(np.float32), dtype=np.float32)

    # -- signals -------------------------------------------------------------------------------------------
    def _obs(self) -> np.ndarray:
        d = self.data
        length = d.ten_length[self._tendon] - self._length0
        tension = -d.actuator_force[self._act]
        theta = d.qpos[self._wrist_qpos]
        touch = d.sensordata[self._touch]
        return np.concatenate([length, tension, theta, touch]).astype(np.float32)

    def _info(self, clipped: np.ndarray) -> dict[str, Any]:
        offset = np.zeros(3) if self._object_qpos is None else self.data.qpos[self._object_qpos : self._object_qpos + 3]
        return {
            "condition": self.condition,
            "time": float(self.data.time),
            "l_ref": self._target.copy(),
            "clipped": clipped,
            "pushing": self._push_steps > 0,
            "object_offset": offset.copy(),
        }

    def moment_arms(self) -> np.ndarray:
        """Moment arms J = dl/dtheta at the current posture, (8, 2) in m/rad: how each length follows the wrist.

        A hand-written baseline maps a wrist error `e` to target changes with it: `dl_ref = -k * J @ e`.
        """
        m, d = self.model, self.data
        jac = np.zeros((m.ntendon, m.nv))
        mujoco.mju_sparse2dense(jac, d.ten_J, m.ten_J_rownnz, m.ten_J_rowadr, m.ten_J_colind)
        return jac[np.ix_(self._tendon, self._wrist_dof)]

    # -- Gymnasium API -------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start at rest: a settled grasp (`options={"grasp": True}`, the default) or an open hand."""
        super().reset(seed=seed)
        grasp = bool((options or {}).get("grasp", True))
        mujoco.mj_resetData(self.model, self.data)
        jitter = self.np_random.uniform(-self.target_jitter, self.target_jitter, size=8)
        base = GRASP_TARGET if grasp else OPEN_TARGET
        self._target = np.clip(base + jitter, TARGET_RANGE[:, 0], TARGET_RANGE[:, 1])
        self._push_steps = 0
        self.data.ctrl[self._act] = self._length0 + self._target
        mujoco.mj_step(self.model, self.data, nstep=round(SETTLE_TIME / self.model.opt.timestep))
        self.data.time = 0.0
        return self._obs(), self._info(np.zeros(8, dtype=bool))

    def step(self, action):
        """Add `action` (dl_ref, m) to the muscle targets, clip them, and simulate one control period."""
        dl = np.asarray(action, dtype=float).reshape(8)
        if not np.all(np.isfinite(dl)):
            raise ValueError(f"hand: dl_ref must be finite, got {dl}")
        wanted = self._target + np.clip(dl, -DL_MAX, DL_MAX)
        self._target = np.clip(wanted, TARGET_RANGE[:, 0], TARGET_RANGE[:, 1])
        self.data.ctrl[self._act] = self._length0 + self._target
        left = self._n_sub
        while left > 0:
            # A push may end inside this period: run its remaining substeps with the force, the rest without.
            n = min(left, self._push_steps) if self._push_steps > 0 else left
            if self._push_steps > 0:
                self.data.xfrc_applied[self._push_body, :3] = self._push_force
            mujoco.mj_step(self.model, self.data, nstep=n)
            if self._push_steps > 0:
                self._push_steps -= n
                if self._push_steps == 0:
                    self.data.xfrc_applied[self._push_body, :3] = 0.0
            left -= n
        return self._obs(), 0.0, False, False, self._info(wanted != self._target)

    def push(self, force, duration: float, body: str | None = None) -> None:
        """Apply `force` (N, world frame, at the body's centre of mass) for `duration` s from the next step on.

        `body` defaults to the grasped object (the palm for `none`). A new push replaces one still active.
        """
        self.data.xfrc_applied[self._push_body, :3] = 0.0
        self._push_body = self._default_push_body if body is None else self.model.body(body).id
        self._push_force = np.asarray(force, dtype=float).reshape(3)
        self._push_steps = max(1, round(duration / self.model.opt.timestep))

    def _camera(self) -> str:
        return "side"


def make(condition: str = DEFAULT_CONDITION, **kwargs: Any) -> FlexibleHandEnv:
    """A new flexible-hand environment holding the object of `condition` (kwargs go to `FlexibleHandEnv`)."""
    return FlexibleHandEnv(condition, **kwargs)
