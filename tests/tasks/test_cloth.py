"""The cloth task: the contract, and the phenomena the cloth experiment rests on, with measured margins."""

import dataclasses
import itertools
import os
import re
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import pytest
import yaml
from gymnasium.utils.env_checker import check_env

import dpmpb.tasks as tasks
from dpmpb.collect import collect
from dpmpb.config import config_from_dict
from dpmpb.data import load_dataset
from dpmpb.errors import ConfigError
from dpmpb.tasks import cloth

pytestmark = pytest.mark.skipif(
    os.environ.get("MUJOCO_GL") != "egl", reason="the cloth observes a camera: no EGL (scripts/test.sh installs it)"
)

SWING = cloth.TARGET_SWING
P = SWING.period
SHOULDERS = [cloth.JOINTS.index("shoulder_l"), cloth.JOINTS.index("shoulder_r")]


def swing(condition, periods, seed=0, swing=SWING):
    """(frames (T, H, W, 3), state (T, 8), spread (T,)) of `periods` periods of `swing` from reset(seed)."""
    env = cloth.make(condition)
    env.reset(seed=seed)
    frames, states, spreads = [], [], []
    for k in range(periods * swing.period):
        obs, _, terminated, _, info = env.step(swing(None, k))
        assert not terminated
        frames.append(obs["camera"])
        states.append(obs["state"])
        spreads.append(info["spread"])
    env.close()
    return np.array(frames), np.array(states), np.array(spreads)


RESPONSE = dataclasses.replace(SWING, amplitude=0.8, k_ref=120.0)
"""A firm swing that every material follows periodically (its sixth swing repeats its fifth within 0.01)."""


@pytest.fixture(scope="module")
def responses():
    """Six periods of RESPONSE in every material, from the same start."""
    return {c: swing(c, 6, swing=RESPONSE) for c in cloth.MATERIALS}


@pytest.fixture(scope="module")
def swings():
    """Four periods of TARGET_SWING in every trained material, from the same start."""
    return {c: swing(c, 4) for c in cloth.CONDITIONS}


def mean_distance(a, b):
    """Mean frame distance of two frame sequences, step by step."""
    return float(np.mean([cloth.frame_distance(x, y) for x, y in zip(a, b, strict=True)]))


