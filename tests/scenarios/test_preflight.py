"""The pre-run checks: shipped scenarios pass them, and their estimates behave."""

from __future__ import annotations

from pathlib import Path

import pytest

from aircraft.linearise import linearise
from scenarios.config import preflight
from scenarios.config.schema import DEFAULT_SCENARIO, ScenarioError, load_scenario, validate
from scenarios.studies.sweeps import plan_sweep

SHIPPED = sorted(Path(DEFAULT_SCENARIO).parent.glob("*.yaml"))


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_scenarios_pass_the_preflight(tmp_path, path):
    scenario = load_scenario(path)
    root = tmp_path / "res"
    if scenario.sweep is None:
        preflight.check_runs([(str(path), scenario)], root, concurrent=2)
    else:
        preflight.check_sweeps([(str(path), scenario, plan_sweep(scenario, root))], root,
                               concurrent=2)
    assert not root.exists()


def test_trims_are_made_once_through_the_linearisation_cache():
    scenario = validate({"backends": ["jsbsim", "lti-jsbsim"],
                         "conditions": [{"vt_fps": 900.0, "h_ft": 20000.0}]})
    preflight.check_trims("s.yaml", scenario)
    before = linearise.cache_info()
    preflight.check_trims("s.yaml", scenario)
    after = linearise.cache_info()
    assert after.misses == before.misses and after.hits == before.hits + 1


def test_lti_thesis_needs_no_trim():
    before = linearise.cache_info()
    preflight.check_trims("s.yaml", validate({"backends": ["lti-thesis"]}))
    assert linearise.cache_info() == before


def test_table_memory_grows_with_the_learners_held_at_once():
    scenario = validate({"backends": ["lti-thesis"]})
    one = {n.what: n.bytes for n in preflight.job_memory(scenario, "q-learning", 1, True)}
    many = {n.what: n.bytes for n in preflight.job_memory(scenario, "q-learning", 32, True)}
    table = next(k for k in one if k.startswith("Q-tables"))
    assert one[table] == 20_000 * 11 * 8 * 2  # thesis Table 1: 20 000 states x 11 levels
    assert many[table] == 32 * one[table]


def test_dqn_memory_counts_the_buffer_and_every_layer():
    scenario = validate({"backends": ["lti-thesis"], "agents": [
        {"name": "d", "kind": "dqn", "params": {"buffer_size": 1000, "net_arch": [10]}}]})
    needs = {n.key: n.bytes for n in preflight.job_memory(scenario, "d")}
    assert needs["agents[0].params.buffer_size"] == 1000 * (2 * 6 * 4 + 8 + 3 * 4)
    parameters = 6 * 10 + 10 + 10 * 11 + 11
    assert needs["task.n_levels"] == parameters * 4 * 5


def test_memory_is_refused_only_beyond_the_machine(monkeypatch):
    scenario = validate({"backends": ["lti-thesis"], "protocol": {"train_seeds": [0, 1]}})
    job = preflight.job_memory(scenario, "q-learning")
    total = sum(n.bytes for n in job)
    monkeypatch.setattr(preflight, "machine_memory_bytes", lambda: 2 * total)
    preflight._check_memory("s.yaml", scenario, [job, job], concurrent=2)
    monkeypatch.setattr(preflight, "machine_memory_bytes", lambda: 2 * total - 1)
    with pytest.raises(ScenarioError, match="2 jobs at once"):
        preflight._check_memory("s.yaml", scenario, [job, job], concurrent=2)
    preflight._check_memory("s.yaml", scenario, [job, job], concurrent=1)


@pytest.mark.parametrize(("n", "text"), [(0, "0 B"), (999, "999 B"), (8e11, "800 GB"),
                                         (2.53e10, "25.3 GB"), (6.8e12, "6.8 TB")])
def test_format_bytes(n, text):
    assert preflight.format_bytes(n) == text


def test_names_at_the_limit_pass_and_one_more_is_refused(tmp_path):
    preflight.check_names("s.yaml", ["a" * 255], tmp_path)
    with pytest.raises(ScenarioError, match="256 characters; expected at most 255"):
        preflight.check_names("s.yaml", ["a" * 256], tmp_path)


def test_results_root_may_be_missing_or_a_directory(tmp_path):
    preflight.check_results_root(tmp_path)
    preflight.check_results_root(tmp_path / "new" / "deeper")
    (tmp_path / "f").write_text("")
    with pytest.raises(ScenarioError, match="is a file"):
        preflight.check_results_root(tmp_path / "f" / "x")
