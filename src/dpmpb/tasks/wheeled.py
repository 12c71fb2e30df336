"""Wheeled base with passive swivel casters on two floors (the paper's Fetch experiment).

The robot (MJCF in `assets/wheeled.xml`): a 56 kg differential-drive base, two driven wheels (radius 6.5 cm,
track 0.44 m) on sprung vertical suspension, and four passive swivel casters at the corners, 0.2 m from the
turning centre. Each caster is a fork on a vertical swivel hinge with a 3 cm trail (the wheel's axle sits behind
the swivel axis), dry friction in the swivel bearing (0.5 N m) and a weak return spring (0.3 N m at 90 degrees)
that pulls the wheel to trail behind the axis, the orientation that forward travel gives. The spring stands in for
what makes the real base drive forward easily (the paper suspects its suspension); it is weaker than the bearing
friction, so it cannot swing a caster by itself, but it helps every swing towards trailing forward and resists
every swing away from it. The base's own low-level controller turns the body-velocity command into wheel-rate
targets and servos them with a limited torque budget for translation (a 100 N push on the floor) and another for
rotation, so that a saturated push does not lose the heading.

Signals, in observation order (2 values, float32):

- `w` (2): body velocity in the body frame, averaged over the control period like visual odometry: translation
  (forward, m/s) and rotation (yaw rate, rad/s), from the pose change over the period, plus a little Gaussian
  measurement noise (`obs_noise`), clipped to `OBS_LIMIT`.

Control (action, 2 values, float32): `w_ref`, the target body velocity: translation in `[-0.3, 0.3]` m/s and
rotation in `[-1.0, 1.0]` rad/s (`W_REF_LOW`, `W_REF_HIGH`; clipped inside). One step is one control period of
0.2 s (the paper's 5 Hz): 20 physics steps of 10 ms.

Conditions (`FLOORS`, the floor's sliding friction coefficient): `room` (0.9, a grippy carpet-like floor) and
`corridor` (0.15, a polished floor); unseen: `hall` (0.4). On the room floor the casters grip, so a sideways push
on a caster turns it about its swivel; on the corridor floor the floor cannot hold the force needed to turn a stiff
caster (0.15 times a caster's 60 N of load is 9 N), so the casters skid sideways instead, and the drive wheels slip
when the base accelerates or turns hard.

Phenomenon (`reset(options={"scenario": "after_rotation"})`): after the base rotates one full turn in place,
every caster trails its circle round the turning centre, sideways to the body. Backing from there, all four casters
have to swing round from standstill at once, against their bearing friction and return springs; the lateral force
that takes at each wheel, about (0.5 + 0.3) N m over the 3 cm trail = 27 N, is what the translation budget can just
give for four. Whether they give way depends on the floor patch under the base and each caster's own state
(`CASTER_WEAR`, `PATCH`, `CASTER_JITTER`), so a constant backward command either gets the base moving within about
a second or leaves it stuck (translation near 0 while the servo pushes at its limit): measured over seeds 1000 to
1063, straight back (-0.2, 0) backs more than 0.15 m in 4 s in 36 of 64, a stuck one moves about 1 cm. Driving
forward is reliable (64 of 64): the springs help. A short drive forward first (0.4 s at 0.15 m/s, about 4 cm, a
caster trail) swings the casters behind their axes; backing, they then lead, start with little resistance and swing
round one by one while the base already moves: 64 of 64 (0.4 s at 0.1 m/s: 58, 0.2 s: 41). Turning in place does
not free them: the casters roll round their circles, trailing or leading (the bearing friction holds a leading
caster), and stay sideways: turning against the rotation for 0.6 s, then straight back, 38 of 64; backing while
turning against it (-0.2, -0.25) 43, the same way (-0.2, 0.25) 36, rotation alternating 38. On the corridor floor
the casters skid sideways instead, and backing after a rotation always works, as on the unseen hall floor (64 of
64 for each of these commands). `python -m dpmpb.experiments.tune_wheeled --physics 64` prints this table.

Scenarios (`options["scenario"]`): `rest` (default) starts at rest with the casters at random angles;
`after_rotation` then turns the base one full turn (`options["direction"]`: +1 counter-clockwise, the default, or
-1; `options["rotation_speed"]`: rad/s, drawn from `ROTATION_SPEED` if not given) and stops for `STOP_STEPS` steps
before returning the first observation. The rotation's observations and commands are in `info["prelude_w"]` and
`info["prelude_w_ref"]` (each `(n, 2)`), to warm up a model's recurrent state.

`info` holds `condition`, `time` (s since the first observation), `pose` (x, y, yaw in the world: m, m, rad),
`caster_angles` (4 swivel angles in `CASTERS` order, rad in (-pi, pi], 0 = trailing behind the axis as in forward
travel), `wheel_speed` (surface speed of the left and right drive wheels, m/s), `drive_force` (the translation
servo's push, N), `friction` (this episode's floor coefficient) and `pushing` (a push is still active).
"""

