"""Sweeps: the schema block, expansion into batched tasks, storage, resuming, sensitivity."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rich.console import Console

from scenarios.config.schema import (
    ScenarioError,
    expand,
    load_scenario,
    sweep_conditions,
    sweep_points,
    validate,
)
from scenarios.results import store
from scenarios.run.configs import resolve
from scenarios.run.executors import LocalExecutor
from scenarios.run.runner import execute_run
from scenarios.studies.sweeps import (
    EPISODE_ARRAYS,
    plan_sweep,
    run_lockstep_task,
    run_sweep,
    sensitivity_rows,
)

REPO = Path(__file__).resolve().parents[2]
SCENARIOS = REPO / "scenarios"

SMALL = {
    "name": "small", "backends": ["lti-thesis"], "task": {"duration_s": 4.0},
    "agents": [{"name": "q", "kind": "tabular", "params": {"k_qpf": 0.05}, "safety": ["pure"]}],
    "protocol": {"episodes": 12, "greedy_every": 4, "greedy_last": 2, "decay_at": [6],
                 "train_seeds": [0, 1], "eval_seeds": [100]},
    "log": {"telemetry": "none"},
    "sweep": {"parameters": [{"name": "epsilon", "values": [0.05, 0.9]},
                             {"name": "gamma", "range": {"start": 0.2, "stop": 0.9,
                                                         "step": 0.7}}],
              "integrations": ["pure", "qpf-backtracking"], "seeds": [0, 1]},
}


def quiet() -> Console:
    return Console(file=open("/dev/null", "w"), width=200)  # noqa: SIM115


def small(**sweep_changes):
    raw = copy.deepcopy(SMALL)
    raw["sweep"].update(sweep_changes)
    return validate(raw)


def task_results(root: Path) -> dict[str, dict]:
    """Every complete task's arrays and learner totals (wall times left out)."""
    out = {}
    for task_dir in sorted((root / "small" / "tasks").iterdir()):
        summary = store.read_json(task_dir / "summary.json")
        with np.load(task_dir / "episodes.npz") as z:
            arrays = {k: z[k] for k in z.files}
        out[task_dir.name] = {"learners": summary["learners"], "arrays": arrays}
    return out


def assert_same_results(a: dict, b: dict) -> None:
    assert sorted(a) == sorted(b)
    for name in a:
        assert a[name]["learners"] == b[name]["learners"]
        for key in a[name]["arrays"]:
            np.testing.assert_array_equal(a[name]["arrays"][key], b[name]["arrays"][key])


# --------------------------------------------------------------------------- schema


def test_range_and_points():
    s = small(parameters=[{"name": "gamma", "range": {"start": 0, "stop": 1, "step": 0.05}}])
    values = s.sweep.parameters[0].points()
    assert len(values) == 21 and values[0] == 0.0 and values[-1] == 1.0 and 0.15 in values
    one = sweep_points(small().sweep)
    assert one == [{"epsilon": 0.05}, {"epsilon": 0.9}, {"gamma": 0.2}, {"gamma": 0.9}]
    grid = small(mode="grid").sweep
    assert len(sweep_points(grid)) == 4 and {"epsilon": 0.9, "gamma": 0.2} in sweep_points(grid)


BAD = {
    "alpha zero": ({"parameters": [{"name": "alpha", "values": [0.0, 0.5]}]},
                   ["sweep.parameters[0]", "alpha", "0.0"]),
    "values and range": ({"parameters": [{"name": "gamma", "values": [0.5],
                                          "range": {"start": 0, "stop": 1, "step": 0.5}}]},
                         ["sweep.parameters[0]", "exactly one of values and range"]),
    "unknown parameter": ({"parameters": [{"name": "lr", "values": [0.5]}]},
                          ["sweep.parameters[0].name", "'lr'", "'alpha'"]),
    "bad step": ({"parameters": [{"name": "gamma", "range": {"start": 0, "stop": 1,
                                                             "step": 0}}]},
                 ["sweep.parameters[0].range.step", "greater than 0"]),
    "unknown integration": ({"integrations": ["pure", "shield"]},
                            ["sweep", "'shield'", "expected one of"]),
    "condition off the thesis models": (
        {"parameters": [{"name": "vt_fps", "values": [700.0]}]},
        ["sweep", "700 ft/s", "lti-thesis"]),
    "repeated parameter": ({"parameters": [{"name": "gamma", "values": [0.1]},
                                           {"name": "gamma", "values": [0.2]}]},
                           ["sweep", "distinct parameter names"]),
    "unknown key": ({"parameter": "alpha"}, ["sweep.parameter", "unknown key", "integrations"]),
}


