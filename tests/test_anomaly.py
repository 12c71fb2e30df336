"""The Anomaly Detector: quiet on normal data, loud when the dynamics change, and it names the disturbed signal."""

import numpy as np
import pytest

from dpmpb import synthetic
from dpmpb.anomaly import ALL, POOLED, AnomalyDetector, one_step_errors
from dpmpb.data import Episode
from dpmpb.errors import DpmpbError
from dpmpb.modelfile import load_model, save_model


@pytest.fixture(scope="module")
def detector(syn_model):
    return AnomalyDetector.from_model(syn_model)


@pytest.fixture(scope="module")
def normal():
    rng = np.random.default_rng(31)
    return [(name, synthetic.rollout(mass, 300, rng)) for name, mass in synthetic.MASSES.items() for _ in range(5)]


def test_training_calibrates_on_validation_episodes(syn_model, detector):
    assert "validation episodes" in syn_model.report["anomaly_calibration"]
    assert set(detector.calibrations) == {POOLED}  # anomaly.per_class is off by default: the paper's pooled one
    assert all(list(c) == [ALL, "q", "dq"] for c in detector.calibrations.values())
    g = detector.calibrations[POOLED][ALL]
    assert g.threshold == pytest.approx(g.d_mean + 3.0 * g.d_std)
    assert np.all(np.linalg.eigvalsh(g.sigma) > 0)


def test_false_alarms_on_held_out_normal_episodes_are_rare(syn_model, detector, normal):
    flagged = [detector.detect(x, syn_model.class_pb(name)).rate() for name, x in normal]
    print(f"false-alarm rate {np.mean(flagged):.4f}; per episode:", np.round(flagged, 4))
    assert np.mean(flagged) <= 0.01


@pytest.mark.parametrize("held, actual", [("m0.5", "m4"), ("m4", "m0.5"), ("m1", "m4")])
def test_a_change_of_dynamics_is_flagged_quickly(syn_model, detector, held, actual):
    x = synthetic.rollout(synthetic.MASSES[actual], 200, np.random.default_rng(5))
    det = detector.detect(x, syn_model.class_pb(held))
    print(f"p held at {held}, data of {actual}: first anomaly at step {det.first_anomaly}, rate {det.rate():.2f}")
    assert det.first_anomaly is not None and det.first_anomaly <= syn_model.config.train.n_burn + 20
    assert det.rate() > 0.3


def test_switch_in_the_middle_is_flagged_after_the_switch(syn_model, detector):
    rng = np.random.default_rng(8)
    x = np.concatenate([synthetic.rollout(0.5, 150, rng), synthetic.rollout(4.0, 150, rng)])
    det = detector.detect(x, syn_model.class_pb("m0.5"))
    before = [s for s in det.anomalies if s < 150]
    after = [s for s in det.anomalies if s >= 150]
    assert len(before) <= 3 and after and after[0] - 150 <= 20


@pytest.mark.parametrize("signal, other, cols", [("q", "dq", slice(0, 2)), ("dq", "q", slice(2, 4))])
def test_per_signal_scores_single_out_the_disturbed_sensor(syn_model, detector, signal, other, cols):
    x = synthetic.rollout(1.0, 300, np.random.default_rng(11))
    x[150:220, cols] += np.random.default_rng(12).normal(0.0, 0.08, (70, 2))  # a faulty sensor, for 70 steps
    det = detector.detect(x, syn_model.class_pb("m1"))
    hits = {k: len([s for s in det.signal_anomalies(k) if 150 <= s < 225]) for k in det.per_signal}
    print(f"{signal} disturbed: steps above each signal's threshold", hits)
    assert hits[signal] >= 20 and hits[signal] > 3 * hits[other]


def test_calibration_is_stored_in_the_model_file(syn_model, detector, tmp_path, normal):
    save_model(syn_model, tmp_path / "m.safetensors")
    loaded = AnomalyDetector.from_model(load_model(tmp_path / "m.safetensors"))
    name, x = normal[0]
    a, b = detector.detect(x, syn_model.class_pb(name)), loaded.detect(x, syn_model.class_pb(name))
    np.testing.assert_allclose(a.distances, b.distances, rtol=1e-5)
    assert a.threshold == pytest.approx(b.threshold)


def test_mahalanobis_distance_by_hand(syn_model, normal):
    name, x = normal[1]
    episodes = [Episode(n, n, xx) for n, xx in normal[:8]]
    cfg = syn_model.config.anomaly.model_copy(update={"per_class": True})
    det = AnomalyDetector.calibrate(syn_model, episodes, [syn_model.class_pb(e.cls) for e in episodes], cfg)
    assert set(det.calibrations) == {POOLED, "m0.5", "m1"}
    e = one_step_errors(syn_model, x, syn_model.class_pb(name))[10]
    errors = [one_step_errors(syn_model, ep.x, syn_model.class_pb(ep.cls))[5:] for ep in episodes]
    own = np.concatenate([err for err, ep in zip(errors, episodes, strict=True) if ep.cls == name])
    mu, sigma = own.mean(0), np.cov(own, rowvar=False) + 1e-6 * np.eye(4)
    v = e - mu
    expected = np.sqrt(v @ np.linalg.inv(sigma) @ v)
    assert det.score(e[None], syn_model.class_pb(name))[ALL][0] == pytest.approx(expected, rel=1e-4)
    pooled = det.calibrations[POOLED][ALL]
    d = pooled.distance(np.concatenate(errors))
    assert pooled.threshold == pytest.approx(d.mean() + 3 * d.std(), rel=1e-5)


def test_uncalibrated_model_says_what_to_do(syn_model):
    bare = load_model_without_anomaly(syn_model)
    with pytest.raises(DpmpbError, match="dpmpb calibrate"):
        AnomalyDetector.from_model(bare)


def load_model_without_anomaly(model):
    import dataclasses

    return dataclasses.replace(model, anomaly={})


def test_rows_marked_disturbed_stay_out_of_the_calibration(syn_model):
    """Episodes spliced from unrelated segments, as if the robot had been moved by hand every 50 steps: unmarked, the
    splices' errors raise the threshold; marked, they and the next n_burn steps stay out, and it comes down towards
    that of unbroken episodes (it would not move if the marks were ignored)."""
    rng = np.random.default_rng(5)
    spliced = [np.concatenate([synthetic.rollout(1.0, 50, rng) for _ in range(6)]) for _ in range(6)]
    flags = np.zeros(300, bool)
    flags[50::50] = True
    clean = [synthetic.rollout(1.0, 300, rng) for _ in range(6)]
    pbs = [syn_model.class_pb("m1")] * 6

    def threshold(episodes):
        return AnomalyDetector.calibrate(syn_model, episodes, pbs).calibrations[POOLED][ALL].threshold

    marked = threshold([Episode("m1", "m1", x, disturbed=flags) for x in spliced])
    unmarked = threshold([Episode("m1", "m1", x) for x in spliced])
    normal = threshold([Episode("m1", "m1", x) for x in clean])
    assert unmarked > 1.3 * normal  # measured 5.9 against 4.0
    assert marked < unmarked - 0.3 * (unmarked - normal), (marked, unmarked, normal)  # measured 5.1
