"""The integration table's stacks, and the stored form of a run's wrappers."""

from __future__ import annotations

import json
from dataclasses import asdict

import pytest

from agents.dqn import DQNConfig
from envs.wrappers import WrapperStack
from scenarios.config.integrations import DQN_SAFETY, TABULAR_SAFETY, integration
from scenarios.config.schema import expand, validate
from scenarios.results import store
from scenarios.run.configs import episodes_of, holds_config, resolve

SCENARIO = {
    "name": "stacks",
    "backends": ["lti-thesis"],
    "task": {"duration_s": 2.0},
    "safety": {"field": {"k": 20000}, "lookahead_s": 1.5, "rpf_k": 0.3,
               "shield": {"u_high": 4, "penalty": 2.5, "override": "nearest"}},
    "agents": [
        {"name": "q", "kind": "tabular", "params": {"gamma": 0.9},
         "bins": {"counts": [5, 5, 4, 6]}, "safety": list(TABULAR_SAFETY)},
        {"name": "d", "kind": "dqn", "safety": list(DQN_SAFETY)},
    ],
    "protocol": {"episodes": 2, "greedy_every": 0, "greedy_last": 1, "decay_at": [],
                 "train_seeds": [0], "eval_seeds": [100]},
}


def written_by_the_runner(scenario, agent, safety):
    """The ``wrappers`` list the runner has always written (``config.json``, format 1)."""
    s = scenario.safety
    field = {"wrapper": "PotentialFieldWrapper",
             "kwargs": {"field": s.field.model_dump(), "lookahead_s": s.lookahead_s}}
    shield = {"wrapper": "BacktrackingShield", "kwargs": s.shield.model_dump()}
    safety_filter = {"wrapper": "PredictiveSafetyFilter", "kwargs": {
        "margin_ft": s.filter.margin_ft, "penalty": s.filter.penalty}}
    if agent.kind == "tabular":
        gamma = agent.params.gamma
        layers = {"pure": [], "qpf": [field], "qpf-softmax": [field],
                  "qpf-backtracking": [field, shield], "filter": [safety_filter],
                  "rpf": [field, {"wrapper": "RewardShaping",
                                  "kwargs": {"mode": "rpf", "k": s.rpf_k, "gamma": gamma}}]}
        return [*layers[safety], {"wrapper": "TableDiscretisation",
                                  "kwargs": {"bins": asdict(agent.bins.spec())}}]
    shaping = {"wrapper": "RewardShaping", "kwargs": {
        "mode": s.dqn_shaping, "k": s.potential_k,
        "gamma": DQNConfig.from_dict(dict(agent.params)).gamma}}
    return {"none": [], "shaping": [field, shaping], "q-modifier": [field],
            "shield": [field, shield], "backtracking": [field, shield],
            "filter": [safety_filter]}[safety]


@pytest.mark.parametrize("kind", ["tabular", "dqn"])
def test_stored_wrappers_keep_the_runner_s_format_byte_for_byte(kind):
    scenario = validate(SCENARIO)
    agent = next(a for a in scenario.agents if a.kind == kind)
    for safety in agent.safety:
        stack = integration(safety, scenario, agent)[1]
        expected = written_by_the_runner(scenario, agent, safety)
        assert json.dumps(stack.to_layers()) == json.dumps(expected), safety
        assert WrapperStack.from_layers(json.loads(json.dumps(expected))) == stack, safety


def test_a_stored_config_still_matches_its_resolved_one(tmp_path):
    scenario = validate(SCENARIO)
    for spec in expand(scenario):
        config = resolve(scenario, spec)
        run_dir = tmp_path / spec.run_id
        run_dir.mkdir()
        store.write_json(run_dir / store.CONFIG, config)
        stored = store.read_json(run_dir / store.CONFIG)
        back = WrapperStack.from_layers(stored["wrappers"]).to_layers()
        assert json.dumps(back) == json.dumps(stored["wrappers"])
        assert holds_config(run_dir, config)
        shielded = spec.safety in ("qpf-backtracking", "shield", "backtracking", "filter")
        assert episodes_of(config) == 2 + (2 if shielded else 1)


def test_a_shield_off_in_greedy_episodes_reaches_the_stack_and_the_stored_config():
    raw = {**SCENARIO, "safety": {**SCENARIO["safety"], "shield": {
        **SCENARIO["safety"]["shield"], "shield_in_greedy": False}}}
    scenario = validate(raw)
    shielded = {("q", "qpf-backtracking"), ("d", "shield"), ("d", "backtracking")}
    for agent in scenario.agents:
        for safety in agent.safety:
            _, stack = integration(safety, scenario, agent)
            assert stack.shield == ((agent.name, safety) in shielded)
            if stack.shield:
                assert stack.shield_in_greedy is False
                (layer,) = [la for la in stack.to_layers()
                            if la["wrapper"] == "BacktrackingShield"]
                assert layer["kwargs"]["in_greedy"] is False
    config = resolve(scenario, next(iter(expand(scenario))))
    assert config["safety"]["shield"]["shield_in_greedy"] is False


def test_the_default_shield_leaves_the_stored_config_as_it_was_before_the_key():
    scenario = validate(SCENARIO)
    config = resolve(scenario, next(iter(expand(scenario))))
    assert sorted(config["safety"]["shield"]) == ["override", "penalty", "u_high"]