@pytest.mark.parametrize("case", BAD, ids=list(BAD))
def test_bad_sweep_blocks_name_the_key_and_value(case):
    change, expected = BAD[case]
    with pytest.raises(ScenarioError) as info:
        small(**change)
    message = str(info.value)
    for text in expected:
        assert text in message, message


def test_hyperparameter_sweeps_need_tabular_agents():
    raw = copy.deepcopy(SMALL)
    raw["agents"] = [{"name": "d", "kind": "dqn", "safety": ["none"]}]
    raw["sweep"]["integrations"] = None
    with pytest.raises(ScenarioError, match="expected tabular agents"):
        validate(raw)


def test_shipped_lti_sensitivity_sweep_is_the_thesis_analysis(tmp_path):
    s = load_scenario(SCENARIOS / "sweep-lti-sensitivity.yaml")
    assert [(c.vt_fps, c.h_ft) for c in s.conditions] == [(900.0, 20000.0), (500.0, 10000.0)]
    values = {p.name: p.points() for p in s.sweep.parameters}
    steps = [round(0.05 * i, 10) for i in range(21)]
    assert values == {"alpha": steps[1:], "gamma": steps, "epsilon": steps}
    assert s.sweep.integrations == ["pure", "qpf", "qpf-backtracking"]
    assert len(s.sweep.seeds) == 5 and s.protocol.episodes == 3000
    tasks = plan_sweep(s, tmp_path)
    assert len(tasks) == 18 and {t.kind for t in tasks} == {"lockstep"}
    assert sum(len(t.config["learners"]) for t in tasks) == 62 * 5 * 3 * 2
    assert not list(tmp_path.iterdir())  # planning writes nothing


def test_shipped_jsbsim_grid_is_valid_and_every_condition_trims(tmp_path):
    from aircraft import JSBSimF16, TrimCondition

    s = load_scenario(SCENARIOS / "sweep-jsbsim-trim.yaml")
    conditions = sweep_conditions(s.conditions, s.sweep)
    assert len(conditions) == 15
    tasks = plan_sweep(s, tmp_path)
    assert len(tasks) == 15 * 3 * 5 and {t.kind for t in tasks} == {"run"}
    assert {(t.config["grid"]["vt_fps"], t.config["grid"]["h_ft"]) for t in tasks} == set(
        conditions)
    for vt, h in conditions:
        trim = JSBSimF16(TrimCondition(vt, h)).trim  # raises if JSBSim cannot trim there
        assert abs(trim.as_row()["alpha_deg"]) < 15


# --------------------------------------------------------------------------- tasks


def test_a_sweep_learner_is_the_plain_run_with_that_value(tmp_path):
    """Batching the points of a sweep is an optimisation, not another result."""
    scenario = small()
    task = next(t for t in plan_sweep(scenario, tmp_path)
                if t.task_id.endswith("qpf-backtracking__epsilon"))
    run_lockstep_task(task.config, str(task.path), {}, lambda n: None)
    with np.load(task.path / "episodes.npz") as z:
        returns, value, seed = z["return"], z["value"], z["seed"]
    b = int(np.flatnonzero((value[:, 0] == 0.9) & (seed == 1))[0])
    raw = copy.deepcopy(SMALL)
    raw.pop("sweep")
    raw["agents"][0].update(params={"k_qpf": 0.05, "epsilon": 0.9}, safety=["qpf-backtracking"])
    raw["protocol"]["train_seeds"] = [1]
    plain = validate(raw)
    execute_run(resolve(plain, expand(plain)[0]), tmp_path / "plain", {})
    rows = store.read_jsonl(tmp_path / "plain" / "episodes.jsonl")
    assert [r["return"] for r in rows] == returns[b].tolist()
    assert not np.array_equal(returns[b], returns[int(np.flatnonzero(value[:, 0] == 0.05)[0])])


#: Parameters of the task and of the env stack: (integration, two values, the scenario keys a
#: plain run sets for the first value).
STACK_LEVEL = {
    "w_h": ("pure", [1e-4, 0.01], {"task": {"duration_s": 4.0, "w_h": 1e-4}}),
    "bonus": ("qpf", [0.0, 1.0], {"task": {"duration_s": 4.0, "bonus": 0.0}}),
    "rpf_k": ("rpf", [1.0, 0.0], {"safety": {"rpf_k": 1.0}}),
    "u_high": ("qpf-backtracking", [1.0, 30.2], {"safety": {"shield": {"u_high": 1.0}}}),
}


