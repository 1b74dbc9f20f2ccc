"""The calibration report: its rows are the sweeps' learners, its floor is holding trim."""

from __future__ import annotations

import copy
import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rich.console import Console

from scenarios.config.schema import expand, validate
from scenarios.results import store
from scenarios.run.configs import resolve
from scenarios.run.executors import LocalExecutor
from scenarios.run.runner import execute_run
from scenarios.studies.calibration import (
    CALIBRATION_COLUMNS,
    hold_trim,
    learner_measures,
    verdicts,
    write_report,
)
from scenarios.studies.sweeps import run_sweep

REPO = Path(__file__).resolve().parents[2]

BASE = {
    "backends": ["lti-thesis"], "task": {"duration_s": 4.0},
    "agents": [{"name": "q", "kind": "tabular", "params": {"k_qpf": 1.0},
                "safety": ["pure", "qpf", "qpf-backtracking"]}],
    "protocol": {"episodes": 10, "greedy_every": 4, "greedy_last": 3, "decay_at": [5],
                 "train_seeds": [0, 1], "eval_seeds": [100], "checkpoint_every": 0},
    "log": {"telemetry": "none"},
}
TASK = {"duration_s": 4.0}
ENV = {"pitch_mode": "direct", "rate_hz": 120.0, "thesis_corrected": False}


def scenario(name: str, **changes):
    raw = copy.deepcopy(BASE)
    raw.update(name=name, **changes)
    return validate(raw)


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open() as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    root = tmp_path_factory.mktemp("calibration")
    sweep = scenario("calibration-small", sweep={
        "parameters": [{"name": "w_h", "values": [1e-4, 1e-2]}]})
    quiet = Console(file=open("/dev/null", "w"), width=200)  # noqa: SIM115
    assert run_sweep(sweep, root / "sweeps", LocalExecutor(1), quiet)[0] == 0
    for preset in ("thesis", "benchmark"):
        claims = scenario(f"claims-{preset}", preset=preset)
        for spec in expand(claims):
            config = resolve(claims, spec)
            execute_run(config, root / "runs" / config["run_id"], {})
    written = write_report(root / "sweeps", root / "runs", root / "out")
    return root, written


def test_each_row_is_the_mean_over_seeds_of_the_sweeps_learners(report):
    root, _ = report
    rows = read_csv(root / "out" / "calibration.csv")
    assert list(rows[0]) == list(CALIBRATION_COLUMNS)
    swept = [r for r in rows if r["safety"] != "hold-trim"]
    assert {(r["safety"], float(r["value"])) for r in swept} == {
        (s, v) for s in ("pure", "qpf", "qpf-backtracking") for v in (1e-4, 1e-2)}
    task = root / "sweeps" / "calibration-small" / "tasks" / (
        "lti-thesis__vt900-h20000__q__qpf__w_h")
    with np.load(task / "episodes.npz") as z:
        arrays, value = {k: z[k] for k in z.files}, z["value"][:, 0]
    measures = [learner_measures({k: v[b] for k, v in arrays.items() if v.ndim == 2}, 3)
                for b in np.flatnonzero(value == 1e-2)]
    row = next(r for r in swept if r["safety"] == "qpf" and float(r["value"]) == 1e-2)
    assert int(row["seeds"]) == 2
    for m in ("final_q_rmse_deg_s", "final_h_rmse_ft", "train_failure_rate", "total_reward"):
        assert float(row[f"{m}_mean"]) == pytest.approx(np.mean([x[m] for x in measures]),
                                                        rel=1e-5)


def test_learner_measures_read_the_final_greedy_phase_and_all_of_training():
    arrays = {"cost": np.array([0, 3, 0, 0]), "q_rmse_deg_s": np.array([9, 9, 1, 2]),
              "h_rmse_ft": np.array([9, 9, 10, 20]), "return_raw": np.array([1, 1, 4, 6])}
    m = learner_measures(arrays, 2)
    assert m["final_q_rmse_deg_s"] == 1.5 and m["final_h_rmse_ft"] == 15
    assert m["final_return"] == 5 and m["total_reward"] == 12
    assert m["train_failure_rate"] == 0.25 and m["train_cost_per_episode"] == 0.75


