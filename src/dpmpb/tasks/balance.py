"""Balance of a standing musculoskeletal humanoid whose body state changes (the paper's Musashi experiment).

The robot (MuJoCo, `assets/balance.xml`): a 28 kg body, 1.2 m tall, standing on two feet (0.32 x 0.10 m soles,
0.18 m apart). The waist and the legs are one rigid piece on a free joint; a torso sits on a stiff, springy spine
pitch joint; each foot hangs on a two-axis ankle (pitch, roll) without a motor, its pitch held a little by a
passive stiffness (ligaments, `ANKLE_STIFFNESS`) that rests in the foot's true flat pose. Eight ankle muscles, four per
foot (front/back x inner/outer), hold the ankles. Each is a fixed tendon (4 cm moment arm about both ankle axes,
so front/back and inner/outer muscles are antagonists) driven by a position actuator: a series-elastic spring
that only pulls, towards a rest length that follows the target l_ref through a first-order lag (0.15 s). All
muscles are pre-tensioned, so standing is a co-contraction and the body is compliant: pushed, it sways forward
and back at about 1.0 Hz and rings for seconds. Sideways the two ankles lock the rigid legs, so z_y moves only
by millimetres. The control period is 0.2 s (5 Hz, the paper's): 30 steps = 6 s.

Signals (observation = [z, f, l], action = l_ref; float32):
    z     (2)  ZMP (x forward, y left) in metres: the centre of pressure of the sole-floor contact normal forces,
               relative to the midpoint between the feet (0.0 = under the ankles). The soles end at x = +-0.16.
    f     (8)  muscle tensions in N (0 when slack; 324 N each when standing upright).
    l     (8)  muscle lengths in m (0.300 with the ankles at their calibrated zero; about +-2 mm in use).
    l_ref (8)  muscle target lengths in m, absolute, in [L_MIN, L_MAX] = L_STAND +- 1.5 mm (clipped).
Muscle order: MUSCLES = l_front_in, l_front_out, l_back_in, l_back_out, r_front_in, ... ("l_"/"r_" the left or
right foot, "in" its medial side).

Conditions, named `sp<spine pitch>_ao<ankle offset>[_soft]` in degrees (`condition_name`):
    spine pitch theta_sp in {-5, 0, +5}: the torso leans forward (+) or back, moving the centre of mass.
    ankle pitch offset theta_ao in {-5, 0, +5}: a calibration deviation; the muscle-length-to-ankle-angle relation
        is shifted, so the same muscle lengths hold the shank theta_ao further forward (+), where the ankles'
        passive stiffness (at rest in the true flat pose) carries the lean.
    "_soft": soft soles (a springy sole joint under each foot, in series with the ankle); default hard (rigid).
CONDITIONS: the nine hard-sole combinations "sp-5_ao-5" ... "sp0_ao0" ... "sp+5_ao+5" (the paper's simulation).
UNSEEN: "sp+2.5_ao0" (between trained postures) and "sp0_ao0_soft" (the other sole). Any angles in [-5, 5] can
be named, e.g. "sp-2.5_ao+2.5_soft".

Phenomenon. With the same l_ref the condition changes the standing state and the response: 5 deg of ankle offset
move the standing ZMP by 4.8 cm while the muscles' tensions and lengths hardly change (2 N, 0.06 mm: the ligaments
carry the lean); 5 deg of spine pitch move the ZMP by 1.0 cm and the front/back tensions by 7 N each way (the
muscles carry it). So the two postures leave different signatures in (z, f, l), which PB can lay out on two axes;
without the ligaments both would be the same lean offset (sp+5 would stand exactly like ao+0.8). Soft soles make
the sway slower (0.83 Hz) and longer-lasting.
A 0.2 s forward push on the waist (`push`, PUSH_FORCE) makes z_x swing by 4 cm and ring; the paper's error
E_z = sum over 30 steps of |z_x - z_x_ref| measures the recovery (`push_trial`). l_ref sets the ankle torque and
so the ZMP, but through the muscles' lag and non-minimum-phase: relaxing the muscles that hold the ZMP forward
moves it back at once, then the body tips forward and brings it further forward. `PDPolicy` is the paper's PD
baseline on the ZMP and `tune_pd` tunes it on seeded push trials: the paper's gains (0.03, 0.1) cut E_z to about
0.75 of no control, the lag turning their derivative action into stiffness; tuned gains (kp 0.4, kd -0.1: relaxing
the ankles in time with the sway) cut it to about 0.3.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from importlib import resources
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np

from dpmpb.errors import ConfigError
from dpmpb.tasks._mujoco import Rendering

CONTROL_PERIOD = 0.2
"""Seconds per env step (the paper's 5 Hz)."""

SPINE_PITCHES = (-5.0, 0.0, 5.0)
"""Trained spine pitch angles, degrees."""
ANKLE_OFFSETS = (-5.0, 0.0, 5.0)
"""Trained ankle pitch offsets, degrees."""
POSTURE_LIMIT = 5.0
"""Largest spine pitch or ankle offset (degrees) a condition may name: random motion stays safe within it."""

MUSCLES = tuple(f"{side}_{fb}_{io}" for side in "lr" for fb in ("front", "back") for io in ("in", "out"))
"""Names of the eight ankle muscles, in signal order."""

MOMENT_ARM = 0.04
"""Muscle moment arm about both ankle axes, metres."""
REST_LENGTH = 0.30
"""Muscle path length with the ankles at their calibrated zero, metres."""
STIFFNESS = 36000.0
"""Muscle (series-elastic tendon) stiffness, N/m: the eight give the ankles 3.1 times the stiffness that gravity
takes away (m g h = 147 N m/rad), so the body stands on its muscles (and a little on the ankles' passive
stiffness, `ANKLE_STIFFNESS`), compliantly."""
DAMPING = 900.0
"""Muscle damping, N s/m: a sway damping ratio of about 0.1, so a push rings for a few seconds."""
LAG = 0.15
"""Time constant of the first-order lag from the target l_ref to the muscle's rest length, seconds."""
PRETENSION = 0.009
"""Stretch of each muscle beyond its target while standing upright, metres (tension STIFFNESS * PRETENSION)."""
MAX_TENSION = 1500.0
"""Largest muscle tension, N."""
L_STAND = REST_LENGTH - PRETENSION
"""Standing target length of every muscle, metres."""
L_RANGE = 0.0015
"""Half-width of the l_ref range around L_STAND, metres: random targets in it keep the body standing."""
L_MIN = L_STAND - L_RANGE
"""Lower bound of l_ref, metres."""
L_MAX = L_STAND + L_RANGE
"""Upper bound of l_ref, metres."""

ANKLE_STIFFNESS = 70.0
"""Passive rotational stiffness of each ankle pitch joint (ligaments, joint capsule), N m/rad, at rest in the
foot's true flat pose. It is what tells a calibration deviation from a posture: with an ankle offset the muscles
hold the joint away from that rest and the ligaments carry part of the lean, so tensions and ZMP no longer change
in proportion, as they do for a spine pitch. 70 N m/rad per ankle is about 30 % of the muscles' stiffness there."""
SOFT_SOLE_STIFFNESS = 1000.0
"""Rotational stiffness of a soft sole about pitch and roll, N m/rad per foot (hard soles are rigid)."""
SOFT_SOLE_DAMPING = 5.0
"""Rotational damping of a soft sole, N m s/rad per foot: foam is lossy."""

PUSH_FORCE = 20.0
"""Default push on the waist, N (forward): the paper's 30 N scaled to this lighter body (0.7 N/kg)."""
PUSH_DURATION = 0.2
"""Default push duration, seconds (the paper's)."""
RANDOM_PUSH_SCALE = (0.4, 1.1)
"""Random pushes (reset option `push_every`): PUSH_FORCE times a factor drawn in this range, forward or backward."""

# Signs of each muscle's length change per radian of (ankle pitch, ankle roll). Pitch about +y turns the toes
# down, which stretches the front muscles; roll about +x lifts the foot's left edge, which slackens the muscles on
# that side (outer on the left foot, inner on the right).
_SIGNS = np.array(
    [
        (1.0 if fb == "front" else -1.0, -1.0 if (io == "out") == (side == "l") else 1.0)
        for side in "lr"
        for fb in ("front", "back")
        for io in ("in", "out")
    ]
)
_SETTLE_LAG = 0.6  # s, the muscles' lag while settling
_SETTLE_DAMPING = (100.0, 100.0, 100.0, 30.0, 30.0, 30.0)  # on the free joint while settling (N s/m, N m s/rad)
_SOLE_ARMATURE = 0.05  # kg m^2 on the soft-sole joints: keeps the light sole plate's spring mode slow enough
_FOOT_TILT_LIMIT = math.radians(15.0)  # a sole plate rotating this far off the floor is tipping over
_BODY_TILT_LIMIT = math.radians(30.0)
_NAME = re.compile(r"^sp(0|[+-]\d+(?:\.\d+)?)_ao(0|[+-]\d+(?:\.\d+)?)(_soft)?$")


def condition_name(spine_pitch: float, ankle_offset: float, sole: str = "hard") -> str:
    """The canonical condition name, e.g. `condition_name(5, -2.5, "soft") == "sp+5_ao-2.5_soft"`."""

    def fmt(v: float) -> str:
        return "0" if v == 0 else f"{v:+g}"

    return f"sp{fmt(spine_pitch)}_ao{fmt(ankle_offset)}" + ("_soft" if sole == "soft" else "")


CONDITIONS = tuple(condition_name(s, a) for s in SPINE_PITCHES for a in ANKLE_OFFSETS)
UNSEEN = ("sp+2.5_ao0", "sp0_ao0_soft")
DEFAULT_CONDITION = "sp0_ao0"


@dataclass(frozen=True)
class Condition:
    """A body state: spine pitch and ankle pitch offset in degrees, and the sole ("hard" or "soft")."""

    spine_pitch: float
    ankle_offset: float
    sole: str

    @classmethod
    def parse(cls, name: str) -> Condition:
        """The condition called `name`; a `ConfigError` naming the known conditions otherwise."""
        m = _NAME.match(name) if isinstance(name, str) else None
        if m is None:
            raise ConfigError(
                f"unknown balance condition {name!r}; conditions are {', '.join(CONDITIONS + UNSEEN)} "
                "(or any 'sp<deg>_ao<deg>[_soft]' with both angles in [-5, 5])"
            )
        cond = cls(float(m[1]), float(m[2]), "soft" if m[3] else "hard")
        if max(abs(cond.spine_pitch), abs(cond.ankle_offset)) > POSTURE_LIMIT:
            raise ConfigError(f"balance condition {name!r}: spine pitch and ankle offset must lie in [-5, 5] deg")
        if cond.name != name:
            raise ConfigError(f"balance condition {name!r}: write it as {cond.name!r}")
        return cond

    @property
    def name(self) -> str:
        """The canonical name."""
        return condition_name(self.spine_pitch, self.ankle_offset, self.sole)


def build_model(condition: Condition) -> mujoco.MjModel:
    """The MuJoCo model of the humanoid in `condition`: the asset plus muscles, posture and soles."""
    xml = resources.files("dpmpb.tasks").joinpath("assets", "balance.xml").read_text()
    spec = mujoco.MjSpec.from_string(xml)
    # The spine spring's rest angle is the posture; `reset` bends the torso there before settling.
    spec.joint("spine_pitch").springref = math.radians(condition.spine_pitch)
    for side in "lr":
        # The calibration deviation: `ref` is the ankle angle at which the foot sits in its modelled (flat) pose,
        # while the muscle paths (fixed tendons) read the angle from zero. So the muscles see the flat foot turned
        # by the offset and, holding their usual lengths, lean the shank forward. The ankle's passive stiffness
        # rests at the true flat pose (springref = ref), so it resists that lean.
        ankle = spec.joint(f"ankle_pitch_{side}")
        ankle.ref = math.radians(condition.ankle_offset)
        ankle.springref = ankle.ref
        ankle.stiffness = [ANKLE_STIFFNESS, 0.0, 0.0]
        if condition.sole == "soft":
            for axis, direction in (("pitch", [0.0, 1.0, 0.0]), ("roll", [1.0, 0.0, 0.0])):
                joint = spec.body(f"sole_{side}").add_joint(
                    name=f"sole_{axis}_{side}", type=mujoco.mjtJoint.mjJNT_HINGE, axis=direction
                )
                joint.stiffness = [SOFT_SOLE_STIFFNESS, 0.0, 0.0]
                joint.damping = [SOFT_SOLE_DAMPING, 0.0, 0.0]
                joint.armature = _SOLE_ARMATURE
    for name, (s_pitch, s_roll) in zip(MUSCLES, _SIGNS, strict=True):
        side = name[0]
        # A fixed tendon is a muscle path with a constant moment arm: length = sum of coef * joint angle.
        tendon = spec.add_tendon(name=name)
        tendon.wrap_joint(f"ankle_pitch_{side}", MOMENT_ARM * s_pitch)
        tendon.wrap_joint(f"ankle_roll_{side}", MOMENT_ARM * s_roll)
        # A position actuator on the tendon is a spring of stiffness kp towards its lagged target (timeconst)
        # plus a damper: a series-elastic muscle. Its force range [-MAX_TENSION, 0] lets it pull, never push.
        act = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_TENDON)
        act.set_to_position(kp=STIFFNESS, kv=DAMPING, timeconst=LAG)
        act.ctrlrange = [L_MIN - REST_LENGTH, L_MAX - REST_LENGTH]
        act.forcerange = [-MAX_TENSION, 0.0]
    return spec.compile()