# -- contract ----------------------------------------------------------------------------------------------------
def test_conditions_follow_the_contract():
    assert cloth.CONDITIONS == ("soft-1", "soft-2", "hard-1", "hard-3") and cloth.UNSEEN == ("hard-2",)
    assert cloth.DEFAULT_CONDITION in cloth.CONDITIONS
    assert set(cloth.MATERIALS) == set(cloth.CONDITIONS + cloth.UNSEEN)
    for name in cloth.MATERIALS:
        assert re.match(r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$", name)
    assert tasks.conditions("cloth") == cloth.CONDITIONS
    assert tasks.conditions("cloth", unseen=True) == cloth.UNSEEN
    assert cloth.CONTROL_PERIOD == 0.2
    env = gym.make("dpmpb/Cloth-v0", condition="soft-2")
    assert env.unwrapped.condition == "soft-2"
    env.close()
    with pytest.raises(ConfigError, match=r"unknown cloth condition 'hard-4'; conditions are soft-1, .*hard-2"):
        cloth.make("hard-4")


def test_materials_are_hardness_times_thickness():
    m = cloth.MATERIALS
    for foam in ("soft", "hard"):
        one = m[f"{foam}-1"]
        for n in (2, 3) if foam == "hard" else (2,):
            more = m[f"{foam}-{n}"]
            assert more.mass == pytest.approx(n * one.mass)  # stacked sheets: n times the mass
            assert more.bending == pytest.approx(n**3 * one.bending)  # bending together as one plate
    # Hardness is not thickness: hard-1 weighs about twice soft-2 but is 15 times as rigid, and hard-2 lies between
    # hard-1 and hard-3 in both.
    assert m["hard-1"].bending > 10 * m["soft-2"].bending and m["hard-1"].mass < 2 * m["soft-2"].mass
    assert m["hard-1"].mass < m["hard-2"].mass < m["hard-3"].mass
    # The simulated plate keeps the bending rigidity exactly, its stretch stiffness capped.
    for mat in m.values():
        young, t = mat.plate()
        assert young * t**3 / (12 * (1 - cloth.POISSON**2)) == pytest.approx(mat.bending)
        assert young * t <= cloth.MEMBRANE_MAX + 1e-6


@pytest.mark.filterwarnings("ignore:.*symmetric and normalized space")  # u is in rad and N m/rad, by design
def test_env_passes_the_gymnasium_checker():
    env = cloth.make("hard-1")
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert env.dt == pytest.approx(0.2)
    assert env.observation_space["state"].shape == (8,) and env.observation_space["camera"].shape == (64, 64, 3)
    assert obs["state"].dtype == np.float32 and obs["camera"].dtype == np.uint8
    assert env.action_space.shape == (3,) and env.action_space.dtype == np.float32
    np.testing.assert_allclose(env.action_space.low, [-1.0, 0.0, 15.0])
    np.testing.assert_allclose(env.action_space.high, [1.0, 1.2, 150.0])
    assert {"condition", "time", "theta_ref", "k_ref", "spread", "cloth_angle", "vertices", "diverged"} <= set(info)
    assert info["vertices"].shape == (49, 3)
    env.close()


def test_config_file_matches_the_env():
    # Plain YAML: the image signal only validates once the image pipeline is in (the branch `imaging`).
    raw = yaml.safe_load((Path(cloth.__file__).parent / "configs" / "cloth.yaml").read_text())
    signals = {s["name"]: s for s in raw["signals"]}
    assert list(signals) == ["z", "f", "l", "theta_ref", "k_ref"]
    assert signals["z"] == {"name": "z", "kind": "image", "size": [64, 64], "latent": 16, "camera": "camera"}
    observation, action = raw["env"]["observation"], raw["env"]["action"]
    assert observation == {"f": [0, 1, 2, 3], "l": [4, 5, 6, 7]} and action == {"theta_ref": [0, 1], "k_ref": [2]}
    lo = np.concatenate([np.atleast_1d(signals[n]["min"]) for n in ("theta_ref", "k_ref")])
    hi = np.concatenate([np.atleast_1d(signals[n]["max"]) for n in ("theta_ref", "k_ref")])
    np.testing.assert_allclose(lo, cloth.U_LOW)
    np.testing.assert_allclose(hi, cloth.U_HIGH)
    assert raw["env"]["entry"] == "dpmpb.tasks.cloth:make" and raw["env"]["period"] == cloth.CONTROL_PERIOD
    z_terms = [t for t in raw["control"]["objective"] if t["signal"] == "z"]
    assert z_terms == [{"term": "target", "signal": "z", "weight": 1.0, "period": P}]  # the paper's periodic mask


def test_bad_input_is_refused_by_name():
    env = cloth.make("soft-1")
    with pytest.raises(ValueError, match=r"unknown option.*push.*the options are theta, k_ref"):
        env.reset(options={"push": 1})
    with pytest.raises(ValueError, match="theta must be 2"):
        env.reset(options={"theta": [0.1]})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="3 finite values"):
        env.step([0.0, 0.0, np.nan])
    with pytest.raises(ValueError, match="3 finite values"):
        env.step([0.0, 0.0])
    with pytest.raises(ConfigError, match="size"):
        cloth.make("soft-1", size=(0, 64))
    with pytest.raises(ValueError, match="differ in size"):
        cloth.frame_distance(np.zeros((32, 32, 3), np.uint8), np.zeros((64, 64, 3), np.uint8))
    env.close()


def test_reset_is_deterministic_per_seed_and_starts_at_rest():
    env = cloth.make("hard-1")
    runs = []
    for seed in (3, 3, 4):
        obs, info = env.reset(seed=seed)
        trace = [obs]
        for k in range(5):
            trace.append(env.step(SWING(None, k))[0])
        runs.append((info, trace))
    (info_a, a), (_, b), (_, c) = runs
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x["state"], y["state"])
        np.testing.assert_array_equal(x["camera"], y["camera"])
    assert np.abs(a[0]["state"][4:] - c[0]["state"][4:]).max() > 1e-3  # another seed: another start posture
    assert info_a["time"] == 0.0 and np.abs(a[0]["state"][4:] - np.tile(info_a["theta_ref"], 2)).max() < 0.1
    # At rest: held still, the cloth hardly moves (it settled in thick air at reset).
    obs, info = env.reset(seed=3, options={"theta": [0.0, 0.5], "k_ref": 100.0})
    assert info["k_ref"] == 100.0 and np.abs(info["theta_ref"] - [0.0, 0.5]).max() <= cloth.START_JITTER
    held = np.array([*info["theta_ref"], 100.0])
    later = env.step(held)[4]
    assert np.abs(later["vertices"] - info["vertices"]).max() < 0.005
    assert info["cloth_angle"] == pytest.approx(0.0, abs=0.05) and info["spread"] < 0.05  # hanging straight down
    env.close()


