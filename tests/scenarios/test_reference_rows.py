"""The reference rows through the runner: kind reference, flightbench baseline, q RMSE / oracle."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from rich.console import Console

from scenarios.config.schema import validate
from scenarios.report.leaderboard.aggregate import leaderboard_tables
from scenarios.report.leaderboard.model import BOUND_METRIC, OOB, Q_RMSE, RATIO_COLUMN, TRAIN_COST
from scenarios.report.leaderboard.render import build_leaderboard
from scenarios.results import store
from scenarios.run.runner import run_scenarios

REPO = Path(__file__).resolve().parents[2]
CONTROLLERS = ("hold-trim", "random", "mpc", "oracle")


def cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "scenarios.cli", *args],
                          capture_output=True, text=True, cwd=cwd, check=False,
                          env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"})


def quiet() -> Console:
    return Console(file=open("/dev/null", "w"))  # noqa: SIM115


def scenario(backends=("lti-thesis",), controllers=CONTROLLERS, duration_s=10.0,
             learner=True) -> dict:
    agents = [{"name": c, "kind": "reference", "params": {"controller": c}}
              for c in controllers]
    if learner:
        agents.append({"name": "q", "kind": "tabular", "safety": ["pure"]})
    return {
        "name": "refs", "backends": list(backends), "task": {"duration_s": duration_s},
        "agents": agents,
        "protocol": {"episodes": 1, "greedy_every": 0, "greedy_last": 1, "decay_at": [],
                     "train_seeds": [0], "eval_seeds": [7, 8], "checkpoint_every": 0},
        "log": {"telemetry": "none"},
    }


@pytest.fixture(scope="module")
def reference_store(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    status, summaries = run_scenarios([validate(scenario())], root, 1, quiet())
    assert status == 0 and len(summaries) == 5
    return root


def q_rmse(root: Path, agent: str) -> float:
    run = next(p for p in root.iterdir() if f"__{agent}__" in p.name)
    return store.read_json(run / store.SUMMARY)["eval"]["none"]["mean_q_rmse_deg_s"]


def table_rows(markdown: str) -> dict[str, dict[str, str]]:
    lines = [line for line in markdown.splitlines() if line.startswith("| ")]
    headers = [c.strip() for c in lines[0].strip("|").split("|")]
    rows = [dict(zip(headers, (c.strip() for c in line.strip("|").split("|")), strict=True))
            for line in lines[1:]]
    return {row["agent"]: row for row in rows}


def test_mpc_and_oracle_runs_fly_the_continuous_elevator(reference_store):
    for controller in CONTROLLERS:
        run = next(p for p in reference_store.iterdir() if f"__{controller}__" in p.name)
        config = store.read_json(run / store.CONFIG)
        assert config["agent"]["kind"] == "reference"
        assert config["env"].get("continuous", False) == (controller in ("mpc", "oracle"))
        assert store.inspect_run(run).complete


def test_the_ratio_column_is_each_rows_q_rmse_over_the_oracles(reference_store, tmp_path):
    markdown = build_leaderboard(reference_store, tmp_path)
    rows = table_rows(markdown)
    oracle = q_rmse(reference_store, "oracle")
    for agent in (*CONTROLLERS, "q"):
        expected = q_rmse(reference_store, agent) / oracle
        assert float(rows[agent][RATIO_COLUMN]) == pytest.approx(expected, abs=0.006)
    with open(tmp_path / "leaderboard.csv") as fh:
        ratios = {r["agent"]: float(r["mean"]) for r in csv.DictReader(fh)
                  if r["metric"] == RATIO_COLUMN}
    assert ratios == pytest.approx({a: q_rmse(reference_store, a) / oracle
                                    for a in (*CONTROLLERS, "q")}, rel=1e-12)
    assert ratios["oracle"] == 1.0


def test_the_rows_are_ranked_by_the_learners_rule(reference_store):
    (table,) = leaderboard_tables(reference_store)
    assert [row.rank for row in table.rows] == list(range(1, 6))
    # in the band first by q RMSE, then by out-of-band rate and q RMSE: one rule for all rows
    keys = [(row.cells[OOB].mean > 0, row.cells[OOB].mean, row.cells[Q_RMSE].mean)
            for row in table.rows]
    assert keys == sorted(keys)
    references = [row for row in table.rows if row.reference]
    assert sorted(r.agent for r in references) == sorted(CONTROLLERS)
    assert all(r.cells[TRAIN_COST].mean is None for r in references)  # they do not train


def test_a_table_without_an_oracle_row_leaves_the_ratio_blank(tmp_path):
    root = tmp_path / "runs"
    raw = scenario(controllers=("hold-trim",), learner=False, duration_s=2.0)
    assert run_scenarios([validate(raw)], root, 1, quiet())[0] == 0
    rows = table_rows(build_leaderboard(root, tmp_path))
    assert rows["hold-trim"][RATIO_COLUMN] == ""
    with open(tmp_path / "leaderboard.csv") as fh:
        assert [r["mean"] for r in csv.DictReader(fh) if r["metric"] == RATIO_COLUMN] == [""]


def test_on_jsbsim_the_leaderboard_states_the_oracles_bound_beside_its_flown_rmse(tmp_path):
    root = tmp_path / "runs"
    raw = scenario(backends=("jsbsim",), controllers=("oracle",), learner=False,
                   duration_s=10.0)
    status, (summary,) = run_scenarios([validate(raw)], root, 1, quiet())
    assert status == 0
    notes = summary["agent_notes"]
    assert len(notes["bound_q_rmse_deg_s"]) == 2 and notes["bound_out_of_band_steps"] == [0, 0]
    markdown = build_leaderboard(root, tmp_path)
    line = next(x for x in markdown.splitlines() if x.startswith("Oracle bound"))
    assert f"{notes['mean_bound_q_rmse_deg_s']:.3g}" in line and notes["model"] in line
    with open(tmp_path / "leaderboard.csv") as fh:
        rows = list(csv.DictReader(fh))
    (bound,) = [r for r in rows if r["metric"] == BOUND_METRIC]
    assert float(bound["mean"]) == pytest.approx(notes["mean_bound_q_rmse_deg_s"])
    # on jsbsim the ratio divides by the bound, not by the open-loop plan flown there
    (flown,) = [r for r in rows if r["metric"] == "greedy q RMSE (deg/s)"]
    (ratio,) = [r for r in rows if r["metric"] == RATIO_COLUMN]
    assert float(ratio["mean"]) == pytest.approx(float(flown["mean"]) / float(bound["mean"]))


def test_flightbench_baseline_runs_the_chosen_references(tmp_path):
    runs = tmp_path / "runs"
    proc = cli("baseline", "--results", str(runs), "--backends", "lti-thesis", "--vt", "500",
               "--h", "10000", "--seeds", "3", "--references", "hold-trim", "oracle",
               cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    dirs = sorted(p.name for p in runs.iterdir())
    assert dirs == ["classical__lti-thesis__vt500-h10000__hold-trim__none__seed0",
                    "classical__lti-thesis__vt500-h10000__oracle__none__seed0"]
    assert all(store.inspect_run(runs / d).complete for d in dirs)
    lines = [x for x in proc.stdout.splitlines() if x.startswith("lti-thesis")]
    assert len(lines) == 2 and "bound on thesis" in lines[1] and "out-of-band steps" in lines[0]


def test_flightbench_baseline_refuses_an_unknown_reference_in_one_line(tmp_path):
    proc = cli("baseline", "--results", str(tmp_path / "runs"), "--references", "oracel",
               cwd=tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "'oracel'" in proc.stderr
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize(("key", "value"), [("controller", "moon"), ("horizon", 0),
                                            ("limit_deg", -1.0), ("controler", "mpc")])
def test_a_bad_reference_param_is_exit_2_in_one_line_naming_the_key(tmp_path, key, value):
    raw = scenario(controllers=("mpc",), learner=False)
    raw["agents"][0]["params"][key] = value
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(raw))
    proc = cli("run", str(path), "--results", str(tmp_path / "runs"), cwd=tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert f"agents[0].params.{key}" in proc.stderr and str(path) in proc.stderr
    assert not (tmp_path / "runs").exists()  # nothing written


def test_an_unknown_agent_kind_lists_the_reference_kind(tmp_path):
    raw = scenario(controllers=("mpc",), learner=False)
    raw["agents"][0]["kind"] = "oracle"
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(raw))
    proc = cli("run", str(path), "--results", str(tmp_path / "runs"), cwd=tmp_path)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    assert "'reference'" in proc.stderr and "agents[0].kind" in proc.stderr


def test_flightbench_baseline_flies_jsbsim_rows_at_the_rate_asked(tmp_path):
    """The reference rows of a table whose learners flew JSBSim at 60 Hz fly at 60 Hz too."""
    runs = tmp_path / "runs"
    proc = cli("baseline", "--results", str(runs), "--backends", "jsbsim", "--vt", "500",
               "--h", "10000", "--seeds", "3", "--references", "hold-trim", "--rate-hz", "60",
               cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    (run_dir,) = runs.iterdir()
    config = json.loads((run_dir / "config.json").read_text())
    assert config["env"]["rate_hz"] == 60.0 and store.inspect_run(run_dir).complete
    assert run_dir.name == "classical-60hz__jsbsim__vt500-h10000__hold-trim__none__seed0"
    # the default rate's row goes beside it, not in its place
    proc = cli("baseline", "--results", str(runs), "--backends", "jsbsim", "--vt", "500",
               "--h", "10000", "--seeds", "3", "--references", "hold-trim", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert len([d for d in runs.iterdir() if store.inspect_run(d).complete]) == 2


@pytest.mark.parametrize("rate", ["0", "-3", "20000"])
def test_flightbench_baseline_refuses_a_rate_out_of_range_in_one_line(tmp_path, rate):
    proc = cli("baseline", "--results", str(tmp_path / "runs"), "--rate-hz", rate,
               cwd=tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "--rate-hz" in proc.stderr
    assert not (tmp_path / "runs").exists()