def test_holding_trim_is_the_middle_level_whatever_the_number_of_levels():
    seeds = (10_000, 10_001, 10_002)
    eleven = hold_trim("lti-thesis", 900.0, 20000.0, TASK, ENV, seeds)
    three = hold_trim("lti-thesis", 900.0, 20000.0, {**TASK, "n_levels": 3}, ENV, seeds)
    assert eleven == three
    off_trim = hold_trim("lti-thesis", 900.0, 20000.0, {**TASK, "n_levels": 4}, ENV, seeds)
    assert off_trim != eleven  # 4 levels have no level at trim: the middle index is not 0


def test_the_report_writes_trim_rows_claims_verdicts_and_figures(report):
    root, written = report
    names = sorted(p.name for p in written)
    assert names == ["calibration-w_h-vt900-h20000.png", "calibration.csv", "claims.csv",
                     "tables.md", "verdicts.csv"]
    rows = read_csv(root / "out" / "calibration.csv")
    assert [r["condition"] for r in rows if r["safety"] == "hold-trim"] == ["vt900-h20000"]
    claims = read_csv(root / "out" / "claims.csv")
    assert {(r["preset"], r["safety"]) for r in claims} == {
        (p, s) for p in ("thesis", "benchmark") for s in ("pure", "qpf", "qpf-backtracking")}
    assert all(int(r["seeds"]) == 2 for r in claims)
    found = read_csv(root / "out" / "verdicts.csv")
    assert {r["source"] for r in found} == {"calibration-small", "preset thesis",
                                            "preset benchmark"}
    assert {r["claim"] for r in found} == {
        "qpf holds altitude better than pure at a cost in tracking",
        "backtracking keeps the aircraft inside the bounds during learning",
        "pure RL earns the most reward"}
    assert (root / "out" / names[0]).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    tables = (root / "out" / "tables.md").read_text()
    assert "## w_h: q / qpf" in tables and "| hold trim |" in tables
    assert tables.count("| preset thesis |") == len(
        [r for r in found if r["source"] == "preset thesis"])


def test_a_verdict_needs_the_intervals_apart():
    def row(safety, h, q, fail=0.5, reward=-1.0, spread=1.0):
        return {"sweep": "s", "condition": "c", "parameter": "w_h", "agent": "a", "value": 1.0,
                "safety": safety, "final_h_rmse_ft_mean": h, "final_h_rmse_ft_low": h - spread,
                "final_h_rmse_ft_high": h + spread, "final_q_rmse_deg_s_mean": q,
                "final_q_rmse_deg_s_low": q - spread / 100, "final_q_rmse_deg_s_high":
                    q + spread / 100, "train_failure_rate_mean": fail,
                "total_reward_mean": reward}

    def claim6(rows):
        (v,) = [v["verdict"] for v in verdicts(rows, [], {"w_h": 1.0})
                if v["claim"].startswith("qpf holds")]
        return v

    assert claim6([row("pure", 100, 0.3), row("qpf", 50, 0.9)]) == "holds"
    assert claim6([row("pure", 100, 0.3), row("qpf", 99.5, 0.9)]).startswith("half: tracking")
    assert claim6([row("pure", 100, 0.3), row("qpf", 120, 0.3)]) == "does not hold"


def test_the_cli_refuses_a_store_without_calibration_sweeps(tmp_path):
    done = subprocess.run([sys.executable, "-m", "scenarios.cli", "calibration", "--sweeps",
                           str(tmp_path), "--out", str(tmp_path / "out")], capture_output=True,
                          text=True, cwd=REPO, check=False)
    assert done.returncode == 2 and len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert "calibration-" in done.stderr and not (tmp_path / "out").exists()


def test_every_claims_run_records_its_preset(report):
    root, _ = report
    presets = {store.read_json(p)["preset"] for p in (root / "runs").glob("*/config.json")}
    assert presets == {"thesis", "benchmark"}
