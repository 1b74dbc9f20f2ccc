"""The LQR reference row as an agent (kind lqr), flightbench baseline, and the transfer study."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from rich.console import Console

from aircraft import TrimCondition, UnknownConditionError, thesis_model_for
from scenarios.config.presets import PRESETS
from scenarios.config.schema import validate
from scenarios.report.leaderboard.model import TABLE_COLUMNS, TRAINING_COLUMNS
from scenarios.report.leaderboard.render import build_leaderboard
from scenarios.results import store
from scenarios.run.runner import run_scenarios
from scenarios.studies.baselines import baseline_scenario, merge_transfer, transfer_study

NOMINAL = TrimCondition(900.0, 20000.0)
REPO = Path(__file__).resolve().parents[2]
ROW_ID = "classical__lti-thesis__vt900-h20000__lqr__classical__seed0"


def cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "scenarios.cli", *args],
                          capture_output=True, text=True, cwd=cwd, check=False,
                          env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"})


def quiet() -> Console:
    return Console(file=open("/dev/null", "w"))  # noqa: SIM115


def lqr_rows_as_before(backend: str, condition: TrimCondition, seeds) -> list[dict]:
    """A copy of the LQR rows ``flightbench baseline`` stored before the LQR was an agent.

    Designed with :func:`aircraft.control.design_lqr` on the thesis model where the thesis
    has one (else JSBSim's linearisation), default weights, snapped to the task's levels,
    commanded from the env's deviation state.
    """
    from aircraft.control import design_lqr
    from aircraft.linearise import linearise
    from envs import F16PitchTrackEnv
    from scenarios.run.episodes import EpisodeStats, evaluate

    try:
        model = thesis_model_for(condition)
    except UnknownConditionError:
        model = linearise(condition)
    # The scenario default task: the benchmark preset's reward weights.
    env = EpisodeStats(F16PitchTrackEnv(backend, condition.vt_fps, condition.h_ft,
                                        task=dict(PRESETS["benchmark"].task)))
    base = env.unwrapped
    controller = design_lqr(model, base.task.dt, levels_deg=base.action_levels_deg)
    return evaluate(env, lambda obs, info: int(controller.nearest_level(
        controller.command(base.deviation, info["time_s"]))[0]), seeds)


def without_timing(rows) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


@pytest.mark.parametrize(("backend", "condition"), [
    ("lti-thesis", NOMINAL), ("lti-jsbsim", TrimCondition(500.0, 10000.0))])
def test_design_on_thesis_reproduces_the_former_baseline_rows(tmp_path, backend, condition):
    scenario = baseline_scenario([backend], condition, [1, 2], design_on="thesis",
                                 references=["lqr"])
    status, summaries = run_scenarios([scenario], tmp_path, 1, quiet())
    assert status == 0 and len(summaries) == 1
    run = tmp_path / summaries[0]["run_id"]
    stored = list(store.read_jsonl(run / store.EVAL))
    assert without_timing(stored) == without_timing(lqr_rows_as_before(backend, condition,
                                                                       [1, 2]))


def test_design_on_env_designs_on_the_backends_own_model(tmp_path):
    """On lti-jsbsim the default design (JSBSim's linearisation) is not the thesis design."""
    condition = TrimCondition(500.0, 10000.0)
    rows = {}
    for design_on in ("env", "thesis"):
        scenario = baseline_scenario(["lti-jsbsim"], condition, [1], design_on=design_on,
                                     references=["lqr"])
        status, summaries = run_scenarios([scenario], tmp_path / design_on, 1, quiet())
        assert status == 0
        rows[design_on] = summaries[0]["eval"]["none"]["mean_q_rmse_deg_s"]
    assert rows["env"] != rows["thesis"]


TINY = {
    "name": "tiny", "backends": ["lti-thesis"], "task": {"duration_s": 2.0},
    "agents": [{"name": "q", "kind": "tabular", "safety": ["pure"]},
               {"name": "lqr", "kind": "lqr", "params": {"design_on": "thesis"}}],
    "protocol": {"episodes": 2, "greedy_every": 0, "greedy_last": 1, "decay_at": [],
                 "train_seeds": [0], "eval_seeds": [7, 8], "checkpoint_every": 0},
    "log": {"telemetry": "none"},
}


def leaderboard_cells(markdown: str, agent: str) -> list[str]:
    line = next(row for row in markdown.splitlines() if f"| {agent} |" in row)
    return [cell.strip() for cell in line.strip("|").split("|")]


def test_an_lqr_scenario_runs_through_flightbench_run_like_a_learner(tmp_path):
    scenario = tmp_path / "tiny.yaml"
    scenario.write_text(yaml.safe_dump(TINY))
    proc = cli("run", str(scenario), "--results", str(tmp_path / "runs"), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    run = tmp_path / "runs" / "tiny__lti-thesis__vt900-h20000__lqr__classical__seed0"
    state = store.inspect_run(run)
    assert state.complete, state.reason  # summary and checksums match the files
    assert {"config.json", "episodes.jsonl", "eval.jsonl", "agent.npz", "summary.json"} <= {
        p.name for p in run.iterdir()}
    assert [r["greedy"] for r in store.read_jsonl(run / store.EPISODES)] == [True, True]
    assert [r["seed"] for r in store.read_jsonl(run / store.EVAL)] == [7, 8]
    from agents.classical import LQRAgent

    assert LQRAgent.load(run / "agent.npz").config.design_on == "thesis"
    markdown = build_leaderboard(tmp_path / "runs", None)
    lqr, learner = leaderboard_cells(markdown, "lqr"), leaderboard_cells(markdown, "q")
    assert lqr[1:3] == ["lqr", "classical"] and len(lqr) == len(learner)
    # The same columns as the learner's: the training ones empty (it does not train), the
    # others filled where the learner's are.
    untrained = {TABLE_COLUMNS.index(c) for c in ("episodes", *TRAINING_COLUMNS)}
    assert all(lqr[i] == "—" for i in untrained) and learner[3] == "2"
    assert [c == "—" for i, c in enumerate(lqr) if i not in untrained] == [
        c == "—" for i, c in enumerate(learner) if i not in untrained]


@pytest.mark.parametrize(("key", "value"), [("q_errr", 1.0), ("design_on", "moon"),
                                            ("limit_deg", -1.0)])
def test_a_bad_lqr_param_is_exit_2_naming_the_key(tmp_path, key, value):
    scenario = tmp_path / "bad.yaml"
    raw = yaml.safe_load(yaml.safe_dump(TINY))
    raw["agents"][1]["params"][key] = value
    scenario.write_text(yaml.safe_dump(raw))
    proc = cli("run", str(scenario), "--results", str(tmp_path / "runs"), cwd=tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert f"agents[1].params.{key}" in proc.stderr and str(scenario) in proc.stderr
    assert not (tmp_path / "runs").exists()  # nothing written


LINE = re.compile(r"^lti-thesis +900 ft/s @ 20000 ft lqr +: q RMSE \d+\.\d{3} deg/s, h RMSE "
                  r"\d+\.\d ft, out-of-band steps \d+ in 1 episodes, \d+\.\d\d s/episode")


def test_flightbench_baseline_stores_the_row_and_replaces_a_row_of_another_config(tmp_path):
    stale = tmp_path / "runs" / ROW_ID  # a row of the former format: no agent section
    stale.mkdir(parents=True)
    store.write_json(stale / store.CONFIG, {"format": store.CONFIG_FORMAT, "run_id": ROW_ID,
                                            "grid": {"kind": "classical"}})
    for seed in ("1", "2"):
        proc = cli("baseline", "--results", str(tmp_path / "runs"), "--backends", "lti-thesis",
                   "--vt", "900", "--h", "20000", "--seeds", seed, "--references", "lqr",
                   cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
        assert [line for line in proc.stdout.splitlines() if LINE.match(line)], proc.stdout
        assert store.inspect_run(stale).complete
        assert [r["seed"] for r in store.read_jsonl(stale / store.EVAL)] == [int(seed)]
    config = store.read_json(stale / store.CONFIG)
    assert config["agent"]["params"]["design_on"] == "env"
    assert config["task"]["safe_band_ft"] == validate({}).task_config().safe_band_ft


def test_flightbench_baseline_refuses_unpaired_conditions(tmp_path):
    proc = cli("baseline", "--results", str(tmp_path / "runs"), "--vt", "900", "500",
               "--h", "20000", cwd=tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and "--vt" in proc.stderr
    assert not (tmp_path / "runs").exists()


TINY_TABULAR = {
    "name": "tiny", "backends": ["lti-thesis", "jsbsim"], "task": {"duration_s": 2.0},
    "agents": [{"name": "q", "kind": "tabular", "safety": ["pure"]}],
    "protocol": {"episodes": 3, "greedy_every": 0, "greedy_last": 1, "decay_at": [],
                 "train_seeds": [0], "eval_seeds": [7, 8], "checkpoint_every": 0},
    "log": {"telemetry": "none"},
}


@pytest.fixture(scope="module")
def two_model_store(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    scenario = validate(TINY_TABULAR)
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



@pytest.fixture(scope="module")
def two_rate_store(tmp_path_factory, two_model_store):
    """The two-model store, plus the same scenario on JSBSim at 60 Hz and on the thesis
    model under the other preset."""
    import shutil

    root = tmp_path_factory.mktemp("rates") / "runs"
    shutil.copytree(two_model_store, root)
    at_60 = validate({**TINY_TABULAR, "name": "tiny-60hz", "backends": ["jsbsim"],
                      "env": {"rate_hz": 60.0}})
    thesis = validate({**TINY_TABULAR, "name": "tiny-thesis", "backends": ["lti-thesis"],
                       "preset": "thesis"})
    status, _ = run_scenarios([at_60, thesis], root, 1, quiet())
    assert status == 0
    return root


def test_transfer_pairs_like_protocols_and_flies_each_jsbsim_rate_apart(two_rate_store):
    rows = transfer_study(two_rate_store)
    assert {(r["trained_on"], r["rate_hz"], r["preset"]) for r in rows} == {
        ("lti-thesis", None, "benchmark"), ("jsbsim", None, "benchmark"),
        ("lti-thesis", 60.0, "benchmark"), ("jsbsim", 60.0, "benchmark")}  # no thesis preset
    by = {(r["trained_on"], r["rate_hz"]): r for r in rows}
    for rate, prefix in ((None, "tiny__"), (60.0, "tiny-60hz__")):
        run = next(p for p in two_rate_store.iterdir()
                   if p.name.startswith(prefix + "jsbsim__"))
        own = store.read_json(run / "summary.json")["eval"]["none"]
        assert by["jsbsim", rate]["q_rmse_home_deg_s"] == pytest.approx(
            own["mean_q_rmse_deg_s"])
    # the same thesis-model policy, home alike, flown on JSBSim at each rate
    assert by["lti-thesis", None]["q_rmse_home_deg_s"] == by["lti-thesis", 60.0][
        "q_rmse_home_deg_s"]
    assert by["lti-thesis", None]["q_rmse_away_deg_s"] != by["lti-thesis", 60.0][
        "q_rmse_away_deg_s"]


def transfer_row(trained_on: str, q_home: float, rate_hz=None, **extra) -> dict:
    scored_on = "jsbsim" if trained_on != "jsbsim" else "lti-thesis"
    return {"vt_fps": 900.0, "h_ft": 20000.0, "agent": "q", "safety": "pure", "episodes": 3,
            "trained_on": trained_on, "scored_on": scored_on, "seeds": 1,
            "q_rmse_home_deg_s": q_home, "q_rmse_away_deg_s": q_home + 1.0,
            "h_rmse_home_ft": 10.0, "h_rmse_away_ft": 20.0, "cost_home_per_episode": 1.0,
            "cost_away_per_episode": 2.0, "failure_rate_home": 0.1, "failure_rate_away": 0.2,
            "rate_hz": rate_hz, **extra}


def test_merging_a_transfer_study_replaces_only_the_rows_made_again():
    earlier = [transfer_row("lti-thesis", 0.5), transfer_row("jsbsim", 0.6)]
    del earlier[0]["rate_hz"]  # a row of an earlier study: the default preset and rate
    new = [transfer_row("lti-thesis", 0.7), transfer_row("jsbsim", 0.8, 60.0, preset="benchmark")]
    merged = merge_transfer(earlier, new)
    assert [(r["trained_on"], r["rate_hz"], r["q_rmse_home_deg_s"]) for r in merged] == [
        ("lti-thesis", None, 0.7), ("jsbsim", None, 0.6), ("jsbsim", 60.0, 0.8)]
    assert all(r["preset"] == "benchmark" for r in merged)


def test_transfer_update_adds_a_stores_rows_to_the_study_and_keeps_its_commands(
        two_model_store, tmp_path):
    out = tmp_path / "fidelity"
    out.mkdir()
    kept = transfer_row("lti-thesis", 0.5, episodes=3000)
    store.write_json(out / "transfer.json", {"rows": [kept], "commands": ["first"]})
    proc = cli("transfer", "--results", str(two_model_store), "--out", str(out), "--update",
               cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    study = store.read_json(out / "transfer.json")
    assert study["commands"][0] == "first" and study["commands"][1].endswith("--update")
    assert [r["episodes"] for r in study["rows"]] == [3, 3, 3000]
    assert "`first`; then `flightbench transfer" in (out / "transfer.md").read_text()
    # a study of an earlier version: no command list, its report names its command
    store.write_json(out / "transfer.json", {"rows": [kept]})
    (out / "transfer.md").write_text("# Policy transfer\n\nRegenerate with `earlier one`.")
    proc = cli("transfer", "--results", str(two_model_store), "--out", str(out), "--update",
               cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert store.read_json(out / "transfer.json")["commands"][0] == "earlier one"


@pytest.mark.parametrize(("planted", "named"), [
    (None, "does not exist"),
    ({"rows": [transfer_row("lti-jsbsim", 0.5)]}, "pairs jsbsim with lti-jsbsim"),
    ({"rows": [{**transfer_row("lti-thesis", 0.5), "rate_hz": "60"}]},
     "rows[0].rate_hz is '60', expected a number or null"),
    ({"rows": [{**transfer_row("lti-thesis", 0.5), "cost_away_per_episode": None}]},
     "rows[0].cost_away_per_episode is None, expected a number")])
def test_a_transfer_update_it_cannot_make_is_one_line_exit_2_and_nothing_written(
        two_model_store, tmp_path, planted, named):
    out = tmp_path / "fidelity"
    if planted is not None:
        out.mkdir()
        store.write_json(out / "transfer.json", planted)
    before = sorted(p.name for p in out.iterdir()) if out.exists() else []
    proc = cli("transfer", "--results", str(two_model_store), "--out", str(out), "--update",
               cwd=tmp_path)
    err = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(err) == 1 and named in err[0], proc.stderr
    assert "Traceback" not in proc.stderr
    assert (sorted(p.name for p in out.iterdir()) if out.exists() else []) == before
