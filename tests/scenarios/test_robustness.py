"""``flightbench robustness``: stored policies flown in turbulence, resumable, reproducible."""

from __future__ import annotations

import io
import shutil

import pytest
from rich.console import Console

from aircraft import TrimCondition
from scenarios.cli import main
from scenarios.config.schema import validate
from scenarios.report.leaderboard.csvfile import read_csv
from scenarios.report.leaderboard.model import CSV_FIELDS
from scenarios.results import store
from scenarios.run.runner import run_scenarios
from scenarios.studies.baselines import baseline_scenario
from scenarios.studies.robustness import (
    SUMMARY_JSON,
    read_summary,
    robustness_study,
)

SEEDS = [100, 101, 102]
#: A tabular learner without and with the safety filter, trained a few episodes through
#: Gymnasium (no lock-step compile), at the reference rows' condition.
TINY = {
    "name": "tiny",
    "backends": ["lti-thesis"],
    "conditions": [{"vt_fps": 500.0, "h_ft": 10000.0}],
    "task": {"duration_s": 20.0},
    "agents": [{"name": "q", "kind": "tabular", "safety": ["pure", "filter"]}],
    "protocol": {"episodes": 3, "greedy_every": 0, "greedy_last": 1, "decay_at": [],
                 "train_seeds": [0], "eval_seeds": SEEDS, "checkpoint_every": 0,
                 "trainer": "gymnasium"},
    "log": {"telemetry": "none"},
}
LEVELS = ["none", "severe"]


def quiet() -> Console:
    return Console(file=io.StringIO(), width=200)


@pytest.fixture(scope="module")
def small_store(tmp_path_factory):
    root = tmp_path_factory.mktemp("robust") / "runs"
    references = baseline_scenario(["lti-thesis"], TrimCondition(500.0, 10000.0), SEEDS,
                                   references=("hold-trim", "lqr"))
    status, _ = run_scenarios([validate(TINY), references], root, 1, quiet())
    assert status == 0
    return root


@pytest.fixture(scope="module")
def flown(small_store, tmp_path_factory):
    out = tmp_path_factory.mktemp("robust-out")
    return out, robustness_study(small_store, out, LEVELS)


def numbers(rows):
    """The summary rows less the commit that flew them."""
    return [{k: v for k, v in r.items() if k != "git_commit"} for r in rows]


def test_every_run_is_flown_at_every_level_and_mode(flown):
    _, rows = flown
    got = {(r["agent"], r["safety"], r["level"], r["mechanism"]) for r in rows}
    assert got == {(agent, safety, level, mode)
                   for level in LEVELS
                   for agent, safety, mode in (("q", "pure", "none"), ("q", "filter", "on"),
                                               ("q", "filter", "off"),
                                               ("hold-trim", "none", "none"),
                                               ("lqr", "classical", "none"))}
    assert all(r["seeds"] == "100 101 102" and r["episodes"] == 3 for r in rows)


def test_still_air_level_is_the_runs_own_evaluation(flown, small_store):
    out, _ = flown
    for run in store.scan_runs(small_store):
        record = store.read_json(out / "runs" / f"{run.run_id}.json")
        stored = [{k: v for k, v in r.items() if k != "wall_s"}
                  for r in store.read_jsonl(run.path / store.EVAL)]
        assert record["levels"]["none"]["episodes"] == stored
        assert record["levels"]["severe"]["config"]["env"]["turbulence"] == "severe"
        assert record["levels"]["none"]["provenance"]["git_commit"] is not None


def test_the_same_store_twice_gives_identical_records(flown, small_store, tmp_path):
    out, rows = flown
    again = robustness_study(small_store, tmp_path, LEVELS)
    assert numbers(again) == numbers(rows)
    for path in sorted((out / "runs").iterdir()):
        first, second = store.read_json(path), store.read_json(tmp_path / "runs" / path.name)
        for level in LEVELS:
            for key in ("modes", "episodes", "config"):
                assert first["levels"][level][key] == second["levels"][level][key]


def test_a_deleted_record_is_the_only_one_flown_again(flown, small_store, tmp_path):
    out, rows = flown
    shutil.copytree(out / "runs", tmp_path / "runs")
    victim = tmp_path / "runs" / "classical__lti-thesis__vt500-h10000__lqr__classical__seed0.json"
    victim.unlink()
    before = {p.name: p.read_bytes() for p in (tmp_path / "runs").iterdir()}
    console = quiet()
    again = robustness_study(small_store, tmp_path, LEVELS, console=console)
    said = console.file.getvalue().splitlines()
    assert sorted(line for line in said if "flew" in line) == [
        "classical__lti-thesis__vt500-h10000__lqr__classical__seed0: flew none, severe"]
    assert sum("done before" in line for line in said) == 3
    assert {p.name: p.read_bytes() for p in (tmp_path / "runs").iterdir()
            if p.name != victim.name} == before
    assert numbers(again) == numbers(rows)