def test_the_camera_shows_the_cloth_and_follows_it():
    env = cloth.make("hard-1", render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(env.render(), obs["camera"])

    def cloth_pixels(frame):  # the cloth is the only orange in the scene
        r, g, b = (frame[..., i].astype(int) for i in range(3))
        return int(np.count_nonzero((r > 150) & (g > 40) & (g < 170) & (b < 80)))

    hanging = cloth_pixels(obs["camera"])
    assert hanging > 0.03 * 64 * 64  # measured 4.5 % of the frame hanging, more when it swings out
    frames = [env.step(SWING(None, k))[0]["camera"] for k in range(P)]
    assert max(cloth.frame_distance(f, obs["camera"]) for f in frames) > 0.1
    assert min(cloth_pixels(f) for f in frames) > 0.02 * 64 * 64  # never leaves the frame (measured 4.4 %)
    env.close()
    small = cloth.make("soft-1", size=(32, 48))
    assert small.reset(seed=0)[0]["camera"].shape == (32, 48, 3)
    assert small.render() is None  # no render_mode: nothing rendered (the observation still has its frame)
    small.close()
    small.close()  # twice is harmless


def test_without_an_opengl_backend_the_error_says_what_to_set():
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "WAYLAND_DISPLAY")}
    env["DISPLAY"] = ""
    env["MUJOCO_GL"] = "glfw"  # a backend that needs the display there is not (unset, dpmpb.tasks would take EGL)
    code = (
        "from dpmpb.errors import RobotError\n"
        "from dpmpb.tasks import cloth\n"
        "try:\n    cloth.make().reset(seed=0)\nexcept RobotError as err:\n    print(err)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "ClothEnv: cannot render offscreen" in out.stdout and "set MUJOCO_GL=egl" in out.stdout


def test_air_drag_gives_a_falling_cloth_its_terminal_velocity():
    for name in ("soft-1", "hard-3"):
        model = cloth.build_model(name)
        data = mujoco.MjData(model)
        data.eq_active[:] = 0  # let go of the corners
        mujoco.mj_step(model, data, nstep=round(6.0 / model.opt.timestep))
        mass = cloth.MATERIALS[name].mass
        dofs = model.body_dofadr[model.flex_vertbodyid] + 2
        assert data.qvel[dofs].mean() == pytest.approx(-mass * 9.81 / cloth.DRAG, rel=0.02)


# -- the materials change the swing ------------------------------------------------------------------------------
def test_materials_differ_in_swing_response(responses):
    last, before = slice(-P, None), slice(-2 * P, -P)
    # The frames at the same steps of the same swing differ between every two trained materials (measured at least
    # 0.053, soft-1 against soft-2), five times more than a material's own consecutive swings differ (at most 0.009).
    for a, (frames, _, _) in responses.items():
        assert mean_distance(frames[last], frames[before]) < 0.015, a
    for a, b in itertools.combinations(cloth.CONDITIONS, 2):
        assert mean_distance(responses[a][0][last], responses[b][0][last]) > 0.045, (a, b)
    # The arms feel the cloth's mass: peak shoulder torques 7.2 (soft-1), 7.5 (soft-2), 10.7 (hard-1), 12.3 (hard-2),
    # 12.8 N m (hard-3).
    peak = {c: float(np.abs(r[1][last][:, SHOULDERS]).max()) for c, r in responses.items()}
    assert peak["soft-1"] < peak["hard-1"] < peak["hard-2"] < peak["hard-3"]
    assert peak["hard-1"] > 1.3 * peak["soft-2"] and peak["hard-3"] > 1.6 * peak["soft-1"]
    # The unseen hard-2 lies between its neighbours: in torque, and its frames are nearer to each of hard-1 and
    # hard-3 than those two are to each other (0.050 and 0.035 against 0.061).
    h1, h2, h3 = (responses[c][0][last] for c in ("hard-1", "hard-2", "hard-3"))
    assert max(mean_distance(h1, h2), mean_distance(h2, h3)) < mean_distance(h1, h3)


def test_k_ref_changes_the_response():
    for name in ("soft-1", "hard-1"):
        compliant = swing(name, 4)
        stiff = swing(name, 4, swing=dataclasses.replace(SWING, k_ref=120.0))
        last = slice(-P, None)
        # A stiff arm follows the swing with twice the torque (measured 4.0 -> 8.4 N m soft-1, 4.7 -> 12.7 hard-1),
        # and the cloth swings differently (mean frame distance 0.08).
        t_compliant = np.abs(compliant[1][last][:, SHOULDERS]).max()
        t_stiff = np.abs(stiff[1][last][:, SHOULDERS]).max()
        assert t_stiff > 1.8 * t_compliant, name
        assert mean_distance(compliant[0][last], stiff[0][last]) > 0.05, name
    # Held still, a compliant arm sags under its weight and the cloth's: 0.27 rad at the lowest k_ref, 0.03 at the
    # highest.
    env = cloth.make("hard-3")
    sag = {}
    for k_ref in (cloth.K_LOW, cloth.K_HIGH):
        obs, info = env.reset(seed=0, options={"theta": [0.0, 0.0], "k_ref": k_ref})
        sag[k_ref] = float(info["theta_ref"][0] - obs["state"][4])
    assert sag[cloth.K_LOW] > 0.15 and sag[cloth.K_HIGH] < 0.2 * sag[cloth.K_LOW]
    env.close()


# -- the target of control ---------------------------------------------------------------------------------------
@pytest.mark.parametrize(("name", "spread"), [("hard-1", 0.95), ("soft-1", 0.65)])
def test_the_swing_reaches_the_target_once_per_period_only(name, spread, swings):
    target = cloth.target(name)
    assert target.frame.shape == (64, 64, 3) and not target.frame.flags.writeable
    assert cloth.target(name) is target  # cached
    # At the height of the swing hard-1 lies flat in front of the robot, the sponge folds (spread 0.98, 0.71).
    assert target.spread > spread
    # From another start the same swing settles into the same cycle: the distance to the target dips once per
    # period, at the target's phase, near 0 (measured <= 0.008 from the fourth period on), and stays far in between
    # (measured >= 0.079): the cloth is in that state only for a moment of each swing.
    frames, _, _ = swing(name, 8, seed=5)
    d = cloth.frame_distance(frames, target.frame).reshape(8, P)[3:]
    assert (d.argmin(axis=1) == target.phase).all()
    assert d[:, target.phase].max() < 0.02
    assert np.delete(d, target.phase, axis=1).min() > 0.06
    # The same commands in another trained material do not bring its cloth there (measured >= 0.046, hard-3 to
    # hard-1's target; the others >= 0.069).
    for other in cloth.CONDITIONS:
        if other != name:
            assert cloth.frame_distance(swings[other][0], target.frame).min() > 0.035, other


def test_frame_distance():
    rng = np.random.default_rng(0)
    a = rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)
    assert cloth.frame_distance(a, a) == 0.0
    assert cloth.frame_distance(np.zeros_like(a), np.full_like(a, 255)) == pytest.approx(1.0)
    batch = np.stack([a, np.zeros_like(a)])
    d = cloth.frame_distance(batch, a)
    assert d.shape == (2,) and d[0] == 0.0 and d[1] == pytest.approx(cloth.frame_distance(np.zeros_like(a), a))


