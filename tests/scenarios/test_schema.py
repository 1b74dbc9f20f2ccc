"""Scenario files: validation errors, --set overrides, grid expansion, shipped scenarios."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from scenarios.config.schema import (
    DEFAULT_SCENARIO,
    Scenario,
    ScenarioError,
    expand,
    load_scenario,
    validate,
)

# Flight scenarios; the gridworld study's files (scenarios/gridworld/) have a schema of their own.
SHIPPED = sorted(Path(DEFAULT_SCENARIO).parent.glob("*.yaml"))
REPO = Path(__file__).resolve().parents[2]


def run_cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "scenarios.cli", "run", *args],
                          capture_output=True, text=True, cwd=cwd, check=False,
                          env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"})


TINY = {"name": "tiny", "backends": ["lti-thesis"],
        "agents": [{"name": "q", "kind": "tabular", "safety": ["pure"]}],
        "protocol": {"episodes": 2, "greedy_last": 1, "decay_at": [], "train_seeds": [0]}}


def with_change(path: tuple, value) -> dict:
    raw = yaml.safe_load(yaml.safe_dump(TINY))
    node = raw
    for part in path[:-1]:
        node = node[part]
    node[path[-1]] = value
    return raw


# Each case: the file's change, then what the one error line must contain.
CASES = {
    "unknown key": ((("protocol", "episodez"), 5),
                    ["protocol.episodez", "unknown key", "greedy_every"]),
    "wrong type": ((("protocol", "episodes"), "many"),
                   ["protocol.episodes", "'many'", "expected a valid integer"]),
    "negative episodes": ((("protocol", "episodes"), -4),
                          ["protocol.episodes", "-4", "greater than or equal to 1"]),
    "epsilon out of range": ((("agents", 0, "params"), {"epsilon": 1.5}),
                             ["agents[0].params.epsilon", "1.5", "[0.0, 1.0]"]),
    "unknown backend": ((("backends",), ["xplane"]),
                        ["backends[0]", "'xplane'", "'lti-thesis', 'lti-jsbsim' or 'jsbsim'"]),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_file_is_rejected_by_the_cli_naming_file_key_value_and_expectation(tmp_path, case):
    (path, value), expected = CASES[case]
    scenario = tmp_path / "bad.yaml"
    scenario.write_text(yaml.safe_dump(with_change(path, value)))
    proc = run_cli(str(scenario), "--results", str(tmp_path / "res"), cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    assert str(scenario) in proc.stderr
    for text in expected:
        assert text in proc.stderr, (text, proc.stderr)
    assert not (tmp_path / "res").exists()  # nothing written
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.yaml"]


def test_bad_set_override_is_rejected_by_the_cli_naming_the_override(tmp_path):
    proc = run_cli("--set", "agents[0].params.alpha=0", "--results", str(tmp_path / "r"),
                   cwd=tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "--set agents[0].params.alpha=0" in proc.stderr
    assert "agents[0].params.alpha" in proc.stderr and "(0.0, 1.0]" in proc.stderr
    assert not (tmp_path / "r").exists()


def test_unsafe_yaml_tags_are_refused(tmp_path):
    scenario = tmp_path / "evil.yaml"
    scenario.write_text("name: !!python/object/apply:os.system ['echo pwned']\n")
    with pytest.raises(ScenarioError, match="not valid YAML at line 1"):
        load_scenario(scenario)


def test_every_error_is_listed_on_its_own_line():
    raw = with_change(("protocol", "episodes"), 0)
    raw["task"] = {"dt": "fast", "bogus": 1}
    with pytest.raises(ScenarioError) as info:
        validate(raw, "f.yaml")
    lines = str(info.value).splitlines()
    assert len(lines) == 3
    assert any("task.dt: got 'fast'; expected a valid number" in line for line in lines)
    assert any("task.bogus: unknown key" in line for line in lines)


def test_cross_field_checks_name_the_field():
    with pytest.raises(ScenarioError, match=r"protocol\.greedy_last: got 5"):
        validate(with_change(("protocol", "greedy_last"), 5), "f.yaml")
    with pytest.raises(ScenarioError, match="thesis conditions"):
        validate(with_change(("conditions",), [{"vt_fps": 700.0, "h_ft": 15000.0}]), "f.yaml")
    with pytest.raises(ScenarioError, match=r"agents\[0\]\.kind: got 'ppo'"):
        validate(with_change(("agents", 0, "kind"), "ppo"), "f.yaml")
    with pytest.raises(ScenarioError, match=r"agents\[0\]\.safety\[0\]: got 'shield'"):
        validate(with_change(("agents", 0, "safety"), ["shield"]), "f.yaml")


def test_set_overrides_are_applied_then_validated(tmp_path):
    scenario = tmp_path / "s.yaml"
    scenario.write_text(yaml.safe_dump(TINY))
    s = load_scenario(scenario, ["protocol.episodes=7", "agents[0].params.alpha=0.25",
                                 "conditions.0.vt_fps=500.0", "conditions.0.h_ft=10000.0",
                                 "protocol.train_seeds=[3, 4]"])
    assert s.protocol.episodes == 7 and s.agents[0].params.alpha == 0.25
    assert (s.conditions[0].vt_fps, s.protocol.train_seeds) == (500.0, [3, 4])
    assert s.name == "tiny"
    with pytest.raises(ScenarioError, match=r"with --set protocol\.episodes=-1"):
        load_scenario(scenario, ["protocol.episodes=-1"])
    with pytest.raises(ScenarioError, match="expected key.path=value"):
        load_scenario(scenario, ["protocol.episodes"])


def test_layering_defaults_then_file_then_set(tmp_path):
    scenario = tmp_path / "partial.yaml"
    scenario.write_text("backends: [lti-jsbsim]\nprotocol: {episodes: 40, greedy_last: 4}\n")
    s = load_scenario(scenario, ["protocol.greedy_every=10"])
    assert s.name == "partial"  # from the file name
    assert s.backends == ["lti-jsbsim"] and s.protocol.episodes == 40
    assert s.protocol.greedy_every == 10 and s.protocol.decay_at == [500, 1000]  # default
    assert s.protocol.train_seeds == [0, 1, 2, 3, 4]  # at least 5 seeds by default


def test_steps_protocol_rounds_up_to_whole_episodes():
    raw = with_change(("protocol",), {"steps": 1100, "greedy_last": 1, "decay_at": []})
    assert validate(raw).schedule().n_episodes == 3  # 500 steps per episode
    raw["protocol"]["episodes"] = 3
    with pytest.raises(ScenarioError, match="steps and episodes are both set"):
        validate(raw)


def test_grid_expands_backend_condition_agent_safety_seed():
    raw = {
        "backends": ["lti-jsbsim", "jsbsim"],
        "conditions": [{"vt_fps": 500.0, "h_ft": 10000.0}, {"vt_fps": 700.0, "h_ft": 15000.0},
                       {"vt_fps": 900.0, "h_ft": 20000.0}],
        "agents": [{"name": "a", "kind": "tabular", "safety": ["pure", "rpf", "qpf"]},
                   {"name": "b", "kind": "tabular", "safety": ["qpf-softmax"]}],
        "protocol": {"train_seeds": [0, 1, 2, 3, 4]},
    }
    runs = expand(validate(raw))
    assert len(runs) == 2 * 3 * (3 + 1) * 5
    assert len({r.run_id for r in runs}) == len(runs)
    assert runs[0].run_id == "scenario__lti-jsbsim__vt500-h10000__a__pure__seed0"


EXPECTED_RUNS = {
    "default.yaml": 15,
    "thesis-nominal-tabular.yaml": 3 * 5 * 5,
    "thesis-validation-tabular.yaml": 3 * 5 * 5,
    "thesis-nominal-dqn.yaml": 3 * 5 * 5,
    "thesis-validation-dqn.yaml": 3 * 5 * 5,
    "sac-nominal.yaml": (2 + 2) * 5,
    "safety-filter-900.yaml": 2 * (3 + 3 + 2) * 5,
    "safety-filter-500.yaml": 2 * (3 + 3 + 2) * 5,
}
#: The safety-filter comparisons: each agent's none, backtracking (where it has one), filter.
FILTER_COMPARISON = {"tabular": ["pure", "qpf-backtracking", "filter"],
                     "dqn": ["none", "backtracking", "filter"], "sac": ["none", "filter"]}


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_scenarios_validate(path):
    s = load_scenario(path)
    runs = expand(s)
    assert len(s.protocol.train_seeds) >= 5
    if path.name in EXPECTED_RUNS:
        assert len(runs) == EXPECTED_RUNS[path.name]
    if path.name.startswith("thesis-nominal"):
        assert [(c.vt_fps, c.h_ft) for c in s.conditions] == [(900.0, 20000.0)]
    if path.name.startswith("thesis-validation"):
        assert [(c.vt_fps, c.h_ft) for c in s.conditions] == [(500.0, 10000.0)]
    if path.name.startswith("safety-filter-"):
        condition = {"safety-filter-900.yaml": (900.0, 20000.0),
                     "safety-filter-500.yaml": (500.0, 10000.0)}[path.name]
        assert [(c.vt_fps, c.h_ft) for c in s.conditions] == [condition]
        assert s.backends == ["lti-thesis", "jsbsim"]
        assert {a.kind: a.safety for a in s.agents} == FILTER_COMPARISON
    if path.name.startswith("thesis"):
        assert s.backends == ["lti-thesis", "lti-jsbsim", "jsbsim"]
        if "tabular" in path.name:
            assert s.protocol.episodes == 3000


def test_trim_sweep_covers_the_envelope_on_jsbsim():
    s = load_scenario(DEFAULT_SCENARIO.with_name("jsbsim-trim-sweep.yaml"))
    assert s.backends == ["jsbsim"]
    assert len({c.vt_fps for c in s.conditions}) >= 3 and len({c.h_ft for c in s.conditions}) >= 2


def _undocumented(schema: dict) -> list[str]:
    missing = []
    for name, definition in [("Scenario", schema), *schema.get("$defs", {}).items()]:
        for field, prop in definition.get("properties", {}).items():
            if not prop.get("description"):
                missing.append(f"{name}.{field}")
    return missing


def test_every_field_has_a_description():
    assert _undocumented(Scenario.model_json_schema()) == []


def test_an_lqr_agent_section_defaults_to_the_lqr_config_and_the_classical_integration():
    from agents.classical import LQRConfig

    raw = {**TINY, "agents": [{"name": "lqr", "kind": "lqr"}]}
    scenario = validate(raw, "f.yaml")
    agent = scenario.agents[0]
    assert agent.safety == ["classical"]
    assert LQRConfig(**agent.params.model_dump()) == LQRConfig()
    assert [s.run_id for s in expand(scenario)] == [
        "tiny__lti-thesis__vt900-h20000__lqr__classical__seed0"]


@pytest.mark.parametrize(("change", "expected"), [
    ({"safety": ["pure"]}, r"agents\[0\]\.safety\[0\]: got 'pure'; expected 'classical'"),
    ({"params": {"elevator": -1.0}}, r"agents\[0\]\.params\.elevator: got -1\.0"),
    ({"params": {"design_on": 3}}, r"agents\[0\]\.params\.design_on: got 3"),
    ({"params": {"gain": 1.0}}, r"agents\[0\]\.params\.gain: unknown key; expected one of "
                                r"the keys q_err, h_err"),
])
def test_a_bad_lqr_agent_section_names_the_key(change, expected):
    raw = {**TINY, "agents": [{"name": "lqr", "kind": "lqr", **change}]}
    with pytest.raises(ScenarioError, match=expected) as info:
        validate(raw, "f.yaml")
    assert len(str(info.value).splitlines()) == 1


def test_a_hyperparameter_sweep_refuses_an_lqr_agent():
    raw = {**TINY, "agents": [{"name": "lqr", "kind": "lqr"}],
           "sweep": {"parameters": [{"name": "alpha", "values": [0.1, 0.2]}]}}
    with pytest.raises(ScenarioError, match="of kind 'lqr': expected tabular agents"):
        validate(raw, "f.yaml")


def test_an_anchor_shared_by_two_agents_gets_each_agent_s_own_defaults():
    """Regression: DQN's preset defaults (k_q) reached SAC through a shared params mapping."""
    text = """
name: anchors
backends: [lti-thesis]
agents:
  - {name: d, kind: dqn, params: &sb3 {learning_starts: 10}, safety: [none]}
  - {name: s, kind: sac, params: *sb3, safety: [none]}
"""
    scenario = validate(yaml.safe_load(text))
    params = {a.kind: dict(a.params) for a in scenario.agents}
    assert "k_q" in params["dqn"] and "k_q" not in params["sac"]
    assert params["sac"]["learning_starts"] == 10