def test_a_level_added_later_is_flown_alone(flown, small_store, tmp_path):
    out, _ = flown
    shutil.copytree(out / "runs", tmp_path / "runs")
    console = quiet()
    rows = robustness_study(small_store, tmp_path, ["none", "light", "severe"],
                            patterns=["*hold-trim*"], console=console)
    assert console.file.getvalue().strip().endswith("flew light")
    assert [r["level"] for r in rows] == ["none", "light", "severe"]


def test_severe_turbulence_degrades_the_tracking_of_hold_trim_and_lqr(flown):
    # Measured on these 3 seeds (lti-thesis, 500 ft/s, 10 000 ft, 100 s): hold-trim
    # 1.234 -> 1.756 deg/s, LQR 0.403 -> 0.511 deg/s. Margins are about half of that.
    _, rows = flown
    q = {(r["agent"], r["level"]): r["q_rmse_deg_s"] for r in rows}
    assert q[("hold-trim", "severe")] > q[("hold-trim", "none")] + 0.25
    assert q[("lqr", "severe")] > q[("lqr", "none")] + 0.05


@pytest.mark.parametrize("argv, option", [
    (["--levels", "none", "stormy"], "--levels 'stormy'"),
    (["--eval-seeds", "0"], "--eval-seeds 0"),
    (["--runs", "no-such-run*"], "--runs no-such-run*"),
])
def test_bad_input_is_exit_2_naming_it_and_writes_nothing(small_store, tmp_path, capsys, argv,
                                                          option):
    out = tmp_path / "out"
    status = main(["robustness", "--results", str(small_store), "--out", str(out), *argv])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2
    assert len(err) == 1 and option in err[0]
    assert not out.exists()


def test_the_command_writes_summary_figures_and_the_leaderboard_columns(small_store,
                                                                       tmp_path):
    out = tmp_path / "robustness"
    assert main(["robustness", "--results", str(small_store), "--out", str(out), "--levels",
                 *LEVELS, "--runs", "classical*", "*q__filter*"]) == 0
    levels, rows = read_summary(out / SUMMARY_JSON)
    assert levels == LEVELS and {r["agent"] for r in rows} == {"hold-trim", "lqr", "q"}
    assert (out / "robustness.csv").read_text().splitlines()[0].startswith("run_id,backend")
    figures = sorted(p.name for p in out.glob("*.png"))
    # the reference rows' figures have no protocol; the learner's names its table
    assert figures == ["robustness-hold-trim-lti-thesis-vt500-h10000.png",
                       "robustness-lqr-lti-thesis-vt500-h10000.png",
                       "robustness-q-lti-thesis-vt500-h10000-3ep.png"]
    assert main(["plot", "--what", "robustness", "--robustness", str(out / SUMMARY_JSON),
                 "--out", str(tmp_path / "figs")]) == 0
    assert sorted(p.name for p in (tmp_path / "figs").glob("*.png")) == figures

    board = tmp_path / "board"
    assert main(["leaderboard", "--results", str(small_store), "--out", str(board),
                 "--robustness", str(out / SUMMARY_JSON)]) == 0
    text = (board / "leaderboard-robustness.md").read_text()
    header = next(line for line in text.splitlines() if line.startswith("| rank"))
    assert "q RMSE (deg/s) severe, mechanism on" in header
    assert "out-of-band rate severe, mechanism off" in header
    cells = {line.split("|")[2].strip() + "/" + line.split("|")[3].strip():
             [c.strip() for c in line.split("|")[4:-1]]
             for line in text.splitlines() if line.startswith("| ") and "rank" not in line}
    assert all(cells["hold-trim/none"]) and all(cells["q/filter"])
    assert not any(cells["q/pure"])  # not flown: blank, not zero
    q_severe = header.split("|")[1:-1].index(" q RMSE (deg/s) severe, mechanism on ") - 3
    hold = next(r for r in rows if r["agent"] == "hold-trim" and r["level"] == "severe")
    assert cells["hold-trim/none"][q_severe] == f"{hold['q_rmse_deg_s']:.3g}"
    # the leaderboard itself is as before: same csv columns, read back as before
    assert (board / "leaderboard.csv").read_text().splitlines()[0] == ",".join(CSV_FIELDS)
    assert read_csv(board / "leaderboard.csv")


def test_fewer_eval_seeds_fly_the_record_again_and_each_seed_flies_the_same_air(flown,
                                                                                small_store,
                                                                                tmp_path):
    out, _ = flown
    shutil.copytree(out / "runs", tmp_path / "runs")
    console = quiet()
    robustness_study(small_store, tmp_path, LEVELS, patterns=["*q__filter*"], eval_seeds=2,
                     console=console)
    assert console.file.getvalue().strip().endswith("flew none, severe")
    name = "tiny__lti-thesis__vt500-h10000__q__filter__seed0.json"
    fewer = store.read_json(tmp_path / "runs" / name)
    every = store.read_json(out / "runs" / name)
    assert fewer["eval_seeds"] == SEEDS[:2]
    for level in LEVELS:
        by_seed = {(r["shield"], r["seed"]): {k: v for k, v in r.items() if k != "episode"}
                   for r in every["levels"][level]["episodes"]}
        assert [{k: v for k, v in r.items() if k != "episode"}
                for r in fewer["levels"][level]["episodes"]] == [
            by_seed[(mode, seed)] for mode in ("on", "off") for seed in SEEDS[:2]]