@pytest.mark.parametrize("name", STACK_LEVEL)
def test_a_swept_task_or_stack_value_gets_its_own_stack_and_is_the_plain_run(name, tmp_path):
    """A reward weight, RPF gain or shield threshold changes what every learner of a batch
    shares: each value trains in its own sub-batch, exactly as a plain run with that value."""
    safety, values, plain_keys = STACK_LEVEL[name]
    scenario = small(parameters=[{"name": name, "values": values}], integrations=[safety])
    (task,) = plan_sweep(scenario, tmp_path)
    assert task.task_id.endswith(f"{safety}__{name}")
    learners = task.config["learners"]
    varies = "task" if name in ("w_h", "bonus") else "wrappers"
    assert len({json.dumps(lr.get(varies), sort_keys=True) for lr in learners}) == 2
    run_lockstep_task(task.config, str(task.path), {}, lambda n: None)
    with np.load(task.path / "episodes.npz") as z:
        returns, value, seed = z["return"], z["value"], z["seed"]
    b = int(np.flatnonzero((value[:, 0] == values[0]) & (seed == 1))[0])
    other = int(np.flatnonzero((value[:, 0] == values[1]) & (seed == 1))[0])
    raw = copy.deepcopy(SMALL)
    raw.pop("sweep")
    for section, keys in plain_keys.items():
        raw[section] = {**raw.get(section, {}), **keys}
    raw["agents"][0]["safety"] = [safety]
    raw["protocol"]["train_seeds"] = [1]
    plain = validate(raw)
    execute_run(resolve(plain, expand(plain)[0]), tmp_path / "plain", {})
    rows = store.read_jsonl(tmp_path / "plain" / "episodes.jsonl")
    assert [r["return"] for r in rows] == returns[b].tolist()
    assert [r["cost"] for r in rows] == z_cost(task.path)[b].tolist()
    assert not np.array_equal(returns[b], returns[other])  # the value took effect


def z_cost(task_dir: Path) -> np.ndarray:
    with np.load(task_dir / "episodes.npz") as z:
        return z["cost"]


def test_a_swept_stack_value_keeps_the_rest_of_the_scenarios_section(tmp_path):
    raw = copy.deepcopy(SMALL)
    raw["safety"] = {"rpf_k": 0.3, "shield": {"penalty": 7.0, "override": "nearest"}}
    raw["task"]["w_q"] = 2.0
    raw["sweep"] = {"parameters": [{"name": "u_high", "values": [5.0]},
                                   {"name": "w_h", "values": [3e-4]}],
                    "integrations": ["qpf-backtracking"]}
    tasks = {t.config["parameter"]: t for t in plan_sweep(validate(raw), tmp_path)}
    (shield_learner, *_) = tasks["u_high"].config["learners"]
    (shield,) = [lr for lr in shield_learner["wrappers"] if lr["wrapper"] == "BacktrackingShield"]
    assert shield["kwargs"]["u_high"] == 5.0 and shield["kwargs"]["penalty"] == 7.0
    assert shield["kwargs"]["override"] == "nearest"
    assert "task" not in shield_learner  # only a task sweep gives learners their own task
    (task_learner, *_) = tasks["w_h"].config["learners"]
    assert task_learner["task"]["w_h"] == 3e-4 and task_learner["task"]["w_q"] == 2.0
    assert not list(tmp_path.iterdir())  # planning writes nothing


def test_a_lockstep_task_held_by_another_process_is_waited_for_not_trained_again(tmp_path):
    import threading

    scenario = small()
    task = next(t for t in plan_sweep(scenario, tmp_path)
                if t.task_id.endswith("pure__epsilon"))
    task.path.mkdir(parents=True)
    # The kernels are compiled (and cached) first, so that the held task would finish well
    # inside the hold below if the lock did not stop it.
    run_lockstep_task(task.config, str(tmp_path / "warm"), {}, lambda n: None)
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys; from scenarios.results import store\n"
         "with store.run_lock(sys.argv[1]):\n    print('held', flush=True); sys.stdin.readline()",
         str(task.path)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "held"
    trained: list[int] = []
    first = threading.Thread(target=run_lockstep_task,
                             args=(task.config, str(task.path), {}, trained.append))
    first.start()
    first.join(5.0)
    assert first.is_alive() and not trained  # waiting for the other process
    assert not (task.path / store.SUMMARY).exists()
    holder.communicate("release\n")
    first.join()
    assert sum(trained) == 4 * 12  # 4 learners x 12 episodes, once
    again: list[int] = []
    run_lockstep_task(task.config, str(task.path), {}, again.append)
    assert again == []  # found complete under the lock: nothing trained twice


