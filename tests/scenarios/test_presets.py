"""Task presets: what each supplies, that a written value wins, and that runs record them."""

from __future__ import annotations

import copy
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from scenarios.config.presets import DEFAULT_PRESET, PRESETS
from scenarios.config.schema import ScenarioError, expand, load_scenario, validate
from scenarios.results import store
from scenarios.run.configs import resolve
from scenarios.run.runner import execute_run
from scenarios.studies.sweeps import plan_sweep

REPO = Path(__file__).resolve().parents[2]
SCENARIOS = REPO / "scenarios"

TINY = {
    "name": "tiny", "backends": ["lti-thesis"], "task": {"duration_s": 4.0},
    "agents": [{"name": "q", "kind": "tabular", "safety": ["pure", "qpf-backtracking"]}],
    "protocol": {"episodes": 6, "greedy_every": 3, "greedy_last": 2, "decay_at": [],
                 "train_seeds": [0], "eval_seeds": [100], "checkpoint_every": 0},
    "log": {"telemetry": "none"},
}


def tiny(**changes):
    raw = copy.deepcopy(TINY)
    raw.update(changes)
    return raw


def resolved_values(scenario) -> dict:
    """The values a preset decides, as the scenario resolved them."""
    agent = scenario.agents[0]
    return {"w_q": scenario.task.w_q, "w_h": scenario.task.w_h, "bonus": scenario.task.bonus,
            "k_qpf": agent.params.k_qpf, "penalty_target": agent.params.penalty_target,
            "rpf_k": scenario.safety.rpf_k, "u_high": scenario.safety.shield.u_high}


def test_the_thesis_preset_is_the_thesis_read_literally():
    s = validate(tiny(preset="thesis"))
    assert s.preset == "thesis"
    values = resolved_values(s)
    assert (values["w_q"], values["w_h"], values["bonus"]) == (1.0, 1.0, 1.0)
    assert values["k_qpf"] == 1.0 and values["penalty_target"] == "previous"
    assert s.safety.shield.shield_in_greedy is False


def test_a_scenario_without_a_preset_gets_the_benchmark_values():
    assert DEFAULT_PRESET == "benchmark"
    s = validate(tiny())
    assert s.preset == "benchmark"
    bench = PRESETS["benchmark"]
    values = resolved_values(s)
    for key, value in {**bench.task, **bench.tabular}.items():
        assert values[key] == value, key
    assert values["rpf_k"] == bench.safety["rpf_k"]
    assert values["u_high"] == bench.safety["shield"]["u_high"]
    assert values != resolved_values(validate(tiny(preset="thesis")))


def test_a_written_value_wins_over_the_preset_and_the_rest_still_comes_from_it(tmp_path):
    raw = tiny(preset="thesis")
    raw["task"]["w_h"] = 0.003
    raw["agents"][0]["params"] = {"penalty_target": "proposed"}
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(raw))
    s = load_scenario(path, ["agents[0].params.k_qpf=2.5", "safety.shield.u_high=12.0"])
    values = resolved_values(s)
    assert values["w_h"] == 0.003 and values["penalty_target"] == "proposed"
    assert values["k_qpf"] == 2.5 and values["u_high"] == 12.0
    assert values["w_q"] == 1.0 and s.task.duration_s == 4.0  # the rest: preset and file


def test_each_agent_kind_takes_its_own_values_and_the_dqn_gain_matches_qpf():
    for preset in ("thesis", "benchmark"):
        raw = tiny(preset=preset)
        raw["agents"].append({"name": "d", "kind": "dqn", "safety": ["none"]})
        s = validate(raw)
        # a DQN config has no k_qpf or penalty_target; its Q-modifier gain is the QPF gain
        assert s.agents[1].params == {"k_q": s.agents[0].params.k_qpf}
    raw = tiny(preset="benchmark")
    raw["agents"].append({"name": "d", "kind": "dqn", "params": {"k_q": 0.5}})
    assert validate(raw).agents[1].params == {"k_q": 0.5}
    default_agent = validate({"preset": "thesis", "backends": ["lti-thesis"]}).agents[0]
    assert default_agent.params.k_qpf == 1.0  # the default learner takes the preset too


def test_validate_leaves_the_callers_mapping_alone():
    raw = tiny(preset="thesis")
    before = copy.deepcopy(raw)
    validate(raw)
    assert raw == before


@pytest.mark.parametrize("preset", ["nope", 3, ["thesis"]])
def test_an_unknown_preset_is_one_line_naming_the_key(preset):
    with pytest.raises(ScenarioError) as info:
        validate(tiny(preset=preset), "s.yaml")
    message = str(info.value)
    assert "\n" not in message and message.startswith("s.yaml: preset")
    assert "'thesis'" in message and "'benchmark'" in message


def test_the_cli_refuses_an_unknown_preset_with_exit_2_and_writes_nothing(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(tiny(preset="thesys")))
    done = subprocess.run([sys.executable, "-m", "scenarios.cli", "run", str(path),
                           "--results", str(tmp_path / "res")], capture_output=True, text=True,
                          cwd=REPO, check=False)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "preset" in lines[0] and "'thesys'" in lines[0], done.stderr
    assert "Traceback" not in done.stderr and not (tmp_path / "res").exists()


def test_each_run_and_sweep_task_records_its_preset_and_the_resolved_values(tmp_path):
    s = validate(tiny(preset="thesis", agents=[
        {"name": "q", "kind": "tabular", "safety": ["qpf"]}]))
    config = resolve(s, expand(s)[0])
    assert config["preset"] == "thesis"
    assert config["task"]["w_h"] == 1.0 and config["agent"]["params"]["k_qpf"] == 1.0
    assert config["agent"]["params"]["penalty_target"] == "previous"
    execute_run(config, tmp_path / "run", {})
    stored = store.read_json(tmp_path / "run" / "config.json")
    assert stored["preset"] == "thesis" and stored["task"]["w_h"] == 1.0
    swept = validate(tiny(preset="thesis",
                          sweep={"parameters": [{"name": "w_h", "values": [0.5]}]}))
    (task, *_) = plan_sweep(swept, tmp_path / "sweeps")
    assert task.config["preset"] == "thesis"
    assert task.config["learners"][0]["params"]["k_qpf"] == 1.0


def test_the_thesis_preset_trains_backtracking_without_the_shield_in_greedy_episodes(tmp_path):
    """Both trainers fly the thesis's backtracking, the same way: no shield when greedy."""
    rows = {}
    for trainer in ("auto", "gymnasium"):  # the lock-step kernel, the Gymnasium stack
        raw = tiny(preset="thesis", agents=[
            {"name": "q", "kind": "tabular", "safety": ["qpf-backtracking"]}])
        raw["protocol"]["trainer"] = trainer
        s = validate(raw)
        config = resolve(s, expand(s)[0])
        shield = next(layer for layer in config["wrappers"]
                      if layer["wrapper"] == "BacktrackingShield")
        assert shield["kwargs"].get("in_greedy") is False
        execute_run(config, tmp_path / trainer, {})
        rows[trainer] = store.read_jsonl(tmp_path / trainer / "episodes.jsonl")
        assert all(r["interventions"] == 0 for r in rows[trainer] if r["greedy"])
        assert any(r["interventions"] > 0 for r in rows[trainer] if not r["greedy"])
    assert [r["return"] for r in rows["auto"]] == [r["return"] for r in rows["gymnasium"]]


def test_every_shipped_scenario_names_its_preset():
    for path in sorted(SCENARIOS.glob("*.yaml")):
        raw = yaml.safe_load(path.read_text())
        assert raw.get("preset") in PRESETS, path.name
