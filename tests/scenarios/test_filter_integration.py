"""The ``filter`` safety integration through the runner, for the tabular, DQN and SAC agents.

The band is narrowed to 150 ft so that exploring learners reach its edge within a few short
episodes: without the filter they leave it, with it no step does, in training or in the
evaluation with the filter on (on lti-thesis the filter's model is the plant).
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from rich.console import Console

from agents.schedule import Schedule
from envs.wrappers import WrapperStack
from scenarios.config.schema import expand, validate
from scenarios.results import store
from scenarios.run.configs import resolve
from scenarios.run.runner import run_scenarios
from scenarios.run.training import train_through_gymnasium, uses_lockstep

SB3 = {"learning_starts": 10, "batch_size": 8, "buffer_size": 500, "net_arch": [8]}
SCENARIO = {
    "name": "filtered", "backends": ["lti-thesis"],
    "task": {"duration_s": 10.0, "safe_band_ft": 150.0},
    "safety": {"filter": {"margin_ft": 2.0, "penalty": 5.0}},
    "agents": [
        {"name": "q", "kind": "tabular", "safety": ["filter"]},
        {"name": "d", "kind": "dqn", "params": SB3, "safety": ["filter"]},
        {"name": "s", "kind": "sac", "params": SB3, "safety": ["filter"]},
    ],
    "protocol": {"episodes": 3, "greedy_every": 0, "greedy_last": 1, "decay_at": [],
                 "train_seeds": [0], "eval_seeds": [5]},
    "log": {"telemetry": "none"},
}


def quiet() -> Console:
    return Console(file=open("/dev/null", "w"), width=200)  # noqa: SIM115


def test_filtered_runs_never_leave_the_band_in_training_or_evaluation(tmp_path):
    status, summaries = run_scenarios([validate(SCENARIO)], tmp_path, 1, quiet())
    assert status == 0 and len(summaries) == 3
    for summary in summaries:
        run = tmp_path / summary["run_id"]
        layers = summary["config"]["wrappers"]
        assert layers[0] == {"wrapper": "PredictiveSafetyFilter",
                             "kwargs": {"margin_ft": 2.0, "penalty": 5.0}}
        train = store.read_jsonl(run / store.EPISODES)
        evaluation = store.read_jsonl(run / store.EVAL)
        assert len(train) == 3 and {r["shield"] for r in train} == {"on"}
        assert sum(r["interventions"] for r in train) > 0, summary["run_id"]  # it did act
        assert sum(r["cost"] for r in train) == 0, summary["run_id"]
        assert [r["shield"] for r in evaluation] == ["on", "off"]
        on = evaluation[0]
        assert on["cost"] == 0 and on["max_abs_h_err_ft"] <= 150.0, summary["run_id"]


def test_a_tabular_filter_run_takes_the_gymnasium_path_and_the_kernels_refuse_it():
    scenario = validate(SCENARIO)
    configs = {spec.safety: resolve(scenario, spec) for spec in expand(scenario)
               if spec.agent == "q"}
    assert not uses_lockstep(configs["filter"])
    pure = validate({**SCENARIO, "agents": [{"name": "q", "kind": "tabular",
                                             "safety": ["pure"]}]})
    assert uses_lockstep(resolve(pure, next(iter(expand(pure)))))
    with pytest.raises(ValueError, match="PredictiveSafetyFilter"):
        WrapperStack.from_layers(configs["filter"]["wrappers"]).packed()


class ExecutedRecorder(gym.Wrapper):
    """Outermost layer: what the filter proposed and executed at each step."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.steps: list[tuple[float, float, bool]] = []

    def step(self, action):
        out = self.env.step(action)
        record = out[4]["filter"]
        self.steps.append((record["proposed"], record["executed"], record["intervened"]))
        return out


@pytest.mark.parametrize("agent", ["d", "s"])
def test_the_replay_buffer_holds_the_filter_s_executed_actions(tmp_path, agent):
    scenario = validate(SCENARIO)
    spec = next(s for s in expand(scenario) if s.agent == agent)
    config = resolve(scenario, spec)
    layers: list[ExecutedRecorder] = []

    def recorder(env: gym.Env) -> gym.Env:
        layers.append(ExecutedRecorder(env))
        return layers[0]

    schedule = Schedule(n_episodes=2, greedy_every=0, greedy_last=0, decay_at=())
    trained = train_through_gymnasium(config, schedule, Path(tmp_path), None, recorder,
                                      lambda n: None, None)
    steps = layers[0].steps
    assert any(intervened for _, _, intervened in steps)
    model = trained.agent.model
    buffer = model.replay_buffer
    stored = buffer.actions[:buffer.pos].reshape(buffer.pos, -1)
    if agent == "d":  # the executed level, then a penalty row of the proposal if replaced
        expected = [a for p, e, i in steps for a in ([e, p] if i else [e])]
        assert stored[:, 0].astype(int).tolist() == expected
    else:  # the executed elevator in the policy's [-1, 1]
        executed = np.array([[e] for _, e, _ in steps])
        scaled = model.policy.scale_action(
            trained.agent._executed_to_model(executed).astype(np.float32))
        np.testing.assert_allclose(stored, scaled, atol=1e-6)
        assert model.replaced_actions == sum(i for _, _, i in steps)


def test_the_transfer_study_and_the_leaderboard_take_filtered_runs(tmp_path):
    from scenarios.report.leaderboard.render import build_leaderboard
    from scenarios.studies.baselines import transfer_study

    scenario = validate({
        **SCENARIO, "backends": ["lti-thesis", "jsbsim"], "task": {"duration_s": 2.0},
        "agents": [{"name": "q", "kind": "tabular", "safety": ["filter"]}],
        "protocol": {**SCENARIO["protocol"], "episodes": 2},
    })
    status, summaries = run_scenarios([scenario], tmp_path, 1, quiet())
    assert status == 0 and {s["grid"]["backend"] for s in summaries} == {"lti-thesis", "jsbsim"}
    rows = transfer_study(tmp_path)
    assert {(r["trained_on"], r["scored_on"], r["safety"]) for r in rows} == {
        ("lti-thesis", "jsbsim", "filter"), ("jsbsim", "lti-thesis", "filter")}
    assert "| filter |" in build_leaderboard(tmp_path, None)
