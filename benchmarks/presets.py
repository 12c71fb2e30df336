"""The benchmark network of SPEC section 13, as a dpmpb `Model` with random weights and identity normalisation.

s = 27 (signals 8, 8, 2, 9), u = 8 in [-1, 1], p = 8, units 128 everywhere, float32, STM; the PB table has 36 rows
(the hand experiment's 36 episodes). Shared by the benchmarks so that they time the same network as
`../shared/bench/torch_reference.py`.
"""

from __future__ import annotations

import jax
import numpy as np

from dpmpb import network
from dpmpb.config import config_from_dict
from dpmpb.data import Normalizer
from dpmpb.model import Model, make_layout

SIGNALS = [
    {"name": "l", "kind": "state", "dim": 8},
    {"name": "f", "kind": "state", "dim": 8},
    {"name": "theta", "kind": "state", "dim": 2},
    {"name": "F", "kind": "state", "dim": 9},
    {"name": "u", "kind": "control", "dim": 8, "min": -1.0, "max": 1.0},
]
EPISODES = 36


def preset_model(seed: int = 0, **sections: dict) -> Model:
    """The SPEC's benchmark network; `sections` update config sections (e.g. `control={"horizon": 10}`)."""
    raw = {"signals": SIGNALS, "model": {"pb_dim": 8, "units": [128] * 8}, **sections}
    config = config_from_dict(raw, "benchmarks/presets.py")
    outputs = [s.name for s in config.states]
    layout = make_layout(config, outputs)
    params = network.init_params(jax.random.PRNGKey(seed), layout)
    rng = np.random.default_rng(seed)
    pb = rng.normal(0.0, 0.1, (EPISODES, 8)).astype(np.float32)
    x_dim = config.s_dim + config.u_dim
    return Model(
        config=config,
        params=jax.tree.map(np.asarray, params),
        normalizer=Normalizer(np.zeros(x_dim, np.float32), np.ones(x_dim, np.float32)),
        pb=pb,
        episodes=[f"c{k % 6}/e{k}" for k in range(EPISODES)],
        episode_classes=[f"c{k % 6}" for k in range(EPISODES)],
        p=pb.mean(0),
        structure="STM",
        outputs=outputs,
        losses={},
    )
