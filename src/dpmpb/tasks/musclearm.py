"""A musculoskeletal arm that closes a box, taught in several motion styles (the paper's MusashiLarm imitation).

The robot (MuJoCo, `assets/musclearm.xml`): a right arm at a desk, origin at the shoulder joint (x forward, y left,
z up; the desk's top at z = -0.38 m). Five joints (`JOINTS`): shoulder pitch (flexion), roll (abduction), yaw
(internal rotation), elbow flexion and forearm rotation; upper arm and forearm 0.30 m each (shoulder to elbow,
elbow to the hand's centre), 2.4 kg in all. Ten muscles (`MUSCLES`, `MOMENT_ARMS`) move it: six about the shoulder
(deltoid anterior, posterior and middle, pectoralis, infraspinatus, subscapularis), the biceps and triceps, which
cross both shoulder and elbow, and a pronator and a supinator. Each is a fixed tendon (a constant moment arm about
each joint it crosses) driven by a position actuator: a series-elastic spring (`STIFFNESS`, `DAMPING`) that only
pulls, towards a rest length that follows the target l_ref through a first-order lag (`LAG`). The arm is
compliant: holding a posture takes co-contraction, and targets that ignore gravity leave the hand 2 cm low
(measured: 20-22 mm at the start posture and along the reach). In front of it a box (0.16 x 0.22 x 0.10 m, a
mocap body placed at reset) whose lid (0.16 m, 0.12 kg) hangs on a hinge along the box's near top edge: open, it
rests on its stop at 100 deg (`LID_OPEN`), leaning 10 deg back towards the arm; pushed forward past the vertical it
falls shut. Only the hand and the forearm touch anything (the desk, the box, the lid). A fixed camera ("camera",
in front of the desk to the arm's right) sees the box, the lid and the arm. The control period is 0.2 s (5 Hz, the
paper's): 100 physics steps of 2 ms.

Signals, as the paper's s = (z, f), u = l_ref:
    z     the camera's frame, (64, 64, 3) uint8 by default (`camera_size`): observation["camera"]; a model encodes it
          into its image latent.
    f     (10) muscle tensions in N, in MUSCLES order: observation["state"]; >= 0 always (a muscle only pulls; 0 when
          slack), at most MAX_TENSION (800 N); 20-105 N in the start posture, 15-200 N while closing the lid; read
          with Gaussian sensor noise (`tension_noise`, 1 N), clipped at 0.
    l_ref (10) muscle target lengths in m, absolute (0.30 with every joint at 0): the action, clipped to
          [L_MIN, L_MAX] (each muscle's path over the joints' ranges, less a full pull's stretch at the short end).
          Shortening one target by 3 mm at the start posture raises that muscle's tension by 19-29 N within a second.
With `observe_camera=False` the observation is the tension vector alone (a Box) and nothing is rendered unless asked.

Conditions: the motion style the demonstration is to show, "<speed>_<elbow>" (`Style`): speed slow, mid or fast
(`SPEEDS`: 16, 10 or 6 s from the start of the reach to the lid shut under the hand), elbow low, mid or high
(`ELBOWS`: the elbow's swivel about the shoulder-hand line, with the forearm turned to match, `FOREARM`). The
physics is the same in every condition: the style is the teacher's, as the paper's "temporal model change" here is
the variability of human motion. It reaches a scripted teacher through `info["condition"]` and labels the
episode's class. CONDITIONS: slow_low, slow_high, fast_low, fast_high (the paper's examples); UNSEEN: mid_mid.

Reset options: "box" = (x, y, yaw) of the box's centre on the desk (m, m, rad; inside `BOX_RANGE`: x 0.34-0.44,
y -0.14-0.04, yaw -0.4-0.4), drawn uniformly there from `np_random` when not given; "lid" = its starting angle
(rad, default LID_OPEN). An episode starts at rest in the start posture (`HOME`, the hand in front of the belly,
4 cm clear of the open lid wherever the box is), each joint off by up to 0.02 rad drawn per reset (`start_jitter`:
trials from the same box differ a little, as a real robot's do), holding the targets that keep it there.

`info` (ground truth, for scoring and for a scripted teacher): "condition", "time" (s), "step" (steps since reset),
"lid_angle" (rad, 0 = shut), "closed" (lid_angle <= CLOSED_ANGLE = 5 deg now), "closed_step" (the first step after
which the lid was closed: the experiment's "steps until the lid is closed"; None until then), "box_pose" (x, y, yaw),
"hand_pos" (3, m) and "hand_quat" (4, w x y z) of the hand, "elbow_pos" (3, m; its z is the elbow's height),
"joint_angle" (5, rad), "muscle_length" (10, m) and "l_ref" (10, m, the clipped targets in force). The reward is
1 while the lid is closed, else 0; episodes never end by themselves.

Demonstrations. `Teacher` stands in for the paper's VR operator: a run-time policy `teacher(s, k, info)` that reads
the box's pose and the style from `info` at k = 0, draws a person's small variations and plans a minimum-jerk
reach to the open lid and a push that carries it over its arc until it lies shut under the hand, through the arm's
inverse kinematics (`ArmModel`, with the style's elbow swivel) and inverse statics (the targets that hold each
posture against gravity). `dpmpb collect --env musclearm --condition fast_high --teach dpmpb.tasks.musclearm:teacher
--episodes 8 --steps 100` records it; a person teaches through `dpmpb.tasks.musclearm:gamepad` (`GamepadTeleop`,
the same retargeting driven by a gamepad's sticks). `rollout` runs any policy for an episode and returns what the
experiment scores.

Phenomenon (measured over the test's seeded set, 5 drawn boxes and 2 corners of BOX_RANGE, and 10 more drawn boxes
per style): every demonstration closes the lid; the fast styles close it after 23-29 steps, the slow ones after
54-64 (about 6.4 s later; mid: 36-43); during the push the elbow is at z = -0.28 m (low) or -0.19 m (high), 9 cm
apart, the speed leaving it unchanged. The commands change by at most 16 mm per step (fast) and 6 mm (slow), and
smoothly: extrapolating the last change predicts the next command to within 0.14-0.63 of a step's change (a
random walk: 1.3).

Speed (`benchmarks/musclearm.py`, medians on the shared 2-core VM): a step with its 64x64 frame 2-5 ms, of which
physics 0.55-0.7 ms and the frame 0.6-4 ms depending on the load; the teacher plans a demonstration in 70-140 ms.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from importlib import resources
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np

from dpmpb.errors import ConfigError, RobotError
from dpmpb.tasks._mujoco import Rendering

CONTROL_PERIOD = 0.2
"""Seconds per env step (the paper's 5 Hz)."""

JOINTS = ("shoulder_pitch", "shoulder_roll", "shoulder_yaw", "elbow", "forearm_rot")
"""The five joints, in `info["joint_angle"]` order: shoulder flexion (+ swings the arm forward), abduction (+ takes
the elbow out to the right), internal rotation of the upper arm, elbow flexion, forearm pronation."""

MUSCLES = (
    "deltoid_ant",
    "deltoid_post",
    "deltoid_mid",
    "pectoralis",
    "infraspinatus",
    "subscapularis",
    "biceps",
    "triceps",
    "pronator",
    "supinator",
)
"""The ten muscles, in signal order (f, l_ref)."""

MOMENT_ARMS = np.array(
    [
        # pitch  roll    yaw    elbow  forearm
        [0.030, 0.012, 0.006, 0.000, 0.000],  # deltoid_ant: flexion, some abduction and internal rotation
        [-0.028, 0.012, -0.006, 0.000, 0.000],  # deltoid_post: extension
        [0.000, 0.032, 0.000, 0.000, 0.000],  # deltoid_mid: abduction
        [0.012, -0.028, 0.010, 0.000, 0.000],  # pectoralis: adduction, flexion, internal rotation
        [-0.006, 0.006, -0.022, 0.000, 0.000],  # infraspinatus: external rotation
        [0.000, -0.010, 0.022, 0.000, 0.000],  # subscapularis: internal rotation
        [0.012, 0.000, 0.000, 0.030, -0.006],  # biceps: elbow and shoulder flexion, supination (two joints)
        [-0.012, 0.000, 0.000, -0.028, 0.000],  # triceps: elbow and shoulder extension (two joints)
        [0.000, 0.000, 0.000, 0.006, 0.012],  # pronator: pronation, a little elbow flexion
        [0.000, 0.000, 0.000, 0.000, -0.012],  # supinator
    ]
)
"""Moment arm of each muscle about each joint, m: a pull of f N gives the joints the torques `MOMENT_ARMS.T @ f`
(N m), and the muscle's path shortens by `MOMENT_ARMS @ dq` when the joints turn by dq (a fixed tendon)."""

JOINT_RANGE = np.array([[-1.0, 2.0], [-0.3, 1.6], [-1.0, 1.3], [0.0, 2.4], [-1.3, 1.3]])
"""Range of each joint, rad (limits in the model)."""

REST_LENGTH = 0.30
"""Muscle path length with every joint at 0 (the arm hanging straight down), m."""
STIFFNESS = 15000.0
"""Muscle (series-elastic tendon) stiffness, N/m: 32 N m/rad at the shoulder's flexion and 26 at the elbow, against
the 6 N m that gravity puts on the shoulder with the arm held out: a compliant, flexible arm."""
DAMPING = 150.0
"""Muscle damping, N s/m."""
LAG = 0.1
"""Time constant of the first-order lag from the target l_ref to the muscle's rest length, seconds."""
PRETENSION = 80.0
"""Tension the teacher's inverse statics aims every muscle at, N (co-contraction): the muscles stay taut and the
joints stiff."""
MIN_TENSION = 20.0
"""Least tension the teacher's inverse statics leaves in a muscle, N."""
MAX_TENSION = 800.0
"""Largest muscle tension, N."""

LID_OPEN = math.radians(100.0)
"""The open lid's angle (on its stop), rad: 10 deg back past the vertical, towards the arm."""
CLOSED_ANGLE = math.radians(5.0)
"""The lid counts as closed at or below this angle, rad (it rests at 0 when shut)."""
LID_LENGTH = 0.16
"""From the hinge to the lid's free edge, m."""
LID_THICKNESS = 0.012
"""Of the lid's plate, m."""
BOX_HEIGHT = 0.10
"""Height of the box's walls, m; the hinge runs along the near top edge."""
BOX_DEPTH = 0.16
"""Outside depth (along the box's x) of the box, m."""
DESK_Z = -0.38
"""Height of the desk's top in the shoulder frame, m."""
_STRETCH = MAX_TENSION / STIFFNESS


def _length_bounds() -> tuple[np.ndarray, np.ndarray]:
    """Shortest and longest path of every muscle over the joints' ranges, m."""
    lo, hi = JOINT_RANGE[:, 0], JOINT_RANGE[:, 1]
    shortening = np.maximum(MOMENT_ARMS * lo, MOMENT_ARMS * hi).sum(axis=1)
    lengthening = np.minimum(MOMENT_ARMS * lo, MOMENT_ARMS * hi).sum(axis=1)
    return REST_LENGTH - shortening, REST_LENGTH - lengthening


L_MIN = np.round(_length_bounds()[0] - _STRETCH, 3)
"""Lower bound of each muscle's target length l_ref, m: its shortest path less the stretch of a full pull."""
L_MAX = np.round(_length_bounds()[1], 3)
"""Upper bound of each muscle's target length l_ref, m: its longest path (slack anywhere in the joints' ranges)."""

BOX_RANGE = {"x": (0.34, 0.44), "y": (-0.14, 0.04), "yaw": (-0.4, 0.4)}
"""Where the box may be: its centre x, y on the desk (m, shoulder frame) and its yaw (rad, about the vertical).
Reset draws it uniformly in these ranges unless told; the arm reaches anywhere in them."""


@dataclass(frozen=True)
class Style:
    """A motion style a demonstrator shows: how fast and with the elbow how high.

    Attributes:
        speed: "slow", "mid" or "fast" (`SPEEDS`: the duration of the reach and the push).
        elbow: "low", "mid" or "high" (`ELBOWS`: the swivel of the elbow about the shoulder-hand line).
    """

    speed: str
    elbow: str

    @classmethod
    def parse(cls, name: str) -> Style:
        """The style called `name` ("<speed>_<elbow>"); a `ConfigError` naming the known conditions otherwise."""
        m = _NAME.match(name) if isinstance(name, str) else None
        if m is None:
            raise ConfigError(
                f"unknown musclearm condition {name!r}; conditions are {', '.join(CONDITIONS + UNSEEN)} "
                f"(any '<speed>_<elbow>' with speed in {', '.join(SPEEDS)} and elbow in {', '.join(ELBOWS)})"
            )
        return cls(m[1], m[2])

    @property
    def name(self) -> str:
        """The condition name, e.g. "fast_high"."""
        return f"{self.speed}_{self.elbow}"


SPEEDS = {"slow": 16.0, "mid": 10.0, "fast": 6.0}
"""Seconds a style takes from the start of the reach to the lid shut under the hand (reach and push together)."""
ELBOWS = {"low": 0.15, "mid": 0.6, "high": 1.05}
"""Swivel of the elbow about the shoulder-hand line, rad, from its lowest position, outwards to the right."""
CONDITIONS = ("slow_low", "slow_high", "fast_low", "fast_high")
UNSEEN = ("mid_mid",)
DEFAULT_CONDITION = "slow_low"
_NAME = re.compile(rf"^({'|'.join(SPEEDS)})_({'|'.join(ELBOWS)})$")


def build_model() -> mujoco.MjModel:
    """The MuJoCo model: the asset plus the ten muscles (fixed tendons and pulling position actuators)."""
    xml = resources.files("dpmpb.tasks").joinpath("assets", "musclearm.xml").read_text()
    spec = mujoco.MjSpec.from_string(xml)
    for joint, bounds in zip(JOINTS, JOINT_RANGE, strict=True):
        spec.joint(joint).range = bounds
    spec.joint("lid").range = [0.0, LID_OPEN]
    for i, (name, arms) in enumerate(zip(MUSCLES, MOMENT_ARMS, strict=True)):
        tendon = spec.add_tendon(name=name)
        for joint, arm in zip(JOINTS, arms, strict=True):
            if arm:
                # The path shortens as the joint turns the way the muscle pulls: coefficient -arm.
                tendon.wrap_joint(joint, -arm)
        # A position actuator on the tendon is a spring of stiffness kp towards its lagged target (timeconst) plus a
        # damper: a series-elastic muscle. Its force range [-MAX_TENSION, 0] lets it pull, never push.
        act = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_TENDON)
        act.set_to_position(kp=STIFFNESS, kv=DAMPING, timeconst=LAG)
        act.ctrlrange = [L_MIN[i] - REST_LENGTH, L_MAX[i] - REST_LENGTH]
        act.forcerange = [-MAX_TENSION, 0.0]
    return spec.compile()