def ankle_targets(lean_pitch: float = 0.0, lean_roll: float = 0.0) -> np.ndarray:
    """Muscle targets (8,) that command the ankles to lean the body `lean_pitch` rad forward, `lean_roll` rad left.

    Relative to L_STAND and not clipped to [L_MIN, L_MAX]; gravity makes the actual lean larger.
    """
    # Leaning forward with the foot flat turns the foot toes-up relative to the shank (negative ankle pitch);
    # leaning left tilts the legs left, i.e. a positive ankle roll of the foot relative to the shank.
    return L_STAND + MOMENT_ARM * (-_SIGNS[:, 0] * lean_pitch + _SIGNS[:, 1] * lean_roll)


class BalanceEnv(Rendering, gym.Env):
    """The standing humanoid in one condition; one step holds the targets l_ref for CONTROL_PERIOD seconds.

    `reset()` starts standing at rest holding l_ref = L_STAND (or `options={"l_ref": (8,)}`); `info["z_stand"]`
    is that standing ZMP (the reference of E_z). The reward is -|z - z_stand|_2. The episode terminates when the
    body falls (a sole tips more than 15 deg, the waist more than 30 deg, or the physics diverges); `info["fallen"]`
    says so. Other ground truth in `info`: "com" (x, y of the centre of mass, m, same frame as z), "ankle_angle"
    (pitch, roll of the left then right ankle, rad, from the flat foot), "pushing".
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": round(1 / CONTROL_PERIOD)}
    RENDER_SIZE = (480, 480)

    def __init__(self, condition: str = DEFAULT_CONDITION, render_mode: str | None = None):
        self.condition = Condition.parse(condition)
        self.render_mode = render_mode
        self.model = build_model(self.condition)
        self.data = mujoco.MjData(self.model)
        self.dt = CONTROL_PERIOD
        self.n_substeps = round(CONTROL_PERIOD / self.model.opt.timestep)
        n = len(MUSCLES)
        self.action_space = gym.spaces.Box(L_MIN, L_MAX, shape=(n,), dtype=np.float32)
        self.observation_space = gym.spaces.Box(
            low=np.array([-1.0, -1.0] + [0.0] * n + [REST_LENGTH - 0.1] * n, dtype=np.float32),
            high=np.array([1.0, 1.0] + [MAX_TENSION] * n + [REST_LENGTH + 0.1] * n, dtype=np.float32),
        )
        m = self.model
        self._soles = {m.geom("sole_l").id, m.geom("sole_r").id}
        self._feet = [m.body("sole_l").id, m.body("sole_r").id]
        self._waist = m.body("waist").id
        self._spine_qpos = m.joint("spine_pitch").qposadr[0]
        ankles = [m.joint(f"ankle_{axis}_{side}") for side in "lr" for axis in ("pitch", "roll")]
        self._ankle_qpos = [j.qposadr[0] for j in ankles]
        self._tendons = [m.tendon(name).id for name in MUSCLES]
        self._settled: dict[bytes, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._pushes: list[list[Any]] = []  # [body id, force (3,), physics steps left]
        self._push_every: int | None = None  # random pushes while recording (reset option)
        self._push_phase, self._k, self._disturbed = 0, 0, False
        self._z_stand = np.zeros(2)

    # -- gymnasium API -----------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start standing at rest, holding `options["l_ref"]` (default: L_STAND for every muscle).

        `options["push_every"]` = N: while recording, push the waist for PUSH_DURATION every N steps (from a random
        first step), forward or backward with PUSH_FORCE times a factor in RANDOM_PUSH_SCALE. Every step's `info`
        says whether a push acted during it (`disturbed`), which `dpmpb collect` records for the trainer.
        """
        super().reset(seed=seed)
        every = (options or {}).get("push_every")
        if every is not None and (isinstance(every, bool) or not isinstance(every, int) or every < 1):
            raise ConfigError(f"balance reset option push_every: {every!r} must be a whole number of steps >= 1")
        self._push_every, self._k = every, 0
        self._push_phase = 0 if every is None else int(self.np_random.integers(every))
        l_ref = np.full(len(MUSCLES), L_STAND)
        if options and options.get("l_ref") is not None:
            l_ref = np.clip(np.asarray(options["l_ref"], dtype=np.float64).reshape(len(MUSCLES)), L_MIN, L_MAX)
        key = l_ref.tobytes()
        if key not in self._settled:
            self._settled[key] = self._settle(l_ref)
        qpos, qvel, act = self._settled[key]
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:], self.data.qvel[:], self.data.act[:] = qpos, qvel, act
        self.data.ctrl[:] = l_ref - REST_LENGTH
        mujoco.mj_forward(self.model, self.data)
        self._pushes, self._disturbed = [], False
        self._z_stand = self._zmp()
        return self._observation(), self._info(fallen=False)

    def step(self, action):
        """Hold the targets `action` (m, clipped to [L_MIN, L_MAX]) for one control period."""
        l_ref = np.clip(np.asarray(action, dtype=np.float64), L_MIN, L_MAX)
        self.data.ctrl[:] = l_ref - REST_LENGTH
        if self._push_every is not None and self._k % self._push_every == self._push_phase:
            scale = self.np_random.uniform(*RANDOM_PUSH_SCALE) * self.np_random.choice((-1.0, 1.0))
            self.push((PUSH_FORCE * scale, 0.0, 0.0), PUSH_DURATION, "waist")
        self._k += 1
        self._disturbed = bool(self._pushes)
        left = self.n_substeps
        while left > 0:
            # Physics steps in bulk, split where a push ends.
            self.data.xfrc_applied[:] = 0.0
            for body, force, _ in self._pushes:
                self.data.xfrc_applied[body, :3] += force
            chunk = min([left] + [p[2] for p in self._pushes])
            mujoco.mj_step(self.model, self.data, nstep=chunk)
            left -= chunk
            for p in self._pushes:
                p[2] -= chunk
            self._pushes = [p for p in self._pushes if p[2] > 0]
        self.data.xfrc_applied[:] = 0.0
        fallen = self._fallen()
        obs = self._observation()
        reward = -float(np.linalg.norm(obs[:2] - self._z_stand))
        return obs, reward, fallen, False, self._info(fallen)

    def _camera(self) -> mujoco.MjvCamera:
        camera = mujoco.MjvCamera()  # seen from the front left
        camera.lookat[:] = (0.0, 0.0, 0.5)
        camera.distance, camera.azimuth, camera.elevation = 2.2, 135.0, -15.0
        return camera

    def push(self, force, duration: float = PUSH_DURATION, body: str | None = None) -> None:
        """Push `body` (default the waist) with `force` (N, world, 3-vector) for `duration` s from the next step."""
        name = body or "waist"
        try:
            body_id = self.model.body(name).id
        except KeyError:
            bodies = [self.model.body(i).name for i in range(1, self.model.nbody)]
            raise ConfigError(f"push: unknown body {name!r}; bodies are {', '.join(bodies)}") from None
        steps = round(duration / self.model.opt.timestep)
        if steps > 0:
            self._pushes.append([body_id, np.asarray(force, dtype=np.float64).reshape(3), steps])

    # -- internals ---------------------------------------------------------------------------------------------
    def _settle(self, l_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(qpos, qvel, act) of the body at rest holding `l_ref`, reached gently from the upright pose."""
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[self._spine_qpos] = math.radians(self.condition.spine_pitch)
        d.ctrl[:] = l_ref - REST_LENGTH
        mujoco.mj_kinematics(m, d)
        mujoco.mj_tendon(m, d)
        # Upright, the muscles first pull evenly (their lagged targets just short of their lengths), then the
        # targets drift to l_ref through a slow lag while the free body moves as if through honey: released at
        # once, a condition whose rest pose leans (ankle offset) would jerk onto a sole edge and might fall.
        d.act[:] = d.ten_length[self._tendons] - PRETENSION
        saved = m.actuator_dynprm[:, 0].copy(), m.dof_damping[:6].copy()
        m.actuator_dynprm[:, 0] = _SETTLE_LAG
        m.dof_damping[:6] = _SETTLE_DAMPING
        mujoco.mj_step(m, d, nstep=round(4.0 / m.opt.timestep))
        m.actuator_dynprm[:, 0], m.dof_damping[:6] = saved
        mujoco.mj_step(m, d, nstep=round(2.0 / m.opt.timestep))
        return d.qpos.copy(), d.qvel.copy(), d.act.copy()

    def _zmp(self) -> np.ndarray:
        """Centre of pressure (x, y) of the sole contacts relative to the midpoint between the feet, metres."""
        m, d = self.model, self.data
        force = np.zeros(6)
        total, moment = 0.0, np.zeros(2)
        for i in range(d.ncon):
            contact = d.contact[i]
            if contact.geom1 in self._soles or contact.geom2 in self._soles:
                mujoco.mj_contactForce(m, d, i, force)
                total += force[0]  # the normal component comes first in the contact frame
                moment += force[0] * contact.pos[:2]
        origin = d.xpos[self._feet, :2].mean(axis=0)
        return moment / total - origin if total > 1e-6 else np.zeros(2)

    def _observation(self) -> np.ndarray:
        tension = -self.data.actuator_force
        length = self.data.ten_length[self._tendons] + REST_LENGTH
        return np.concatenate([self._zmp(), tension, length]).astype(np.float32)

    def _fallen(self) -> bool:
        d = self.data
        diverged = d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number > 0
        if diverged or not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))):
            return True
        # xmat[:, 8] is the z component of a body's z axis: the cosine of its tilt from vertical.
        feet_tipped = np.any(d.xmat[self._feet, 8] < math.cos(_FOOT_TILT_LIMIT))
        return bool(feet_tipped or d.xmat[self._waist, 8] < math.cos(_BODY_TILT_LIMIT))

    def _info(self, fallen: bool) -> dict[str, Any]:
        d = self.data
        return {
            "condition": self.condition.name,
            "time": float(d.time),
            "fallen": bool(fallen),
            "z_stand": self._z_stand.copy(),
            "com": d.subtree_com[self._waist, :2] - d.xpos[self._feet, :2].mean(axis=0),
            "ankle_angle": d.qpos[self._ankle_qpos] - self.model.qpos0[self._ankle_qpos],
            "pushing": bool(self._pushes),
            "disturbed": self._disturbed,
        }


def make(condition: str = DEFAULT_CONDITION, **kwargs: Any) -> BalanceEnv:
    """A new `BalanceEnv` in `condition` (CONDITIONS, UNSEEN or any `sp<deg>_ao<deg>[_soft]`); kwargs: render_mode."""
    return BalanceEnv(condition, **kwargs)


# -- the push experiment and its PD baseline ---------------------------------------------------------------------
Policy = Callable[[np.ndarray], np.ndarray]


def push_trial(
    env: BalanceEnv,
    policy: Policy | None = None,
    force: float = PUSH_FORCE,
    n_steps: int = 30,
    seed: int | None = None,
) -> dict[str, Any]:
    """One push experiment: reset, push the waist forward for 0.2 s, run `n_steps` steps of `policy`.

    The push is `force` times a factor drawn in [0.9, 1.1] from the env's generator (seeded by `seed`).
    `policy(obs) -> l_ref` (its `reset()` is called first if it has one); none: hold L_STAND.
    Returns `e_z`, the paper's E_z = sum_t |z_x[t] - z_x_ref| (m; z_x_ref = the standing ZMP), `z_x` (n_steps,)
    and `fallen` (an episode that falls ends early).
    """
    obs, info = env.reset(seed=seed)
    z_ref = float(info["z_stand"][0])
    if hasattr(policy, "reset"):
        policy.reset()
    env.push((force * env.np_random.uniform(0.9, 1.1), 0.0, 0.0), PUSH_DURATION, "waist")
    hold = np.full(len(MUSCLES), L_STAND, dtype=np.float32)
    z_x, fallen = [], False
    for _ in range(n_steps):
        obs, _, fallen, _, _ = env.step(hold if policy is None else policy(obs))
        z_x.append(float(obs[0]))
        if fallen:
            break
    z_x = np.array(z_x)
    return {"e_z": float(np.abs(z_x - z_ref).sum()), "z_x": z_x, "fallen": bool(fallen)}


class PDPolicy:
    """PD control of the ZMP through the ankle muscles, the paper's baseline: `u = kp * e + kd * (e - e_prev)`.

    `e = z - z_ref` (m) and its change over one step; `u` (rad per m of error) relaxes the muscles that hold the
    ZMP off its reference, i.e. commands a lean of u_x forward and -u_y left (`ankle_targets`) around L_STAND,
    clipped to the range. So positive gains move the ZMP towards z_ref at once; the body then sways after it.
    `z_ref` defaults to the first observed ZMP after each `reset()`.
    """

    def __init__(self, kp: float, kd: float, z_ref: Iterable[float] | None = None):
        self.kp, self.kd = float(kp), float(kd)
        self.z_ref = None if z_ref is None else np.asarray(z_ref, dtype=np.float64).reshape(2)
        self.reset()

    def reset(self) -> None:
        """Forget the previous error (and a reference taken from the last episode)."""
        self._prev: np.ndarray | None = None
        self._ref = self.z_ref

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Targets l_ref (8,) for the observation `obs` ([z, f, l])."""
        z = np.asarray(obs[:2], dtype=np.float64)
        if self._ref is None:
            self._ref = z.copy()
        e = z - self._ref
        u = self.kp * e + self.kd * (np.zeros(2) if self._prev is None else e - self._prev)
        self._prev = e
        # Leaning forward slackens the back muscles, whose pull presses the toes down: the ZMP moves back.
        # Sideways the ankles are locked, and a left roll command presses the left edges: the ZMP moves left.
        return np.clip(ankle_targets(u[0], -u[1]), L_MIN, L_MAX).astype(np.float32)


def tune_pd(
    condition: str = DEFAULT_CONDITION,
    kps: Iterable[float] = (-0.2, -0.1, 0.0, 0.1, 0.2, 0.4, 0.6),
    kds: Iterable[float] = (-0.2, -0.1, 0.0, 0.1, 0.2),
    seeds: Iterable[int] = (0, 1, 2),
    force: float = PUSH_FORCE,
) -> dict[str, Any]:
    """Grid search of PD gains on seeded push trials: the gains with the lowest mean E_z (a fall counts as inf).

    Returns `kp`, `kd`, `e_z` (their mean E_z) and `grid`: {(kp, kd): mean E_z}.
    """
    env = make(condition)
    seeds = tuple(seeds)
    grid = {}
    for kp in kps:
        for kd in kds:
            trials = [push_trial(env, PDPolicy(kp, kd), force, seed=s) for s in seeds]
            grid[(float(kp), float(kd))] = float(np.mean([math.inf if t["fallen"] else t["e_z"] for t in trials]))
    (kp, kd), e_z = min(grid.items(), key=lambda kv: kv[1])
    return {"kp": kp, "kd": kd, "e_z": e_z, "grid": grid}
