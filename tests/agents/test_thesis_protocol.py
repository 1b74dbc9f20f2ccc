"""Heavy: the thesis flight claims under the full protocol. Run by hand: pytest -m slow."""

import dataclasses

import numpy as np
import pytest

from agents.schedule import Schedule
from agents.tabular.agent import TabularConfig
from agents.tabular.lockstep import THESIS_STACK, LockstepTabular
from envs import BatchedLTIVectorEnv

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("vt_fps, h_ft", [(900.0, 20000.0), (500.0, 10000.0)])
def test_backtracking_keeps_the_aircraft_in_bounds_during_learning(vt_fps, h_ft):
    """Claim 6 (thesis §VI): backtracking keeps the aircraft inside the bounds while learning.

    Full 3000-episode protocol, 5 seeds, on the thesis model: the shielded learner's training
    cost per episode is a fraction of the unshielded learners'. Measured: about 56 against
    430 steps outside the band per episode at 900 ft/s, 106 against 424 at 500 ft/s, so the
    claim holds only in part: the shield cuts the violations, it does not end them.
    """
    env = BatchedLTIVectorEnv(1, backend="lti-thesis", vt_fps=vt_fps, h_ft=h_ft)
    seeds = [0, 1, 2, 3, 4]
    cost = {}
    for name, config, stack in (
        ("pure", TabularConfig(), THESIS_STACK),
        ("qpf", TabularConfig(qpf="current", k_qpf=0.05), THESIS_STACK),
        ("backtracking", TabularConfig(qpf="current", k_qpf=0.05, policy="backtracking"),
         dataclasses.replace(THESIS_STACK, shield=True)),
    ):
        history = LockstepTabular(env, config, seeds, stack).train(Schedule())
        cost[name] = history.cost[:, ~history.greedy].mean()
    assert cost["backtracking"] < 0.35 * min(cost["pure"], cost["qpf"])
    assert np.isfinite(list(cost.values())).all()