HOME = np.array([-0.42, -0.07, -0.77, 1.97, 0.0])
"""Joint angles of the start posture, rad: the upper arm hanging a little back, the forearm raised, the hand in front
of the belly at (0.10, -0.18, -0.26), 4 cm clear of the open lid wherever the box may be (`BOX_RANGE`)."""

_SETTLE_TIME = 1.5  # s simulated at reset holding the home targets, so an episode starts at rest


class ArmModel:
    """The arm's nominal kinematics and statics, from its own copy of the model (the env's physics are untouched).

    What a retargeting system knows about the robot: where the hand and the elbow are for joint angles q `(5,)`,
    the muscles' path lengths, and the muscle targets that hold a posture against gravity.
    """

    def __init__(self):
        self.model = build_model()
        self.data = mujoco.MjData(self.model)
        self._hand = self.model.site("hand").id
        self._elbow = self.model.site("elbow").id
        hand, elbow = self.points(np.zeros(len(JOINTS)))
        self.upper_length = float(np.linalg.norm(elbow))
        """Shoulder to elbow, m."""
        self.forearm_length = float(np.linalg.norm(hand - elbow))
        """Elbow to the hand's centre, m."""

    def _pose(self, q: np.ndarray) -> None:
        self.data.qpos[: len(JOINTS)] = q
        self.data.qvel[:] = 0.0
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)

    def points(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(hand, elbow) positions `(3,)` each, m, shoulder frame."""
        self._pose(q)
        return self.data.site_xpos[self._hand].copy(), self.data.site_xpos[self._elbow].copy()

    def jacobians(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(hand, elbow) position Jacobians `(3, 5)` each, m/rad."""
        self._pose(q)
        jh, je = np.zeros((3, self.model.nv)), np.zeros((3, self.model.nv))
        mujoco.mj_jacSite(self.model, self.data, jh, None, self._hand)
        mujoco.mj_jacSite(self.model, self.data, je, None, self._elbow)
        n = len(JOINTS)
        return jh[:, :n], je[:, :n]

    def elbow_for(self, hand: np.ndarray, swivel: float) -> np.ndarray:
        """Where the elbow goes `(3,)` when the hand is at `hand` and the arm swivels by `swivel` rad.

        The elbow lies on a circle about the shoulder-hand line; swivel 0 is the circle's lowest point, positive
        angles turn it outwards (to the right, -y) and up.
        """
        hand = np.asarray(hand, dtype=np.float64)
        d = float(np.linalg.norm(hand))
        a, b = self.upper_length, self.forearm_length
        d = min(max(d, abs(a - b) + 1e-6), a + b - 1e-6)
        axis = hand / np.linalg.norm(hand)
        along = (a * a - b * b + d * d) / (2 * d)
        radius = math.sqrt(max(a * a - along * along, 0.0))
        down = np.array([0.0, 0.0, -1.0]) - axis * -axis[2]
        down /= np.linalg.norm(down)
        out = np.cross(axis, down)
        if out[1] > 0:  # outwards is to the right of a right arm
            out = -out
        return axis * along + radius * (math.cos(swivel) * down + math.sin(swivel) * out)

    def solve(self, hand: np.ndarray, elbow: np.ndarray, forearm: float, q0: np.ndarray | None = None) -> np.ndarray:
        """Joint angles `(5,)` that put the hand and the elbow at the given points `(3,)`, the forearm at `forearm` rad.

        Damped Newton steps from `q0` (default HOME) within the joints' ranges; the forearm's rotation moves neither
        point, so it is set directly.
        """
        q = (HOME if q0 is None else np.asarray(q0, dtype=np.float64)).copy()
        q[4] = forearm
        goal = np.concatenate([hand, elbow])
        for _ in range(50):
            h, e = self.points(q)
            err = goal - np.concatenate([h, e])
            if np.max(np.abs(err)) < 1e-5:
                break
            jh, je = self.jacobians(q)
            jac = np.concatenate([jh, je])[:, :4]
            dq = np.linalg.solve(jac.T @ jac + 1e-4 * np.eye(4), jac.T @ err)
            q[:4] = np.clip(q[:4] + dq, JOINT_RANGE[:4, 0], JOINT_RANGE[:4, 1])
        return q

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """Joint torques `(5,)` that hold the arm still at q against gravity, N m."""
        self._pose(q)
        out = np.zeros(self.model.nv)
        mujoco.mj_rne(self.model, self.data, 0, out)
        return out[: len(JOINTS)]

    @staticmethod
    def lengths(q: np.ndarray) -> np.ndarray:
        """Muscle path lengths `(10,)` at joint angles q, m."""
        return REST_LENGTH - MOMENT_ARMS @ np.asarray(q, dtype=np.float64)

    def tensions(self, q: np.ndarray, pretension: float = PRETENSION) -> np.ndarray:
        """Muscle tensions `(10,)` (N) that hold the arm still at q against gravity.

        The tensions closest to `pretension` each whose torques `MOMENT_ARMS.T @ f` equal the gravity torques, none
        below MIN_TENSION (least squares, muscles that would fall below it fixed there and the rest solved again).
        """
        tau = self.gravity(q)
        free = np.ones(len(MUSCLES), dtype=bool)
        f = np.full(len(MUSCLES), float(pretension))
        for _ in range(len(MUSCLES)):
            fixed = ~free
            a = MOMENT_ARMS[free].T
            rest = tau - MOMENT_ARMS[fixed].T @ np.full(fixed.sum(), MIN_TENSION)
            f_free = pretension + np.linalg.pinv(a) @ (rest - a @ np.full(free.sum(), float(pretension)))
            f = np.full(len(MUSCLES), MIN_TENSION)
            f[free] = f_free
            low = free & (f < MIN_TENSION)
            if not low.any():
                break
            free &= ~low
        return np.clip(f, MIN_TENSION, MAX_TENSION)

    def targets(self, q: np.ndarray, pretension: float = PRETENSION) -> np.ndarray:
        """Muscle targets l_ref `(10,)` (m) that hold the arm at q: each path shortened by its tension's stretch."""
        return np.clip(self.lengths(q) - self.tensions(q, pretension) / STIFFNESS, L_MIN, L_MAX)


class MuscleArmEnv(Rendering, gym.Env):
    """The arm at the desk; one step holds the muscle targets l_ref for CONTROL_PERIOD seconds.

    See the module docstring for signals, reset options and `info`.

    Args:
        condition: the motion style the demonstration is to show (`CONDITIONS`, `UNSEEN` or any "<speed>_<elbow>").
        render_mode: None or "rgb_array" (`render()` returns the camera's frame).
        camera_size: (height, width) of the camera's frame.
        observe_camera: put the frame into the observation (a Dict of "state" and "camera"); False: the observation
            is the state vector alone (no rendering unless asked).
        start_jitter: half-width (rad) of the uniform offset of every joint of the start posture from HOME, drawn
            at each reset, so that trials from the same box differ as a real robot's do.
        tension_noise: standard deviation (N) of the Gaussian noise of the tension sensors.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": round(1 / CONTROL_PERIOD)}

    def __init__(
        self,
        condition: str = DEFAULT_CONDITION,
        render_mode: str | None = None,
        camera_size: tuple[int, int] = (64, 64),
        observe_camera: bool = True,
        start_jitter: float = 0.02,
        tension_noise: float = 1.0,
    ):
        self.style = Style.parse(condition)
        self.condition = self.style.name
        if render_mode not in (None, "rgb_array"):
            raise ConfigError(f"musclearm: render_mode must be None or 'rgb_array', got {render_mode!r}")
        size = tuple(int(v) for v in camera_size)
        if len(size) != 2 or min(size) < 8:
            raise ConfigError(f"musclearm: camera_size must be (height, width) of at least 8 pixels, got {camera_size}")
        self.render_mode = render_mode
        self.RENDER_SIZE = size
        self.observe_camera = bool(observe_camera)
        self.start_jitter, self.tension_noise = float(start_jitter), float(tension_noise)
        if not (0.0 <= self.start_jitter <= 0.1 and self.tension_noise >= 0.0):
            raise ConfigError(
                f"musclearm: start_jitter must be in [0, 0.1] rad and tension_noise >= 0 N, got {start_jitter}, "
                f"{tension_noise}"
            )
        self.model = build_model()
        self.data = mujoco.MjData(self.model)
        self.dt = CONTROL_PERIOD
        m = self.model
        self.n_substeps = round(CONTROL_PERIOD / m.opt.timestep)
        self.arm = ArmModel()
        self._hand = m.site("hand").id
        self._elbow = m.site("elbow").id
        self._lid_qpos = m.joint("lid").qposadr[0]
        self._box = m.body("box").mocapid[0]
        n = len(MUSCLES)
        state = gym.spaces.Box(0.0, MAX_TENSION, shape=(n,), dtype=np.float32)
        if self.observe_camera:
            camera = gym.spaces.Box(0, 255, shape=(*size, 3), dtype=np.uint8)
            self.observation_space = gym.spaces.Dict({"state": state, "camera": camera})
        else:
            self.observation_space = state
        self.action_space = gym.spaces.Box(L_MIN.astype(np.float32), L_MAX.astype(np.float32), dtype=np.float32)
        self._l_ref = self.arm.targets(HOME)
        self._k = 0
        self._closed_step: int | None = None
        self._frame: np.ndarray | None = None

    # -- gymnasium API -----------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start at rest in the home posture, the lid open on its stop, the box where `options` say or drawn.

        Options: "box" = (x, y, yaw) of the box (m, m, rad; default: uniform in BOX_RANGE from `np_random`),
        "lid" = the lid's starting angle (rad in [0, LID_OPEN], default LID_OPEN).
        """
        super().reset(seed=seed)
        options = dict(options or {})
        box = options.pop("box", None)
        lid = options.pop("lid", LID_OPEN)
        if options:
            raise ValueError(f"musclearm: unknown reset options {sorted(options)}; known: box, lid")
        if box is None:
            box = [self.np_random.uniform(*BOX_RANGE[key]) for key in ("x", "y", "yaw")]
        box = np.asarray(box, dtype=np.float64)
        if box.shape != (3,) or not np.all(np.isfinite(box)):
            raise ValueError(f"musclearm: reset option box must be (x, y, yaw) in m, m, rad, got {box.tolist()}")
        for value, key in zip(box, ("x", "y", "yaw"), strict=True):
            lo, hi = BOX_RANGE[key]
            if not lo <= value <= hi:
                raise ValueError(f"musclearm: reset option box {key} = {value:.3f} is outside [{lo}, {hi}]")
        if not 0.0 <= float(lid) <= LID_OPEN:
            raise ValueError(f"musclearm: reset option lid = {lid} must be in [0, {LID_OPEN:.4f}] rad")
        m, d = self.model, self.data
        start = HOME + self.np_random.uniform(-self.start_jitter, self.start_jitter, len(JOINTS))
        self._l_ref = self.arm.targets(start)
        self._settle(start, box)
        d.qpos[self._lid_qpos] = float(lid)
        mujoco.mj_forward(m, d)
        self._box_pose = box
        self._k = 0
        self._closed_step = 0 if self._lid_angle() <= CLOSED_ANGLE else None
        return self._observation(), self._info()

    def step(self, action):
        """Hold the muscle targets `action` (l_ref, m, clipped to [L_MIN, L_MAX]) for one control period."""
        l_ref = np.asarray(action, dtype=np.float64).reshape(len(MUSCLES))
        if not np.all(np.isfinite(l_ref)):
            raise ValueError(f"musclearm: l_ref must be finite, got {l_ref}")
        self._l_ref = np.clip(l_ref, L_MIN, L_MAX)
        self.data.ctrl[:] = self._l_ref - REST_LENGTH
        mujoco.mj_step(self.model, self.data, nstep=self.n_substeps)
        self._k += 1
        if self._closed_step is None and self._lid_angle() <= CLOSED_ANGLE:
            self._closed_step = self._k
        return self._observation(), float(self._lid_angle() <= CLOSED_ANGLE), False, False, self._info()

    def render(self):
        """The camera's frame `(H, W, 3)` uint8 after the last step in "rgb_array" mode; None otherwise."""
        if self.render_mode != "rgb_array":
            return None
        return (self._frame if self._frame is not None else self._draw()).copy()

    def _camera(self) -> str:
        return "camera"

    # -- internals ---------------------------------------------------------------------------------------------
    def _draw(self) -> np.ndarray:
        """Render the camera's frame of the present state (one renderer per env) and keep it for `render()`."""
        if self._renderer is None:
            try:
                self._renderer = mujoco.Renderer(self.model, *self.RENDER_SIZE)
            except Exception as err:  # no OpenGL context: say what to set, not mujoco's internals
                raise RobotError(
                    f"musclearm: cannot render the camera ({type(err).__name__}: {err}); a headless machine needs "
                    "MUJOCO_GL=egl (Debian libegl1 libegl-mesa0) set before mujoco is imported, or "
                    "make(..., observe_camera=False) for the tensions alone"
                ) from None
        self._renderer.update_scene(self.data, self._camera())
        self._frame = self._renderer.render()
        return self._frame

    def _settle(self, start: np.ndarray, box: np.ndarray) -> None:
        """Place the box, bring the arm to rest from the joint angles `start` holding `self._l_ref`; time 0."""
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.mocap_pos[self._box] = (box[0], box[1], DESK_Z)
        d.mocap_quat[self._box] = (math.cos(box[2] / 2), 0.0, 0.0, math.sin(box[2] / 2))
        d.qpos[: len(JOINTS)] = start
        d.qpos[self._lid_qpos] = LID_OPEN
        d.ctrl[:] = self._l_ref - REST_LENGTH
        d.act[:] = d.ctrl
        mujoco.mj_step(m, d, nstep=round(_SETTLE_TIME / m.opt.timestep))
        d.qvel[:] = 0.0
        d.time = 0.0

    def _lid_angle(self) -> float:
        return float(self.data.qpos[self._lid_qpos])

    def _observation(self):
        tension = -self.data.actuator_force
        if self.tension_noise > 0:
            tension = tension + self.np_random.normal(0.0, self.tension_noise, tension.shape)
        tension = np.clip(tension, 0.0, MAX_TENSION).astype(np.float32)  # a sensor of pull: never below 0
        self._frame = None
        if not self.observe_camera:
            return tension
        return {"state": tension, "camera": self._draw().copy()}

    def _info(self) -> dict[str, Any]:
        d = self.data
        hand_quat = np.zeros(4)
        mujoco.mju_mat2Quat(hand_quat, d.site_xmat[self._hand])
        q = d.qpos[: len(JOINTS)].copy()
        return {
            "condition": self.condition,
            "time": float(d.time),
            "step": self._k,
            "lid_angle": self._lid_angle(),
            "closed": self._lid_angle() <= CLOSED_ANGLE,
            "closed_step": self._closed_step,
            "box_pose": self._box_pose.copy(),
            "hand_pos": d.site_xpos[self._hand].copy(),
            "hand_quat": hand_quat,
            "elbow_pos": d.site_xpos[self._elbow].copy(),
            "joint_angle": q,
            "muscle_length": ArmModel.lengths(q),
            "l_ref": self._l_ref.copy(),
        }


def make(condition: str = DEFAULT_CONDITION, **kwargs: Any) -> MuscleArmEnv:
    """A new `MuscleArmEnv` for the style `condition` (kwargs: those of `MuscleArmEnv`)."""
    return MuscleArmEnv(condition, **kwargs)


# -- the scripted teacher ------------------------------------------------------------------------------------------
FOREARM = {"low": -0.3, "mid": 0.2, "high": 0.7}
"""Forearm rotation a style holds while pushing, rad: a raised elbow comes with a pronated forearm."""
_HOME_SWIVEL = 0.4  # rad: the start posture's swivel
_TOUCH_CLEARANCE = 0.07  # m from the lid's face, where the reach ends and the push begins
_APPROACH = 0.03  # m: how far out along the lid's normal the reach's path bends in
_HAND_DEPTH = 0.045  # m: the hand's half-depth towards the lid in the push (between its palm and its tip)
_PRESS = 0.025  # m: how far the teacher's hand aims beyond the lid's face, so the compliant arm presses on it
_LID_END = math.radians(2.0)  # rad: the lid angle the push ends at (shut)


def box_frame(box_pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(the hinge's midpoint `(3,)`, the rotation `(3, 3)` of the box's frame) for a box pose (x, y, yaw)."""
    x, y, yaw = (float(v) for v in box_pose)
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return np.array([x, y, DESK_Z]) + rot @ np.array([-BOX_DEPTH / 2, 0.0, BOX_HEIGHT]), rot


def lid_point(box_pose: np.ndarray, angle: float, along: float, off: float) -> np.ndarray:
    """A point `(3,)` (m, shoulder frame) `along` m from the hinge on the lid at `angle`, `off` m out from its face.

    The face is the lid's outer one: up when the lid is shut, towards the arm when it is open.
    """
    hinge, rot = box_frame(box_pose)
    direction = np.array([math.cos(angle), 0.0, math.sin(angle)])
    normal = np.array([-math.sin(angle), 0.0, math.cos(angle)])
    return hinge + rot @ (along * direction + (LID_THICKNESS + off) * normal)


def _min_jerk(x: np.ndarray) -> np.ndarray:
    """The minimum-jerk profile 10 x^3 - 15 x^4 + 6 x^5 of a human reach, for x clipped to [0, 1]."""
    x = np.clip(x, 0.0, 1.0)
    return x**3 * (10 - 15 * x + 6 * x * x)


@dataclass(frozen=True)
class Demonstration:
    """The plan of one demonstration: what the teacher does, in the style it drew.

    Attributes:
        style: the style's name.
        duration: seconds from the start of the reach to the lid shut under the hand.
        onset: seconds the teacher waits before it starts moving.
        swivel: the elbow's swivel while pushing, rad (`ArmModel.elbow_for`).
        forearm: forearm rotation while pushing, rad.
        along: where on the lid the hand pushes, m from the hinge.
        q: joint angles `(K, 5)` the teacher commands at the end of each step k, rad.
        l_ref: the muscle targets `(K, 10)` that hold them, m.
    """

    style: str
    duration: float
    onset: float
    swivel: float
    forearm: float
    along: float
    q: np.ndarray
    l_ref: np.ndarray


class Teacher:
    """A scripted demonstrator standing in for the paper's VR operator: it closes the lid in the episode's style.

    `teacher(s, k, info) -> l_ref` is a run-time policy that asks for the env's `info` (see `dpmpb.runtime.Policy`):
    at k = 0 it reads the box's pose (`info["box_pose"]`, what a person sees) and the style the episode is to show
    (`info["condition"]`, or the `style` given here), draws its own small variations (a person never repeats a
    motion exactly: the duration within 8 %, the elbow's swivel within 0.08 rad, the forearm within 0.1 rad, the
    onset between 0.6 and 1.4 s, where on the lid it pushes) and plans the whole motion as a person moves: a
    minimum-jerk reach from the start posture to just in front of the open lid, then a minimum-jerk push that
    carries the hand over the lid's arc until it lies shut under the hand, which then rests there. The hand's path
    and the elbow's swivel go through the arm's inverse kinematics (`ArmModel`) to joint angles, and those to the
    muscle targets that hold them against gravity: the retargeting a VR teleoperation system does. It reads nothing
    else: the commands are smooth functions of time, as a person's are.

    Args:
        style: a style name to show instead of the episode's condition.
        seed: seed of the teacher's variations (reproducible over a sequence of episodes).
        jitter: scale of the variations (0: the style's exact figures).
    """

    def __init__(self, style: str | None = None, seed: int = 0, jitter: float = 1.0):
        self.style = None if style is None else Style.parse(style)
        self.rng = np.random.default_rng(seed)
        self.jitter = float(jitter)
        self.arm = ArmModel()
        self.plan: Demonstration | None = None

    def __call__(self, s: np.ndarray, k: int, info: dict | None = None) -> np.ndarray:
        """The muscle targets l_ref `(10,)` (m) for step `k`; plans the episode at k = 0 from `info`."""
        if k == 0 or self.plan is None:
            start = (info or {}).get("joint_angle")
            self.plan = self.demonstrate(_box_pose_of(info), self._style_of(info), start=start)
        return self.plan.l_ref[min(k, len(self.plan.l_ref) - 1)].copy()

    def _style_of(self, info: dict | None) -> Style:
        if self.style is not None:
            return self.style
        name = (info or {}).get("condition")
        if name is None:
            raise ConfigError("the musclearm teacher needs a style: info['condition'] from the env, or Teacher(style=)")
        return Style.parse(name)

    def demonstrate(
        self, box_pose: np.ndarray, style: Style, steps: int = 150, start: np.ndarray | None = None
    ) -> Demonstration:
        """Plan `steps` steps of a demonstration of `style` for the box at `box_pose` (x, y, yaw).

        It starts from the joint angles `start` (the start posture the teacher sees; default HOME).
        """
        j = self.jitter
        rng = self.rng
        duration = SPEEDS[style.speed] * (1 + 0.08 * j * rng.uniform(-1, 1))
        swivel = ELBOWS[style.elbow] + 0.08 * j * rng.uniform(-1, 1)
        forearm = FOREARM[style.elbow] + 0.1 * j * rng.uniform(-1, 1)
        onset = 1.0 + 0.4 * j * rng.uniform(-1, 1)
        along = (0.7 + 0.06 * j * rng.uniform(-1, 1)) * LID_LENGTH
        reach, push = 0.45 * duration, 0.55 * duration
        touch = lid_point(box_pose, LID_OPEN, along, _HAND_DEPTH + _TOUCH_CLEARANCE)
        # The reach curves in to meet the lid face-on, as a hand does, rather than sweep across its edge: a quadratic
        # Bezier path whose middle control point lies further out along the face's normal.
        via = lid_point(box_pose, LID_OPEN, along, _HAND_DEPTH + _TOUCH_CLEARANCE + _APPROACH)
        q = HOME.copy() if start is None else np.asarray(start, dtype=np.float64).reshape(len(JOINTS)).copy()
        home = self.arm.points(q)[0]
        qs = []
        for k in range(steps):
            t = (k + 1) * CONTROL_PERIOD - onset  # the posture to reach at the end of step k
            a = float(_min_jerk(t / reach))
            b = float(_min_jerk((t - reach) / push))
            if b <= 0.0:
                hand = (1 - a) ** 2 * home + 2 * a * (1 - a) * via + a**2 * touch
            else:
                # Close in on the face during the first third of the push, then carry it over its arc.
                angle = LID_OPEN + (_LID_END - LID_OPEN) * b
                gap = _TOUCH_CLEARANCE - (_TOUCH_CLEARANCE + _PRESS) * float(_min_jerk(3 * b))
                hand = lid_point(box_pose, angle, along, _HAND_DEPTH + gap)
            sw = _HOME_SWIVEL + float(_min_jerk(1.6 * t / reach - 0.6)) * (swivel - _HOME_SWIVEL)
            fa = a * forearm
            q = self.arm.solve(hand, self.arm.elbow_for(hand, sw), fa, q)
            qs.append(q)
        q_all = np.array(qs)
        l_ref = np.array([self.arm.targets(q) for q in q_all])
        return Demonstration(style.name, duration, onset, swivel, forearm, along, q_all, l_ref)


def _box_pose_of(info: dict | None) -> np.ndarray:
    pose = (info or {}).get("box_pose")
    if pose is None:
        raise ConfigError(
            "the musclearm teacher needs the box's pose: run it on dpmpb.tasks.musclearm (info['box_pose']) through "
            "a run time that hands the policy the env's info"
        )
    return np.asarray(pose, dtype=np.float64).reshape(3)


def teacher(config: Any = None) -> Teacher:
    """The scripted teacher as a `dpmpb collect --teach dpmpb.tasks.musclearm:teacher` entry (config unused)."""
    return Teacher()


# -- a person teaching ----------------------------------------------------------------------------------------
class GamepadTeleop:
    """A person teaches the arm with a gamepad, as the paper's operator did with a VR device.

    The person moves the hand, and the teacher's retargeting (`ArmModel`: inverse kinematics with an elbow swivel,
    then the muscle targets that hold the posture) turns that into l_ref.

    Left stick: the hand forward/back (up/down on the stick) and left/right; right stick: the hand up/down, and the
    elbow's swivel (right raises the elbow); buttons 4 and 5 turn the forearm (supinate, pronate); button 0 takes
    the arm back to the start posture. Speeds at full deflection: `HAND_SPEED`, `SWIVEL_SPEED`, `FOREARM_SPEED`.
    The hand stays within reach and above the desk. A run-time policy `policy(s, k, info) -> l_ref`.
    """

    HAND_SPEED = 0.15
    """m/s of the hand at a full deflection."""
    SWIVEL_SPEED = 1.0
    """rad/s of the elbow's swivel."""
    FOREARM_SPEED = 1.0
    """rad/s of the forearm's rotation."""
    SUPINATE, PRONATE, HOME_BUTTON = 4, 5, 0

    def __init__(self, gamepad: Any):
        self.gamepad = gamepad
        self.arm = ArmModel()
        self.home()

    def home(self, q: np.ndarray | None = None) -> None:
        """Back to the start posture (or to the joint angles `q` `(5,)`)."""
        self.q = HOME.copy() if q is None else np.asarray(q, dtype=np.float64).copy()
        self.hand = self.arm.points(self.q)[0]
        self.swivel, self.forearm = _HOME_SWIVEL, float(self.q[4])

    def __call__(self, s: np.ndarray, k: int, info: dict | None = None) -> np.ndarray:
        """The muscle targets l_ref `(10,)` (m) after the sticks and buttons as they are now.

        At k = 0 it starts from the posture the robot is in (`info["joint_angle"]`, default HOME).
        """
        if k == 0:
            self.home((info or {}).get("joint_angle"))
        axes, buttons = self.gamepad.read()
        if len(buttons) > self.HOME_BUTTON and buttons[self.HOME_BUTTON]:
            self.home()
        left_x, left_y, right_x, right_y = self.gamepad.stick_values(axes)
        dt = CONTROL_PERIOD
        # SDL reads a stick pushed up as negative: up moves the hand forward (left stick) or up (right stick).
        hand = self.hand + dt * self.HAND_SPEED * np.array([-left_y, -left_x, -right_y])
        reach = self.arm.upper_length + self.arm.forearm_length - 0.02
        hand *= min(1.0, reach / float(np.linalg.norm(hand)))
        hand[2] = max(hand[2], DESK_Z + 0.04)
        self.hand = hand
        self.swivel = float(np.clip(self.swivel + dt * self.SWIVEL_SPEED * right_x, -0.3, 1.5))
        turn = sum(bool(buttons[b]) * sign for b, sign in ((self.SUPINATE, -1), (self.PRONATE, 1)) if b < len(buttons))
        self.forearm = float(np.clip(self.forearm + dt * self.FOREARM_SPEED * turn, *JOINT_RANGE[4]))
        self.q = self.arm.solve(self.hand, self.arm.elbow_for(self.hand, self.swivel), self.forearm, self.q)
        return self.arm.targets(self.q)


def gamepad(config: Any = None) -> GamepadTeleop:
    """A person teaching with the first gamepad (`pip install 'dpmpb[gamepad]'`; config unused).

    `dpmpb collect --env musclearm --condition fast_high --teach dpmpb.tasks.musclearm:gamepad --realtime`.
    """
    from dpmpb.collect import Gamepad

    return GamepadTeleop(Gamepad())


# -- evaluation ------------------------------------------------------------------------------------------------
def rollout(
    env: MuscleArmEnv,
    policy: Any,
    n_steps: int = 100,
    seed: int | None = None,
    options: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """One episode of `policy` on `env` from `env.reset(seed=seed, options=options)`, with what it shows.

    `policy(s, k)` or `policy(s, k, info)` (as the run time calls it; `s` is the tension vector f) returns l_ref.
    Returns `closed_step` (the first step after which the lid was shut, None if never), `closed` (shut at the end),
    `box_pose` (3,), and per step (n_steps rows, after each step): `lid_angle`, `l_ref` (n, 10), `f` (n, 10),
    `muscle_length` (n, 10), `hand` (n, 3), `elbow` (n, 3), `joint_angle` (n, 5).
    """
    from dpmpb.runtime import wants_info

    obs, info = env.reset(seed=seed, options=options)
    takes_info = wants_info(policy)
    rows: dict[str, list] = {
        k: [] for k in ("lid_angle", "l_ref", "f", "muscle_length", "hand", "elbow", "joint_angle")
    }
    for k in range(n_steps):
        s = obs["state"] if isinstance(obs, dict) else obs
        u = policy(s, k, info=info) if takes_info else policy(s, k)
        obs, _, _, _, info = env.step(u)
        rows["lid_angle"].append(info["lid_angle"])
        rows["l_ref"].append(info["l_ref"])
        rows["f"].append(obs["state"] if isinstance(obs, dict) else obs)
        rows["muscle_length"].append(info["muscle_length"])
        rows["hand"].append(info["hand_pos"])
        rows["elbow"].append(info["elbow_pos"])
        rows["joint_angle"].append(info["joint_angle"])
    out: dict[str, Any] = {k: np.array(v) for k, v in rows.items()}
    out.update(closed_step=info["closed_step"], closed=bool(info["closed"]), box_pose=info["box_pose"])
    return out
