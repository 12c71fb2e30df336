"""The experiments' shared steps."""

from dpmpb import synthetic
from dpmpb.experiments.common import Experiment, collect_conditions


def test_a_second_run_into_the_same_folder_collects_the_same_data(tmp_path):
    cfg = synthetic.config()
    sizes = []
    for _ in range(2):
        exp = Experiment("synthetic", tmp_path / "run")
        data = collect_conditions(exp, "dpmpb.synthetic:make", cfg, ["m1", "m2"], 2, 30)
        # Within one run, a second call into the same folder adds to it (as the balance experiment's unseen ones).
        more = collect_conditions(exp, "dpmpb.synthetic:make", cfg, ["m4"], 1, 30, seed_offset=500)
        sizes.append((len(data.episodes), len(more.episodes)))
    assert sizes == [(4, 5), (4, 5)]