def test_worker_count_changes_nothing_and_a_sweep_resumes_by_task(tmp_path):
    scenario = small()
    for workers in (1, 2):
        status, tasks = run_sweep(scenario, tmp_path / f"w{workers}", LocalExecutor(workers),
                                  quiet())
        assert status == 0 and len(tasks) == 4
    one, two = task_results(tmp_path / "w1"), task_results(tmp_path / "w2")
    assert_same_results(one, two)
    base = tmp_path / "w2" / "small"
    # The documented layout.
    assert sorted(p.name for p in base.iterdir()) == ["sensitivity.csv", "sweep.json", "tasks"]
    task_dir = base / "tasks" / "lti-thesis__vt900-h20000__q__pure__gamma"
    assert sorted(p.name for p in task_dir.iterdir()) == [".lock", "config.json",
                                                          "episodes.npz", "summary.json"]
    with np.load(task_dir / "episodes.npz") as z:
        assert set(z.files) == {*EPISODE_ARRAYS, "greedy", "seed", "value"}
        assert z["return"].shape == (4, 12) and z["value"][:, 0].tolist() == [0.2, 0.2, 0.9, 0.9]
    # An interrupted sweep: one task never finished. Only that task runs again.
    (task_dir / "summary.json").unlink()
    (task_dir / "episodes.npz").unlink()
    others = {p: p.stat().st_mtime_ns for p in base.glob("tasks/*/summary.json")}
    tasks = plan_sweep(scenario, tmp_path / "w2")
    assert [t.task_id for t in tasks if not t.complete] == [task_dir.name]
    assert run_sweep(scenario, tmp_path / "w2", LocalExecutor(2), quiet())[0] == 0
    assert {p: p.stat().st_mtime_ns for p in others} == others
    assert_same_results(one, task_results(tmp_path / "w2"))


def test_a_changed_sweep_is_refused_where_the_old_one_is_stored(tmp_path):
    run_sweep(small(), tmp_path, LocalExecutor(1), quiet())
    changed = small(parameters=[{"name": "epsilon", "values": [0.05, 0.5]},
                                {"name": "gamma", "values": [0.2, 0.9]}])
    with pytest.raises(ScenarioError, match="another config"):
        plan_sweep(changed, tmp_path)


def test_sensitivity_rows_are_totals_over_the_training_run_per_value(tmp_path):
    run_sweep(small(), tmp_path, LocalExecutor(1), quiet())
    rows = sensitivity_rows(tmp_path / "small")
    assert len(rows) == 2 * 4  # integrations x points
    row = next(r for r in rows if r["safety"] == "pure" and r["point"] == {"epsilon": 0.9})
    task = tmp_path / "small" / "tasks" / "lti-thesis__vt900-h20000__q__pure__epsilon"
    with np.load(task / "episodes.npz") as z:
        totals = z["return_raw"][z["value"][:, 0] == 0.9].sum(axis=1)
        steps = z["length"][z["value"][:, 0] == 0.9].sum(axis=1)
    assert row["seeds"] == 2
    assert row["total_reward_mean"] == pytest.approx(totals.mean())
    assert row["total_reward_std"] == pytest.approx(totals.std())
    assert row["total_reward_min"] == pytest.approx(totals.min())
    assert row["total_steps_mean"] == pytest.approx(steps.mean())
    csv_lines = (tmp_path / "small" / "sensitivity.csv").read_text().splitlines()
    assert len(csv_lines) == 1 + len(rows) and "epsilon=0.9" in "".join(csv_lines)


def test_plot_draws_the_sensitivity_curves(tmp_path):
    from scenarios.report.plots import plot_sensitivity

    run_sweep(small(), tmp_path / "sweeps", LocalExecutor(1), quiet())
    written = plot_sensitivity(tmp_path / "sweeps", tmp_path / "figures")
    assert sorted(p.name for p in written) == [
        "sensitivity-small-lti-thesis-vt900-h20000.png", "sensitivity-small.csv"]
    assert written[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # --sweep keeps only the named sweeps
    assert plot_sensitivity(tmp_path / "sweeps", tmp_path / "none", ["other"]) == []
    assert len(plot_sensitivity(tmp_path / "sweeps", tmp_path / "some", ["small"])) == 2


def run_cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "scenarios.cli", *args], capture_output=True,
                          text=True, cwd=cwd, check=False)


def test_cli_sweep_dry_run_and_the_run_command_refuses_sweep_files(tmp_path):
    sweep = str(SCENARIOS / "sweep-lti-sensitivity.yaml")
    dry = run_cli("sweep", sweep, "--dry-run", "--results", str(tmp_path), cwd=REPO)
    assert dry.returncode == 0, dry.stderr
    assert "62 points, 18 tasks" in dry.stdout and "1860 training runs" in dry.stdout
    refused = run_cli("run", sweep, "--results", str(tmp_path), cwd=REPO)
    assert refused.returncode == 2 and "flightbench sweep" in refused.stderr
    plain = run_cli("sweep", str(SCENARIOS / "default.yaml"), "--dry-run", cwd=REPO)
    assert plain.returncode == 2 and "no sweep block" in plain.stderr
    bad = run_cli("sweep", sweep, "--dry-run", "--set", "sweep.parameters[0].values=[2.0]",
                  cwd=REPO)
    assert bad.returncode == 2 and "sweep.parameters[0]" in bad.stderr
