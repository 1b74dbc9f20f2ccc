"""JSBSim runs interrupted mid-way resume bit for bit, as LTI runs do."""

from __future__ import annotations

import numpy as np
import pytest

from scenarios.config.schema import expand, validate
from scenarios.results import store
from scenarios.run.configs import resolve
from scenarios.run.runner import execute_run
from tests.scenarios.test_runner import Interrupt, without_wall

#: Short episodes flown hard (a wide epsilon, large levels): the resume point is reached
#: by an aircraft whose flaps, actuators and engine have been far from trim.
JSBSIM_TABULAR = {
    "name": "jsbsim-resume",
    "backends": ["jsbsim"],
    "task": {"duration_s": 6.0},
    "agents": [{"name": "q", "kind": "tabular", "params": {"k_qpf": 0.05, "epsilon": 0.5},
                "safety": ["qpf-backtracking"]}],
    "protocol": {"episodes": 10, "greedy_every": 4, "greedy_last": 2, "decay_at": [5],
                 "train_seeds": [1], "eval_seeds": [100], "checkpoint_every": 3,
                 "trainer": "gymnasium"},
    "log": {"telemetry": "none"},
}


def _stop_at(episode):
    def stop(row):
        if row["episode"] == episode:
            raise Interrupt
    return stop


def _assert_same_run(whole, broken, whole_summary, resumed_summary):
    for name in ("episodes.jsonl", "eval.jsonl"):
        assert without_wall(store.read_jsonl(whole / name)) == without_wall(
            store.read_jsonl(broken / name))
    assert whole_summary["train"] == resumed_summary["train"]
    assert whole_summary["eval"] == resumed_summary["eval"]


def test_resumed_jsbsim_tabular_run_is_bit_identical_to_an_uninterrupted_one(tmp_path):
    """Regression: resumed JSBSim runs differed at 1e-14 some episodes after the resume."""
    scenario = validate(JSBSIM_TABULAR)
    config = resolve(scenario, next(iter(expand(scenario))))
    whole = execute_run(config, tmp_path / "whole", {})
    broken = tmp_path / "broken"
    with pytest.raises(Interrupt):  # checkpoints after episodes 3 and 6: resume from 6
        execute_run(config, broken, {}, on_episode=_stop_at(7))
    resumed = execute_run(config, broken, {})
    assert resumed["resumed_from_episode"] == 6
    # The rows are rounded; the Q-table is not.
    with np.load(tmp_path / "whole" / "agent.npz") as a, np.load(broken / "agent.npz") as b:
        np.testing.assert_array_equal(a["q"], b["q"])
    _assert_same_run(tmp_path / "whole", broken, whole, resumed)


def test_resumed_jsbsim_dqn_run_equals_an_uninterrupted_one(tmp_path):
    pytest.importorskip("agents.dqn")
    scenario = validate({
        **JSBSIM_TABULAR, "name": "jsbsim-dqn-resume",
        "agents": [{"name": "d", "kind": "dqn",
                    "params": {"learning_starts": 10, "batch_size": 8, "buffer_size": 500,
                               "net_arch": [16]},
                    "safety": ["shield"]}],
        "protocol": {"episodes": 6, "greedy_every": 0, "greedy_last": 1, "decay_at": [],
                     "train_seeds": [3], "eval_seeds": [5], "checkpoint_every": 2},
    })
    config = resolve(scenario, next(iter(expand(scenario))))
    whole = execute_run(config, tmp_path / "whole", {})
    broken = tmp_path / "broken"
    with pytest.raises(Interrupt):  # checkpoints after episodes 1 and 3: resume from 4
        execute_run(config, broken, {}, on_episode=_stop_at(5))
    resumed = execute_run(config, broken, {})
    assert resumed["resumed_from_episode"] == 4
    _assert_same_run(tmp_path / "whole", broken, whole, resumed)
    # The rows are rounded; the network's weights are not.
    from agents.sb3_generic import SB3AlgorithmAgent

    weights = [SB3AlgorithmAgent.load(run / "agent.zip").model.policy.state_dict()
               for run in (tmp_path / "whole", broken)]
    assert weights[0].keys() == weights[1].keys()
    for name in weights[0]:
        assert weights[0][name].equal(weights[1][name]), name