from __future__ import annotations

from importlib import resources
from typing import Any, ClassVar

import gymnasium
import mujoco
import numpy as np
from gymnasium import spaces

from dpmpb.errors import ConfigError
from dpmpb.tasks._mujoco import Rendering

FLOORS = {"room": 0.9, "corridor": 0.15, "hall": 0.4}
"""Floor sliding friction coefficient per condition."""
CONDITIONS = ("room", "corridor")
UNSEEN = ("hall",)
DEFAULT_CONDITION = "room"

CASTERS = ("fl", "fr", "rl", "rr")
"""Caster order: front-left, front-right, rear-left, rear-right."""
CASTER_RADIUS = 0.2
"""Distance (m) of the casters' swivel axes from the base's turning centre, the middle of the drive axle."""

CONTROL_PERIOD = 0.2
"""Seconds per env step (the paper's 5 Hz)."""

W_REF_LOW = np.array([-0.3, -1.0])
W_REF_HIGH = np.array([0.3, 1.0])
"""Range of the velocity command `w_ref` (m/s, rad/s)."""

OBS_LIMIT = np.array([2.0, 4.0])
"""Bounds of the measured velocity `w` (m/s, rad/s), far beyond what the commands and pushes produce."""

FRICTION_JITTER = 0.1
"""Per-episode relative spread of the floor friction (uniform, +-10%): a floor is never the same everywhere."""
CASTER_WEAR = 0.35
"""Relative spread (uniform, +-35%) of the swivel friction and return spring of all four casters together: the
floor's pile and the grit in the casters' bearings differ from place to place. This is what makes backing after a
rotation succeed in some trials and not others."""
PATCH = 0.3
"""Side (m) of the square floor patches over which the common factor (`CASTER_WEAR`) is the same: it is a property
of where the base stands (drawn per patch and per episode), so a base that turns in place or is stuck keeps its
patch, and an episode that drives across many patches does not have casters of its own."""
CASTER_JITTER = 0.1
"""Relative spread (uniform, +-10%) of each caster's own friction and spring around the episode's common value."""
CASTER_RACE = np.pi
"""Swivel angle (rad) over which a caster's friction and spring factors are redrawn once on average: a worn bearing
does not turn equally freely all round its race. So the casters' stiffness changes as they swivel, inside an
episode as well as between episodes, and a caster that does not swivel (a stalled base) keeps its own."""

SETTLE_TIME = 0.5
"""Seconds simulated at reset with a zero command, so that the base starts at rest on its suspension."""
ROTATION_SPEED = (0.7, 1.0)
"""Range (rad/s) from which the `after_rotation` scenario draws its rotation speed."""
STOP_STEPS = 3
"""Steps with a zero command between the end of that rotation and the first observation."""


