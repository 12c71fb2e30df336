"""A golden model file pins the network's numbers and the file format across refactors."""

from pathlib import Path

import numpy as np

from dpmpb.modelfile import load_model

GOLDEN = Path(__file__).parent / "golden"


def test_golden_model_predicts_what_it_predicted_when_written():
    model = load_model(GOLDEN / "model.safetensors")
    expected = np.load(GOLDEN / "expected.npz")
    np.testing.assert_allclose(model.simulate(expected["x"]), expected["simulate"], rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(model.one_step(expected["x"]), expected["one_step"], rtol=1e-4, atol=1e-5)