# -- recording policies ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("make_policy", [cloth.data_policy, cloth.swing_operator, cloth.random_commands])
def test_recording_policies_are_seeded_and_stay_in_range(make_policy):
    a, b, c = make_policy(1), make_policy(1), make_policy(2)
    ua = np.array([a(None, k) for k in range(400)])
    ub = np.array([b(None, k) for k in range(400)])
    uc = np.array([c(None, k) for k in range(400)])
    np.testing.assert_array_equal(ua, ub)
    assert np.abs(ua - uc).max() > 0.1
    assert (ua >= cloth.U_LOW).all() and (ua <= cloth.U_HIGH).all()
    spans = np.ptp(ua, axis=0) / (cloth.U_HIGH - cloth.U_LOW)
    assert (spans > 0.5).all()  # the recording explores the whole range of every command


def test_the_operator_swings_periodically_and_changes_setting():
    operator = cloth.swing_operator(0)
    u = np.array([operator(None, k) for k in range(400)])
    k_ref = u[:, 2]
    changes = np.flatnonzero(np.diff(k_ref) != 0) + 1
    assert 400 / 60 - 1 <= len(changes) <= 400 / 20  # a new setting every 20-60 steps
    shoulder = u[: changes[0], 0]
    signs = np.diff(np.sign(np.diff(shoulder)))
    assert np.count_nonzero(signs) >= 2  # it swings back and forth within a setting
    # Random commands jump: held for 3.3 steps on average, not swinging.
    randoms = cloth.random_commands(0)
    r = np.array([randoms(None, k) for k in range(400)])
    assert 0.2 < np.mean(np.any(np.diff(r, axis=0) != 0, axis=1)) < 0.4


