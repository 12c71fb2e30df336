"""Two arms swinging a cloth whose material changes (the paper's dynamic cloth manipulation by Musashi-W).

The robot (MJCF in `assets/cloth.xml`): two identical arms in front of a torso, shoulders 1.3 m high and 0.5 m
apart, each with a shoulder pitch and an elbow pitch (0.3 m upper arm, 0.3 m forearm and hand). Both arms take the
same command, as in the paper (the sagittal-plane pitch joints, the same for both arms). Each joint is a position
servo of adjustable stiffness: torque = k (theta_ref' - q) - k_v qdot, where theta_ref' is the command through a
0.1 s lag (the arm's motor bandwidth), k = k_ref at the shoulders and ELBOW_SHARE * k_ref at the elbows, and
k_v = 2 DAMPING_RATIO sqrt(k I) keeps each joint's damping ratio at 0.3 whatever the stiffness (I: the joint's own
inertia), as co-contracting muscles stiffen and damp together. A compliant arm (low k_ref) sags under the load and
lags and overshoots the swing, so the same theta_ref swings the cloth differently. A square foam cloth (0.5 x
0.5 m, a MuJoCo `flexcomp` grid of 7 x 7 vertices with shell elasticity, `elastic2d="both"`) hangs from the two
hands by its top corners (ball joints); it meets air drag (DRAG) and its own internal damping, and touches nothing
(no contacts: it hangs in the air in front of the robot).

Observation (`gymnasium.spaces.Dict`), the paper's `s = (z, f, l)`:

- `"camera"`: `(H, W, 3)` uint8, the fixed camera's frame after the step (64 x 64 by default, `size`): the robot from
  the front right and above, the orange cloth large in the frame, its face visible whether it hangs, trails or
  spreads out in front; `z` is this frame's autoencoder latent. `render()` (`render_mode="rgb_array"`) returns the
  same camera's frame.
- `"state"` (8 values, float32): `f` (4, N m), the joint torques standing in for the paper's muscle tensions, then
  `l` (4, rad), the joint angles standing in for the muscle lengths, each in `JOINTS` order (left shoulder, left
  elbow, right shoulder, right elbow; positive torque and angle raise the arm / bend the elbow up). The arms are
  identical and commanded alike, but the cloth loads them unequally (it twists, and its triangulation is not
  mirror-symmetric): over a recorded episode the left and right shoulder torques differ by up to 0.4 (soft-1) to
  2.8 N m (hard-1), 2-11 % of their range, so both arms are kept, as the paper keeps the muscles of both arms.

Control (action, 3 values, float32, clipped inside), the paper's `u = (theta_ref, k_ref)`: `theta_ref` (2, rad),
shoulder pitch in [-1, 1] (0 = arms straight forward) and elbow pitch in [0, 1.2], the same for both arms; `k_ref`
(1, N m/rad), the arms' stiffness, in [15, 150]. One step is one control period of 0.2 s (the paper's 5 Hz): 40
physics steps of 5 ms.

Conditions (`MATERIALS`): soft or hard foam, 1 to 3 stacked sheets: `soft-1`, `soft-2`, `hard-1`, `hard-3` trained,
`hard-2` held out (UNSEEN). A soft sheet (`FOAMS`) is 8 mm of 25 kg/m^3 foam with E = 20 kPa (a sponge sheet); a
hard one 5 mm of 150 kg/m^3 foam with E = 10 MPa (an EVA mat). Stacked sheets bend together as one plate of their
total thickness t: mass grows as t and bending rigidity D = E t^3 / 12 (1 - nu^2) as t^3, so the five cloths weigh
0.05, 0.10, 0.19, 0.38, 0.56 kg and have D = 0.0009, 0.0075, 0.11, 0.92, 3.1 N m: from a sponge that folds and
trails to a board that swings out flat. Thickness moves mass and rigidity together (D ~ m^3); hardness moves
rigidity alone (hard-1 is twice soft-2's mass, 15 times as rigid), so the two are distinct directions, and hard-2
lies between hard-1 and hard-3 on both. Measured (tests/tasks/test_cloth.py), on a firm swing (TARGET_SWING with
amplitude 0.8 and k_ref 120) that every material follows periodically: the peak shoulder torque grows with the
mass (7.2, 7.5, 10.7, 12.3, 12.8 N m in the order above); the frames of two trained materials at the same steps
differ by at least 0.053 (mean RMS difference, intensities in [0, 1]; a material's own consecutive swings by at
most 0.009), and hard-2's frames are nearer to both hard-1's and hard-3's than those are to each other. At
TARGET_SWING the rigid cloths spread out flat at the height of the swing (`spread` 0.98 for hard-1), the sponges
fold (0.71 for soft-1).

Phenomenon: a periodic swing of the arms flings the cloth out in front of the robot and lets it fall back; the
cloth is spread out (nearly flat, face up, in front of the hands, as when laying a tablecloth) for a moment in
each swing only, the moment the arms come down while the cloth still travels forward. `target(condition)` is that
frame in TARGET_SWING (deterministic); `frame_distance` to it dips once per period of the swing, at the same
phase, to below 0.01 once the swing has settled (from the fourth period from reset) and stays above 0.079 in
between; the same commands with another trained cloth never come within 0.046 of it. How a swing must look to
reach a given spread-out shape depends on the material and on k_ref, which is what the controller's model must know
(the experiment's Correct / Wrong PB).

Reset (`options`): `theta` (2, rad; default THETA_START) and `k_ref` (default K_START) to start from, each episode
jittered by up to START_JITTER rad from `np_random`; the cloth starts hanging at rest. Recording policies
`policy(s, k) -> u` (seeded): `swing_operator` (the paper's GUI operator: periodic swings whose amplitude, period,
posture and stiffness change now and then), `random_commands` (held uniform draws) and `data_policy` (both, in
alternating segments).

`info`: `condition`, `time` (s since reset), `theta_ref` and `k_ref` (the clipped command), `spread` (the cloth's
area seen from above over its area: 0 hanging straight down, 1 flat), `cloth_angle` (rad, from the held edge's
middle to the free edge's: 0 hanging, pi/2 straight out in front, pi straight up), `vertices` (`(49, 3)`, world,
m) and `diverged` (the physics blew up; the episode terminates).

Simulation notes. Flex elasticity needs MuJoCo's `discrete` integrator, which is implicit in the stiffness. Its
numerical damping (about one timestep, in seconds, on stiff modes) grows with the in-plane stiffness E t, which is
far above what the swing loads (50 kN/m for a hard sheet against a few N): a stiff membrane taken at face value
damps the swing itself (hard-3 at 5 ms swung through 55-107 degrees where 1 ms gave 120-185). So the simulated
plate keeps the material's bending rigidity exactly but caps its stretch stiffness at MEMBRANE_MAX (the cloth
stretches at most 1 % under its weight). Even so, the 5 ms step (chosen for speed: benchmarks/cloth_env.py) leaves the
cloths more damped than their parameters say: on periodic swings their swing range is 10-40 % smaller than at 1 ms
(hard-1 63-119 degrees against 70-132; soft-1 50-111 against 79-142; 2.5 ms is within 10 %), the same in every
run, materials in the same order. A vigorous swing of a compliant arm (TARGET_SWING) drives hard-2 and hard-3
irregularly (period doubling; at 1 ms as at 5 ms), soft-1 and hard-1 periodically.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from typing import Any, ClassVar

import gymnasium
import mujoco
import numpy as np
from gymnasium import spaces

from dpmpb.collect import random_policy
from dpmpb.errors import ConfigError
from dpmpb.tasks._mujoco import Rendering

CONTROL_PERIOD = 0.2
"""Seconds per env step (the paper's 5 Hz)."""

JOINTS = ("shoulder_l", "elbow_l", "shoulder_r", "elbow_r")
"""The arm joints in signal order (f and l): left arm, then right arm."""


@dataclass(frozen=True)
class Foam:
    """One foam sheet."""

    young: float
    """Young's modulus, Pa."""
    density: float
    """kg/m^3."""
    thickness: float
    """m."""


FOAMS = {"soft": Foam(2e4, 25.0, 0.008), "hard": Foam(1e7, 150.0, 0.005)}
"""A soft sponge sheet and a hard EVA-like mat."""
POISSON = 0.3
"""Poisson's ratio of both foams."""
CLOTH_SIZE = 0.5
"""Side of the square cloth, m (the asset's grid spans it)."""
MEMBRANE_MAX = 1000.0
"""Largest in-plane (stretch) stiffness E t given to the simulation, N/m (see the module docstring)."""


@dataclass(frozen=True)
class Material:
    """A cloth: `sheets` stacked sheets of one foam, bending together as one plate of their total thickness."""

    foam: str
    """A key of `FOAMS`."""
    sheets: int
    """Number of stacked sheets."""

    @property
    def thickness(self) -> float:
        """Total thickness, m."""
        return self.sheets * FOAMS[self.foam].thickness

    @property
    def mass(self) -> float:
        """Mass, kg."""
        return FOAMS[self.foam].density * self.thickness * CLOTH_SIZE**2

    @property
    def bending(self) -> float:
        """Bending rigidity D = E t^3 / (12 (1 - nu^2)), N m."""
        return FOAMS[self.foam].young * self.thickness**3 / (12 * (1 - POISSON**2))

    def plate(self) -> tuple[float, float]:
        """(Young's modulus Pa, thickness m) of the simulated plate.

        Its bending rigidity is the material's, its stretch stiffness E t at most MEMBRANE_MAX.
        """
        young, t = FOAMS[self.foam].young, self.thickness
        if young * t <= MEMBRANE_MAX:
            return young, t
        t_sim = math.sqrt(12 * (1 - POISSON**2) * self.bending / MEMBRANE_MAX)
        return MEMBRANE_MAX / t_sim, t_sim


MATERIALS = {
    f"{foam}-{n}": Material(foam, n) for foam, n in [("soft", 1), ("soft", 2), ("hard", 1), ("hard", 2), ("hard", 3)]
}
"""The paper's five cloths."""
CONDITIONS = ("soft-1", "soft-2", "hard-1", "hard-3")
UNSEEN = ("hard-2",)
DEFAULT_CONDITION = "hard-1"

DRAG = 0.8
"""Linear air drag on the cloth, N s/m in all, spread over its vertices: the quadratic drag on a 0.5 m plate moving
face-on (drag coefficient 1.2) is 0.4 N at 1.5 m/s and 1.6 N at 3 m/s, this gives 1.2 and 2.4 N."""
ELASTIC_DAMPING = 0.01
"""Internal damping of the foam, s (MuJoCo's elasticity damping, D = damping * K): a damping ratio of about 0.1 on a
3 Hz bending mode, a lossy foam's."""

THETA_LOW = np.array([-1.0, 0.0])
"""Lower bounds of theta_ref (shoulder, elbow pitch), rad."""
THETA_HIGH = np.array([1.0, 1.2])
"""Upper bounds of theta_ref, rad: the hands stay in front of or above the shoulders, the cloth clear of the floor."""
K_LOW, K_HIGH = 15.0, 150.0
"""Range of k_ref, N m/rad: from an arm that sags 0.2-0.3 rad under its own weight and the cloth's (straight
forward) and resonates at about 1.8 Hz, near the swings' frequencies, to one that follows the command closely
(5.6 Hz)."""
U_LOW = np.array([*THETA_LOW, K_LOW])
"""Lower bounds of the action (theta_ref, k_ref)."""
U_HIGH = np.array([*THETA_HIGH, K_HIGH])
"""Upper bounds of the action."""
ELBOW_SHARE = 0.5
"""The elbows' stiffness as a fraction of k_ref (they move less inertia than the shoulders)."""
DAMPING_RATIO = 0.3
"""Damping ratio of each joint servo on the arm's own inertia."""
THETA_START = np.array([-0.3, 0.3])
"""theta_ref at reset (rad): arms a little down, elbows a little bent, the cloth hanging in front."""
K_START = 60.0
"""k_ref at reset, N m/rad."""
START_JITTER = 0.05
"""Half-width of the uniform jitter (rad) of the starting theta_ref drawn at each reset."""
SETTLE_TIME = 2.0
"""Seconds simulated in thick air (SETTLE_DRAG times the drag) at reset: the arms reach the start posture and the
cloth comes to rest; then 0.5 s in normal air."""
SETTLE_DRAG = 20.0
"""Factor on the air drag while settling at reset."""


def build_model(condition: str) -> mujoco.MjModel:
    """The compiled arms holding the cloth of `condition` (see `MATERIALS`)."""
    if condition not in MATERIALS:
        raise ConfigError(f"unknown cloth condition {condition!r}; conditions are {', '.join(CONDITIONS + UNSEEN)}")
    material = MATERIALS[condition]
    xml = resources.files("dpmpb.tasks").joinpath("assets", "cloth.xml").read_text()
    spec = mujoco.MjSpec.from_string(xml)
    flex = spec.flexes[0]
    flex.young, flex.thickness = material.plate()
    flex.poisson, flex.damping = POISSON, ELASTIC_DAMPING
    bodies = [b for b in spec.bodies if b.name.startswith("cloth_")]
    for body in bodies:
        body.mass = material.mass / len(bodies)
    model = spec.compile()
    first, n = model.flex_vertadr[0], model.flex_vertnum[0]
    dofs = (model.body_dofadr[model.flex_vertbodyid[first : first + n]][:, None] + np.arange(3)).ravel()
    # Air drag as a viscous force on every vertex: the compiler refuses joint damping on a flex's vertices, but set
    # afterwards it acts as the world-frame damping it is (a falling cloth reaches v = m g / DRAG; test_cloth.py).
    model.dof_damping[dofs] = DRAG / n
    return model


def _inertia(model: mujoco.MjModel, joints: np.ndarray) -> np.ndarray:
    """Each arm joint's own inertia (kg m^2): the mass matrix's diagonal in the straight posture.

    The cloth hangs on constraints, not on the arm's joints, so this is the same for every material.
    """
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    out = []
    for dof in model.jnt_dofadr[joints]:
        unit, column = np.zeros(model.nv), np.zeros(model.nv)
        unit[dof] = 1.0
        mujoco.mj_mulM(model, data, column, unit)
        out.append(column[dof])
    return np.array(out)


def spread(vertices: np.ndarray, elements: np.ndarray) -> float:
    """How spread out the cloth is: its area seen from above over its own area, 0 hanging to 1 flat.

    Args:
        vertices: `(V, 3)` world positions.
        elements: `(E, 3)` vertex indices of its triangles.
    """
    a, b, c = (vertices[elements[:, i]] for i in range(3))
    cross = np.cross(b - a, c - a)
    return float(np.abs(cross[:, 2]).sum() / np.linalg.norm(cross, axis=1).sum())


def cloth_angle(vertices: np.ndarray, side: int) -> float:
    """The cloth's swing angle (rad): from the middle of the held top edge to the middle of the free edge.

    0 = hanging straight down, pi / 2 = straight out in front, pi = straight up (negative: swung back).
    `vertices` `(side * side, 3)`, row by row from the held edge.
    """
    top, bottom = vertices[:side].mean(axis=0), vertices[-side:].mean(axis=0)
    return float(math.atan2(bottom[0] - top[0], top[2] - bottom[2]))


class ClothEnv(Rendering, gymnasium.Env):
    """The arms and the cloth as a Gymnasium environment; see the module docstring for signals and conditions.

    Args:
        condition: the cloth, one of `CONDITIONS` or `UNSEEN`.
        render_mode: `None` or `"rgb_array"` (needs an OpenGL backend, e.g. `MUJOCO_GL=egl`; the observation's
            frame needs one in either mode).
        size: (height, width) of the camera frame, pixels.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 5}

    def __init__(
        self, condition: str = DEFAULT_CONDITION, render_mode: str | None = None, size: tuple[int, int] = (64, 64)
    ):
        self.model = build_model(condition)
        self.data = mujoco.MjData(self.model)
        self.condition = condition
        self.render_mode = render_mode
        height, width = (int(v) for v in size)
        if height < 1 or width < 1:
            raise ConfigError(f"cloth: size must be (height, width) in pixels, got {size}")
        self.RENDER_SIZE = (height, width)
        self.dt = CONTROL_PERIOD
        m = self.model
        self._n_sub = round(CONTROL_PERIOD / m.opt.timestep)
        self._joints = np.array([m.joint(name).id for name in JOINTS])
        self._qpos = m.jnt_qposadr[self._joints]
        self._act = np.array([m.actuator(name).id for name in JOINTS])
        self._elbow = np.array(["elbow" in name for name in JOINTS])
        self._inertia = _inertia(m, self._joints)
        first, n = m.flex_vertadr[0], m.flex_vertnum[0]
        self._verts = slice(first, first + n)
        self._side = round(math.sqrt(n))
        elem = m.flex_elemdataadr[0]
        self._elements = m.flex_elem[elem : elem + 3 * m.flex_elemnum[0]].reshape(-1, 3)
        self._drag = m.dof_damping.copy()
        self._theta_ref, self._k_ref = THETA_START.copy(), K_START
        torque = m.actuator_forcerange[self._act]
        limits = m.jnt_range[self._joints] + [-0.2, 0.2]  # the joint limits are soft: a margin
        self.observation_space = spaces.Dict(
            {
                "state": spaces.Box(
                    np.concatenate([torque[:, 0], limits[:, 0]]).astype(np.float32),
                    np.concatenate([torque[:, 1], limits[:, 1]]).astype(np.float32),
                    dtype=np.float32,
                ),
                "camera": spaces.Box(0, 255, (height, width, 3), dtype=np.uint8),
            }
        )
        self.action_space = spaces.Box(U_LOW.astype(np.float32), U_HIGH.astype(np.float32), dtype=np.float32)

    # -- the arms' servos ----------------------------------------------------------------------------------
    def _command(self, theta_ref: np.ndarray, k_ref: float) -> None:
        m = self.model
        kp = np.where(self._elbow, ELBOW_SHARE * k_ref, k_ref)
        m.actuator_gainprm[self._act, 0] = kp
        m.actuator_biasprm[self._act, 1] = -kp
        m.actuator_biasprm[self._act, 2] = -2.0 * DAMPING_RATIO * np.sqrt(kp * self._inertia)
        self.data.ctrl[self._act] = np.tile(theta_ref, 2)
        self._theta_ref, self._k_ref = theta_ref.copy(), float(k_ref)

    # -- signals -------------------------------------------------------------------------------------------
    def _obs(self) -> dict[str, np.ndarray]:
        d = self.data
        state = np.concatenate([d.actuator_force[self._act], d.qpos[self._qpos]]).astype(np.float32)
        return {"state": state, "camera": self.frame()}

    def cloth_vertices(self) -> np.ndarray:
        """The cloth's vertex positions `(49, 3)` (world, m), row by row from the held top edge."""
        return self.data.flexvert_xpos[self._verts].copy()

    def _info(self, diverged: bool = False) -> dict[str, Any]:
        v = self.cloth_vertices()
        return {
            "condition": self.condition,
            "time": float(self.data.time),
            "theta_ref": self._theta_ref.copy(),
            "k_ref": self._k_ref,
            "spread": spread(v, self._elements),
            "cloth_angle": cloth_angle(v, self._side),
            "vertices": v,
            "diverged": diverged,
        }

    # -- Gymnasium API -------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start with the cloth hanging at rest from the arms at `options["theta"]` (jittered), `options["k_ref"]`."""
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = sorted(set(options) - {"theta", "k_ref"})
        if unknown:
            raise ValueError(f"cloth reset: unknown option(s) {', '.join(unknown)}; the options are theta, k_ref")
        theta = np.asarray(options.get("theta", THETA_START), dtype=float)
        k_ref = float(options.get("k_ref", K_START))
        if theta.shape != (2,) or not np.all(np.isfinite(theta)) or not math.isfinite(k_ref):
            raise ValueError(f"cloth reset: theta must be 2 finite angles (rad) and k_ref finite, got {theta}, {k_ref}")
        theta = np.clip(theta + self.np_random.uniform(-START_JITTER, START_JITTER, 2), THETA_LOW, THETA_HIGH)
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        self._command(theta, float(np.clip(k_ref, K_LOW, K_HIGH)))
        # The cloth is laid out for the straight arms (qpos0): the servos' lag takes the arms to the start posture,
        # and thick air stills the swing that this starts, so that every episode starts at rest.
        m.dof_damping[:] = self._drag * SETTLE_DRAG
        mujoco.mj_step(m, d, nstep=round(SETTLE_TIME / m.opt.timestep))
        m.dof_damping[:] = self._drag
        mujoco.mj_step(m, d, nstep=round(0.5 / m.opt.timestep))
        d.time = 0.0
        return self._obs(), self._info()

    def step(self, action):
        """Command theta_ref (rad) and k_ref (N m/rad), clipped to their ranges, for one control period."""
        u = np.asarray(action, dtype=float).reshape(-1)
        if u.shape != (3,) or not np.all(np.isfinite(u)):
            raise ValueError(f"cloth: the action must be 3 finite values (theta_ref (2), k_ref), got {action}")
        u = np.clip(u, U_LOW, U_HIGH)
        self._command(u[:2], u[2])
        mujoco.mj_step(self.model, self.data, nstep=self._n_sub)
        d = self.data
        diverged = d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number > 0 or not np.all(np.isfinite(d.qpos))
        return self._obs(), 0.0, bool(diverged), False, self._info(bool(diverged))

    def _camera(self) -> str:
        return "camera"


def make(condition: str = DEFAULT_CONDITION, **kwargs: Any) -> ClothEnv:
    """A new cloth environment with the cloth of `condition` (kwargs go to `ClothEnv`)."""
    return ClothEnv(condition, **kwargs)


# -- the recording policies ----------------------------------------------------------------------------------
Policy = Callable[[np.ndarray, int], np.ndarray]


@dataclass(frozen=True)
class Swing:
    """A periodic swing of both arms, as a policy `swing(s, k) -> u`.

    The shoulder follows `centre + amplitude sin(2 pi k / period)` (rad, step k); the elbow and k_ref stay fixed.
    """

    period: int = 6
    """Steps per swing (6: 1.2 s)."""
    amplitude: float = 1.0
    """Shoulder amplitude, rad."""
    centre: float = -0.1
    """Shoulder centre, rad."""
    elbow: float = 0.2
    """Elbow pitch, rad."""
    k_ref: float = 30.0
    """Arm stiffness, N m/rad."""

    def __call__(self, s: np.ndarray | None, k: int) -> np.ndarray:
        """The command at step `k`, `(3,)`, clipped to the ranges."""
        shoulder = self.centre + self.amplitude * math.sin(2 * math.pi * k / self.period)
        return np.clip(np.array([shoulder, self.elbow, self.k_ref]), U_LOW, U_HIGH)


TARGET_SWING = Swing()
"""The swing of the target frames: a vigorous swing of a compliant arm (1.2 s, the shoulder from -1 to 0.9 rad,
k_ref 30) that flings every cloth out in front of the robot once per period (its N_periodic is 6 steps)."""
TARGET_PERIODS = 5
"""Periods of TARGET_SWING from reset before the target is taken: by then the swing repeats itself."""

OPERATOR_PERIOD = (5, 10)
"""Range of the operator's swing periods, steps (1.0-2.0 s), both ends included."""
OPERATOR_AMPLITUDE = (0.2, 1.0)
"""Range of the operator's shoulder amplitudes, rad."""
OPERATOR_CENTRE = (-0.4, 0.2)
"""Range of the operator's shoulder centres, rad."""
OPERATOR_ELBOW = (0.0, 0.8)
"""Range of the operator's elbow pitches, rad."""
SEGMENT = (20, 60)
"""Range of the steps the operator keeps one setting (and `data_policy` one kind of motion)."""


def swing_operator(seed: int) -> Policy:
    """The paper's GUI operator: periodic swings whose amplitude, period, posture and stiffness change now and then.

    Every SEGMENT steps (drawn) the operator draws a new `Swing` (period, amplitude, centre, elbow uniformly in the
    OPERATOR_* ranges, k_ref log-uniformly in [K_LOW, K_HIGH]); the swing's phase runs on across the change, as a
    person's arms do when they move a slider. A new episode (k = 0) starts with a new draw.
    """
    rng = np.random.default_rng(seed)
    swing, left, phase = Swing(), 0, 0.0

    def policy(s: np.ndarray | None, k: int) -> np.ndarray:
        nonlocal swing, left, phase
        if k == 0 or left == 0:
            swing = Swing(
                period=int(rng.integers(OPERATOR_PERIOD[0], OPERATOR_PERIOD[1] + 1)),
                amplitude=float(rng.uniform(*OPERATOR_AMPLITUDE)),
                centre=float(rng.uniform(*OPERATOR_CENTRE)),
                elbow=float(rng.uniform(*OPERATOR_ELBOW)),
                k_ref=float(np.exp(rng.uniform(math.log(K_LOW), math.log(K_HIGH)))),
            )
            left = int(rng.integers(SEGMENT[0], SEGMENT[1] + 1))
        left -= 1
        phase += 2 * math.pi / swing.period
        shoulder = swing.centre + swing.amplitude * math.sin(phase)
        return np.clip(np.array([shoulder, swing.elbow, swing.k_ref]), U_LOW, U_HIGH)

    return policy


RANDOM_HOLD = 0.3
"""Probability of a new random command at each step (`random_commands`): held 3.3 steps on average."""


def random_commands(seed: int, hold: float = RANDOM_HOLD) -> Policy:
    """The paper's random control inputs: uniform draws of (theta_ref, k_ref) in their ranges, held a while.

    A new draw with probability `hold` at each step (`dpmpb.collect.random_policy`, kind `hold`).
    """
    return random_policy(U_LOW, U_HIGH, "hold", hold, seed)


def data_policy(seed: int, random_share: float = 0.5) -> Policy:
    """The recording of the training data: random commands and the operator's swings in alternating segments.

    Each segment (SEGMENT steps, drawn) is random commands with probability `random_share`, else the operator's
    swing; so every episode shows the cloth under both and its PB is left to code the material, not the motion.
    Use as `dpmpb.collect.collect(..., policy_factory=lambda i: data_policy(seed + i))`.
    """
    rng = np.random.default_rng(seed)
    operator = swing_operator(int(rng.integers(2**31)))
    randoms = random_commands(int(rng.integers(2**31)))
    use_random, left = False, 0

    def policy(s: np.ndarray | None, k: int) -> np.ndarray:
        nonlocal use_random, left
        if k == 0 or left == 0:
            use_random, left = bool(rng.random() < random_share), int(rng.integers(SEGMENT[0], SEGMENT[1] + 1))
        left -= 1
        return randoms(s, k) if use_random else operator(s, k)

    return policy


# -- the target of control -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Target:
    """A target for control: the cloth spread out at one moment of a swing."""

    frame: np.ndarray
    """`(H, W, 3)` uint8, the camera's frame at that moment (read-only)."""
    phase: int
    """Step within the swing's period (k % period, k counted from reset) at which it was taken."""
    spread: float
    """The cloth's `spread` in that frame."""
    condition: str
    """The material it was taken in."""
    swing: Swing
    """The swing."""


@functools.lru_cache(maxsize=32)
def target(condition: str, swing: Swing = TARGET_SWING, size: tuple[int, int] = (64, 64)) -> Target:
    """The cloth of `condition` most spread out in the swing: deterministic (reset seed 0).

    Runs `swing` for TARGET_PERIODS periods from reset and returns the frame of the period that follows at the step
    where `spread` is largest, the moment the cloth lies flattest in front of the robot. Cached.
    """
    env = make(condition, size=size)
    try:
        env.reset(seed=0)
        warmup = TARGET_PERIODS * swing.period
        for k in range(warmup):
            env.step(swing(None, k))
        best = None
        for k in range(warmup, warmup + swing.period):
            obs, _, _, _, info = env.step(swing(None, k))
            if best is None or info["spread"] > best[2]:
                best = (obs["camera"], k % swing.period, info["spread"])
    finally:
        env.close()
    frame = best[0].copy()
    frame.setflags(write=False)
    return Target(frame, best[1], float(best[2]), condition, swing)


def frame_distance(frames: np.ndarray, target_frame: np.ndarray) -> np.ndarray | float:
    """Pixel-space distance of frames to a target frame: the RMS difference of intensities in [0, 1].

    `frames` `(H, W, 3)` or `(..., H, W, 3)` uint8 and `target_frame` `(H, W, 3)`: a float, or an array of the leading
    shape. 0 is the same frame; the cloth alone moving between two swing moments gives 0.05-0.2 at 64 x 64.
    """
    frames, target_frame = np.asarray(frames), np.asarray(target_frame)
    if frames.shape[-3:] != target_frame.shape or target_frame.ndim != 3:
        raise ValueError(f"frame_distance: frames {frames.shape} and target {target_frame.shape} differ in size")
    diff = (frames.astype(np.float32) - target_frame.astype(np.float32)) / 255.0
    out = np.sqrt(np.mean(diff**2, axis=(-3, -2, -1)))
    return float(out) if out.ndim == 0 else out
