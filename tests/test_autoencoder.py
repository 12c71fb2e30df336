"""The convolutional autoencoder: shapes for any frame size, batching that changes nothing, learning."""

import jax
import numpy as np
import pytest

from dpmpb import autoencoder, synthetic
from dpmpb.autoencoder import AELayout, Autoencoder, fit, init_params
from dpmpb.config import AutoencoderConfig
from dpmpb.progress import Reporter


@pytest.mark.parametrize(
    ("size", "channels", "widths"),
    [((64, 64), 3, (16, 32, 32, 32)), ((30, 45), 3, (8, 16, 16)), ((17, 9), 1, (4, 8))],
)
def test_any_frame_size_comes_back_exactly(size, channels, widths):
    layout = AELayout(size, channels, 5, widths)
    ae = Autoencoder(layout, init_params(jax.random.PRNGKey(0), layout))
    frames = np.random.default_rng(0).integers(0, 256, (3, *size, channels), dtype=np.uint8)
    z = ae.encode(frames)
    assert z.shape == (3, 5) and z.dtype == np.float32 and np.isfinite(z).all()
    back = ae.decode(z)
    assert back.shape == (3, *size, channels) and back.dtype == np.uint8
    assert layout.levels[-1] == tuple(int(np.ceil(s / 2 ** len(widths))) for s in size)


def test_batching_and_padding_do_not_change_the_encoding():
    layout = AELayout((16, 16), 3, 4, (8, 8))
    ae = Autoencoder(layout, init_params(jax.random.PRNGKey(1), layout))
    frames = np.random.default_rng(1).integers(0, 256, (300, 16, 16, 3), dtype=np.uint8)
    together = ae.encode(frames)
    one_by_one = np.concatenate([ae.encode(f[None]) for f in frames[:40]])
    np.testing.assert_allclose(together[:40], one_by_one, rtol=1e-5, atol=1e-6)
    before = autoencoder._encode._cache_size()
    for n in (1, 2, 3, 5, 9, 17, 33, 65, 129, 257, 300, 7, 100):
        ae.encode(frames[:n])
    assert autoencoder._encode._cache_size() - before <= 9  # chunks padded to powers of two: a few shapes


def test_training_reconstructs_the_camera_plant():
    rng = np.random.default_rng(0)
    frames = np.concatenate([synthetic.image_rollout(d, 60, rng, size=16)[2] for d in (0.5, 1.0, 2.0)])
    layout = AELayout((16, 16), 3, 3, (8, 16))
    cfg = AutoencoderConfig(widths=[8, 16], epochs=20, batch=8, lr=0.005)
    ae, history = fit(frames, layout, cfg, 0, Reporter.quiet(), "test", val=frames[::7])
    assert len(history) == 20 and history[-1]["loss"] < 0.3 * history[0]["loss"]
    mean = frames.mean(0) / 255.0
    baseline = ((frames / 255.0 - mean) ** 2).mean()
    assert ae.errors(frames).mean() < 0.5 * baseline  # even a tiny one beats the mean frame
    again, _ = fit(frames, layout, cfg, 0, Reporter.quiet(), "test")
    np.testing.assert_array_equal(again.encode(frames[:5]), ae.encode(frames[:5]))  # seeded: reproducible