def build_model(condition: str) -> mujoco.MjModel:
    """The compiled base on the floor of `condition` (see `FLOORS`)."""
    if condition not in FLOORS:
        known = ", ".join(CONDITIONS + UNSEEN)
        raise ConfigError(f"unknown wheeled condition {condition!r}; conditions are {known}")
    xml = resources.files("dpmpb.tasks").joinpath("assets", "wheeled.xml").read_text()
    model = mujoco.MjModel.from_xml_string(xml)
    model.geom_friction[model.geom("floor").id, 0] = FLOORS[condition]
    return model


def _yaw(quat: np.ndarray) -> float:
    w, x, y, z = quat
    return float(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def _wrap(angle):
    return np.angle(np.exp(1j * np.asarray(angle)))


class WheeledBaseEnv(Rendering, gymnasium.Env):
    """The caster base as a Gymnasium environment; see the module docstring for signals, conditions, scenarios.

    Args:
        condition: the floor, one of `CONDITIONS` or `UNSEEN`.
        render_mode: `None` or `"rgb_array"` (needs an OpenGL backend, e.g. `MUJOCO_GL=egl`).
        obs_noise: standard deviations of the Gaussian noise on `w` (m/s, rad/s); `(0, 0)` for exact readings.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 5}

    def __init__(
        self,
        condition: str = DEFAULT_CONDITION,
        render_mode: str | None = None,
        obs_noise: tuple[float, float] = (0.005, 0.01),
    ):
        self.model = build_model(condition)
        self.data = mujoco.MjData(self.model)
        self.condition = condition
        self.render_mode = render_mode
        self.obs_noise = np.asarray(obs_noise, dtype=float).reshape(2)
        self.dt = CONTROL_PERIOD
        m = self.model
        self._n_sub = round(CONTROL_PERIOD / m.opt.timestep)
        self._base = m.body("base").id
        self._swivel_qpos = np.array([m.joint(f"swivel_{c}").qposadr[0] for c in CASTERS])
        self._swivel_dof = np.array([m.joint(f"swivel_{c}").dofadr[0] for c in CASTERS])
        self._springs = np.array([m.tendon(f"return_{c}").id for c in CASTERS])
        self._wheel_dof = np.array([m.joint(f"wheel_{s}").dofadr[0] for s in "lr"])
        self._translation = m.actuator("translation").id
        self._rotation = m.actuator("rotation").id
        self._floor = m.geom("floor").id
        # The base controller converts w_ref into wheel rates with the drive geometry (m).
        self._wheel_radius = float(m.geom("wheel_l").size[0])
        self._track = float(m.body("hub_l").pos[1] - m.body("hub_r").pos[1])
        # Nominal values that the per-episode jitter scales.
        self._friction0 = float(m.geom_friction[self._floor, 0])
        self._swivel_friction0 = m.dof_frictionloss[self._swivel_dof].copy()
        self._spring0 = m.tendon_stiffness[self._springs].copy()
        self._wear = 1.0
        self._own = np.ones((2, 4))
        self._floor_seed = 0
        self._patch: tuple[int, int] | None = None
        self._push_force = np.zeros(3)
        self._push_body = self._base
        self._push_steps = 0
        self._last_w = np.zeros(2)
        self.observation_space = spaces.Box(
            -OBS_LIMIT.astype(np.float32), OBS_LIMIT.astype(np.float32), dtype=np.float32
        )
        self.action_space = spaces.Box(W_REF_LOW.astype(np.float32), W_REF_HIGH.astype(np.float32), dtype=np.float32)

    # -- signals -------------------------------------------------------------------------------------------
    def _pose(self) -> tuple[float, float, float]:
        q = self.data.qpos
        return float(q[0]), float(q[1]), _yaw(q[3:7])

    def _obs(self) -> np.ndarray:
        noisy = self._last_w + self.obs_noise * self.np_random.standard_normal(2)
        return np.clip(noisy, -OBS_LIMIT, OBS_LIMIT).astype(np.float32)

    def _info(self) -> dict[str, Any]:
        d = self.data
        return {
            "condition": self.condition,
            "time": float(d.time),
            "pose": np.array(self._pose()),
            "caster_angles": _wrap(d.qpos[self._swivel_qpos]),
            "wheel_speed": d.qvel[self._wheel_dof] * self._wheel_radius,
            "drive_force": float(d.actuator_force[self._translation] / self._wheel_radius),
            "friction": float(self.model.geom_friction[self._floor, 0]),
            "pushing": self._push_steps > 0,
        }

    # -- simulation ----------------------------------------------------------------------------------------
    def _simulate(self, w_ref: np.ndarray) -> None:
        """One control period at the command `w_ref`; sets `_last_w` to the period's mean body velocity."""
        d = self.data
        # Wheel rates (rad/s) of the translation (mean) and rotation (half difference) coordinates.
        d.ctrl[self._translation] = w_ref[0] / self._wheel_radius
        d.ctrl[self._rotation] = w_ref[1] * self._track / (2.0 * self._wheel_radius)
        x0, y0, yaw0 = self._pose()
        swivel0 = d.qpos[self._swivel_qpos].copy()
        left = self._n_sub
        while left > 0:
            # A push may end inside this period: run its remaining substeps with the force, the rest without.
            n = min(left, self._push_steps) if self._push_steps > 0 else left
            if self._push_steps > 0:
                d.xfrc_applied[self._push_body, :3] = self._push_force
            mujoco.mj_step(self.model, d, nstep=n)
            if self._push_steps > 0:
                self._push_steps -= n
                if self._push_steps == 0:
                    d.xfrc_applied[self._push_body, :3] = 0.0
            left -= n
        x1, y1, yaw1 = self._pose()
        turn = float(_wrap(yaw1 - yaw0))
        heading = yaw0 + turn / 2.0  # the displacement is projected on the mid-period heading
        forward = np.cos(heading) * (x1 - x0) + np.sin(heading) * (y1 - y0)
        # Each caster gets new own factors with a probability set by how far it swivelled in this period; the
        # common factor follows the floor patch the base stands on.
        swivelled = np.abs(d.qpos[self._swivel_qpos] - swivel0)
        self._redraw_casters(self.np_random.random(4) < swivelled / CASTER_RACE)
        self._last_w = np.array([forward, turn]) / CONTROL_PERIOD

    def _redraw_casters(self, which: np.ndarray) -> None:
        """New own friction and spring factors for the casters selected by `which` `(4,)`; the patch's factor."""
        n = int(which.sum())
        if n:
            self._own[:, which] = self.np_random.uniform(1 - CASTER_JITTER, 1 + CASTER_JITTER, (2, n))
        x, y, _ = self._pose()
        patch = (int(np.floor(x / PATCH + 0.5)), int(np.floor(y / PATCH + 0.5)))
        if patch != self._patch:
            self._patch = patch
            field = np.random.default_rng((self._floor_seed, patch[0] % 2**31, patch[1] % 2**31))
            self._wear = float(field.uniform(1 - CASTER_WEAR, 1 + CASTER_WEAR))
        elif not n:
            return
        m = self.model
        m.dof_frictionloss[self._swivel_dof] = self._swivel_friction0 * self._wear * self._own[0]
        m.tendon_stiffness[self._springs] = self._spring0 * self._wear * self._own[1]

    def _rotate_in_place(self, direction: float, speed: float) -> tuple[np.ndarray, np.ndarray]:
        """Turn one full turn at `speed` rad/s, then stop; returns the observations and commands of the way."""
        w_refs, ws = [], []
        turned, yaw = 0.0, self._pose()[2]
        command = np.array([0.0, direction * speed])
        # Closed on the measured heading, as a robot would do it; the cap only guards against a stalled base.
        for _ in range(round(4 * np.pi / (speed * CONTROL_PERIOD))):
            if turned >= 2 * np.pi:
                break
            self._simulate(command)
            new_yaw = self._pose()[2]
            turned += abs(float(_wrap(new_yaw - yaw)))
            yaw = new_yaw
            w_refs.append(command)
            ws.append(self._obs())
        for _ in range(STOP_STEPS):
            self._simulate(np.zeros(2))
            w_refs.append(np.zeros(2))
            ws.append(self._obs())
        return np.array(ws, dtype=np.float32), np.array(w_refs, dtype=np.float32)

    # -- Gymnasium API -------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start at rest with fresh per-episode physics; `options["scenario"]`: `rest` or `after_rotation`."""
        super().reset(seed=seed)
        options = dict(options or {})
        scenario = options.pop("scenario", "rest")
        direction = float(np.sign(options.pop("direction", 1.0)) or 1.0)
        speed = options.pop("rotation_speed", None)
        if scenario not in ("rest", "after_rotation"):
            raise ValueError(f"wheeled: unknown scenario {scenario!r}; scenarios are rest, after_rotation")
        if options:
            raise ValueError(
                f"wheeled: unknown reset options {sorted(options)}; known: scenario, direction, rotation_speed"
            )
        if speed is not None and not 0.05 <= speed <= W_REF_HIGH[1]:
            raise ValueError(f"wheeled: rotation_speed must be in [0.05, {W_REF_HIGH[1]}] rad/s, got {speed}")
        m, d, rng = self.model, self.data, self.np_random
        m.geom_friction[self._floor, 0] = self._friction0 * rng.uniform(1 - FRICTION_JITTER, 1 + FRICTION_JITTER)
        mujoco.mj_resetData(m, d)
        # The floor's patches are new in every episode; the base starts in the middle of one.
        self._floor_seed, self._patch = int(rng.integers(2**31)), None
        self._redraw_casters(np.ones(4, bool))
        d.qpos[self._swivel_qpos] = rng.uniform(-np.pi, np.pi, size=4)
        self._push_steps = 0
        d.ctrl[:] = 0.0
        mujoco.mj_step(m, d, nstep=round(SETTLE_TIME / m.opt.timestep))
        self._last_w = np.zeros(2)
        prelude_w, prelude_w_ref = np.zeros((0, 2), np.float32), np.zeros((0, 2), np.float32)
        if scenario == "after_rotation":
            speed = float(rng.uniform(*ROTATION_SPEED) if speed is None else speed)
            prelude_w, prelude_w_ref = self._rotate_in_place(direction, speed)
        d.time = 0.0
        info = self._info()
        info.update(scenario=scenario, prelude_w=prelude_w, prelude_w_ref=prelude_w_ref)
        return self._obs(), info

    def step(self, action):
        """Command the body velocity `action` (w_ref: m/s, rad/s; clipped) for one control period."""
        w_ref = np.asarray(action, dtype=float).reshape(2)
        if not np.all(np.isfinite(w_ref)):
            raise ValueError(f"wheeled: w_ref must be finite, got {w_ref}")
        self._simulate(np.clip(w_ref, W_REF_LOW, W_REF_HIGH))
        return self._obs(), 0.0, False, False, self._info()

    def push(self, force, duration: float, body: str | None = None) -> None:
        """Apply `force` (N, world frame, at the body's centre of mass) for `duration` s from the next step on.

        `body` defaults to the base. A new push replaces one still active.
        """
        self.data.xfrc_applied[self._push_body, :3] = 0.0
        self._push_body = self._base if body is None else self.model.body(body).id
        self._push_force = np.asarray(force, dtype=float).reshape(3)
        self._push_steps = max(1, round(duration / self.model.opt.timestep))

    def _camera(self) -> str:
        return "track"  # follows the base


def make(condition: str = DEFAULT_CONDITION, **kwargs: Any) -> WheeledBaseEnv:
    """A new wheeled-base environment on the floor of `condition` (kwargs go to `WheeledBaseEnv`)."""
    return WheeledBaseEnv(condition, **kwargs)
