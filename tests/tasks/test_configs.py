"""What every shipped task config promises before any data is seen."""

import pytest

from dpmpb.tasks import TASKS, task_config
from dpmpb.trainer import inferable


@pytest.mark.parametrize("task", TASKS)
def test_the_state_signals_the_objectives_need_are_kept_by_design(task):
    # A target that structure selection can drop at an unlucky seed stops the experiment (the hand's F did at seed 1):
    # every state signal a control or online objective term needs is in train.keep, so selection cannot drop it.
    config = task_config(task)
    needed = {t.signal for t in (*config.control.objective, *config.online.objective)}
    states = {n for n in needed if config.signal(n).kind != "control"}
    assert states <= set(config.train.keep), (task, sorted(states - set(config.train.keep)))
    hopeless = {n: 99.0 for n in (s.name for s in config.signals)}  # an L_n far above any l_thre
    assert all(inferable(n, hopeless, hopeless, config) for n in states)