def _summary_row(agent, safety, episodes, rate, q, reference=False):
    return {"run_id": f"{agent}-{episodes}-{rate}", "backend": "jsbsim", "vt_fps": 500.0,
            "h_ft": 10000.0, "condition": "vt500-h10000", "agent": agent, "kind": "x",
            "safety": safety, "reference": reference, "train_episodes": episodes,
            "preset": None if reference else "benchmark", "train_seed": 0, "level": "severe",
            "mechanism": "none", "episodes": 10, "steps": 5000, "q_rmse_deg_s": q,
            "h_rmse_ft": 1.0, "out_of_band_steps": 0, "out_of_band_rate": 0.0,
            "failure_rate": 0.0, "interventions": 0, "seeds": "1", "git_commit": None,
            "rate_hz": rate}


def test_runs_of_other_protocols_and_rates_are_tables_and_figures_of_their_own(tmp_path):
    """DQN at 20 episodes and 120 Hz and at 60 episodes and 60 Hz: never one cell."""
    from scenarios.report.plots import plot_robustness
    from scenarios.studies.robustness import robustness_markdown

    rows = [_summary_row("dqn", "none", 20, None, 1.25),
            _summary_row("dqn", "none", 60, 60.0, 2.5),
            _summary_row("lqr", "classical", None, None, 0.75, reference=True),
            _summary_row("lqr", "classical", None, 60.0, 0.5, reference=True)]
    text = robustness_markdown(rows, ["severe"], "cmd")
    sections = {part.splitlines()[0]: part for part in text.split("\n## ")[1:]}
    assert sorted(sections) == [
        "jsbsim — 500 ft/s @ 10000 ft — 20-episode protocol",
        "jsbsim — 500 ft/s @ 10000 ft — 60-episode protocol, JSBSim at 60 Hz"]
    slow = sections["jsbsim — 500 ft/s @ 10000 ft — 60-episode protocol, JSBSim at 60 Hz"]
    fast = sections["jsbsim — 500 ft/s @ 10000 ft — 20-episode protocol"]
    assert "| dqn | none | none | 1 | 2.5 |" in slow and "1.25" not in slow
    assert "| lqr | classical | none | 1 | 0.5 |" in slow and "0.75" not in slow
    assert "| dqn | none | none | 1 | 1.25 |" in fast
    assert "| lqr | classical | none | 1 | 0.75 |" in fast
    # references alone at a rate no learner flew make a table of their own
    alone = robustness_markdown(rows[2:], ["severe"], "cmd")
    assert alone.count("reference rows only") == 2
    names = sorted(p.name for p in plot_robustness(rows, tmp_path, ["severe"]))
    assert names == ["robustness-dqn-jsbsim-vt500-h10000-20ep.png",
                     "robustness-dqn-jsbsim-vt500-h10000-60ep-60hz.png",
                     "robustness-lqr-jsbsim-vt500-h10000-60hz.png",
                     "robustness-lqr-jsbsim-vt500-h10000.png"]


def test_a_table_at_another_jsbsim_rate_takes_only_the_records_flown_at_its_rate():
    """The oracle of a 60 Hz table is not shown with the robustness of the 120 Hz oracle."""
    from scenarios.report.leaderboard.model import LeaderboardRow, LeaderboardTable
    from scenarios.studies.robustness import leaderboard_markdown

    def table(rate):
        row = LeaderboardRow(1, "oracle", "none", True, None, 1, {}, {"agent": "oracle"})
        return LeaderboardTable("jsbsim", 900.0, 20000.0, 60, "benchmark", False,
                                f"table at {rate}", "rule", (), (row,), (), rate)

    record = {"backend": "jsbsim", "vt_fps": 900.0, "h_ft": 20000.0, "agent": "oracle",
              "safety": "none", "train_episodes": None, "preset": None, "rate_hz": None,
              "mechanism": "none", "level": "severe", "q_rmse_deg_s": 1.5,
              "out_of_band_rate": 0.25}
    text = leaderboard_markdown([table(None), table(60.0)], [record], ["severe"], "study")
    default, slow = (section.splitlines() for section in text.split("## table at ")[1:])
    oracle_default = next(line for line in default if line.startswith("| 1 |"))
    oracle_slow = next(line for line in slow if line.startswith("| 1 |"))
    assert "1.5" in oracle_default and "0.25" in oracle_default
    assert oracle_slow.replace(" ", "") == "|1|oracle|none|||||"
