import pytest
from rich.console import Console

from aircraft import TrimCondition
from scenarios.config.schema import validate
from scenarios.report.leaderboard import build_leaderboard
from scenarios.results import store
from scenarios.run.runner import run_scenarios
from scenarios.studies.baselines import evaluate_lqr, transfer_study, write_baseline_run

NOMINAL = TrimCondition(900.0, 20000.0)


def test_lqr_rows_fly_the_task_inside_the_band():
    rows = evaluate_lqr("lti-thesis", NOMINAL, seeds=[1, 2])
    assert [r["seed"] for r in rows] == [1, 2]
    for r in rows:
        assert r["length"] == 500 and r["cost"] == 0.0
        assert r["q_rmse_deg_s"] < 0.6 and r["max_abs_h_err_ft"] < 500.0


def test_classical_row_enters_the_leaderboard(tmp_path):
    write_baseline_run(tmp_path / "runs", "lti-thesis", NOMINAL, seeds=[1])
    markdown = build_leaderboard(tmp_path / "runs", None)
    row = next(line for line in markdown.splitlines() if "| lqr | classical |" in line)
    assert "| 1 | lqr | classical | — | 1 | — |" in row  # no training columns


@pytest.fixture(scope="module")
def two_model_store(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    scenario = validate({
        "name": "tiny", "backends": ["lti-thesis", "jsbsim"], "task": {"duration_s": 2.0},
        "agents": [{"name": "q", "kind": "tabular", "safety": ["pure"]}],
        "protocol": {"episodes": 3, "greedy_every": 0, "greedy_last": 1, "decay_at": [],
                     "train_seeds": [0], "eval_seeds": [7, 8], "checkpoint_every": 0},
        "log": {"telemetry": "none"},
    })
    status, _ = run_scenarios([scenario], root, 1, Console(file=open("/dev/null", "w")))  # noqa: SIM115
    assert status == 0
    return root


def test_transfer_scores_each_agent_at_home_as_its_own_evaluation(two_model_store):
    rows = transfer_study(two_model_store)
    assert {(r["trained_on"], r["scored_on"]) for r in rows} == {
        ("lti-thesis", "jsbsim"), ("jsbsim", "lti-thesis")}
    for r in rows:
        run = next(p for p in two_model_store.iterdir() if f"__{r['trained_on']}__" in p.name)
        own = store.read_json(run / "summary.json")["eval"]["none"]
        assert r["q_rmse_home_deg_s"] == pytest.approx(own["mean_q_rmse_deg_s"])
        assert r["q_rmse_away_deg_s"] != pytest.approx(r["q_rmse_home_deg_s"])


@pytest.mark.parametrize("checksums", [True, False])
def test_transfer_skips_a_run_whose_agent_file_is_missing(two_model_store, tmp_path, caplog,
                                                          checksums):
    """Regression: one missing agent file aborted the whole transfer study."""
    import shutil

    root = tmp_path / "runs"
    shutil.copytree(two_model_store, root)
    lti = next(p for p in root.iterdir() if "__lti-thesis__" in p.name)
    shutil.copytree(lti, root / lti.name.replace("seed0", "seed1"))  # a second intact seed
    (lti / "agent.npz").unlink()
    if not checksums:  # a summary of an older version: only loading finds the gap
        summary = store.read_json(lti / "summary.json")
        del summary["sha256"]
        store.write_json(lti / "summary.json", summary)
    rows = transfer_study(root)
    assert len(caplog.messages) == 1
    assert caplog.messages[0].startswith(f"warning: {lti}: ")
    assert caplog.messages[0].endswith(": skipped") and "agent.npz" in caplog.messages[0]
    assert {(r["trained_on"], r["seeds"]) for r in rows} == {("lti-thesis", 1), ("jsbsim", 1)}