def test_a_recorded_episode_is_safe_and_informative():
    env = cloth.make("soft-2")
    obs, _ = env.reset(seed=0)
    policy = cloth.data_policy(7)
    states, spreads, angles = [], [], []
    for k in range(120):
        obs, _, terminated, truncated, info = env.step(policy(obs["state"], k))
        assert not terminated and not truncated and env.observation_space.contains(obs)
        states.append(obs["state"])
        spreads.append(info["spread"])
        angles.append(info["cloth_angle"])
    states = np.array(states)
    assert (states[:, :4].std(axis=0) > 0.3).all()  # the torques vary by N m
    assert (states[:, 4:].std(axis=0) > 0.1).all()  # the joints move by tenths of a radian
    assert np.std(spreads) > 0.1 and np.ptp(angles) > 1.0  # the cloth swings out and back
    # The left and right arms read alike but not the same: the cloth loads them unequally.
    gap = np.abs(states[:, :2] - states[:, 2:4]).max()
    assert 0.01 < gap < 0.3 * np.abs(states[:, :4]).max()
    env.close()


class NumericPart(gym.ObservationWrapper):
    """The cloth's numeric signals alone, for dpmpb's run time before it reads camera frames (branch `imaging`)."""

    def __init__(self, env):
        super().__init__(env)
        self.observation_space = env.observation_space["state"]

    def observation(self, observation):
        return observation["state"]


def test_dpmpb_collect_records_the_policies(tmp_path):
    # The shipped config without its image signal (and the z term), so that it validates before `imaging` merges.
    raw = yaml.safe_load((Path(cloth.__file__).parent / "configs" / "cloth.yaml").read_text())
    raw["signals"] = [s for s in raw["signals"] if s["kind"] != "image"]
    raw["control"]["objective"] = [t for t in raw["control"]["objective"] if t["signal"] != "z"]
    raw["train"]["keep"] = [n for n in raw["train"]["keep"] if n != "z"]
    config = config_from_dict(raw, "cloth.yaml without z")
    if "test/ClothNumeric-v0" not in gym.registry:
        gym.register("test/ClothNumeric-v0", entry_point=lambda condition: NumericPart(cloth.make(condition)))
    collect("test/ClothNumeric-v0", config, "hard-1", 2, 30, tmp_path, lambda i: cloth.data_policy(10 + i), seed=10)
    episodes = load_dataset(tmp_path, config).episodes
    assert [(e.cls, len(e)) for e in episodes] == [("hard-1", 30), ("hard-1", 30)]
    a, b = (e.x for e in episodes)
    assert a.shape == (30, 11) and np.abs(a - b).max() > 0.1  # f, l, theta_ref, k_ref; two seeds, two episodes
    # The recorded commands are the policy's (float32 through the action space), the joints follow them.
    policy = cloth.data_policy(10)
    np.testing.assert_allclose(a[:, 8:], [policy(None, k) for k in range(30)], rtol=1e-6, atol=1e-6)
    assert np.corrcoef(a[:-1, 8], a[1:, 4])[0, 1] > 0.5  # the left shoulder follows theta_ref (one step later)


def test_the_benchmark_reports_medians():
    bench = Path(__file__).parents[2] / "benchmarks" / "cloth_env.py"
    out = subprocess.run(
        [sys.executable, str(bench), "--steps", "5", "--conditions", "hard-1"],
        capture_output=True,
        text=True,
        check=True,
        timeout=120,
    ).stdout.splitlines()
    row, summary = (yaml.safe_load(line) for line in out)
    assert row["condition"] == "hard-1" and row["steps"] == 5
    assert 0 < row["render_ms"] < row["step_ms"] and row["without_frame_ms"] > 0
    assert summary["steps_per_s"] == pytest.approx(1e3 / summary["median_step_ms"], rel=0.01)
