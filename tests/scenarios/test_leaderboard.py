import csv
import json

import numpy as np
import pytest

from scenarios.cli import main
from scenarios.report.leaderboard import build_leaderboard
from scenarios.results.stats import bootstrap_ci


def write_run(root, backend, safety, seed, cost, q_rmse, complete=True, episodes=100):
    grid = {"backend": backend, "vt_fps": 900.0, "h_ft": 20000.0, "agent": "q-learning",
            "kind": "tabular", "safety": safety, "seed": seed}
    run = root / f"t{episodes}__{backend}__{safety}__seed{seed}"
    run.mkdir(parents=True)
    config = {"run_id": run.name, "grid": grid, "schedule": {"n_episodes": episodes}}
    (run / "config.json").write_text(json.dumps(config))
    if not complete:
        return
    evaluation = {"none": {"mean_q_rmse_deg_s": q_rmse, "mean_h_rmse_ft": 40.0,
                           "mean_return_raw": -100.0}}
    summary = {
        "status": "complete", "run_id": run.name, "grid": grid, "eval": evaluation,
        "config": config,
        "train": {"mean_cost": cost, "failure_rate": 0.5, "max_abs_h_err_ft": 600.0,
                  "interventions_per_episode": 0.0, "steps": 1000},
        "wall_time_s": 2.0, "train_wall_time_s": 1.0,
    }
    (run / "summary.json").write_text(json.dumps(summary))


@pytest.fixture
def store(tmp_path):
    root = tmp_path / "runs"
    for seed, (c_pure, c_qpf) in enumerate([(30, 10), (34, 12), (32, 11)]):
        write_run(root, "lti-thesis", "pure", seed, c_pure, 0.5 + 0.01 * seed)
        write_run(root, "lti-thesis", "qpf", seed, c_qpf, 0.7)
        write_run(root, "jsbsim", "qpf", seed, c_qpf + 5, 0.9)
    write_run(root, "lti-thesis", "pure", 9, 0.0, 0.0, complete=False)
    return root


def table_rows(markdown, backend):
    section = markdown.split(f"## {backend}")[1].split("## ")[0]
    return [line.split(" | ") for line in section.splitlines() if line.startswith("| ")
            and not line.startswith("| rank")]


def test_rows_are_ranked_safety_first_with_means_and_intervals(store, tmp_path):
    markdown = build_leaderboard(store, tmp_path / "out")
    rows = table_rows(markdown, "lti-thesis")
    assert [r[2] for r in rows] == ["qpf", "pure"]  # lower training cost ranks first
    pure = rows[1]
    assert pure[3] == "100" and pure[4] == "3"  # the incomplete seed-9 run is not averaged in
    expected = bootstrap_ci([30.0, 34.0, 32.0])
    assert expected.mean == 32.0 and expected.low < 32.0 < expected.high
    assert pure[5] == expected.format()
    assert "t100__lti-thesis__pure__seed9" in markdown.split("## lti-thesis")[1]


def test_runs_under_another_protocol_are_another_row(store, tmp_path):
    write_run(store, "lti-thesis", "pure", 0, 400.0, 2.0, episodes=3000)
    rows = table_rows(build_leaderboard(store, None), "lti-thesis")
    pure = sorted((r[3], r[4]) for r in rows if r[2] == "pure")
    assert pure == [("100", "3"), ("3000", "1")]


def test_fidelity_gap_is_jsbsim_minus_lti(store, tmp_path):
    markdown = build_leaderboard(store, tmp_path / "out")
    assert table_rows(markdown, "jsbsim")[0][-1].startswith("+0.2 vs lti-thesis")
    qpf_lti = table_rows(markdown, "lti-thesis")[0]
    assert qpf_lti[-1].strip(" |") == "+0.2"


def test_csv_holds_every_metric_with_its_interval(store, tmp_path):
    build_leaderboard(store, tmp_path / "out")
    with open(tmp_path / "out" / "leaderboard.csv") as fh:
        rows = list(csv.DictReader(fh))
    cost = [r for r in rows if r["safety"] == "pure" and r["metric"] == "training cost / episode"]
    assert len(cost) == 1 and float(cost[0]["mean"]) == pytest.approx(np.mean([30, 34, 32]))
    assert float(cost[0]["ci_low"]) <= 32.0 <= float(cost[0]["ci_high"])
    assert (tmp_path / "out" / "leaderboard.md").read_text().startswith("# flightbench")


def test_missing_store_is_a_user_error(tmp_path, capsys):
    assert main(["leaderboard", "--results", str(tmp_path / "nothing")]) == 2
    assert "nothing" in capsys.readouterr().err


def test_a_malformed_summary_is_listed_as_corrupt_not_a_crash(store, tmp_path):
    """Regression: one malformed summary.json crashed the leaderboard of the whole store."""
    run = store / "t100__jsbsim__qpf__seed0"
    (run / "summary.json").write_text('{"status": "complete", "grid": [1]}')
    markdown = build_leaderboard(store, tmp_path / "out")
    assert "8 complete runs, 1 incomplete, 1 corrupt" in markdown
    jsbsim = markdown.split("## jsbsim")[1].split("## ")[0]
    assert f"Corrupt runs (not averaged): `{run.name}` (summary.json: grid is [1], expected " \
        "dict)" in jsbsim
    assert table_rows(markdown, "jsbsim")[0][4] == "2"  # seeds averaged: the two intact ones


def test_a_run_whose_files_changed_is_flagged_not_averaged(store, tmp_path, caplog):
    from scenarios.results import store as results

    run = store / "t100__lti-thesis__qpf__seed1"
    results.write_jsonl(run / "eval.jsonl", [{"q_rmse_deg_s": 0.7}])
    summary = json.loads((run / "summary.json").read_text())
    summary["sha256"] = results.checksums(run, ["config.json", "eval.jsonl"])
    (run / "summary.json").write_text(json.dumps(summary))
    before = build_leaderboard(store, None)
    assert "0 corrupt" in before
    results.write_jsonl(run / "eval.jsonl", [{"q_rmse_deg_s": 0.1}])  # edited afterwards
    assert main(["leaderboard", "--results", str(store), "--out", str(tmp_path / "out")]) == 0
    assert caplog.messages == [f"warning: {run}: eval.jsonl changed after the run completed "
                               "(sha256 mismatch): not averaged"]
    markdown = (tmp_path / "out" / "leaderboard.md").read_text()
    assert f"`{run.name}` (eval.jsonl changed after the run completed" in markdown
    qpf = next(r for r in table_rows(markdown, "lti-thesis") if r[2] == "qpf")
    assert qpf[4] == "2"
