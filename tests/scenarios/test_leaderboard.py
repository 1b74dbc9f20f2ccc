import csv
import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rich.console import Console

from scenarios.cli import main
from scenarios.report.leaderboard.aggregate import leaderboard_tables
from scenarios.report.leaderboard.csvfile import read_csv
from scenarios.report.leaderboard.model import GAP_COLUMN, Q_RMSE, RANKING_RULE, TABLE_COLUMNS
from scenarios.report.leaderboard.render import build_leaderboard, print_tables, write
from scenarios.report.leaderboard.update import read_leaderboard
from scenarios.results.stats import Cell, bootstrap_ci

REPO = Path(__file__).resolve().parents[2]
#: Steps of a whole episode of the fixture's task: 100 s at 0.2 s.
STEPS = 500


def write_run(root, backend, safety, seed, cost, q_rmse, complete=True, episodes=100,
              eval_cost=0.0, agent="q-learning", kind="tabular", h_rmse=40.0, controller=None,
              rate_hz=120.0):
    """A run directory as the runner writes it, with the fields the leaderboard reads."""
    grid = {"backend": backend, "vt_fps": 900.0, "h_ft": 20000.0, "agent": agent,
            "kind": kind, "safety": safety, "seed": seed}
    rate = "" if rate_hz == 120.0 else f"{rate_hz:g}hz"
    run = root / f"{rate}t{episodes}__{backend}__{agent}__{safety}__seed{seed}"
    run.mkdir(parents=True)
    params = {} if controller is None else {"controller": controller}
    config = {"run_id": run.name, "grid": grid, "schedule": {"n_episodes": episodes},
              "preset": "benchmark", "agent": {"kind": kind, "params": params},
              "task": {"duration_s": 100.0, "dt": 0.2}, "env": {"rate_hz": rate_hz}}
    (run / "config.json").write_text(json.dumps(config))
    if not complete:
        return
    evaluation = {"none": {"mean_q_rmse_deg_s": q_rmse, "mean_h_rmse_ft": h_rmse,
                           "mean_return_raw": -100.0, "mean_cost": eval_cost}}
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
        # pure tracks better but leaves the band in evaluation; qpf stays in it
        write_run(root, "lti-thesis", "pure", seed, c_pure, 0.5 + 0.01 * seed, eval_cost=10.0)
        write_run(root, "lti-thesis", "qpf", seed, c_qpf, 0.7)
        write_run(root, "jsbsim", "qpf", seed, c_qpf + 5, 0.9)
    write_run(root, "lti-thesis", "pure", 9, 0.0, 0.0, complete=False)
    return root


def sections(markdown, backend):
    """The markdown's tables of one backend, in order."""
    return [part.split("\n## ")[0] for part in markdown.split(f"\n## {backend} — ")[1:]]


def table_rows(markdown, backend, index=0):
    section = sections(markdown, backend)[index]
    return [line.split(" | ") for line in section.splitlines() if line.startswith("| ")
            and not line.startswith("| rank")]


def test_rows_are_ranked_by_the_stated_rule_with_means_and_intervals(store, tmp_path):
    markdown = build_leaderboard(store, tmp_path / "out")
    (section,) = sections(markdown, "lti-thesis")
    assert RANKING_RULE in section.split("| rank")[0]  # the rule is stated above the table
    rows = table_rows(markdown, "lti-thesis")
    # qpf never leaves the band in evaluation: it ranks first though pure tracks better
    assert [r[2] for r in rows] == ["qpf", "pure"]
    pure = rows[1]
    assert pure[3] == "100" and pure[4] == "3"  # the incomplete seed-9 run is not averaged in
    expected = bootstrap_ci([30.0, 34.0, 32.0])
    assert expected.mean == 32.0 and expected.low < 32.0 < expected.high
    assert pure[5] == expected.format()
    assert "t100__lti-thesis__q-learning__pure__seed9" in section


def test_runs_under_two_protocol_lengths_are_two_tables_the_canonical_first(store):
    write_run(store, "lti-thesis", "pure", 0, 400.0, 2.0, episodes=3000)
    markdown = build_leaderboard(store, None)
    titles = [line for line in markdown.splitlines() if line.startswith("## lti-thesis")]
    assert titles == [
        "## lti-thesis — 900 ft/s @ 20000 ft — 3000-episode protocol (canonical)",
        "## lti-thesis — 900 ft/s @ 20000 ft — 100-episode protocol"]
    long, short = table_rows(markdown, "lti-thesis", 0), table_rows(markdown, "lti-thesis", 1)
    assert [(r[2], r[3], r[4]) for r in long] == [("pure", "3000", "1")]
    assert sorted((r[2], r[3], r[4]) for r in short) == [("pure", "100", "3"),
                                                         ("qpf", "100", "3")]
    tables = leaderboard_tables(store)
    assert [(t.backend, t.episodes, t.canonical) for t in tables] == [
        ("jsbsim", 100, False), ("lti-thesis", 3000, True), ("lti-thesis", 100, False)]
    assert all(t.ranking_rule == RANKING_RULE for t in tables)


def test_a_reference_row_without_training_cost_ranks_by_the_rule_not_last(store):
    write_run(store, "lti-thesis", "pure", 0, 400.0, 2.0, episodes=3000, eval_cost=10.0)
    for seed in (0, 1):
        write_run(store, "lti-thesis", "none", seed, 0.0, 0.3, episodes=1, agent="mpc",
                  kind="reference", controller="mpc")
        write_run(store, "lti-thesis", "none", seed, 0.0, 2.5, episodes=1, agent="random",
                  kind="reference", controller="random", eval_cost=5.0)
    tables = [t for t in leaderboard_tables(store) if t.backend == "lti-thesis"]
    assert len(tables) == 2
    for table in tables:  # the references are in every table of their backend x condition
        order = [row.agent + "/" + row.safety for row in table.rows]
        learners = [o for o in order if o.startswith("q-learning")]
        # in the band first, by q RMSE; then by out-of-band rate: random (1 %) before pure (2 %)
        expected = (["mpc/none", "q-learning/qpf", "random/none", "q-learning/pure"]
                    if len(learners) == 2 else ["mpc/none", "random/none", "q-learning/pure"])
        assert order == expected
        mpc = table.rows[0]
        assert mpc.reference and mpc.episodes is None and mpc.seeds == 2
        assert mpc.cells["training cost / episode"].mean is None
        assert mpc.text["training cost / episode"] == "—"
        random = next(r for r in table.rows if r.agent == "random")
        assert random.cells["greedy out-of-band rate"].mean == pytest.approx(5.0 / STEPS)


def test_without_a_transfer_study_the_fidelity_gap_is_empty(store):
    """The gap is never a subtraction of agents trained separately on each model."""
    for table in leaderboard_tables(store):
        assert all(row.text[GAP_COLUMN] == "" and row.cells[GAP_COLUMN].mean is None
                   for row in table.rows)


def write_transfer(path, rows):
    base = {"vt_fps": 900.0, "h_ft": 20000.0, "agent": "q-learning", "episodes": 100,
            "seeds": 3}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"rows": [{**base, **r} for r in rows]}))


def test_the_fidelity_gap_is_the_transfer_studys_same_policy_difference(store, tmp_path):
    transfer = tmp_path / "fidelity" / "transfer.json"  # beside the store: found by default
    write_transfer(transfer, [
        {"safety": "qpf", "trained_on": "lti-thesis", "scored_on": "jsbsim",
         "q_rmse_home_deg_s": 0.7, "q_rmse_away_deg_s": 0.95},
        {"safety": "qpf", "trained_on": "jsbsim", "scored_on": "lti-thesis",
         "q_rmse_home_deg_s": 0.9, "q_rmse_away_deg_s": 0.6}])
    markdown = build_leaderboard(store, None, transfer=transfer)
    headers = [c.strip() for c in sections(markdown, "lti-thesis")[0].split("| rank")[1]
               .splitlines()[0].split("|")]
    assert headers[-2] == GAP_COLUMN
    lti = {r[2]: r[-1].strip(" |") for r in table_rows(markdown, "lti-thesis")}
    assert lti == {"qpf": "+0.25", "pure": ""}  # pure has no transfer row: empty
    assert table_rows(markdown, "jsbsim")[0][-1].strip(" |") == "+0.3 vs lti-thesis"
    out = tmp_path / "out"
    assert main(["leaderboard", "--results", str(store), "--out", str(out)]) == 0
    assert "+0.25" in (out / "leaderboard.md").read_text()


def test_jsbsims_canonical_table_is_the_thesis_protocol_at_60_hz_and_comes_first(tmp_path):
    root = tmp_path / "runs"
    for episodes, rate in ((100, 120.0), (3000, 120.0), (3000, 60.0), (100, 60.0)):
        write_run(root, "jsbsim", "qpf", 0, 10, 0.9, episodes=episodes, rate_hz=rate)
    write_run(root, "lti-thesis", "qpf", 0, 10, 0.9, episodes=3000)
    markdown = build_leaderboard(root, None)
    titles = [section.splitlines()[0] for section in sections(markdown, "jsbsim")]
    assert titles == ["900 ft/s @ 20000 ft — 3000-episode protocol, JSBSim at 60 Hz (canonical)",
                      "900 ft/s @ 20000 ft — 3000-episode protocol",
                      "900 ft/s @ 20000 ft — 100-episode protocol",
                      "900 ft/s @ 20000 ft — 100-episode protocol, JSBSim at 60 Hz"]
    assert [section.splitlines()[0] for section in sections(markdown, "lti-thesis")] == [
        "900 ft/s @ 20000 ft — 3000-episode protocol (canonical)"]


def test_a_jsbsim_rows_gap_is_its_own_rates_and_an_lti_row_names_another_rate(tmp_path):
    root = tmp_path / "runs"
    for seed in range(2):
        write_run(root, "lti-thesis", "qpf", seed, 10, 0.7, episodes=3000)
        write_run(root, "jsbsim", "qpf", seed, 12, 0.9, episodes=3000, rate_hz=60.0)
        write_run(root, "jsbsim", "qpf", seed, 12, 0.95, episodes=3000)
    transfer = tmp_path / "transfer.json"
    write_transfer(transfer, [
        {"safety": "qpf", "episodes": 3000, "trained_on": "lti-thesis", "scored_on": "jsbsim",
         "rate_hz": 60.0, "q_rmse_home_deg_s": 0.7, "q_rmse_away_deg_s": 0.95},
        {"safety": "qpf", "episodes": 3000, "trained_on": "jsbsim", "scored_on": "lti-thesis",
         "rate_hz": 60.0, "q_rmse_home_deg_s": 0.9, "q_rmse_away_deg_s": 0.6}])
    markdown = build_leaderboard(root, None, transfer=transfer)
    assert table_rows(markdown, "lti-thesis")[0][-1].strip(" |") == "+0.25 (JSBSim at 60 Hz)"
    gaps = {}
    for index in range(2):
        title = sections(markdown, "jsbsim")[index].splitlines()[0]
        gaps["60 Hz" in title] = table_rows(markdown, "jsbsim", index)[0][-1].strip(" |")
    assert gaps == {True: "+0.3 vs lti-thesis", False: ""}  # no transfer row at 120 Hz
    # a row at the default rate is the one an LTI row shows when there is one
    write_transfer(transfer, [
        {"safety": "qpf", "episodes": 3000, "trained_on": "lti-thesis", "scored_on": "jsbsim",
         "rate_hz": rate, "q_rmse_home_deg_s": 0.7, "q_rmse_away_deg_s": away}
        for rate, away in ((60.0, 0.95), (None, 1.0))])
    markdown = build_leaderboard(root, None, transfer=transfer)
    assert table_rows(markdown, "lti-thesis")[0][-1].strip(" |") == "+0.3"


@pytest.mark.parametrize(("document", "named"), [
    ({"rows": [{"agent": "q"}]}, "rows[0].vt_fps is None, expected a number"),
    ({"rows": 3}, "rows is 3, expected a list"),
    ("not json", "unreadable transfer study")])
def test_a_malformed_transfer_study_is_one_line_exit_2_and_nothing_written(
        store, tmp_path, capsys, document, named):
    transfer = tmp_path / "transfer.json"
    transfer.write_text(document if isinstance(document, str) else json.dumps(document))
    out = tmp_path / "out"
    assert main(["leaderboard", "--results", str(store), "--transfer", str(transfer),
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(transfer) in err[0] and named in err[0]
    assert not out.exists()


def test_csv_holds_every_metric_with_its_interval(store, tmp_path):
    build_leaderboard(store, tmp_path / "out")
    with open(tmp_path / "out" / "leaderboard.csv") as fh:
        rows = list(csv.DictReader(fh))
    cost = [r for r in rows if r["safety"] == "pure" and r["metric"] == "training cost / episode"]
    assert len(cost) == 1 and float(cost[0]["mean"]) == pytest.approx(np.mean([30, 34, 32]))
    assert float(cost[0]["ci_low"]) <= 32.0 <= float(cost[0]["ci_high"])
    assert cost[0]["table_episodes"] == "100" and cost[0]["preset"] == "benchmark"
    assert (tmp_path / "out" / "leaderboard.md").read_text().startswith("# flightbench")


def long_named_store(root):
    """Long names and wide numbers: what a terminal table must fit."""
    for seed in range(3):
        write_run(root, "lti-jsbsim", "qpf-backtracking", seed, 1234.5 + seed, 1.2345 + seed,
                  episodes=3000, agent="q-learning-prioritised-sweeping", eval_cost=123.0,
                  h_rmse=13456.0 + 100 * seed)
        write_run(root, "lti-jsbsim", "qpf-softmax", seed, 0.0123 + seed, 0.1 + seed,
                  episodes=3000, agent="dqn-double-dueling-replay")
    write_run(root, "lti-jsbsim", "none", 0, 0.0, 0.2, episodes=1, agent="hold-trim",
              kind="reference", controller="hold-trim", eval_cost=33.0)


NAMES = ("q-learning-prioritised-sweeping", "dqn-double-dueling-replay", "qpf-backtracking",
         "qpf-softmax", "hold-trim")


def test_terminal_tables_fit_120_columns_with_full_names(tmp_path):
    root = tmp_path / "runs"
    long_named_store(root)
    buffer = io.StringIO()
    print_tables(leaderboard_tables(root), Console(file=buffer, width=120))
    lines = buffer.getvalue().splitlines()
    assert max(len(line) for line in lines) <= 120
    for name in NAMES:  # each name whole on one line
        assert any(f" {name} " in f"{line} " for line in lines), name
    header = next(line for line in lines if "out-of-band" in line)
    assert "q RMSE" in "".join(lines) and "oracle" in header + "".join(lines)
    assert not any("wall time" in line or "steps/s" in line for line in lines)  # csv only


def test_the_leaderboard_piped_fits_120_columns_and_writes_beside_the_store(tmp_path):
    root = tmp_path / "store" / "runs"
    long_named_store(root)
    work = tmp_path / "work"
    (work / "results").mkdir(parents=True)
    proc = subprocess.run(
        [sys.executable, "-m", "scenarios.cli", "leaderboard", "--results", str(root)],
        capture_output=True, text=True, cwd=work, check=False, timeout=120,
        env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"})
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert max(len(line) for line in lines) <= 120
    assert all(any(name in line for line in lines) for name in NAMES)
    # nothing under a committed results folder; the files beside the store
    assert list((work / "results").iterdir()) == []
    reports = tmp_path / "store" / "reports"
    assert sorted(p.name for p in reports.iterdir()) == ["leaderboard.csv", "leaderboard.md"]
    assert f"written: {reports / 'leaderboard.md'}" in proc.stdout


def test_missing_store_is_a_user_error(tmp_path, capsys):
    assert main(["leaderboard", "--results", str(tmp_path / "nothing")]) == 2
    assert "nothing" in capsys.readouterr().err
    assert not (tmp_path / "reports").exists()


def test_a_malformed_summary_is_listed_as_corrupt_not_a_crash(store, tmp_path):
    """Regression: one malformed summary.json crashed the leaderboard of the whole store."""
    run = store / "t100__jsbsim__q-learning__qpf__seed0"
    (run / "summary.json").write_text('{"status": "complete", "grid": [1]}')
    markdown = build_leaderboard(store, tmp_path / "out")
    assert "8 complete runs, 1 incomplete, 1 corrupt" in markdown
    (jsbsim,) = sections(markdown, "jsbsim")
    assert f"Corrupt runs (not averaged): `{run.name}` (summary.json: grid is [1], expected " \
        "dict)" in jsbsim
    assert table_rows(markdown, "jsbsim")[0][4] == "2"  # seeds averaged: the two intact ones


def test_a_run_whose_files_changed_is_flagged_not_averaged(store, tmp_path, caplog):
    from scenarios.results import store as results

    run = store / "t100__lti-thesis__q-learning__qpf__seed1"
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


# ------------------------------------------------------------ --update: one table regenerated

#: The csv lines of table B, the 20-episode table: what an update of it replaces.
B_TABLE = "lti-thesis,900.0,20000.0,20,benchmark,"


def references(root):
    for seed in (0, 1):
        write_run(root, "lti-thesis", "none", seed, 0.0, 0.3, episodes=1, agent="oracle",
                  kind="reference", controller="oracle")
        write_run(root, "lti-thesis", "none", seed, 0.0, 2.5, episodes=1, agent="hold-trim",
                  kind="reference", controller="hold-trim", eval_cost=5.0)


def table_a(root):
    """The 100-episode tables on lti-thesis and jsbsim, one incomplete run noted under one."""
    for seed in range(3):
        write_run(root, "lti-thesis", "pure", seed, 30 + seed, 0.5 + 0.01 * seed,
                  eval_cost=10.0)
        write_run(root, "lti-thesis", "qpf", seed, 10 + seed, 0.7 + 0.02 * seed)
        write_run(root, "jsbsim", "qpf", seed, 15 + seed, 0.9 - 0.01 * seed)
    write_run(root, "lti-thesis", "qpf", 9, 0.0, 0.0, complete=False)


def table_b(root, q_rmse):
    for seed in range(2):
        write_run(root, "lti-thesis", "qpf", seed, 50 + seed, q_rmse + 0.01 * seed, episodes=20)
        write_run(root, "lti-thesis", "pure", seed, 70 + seed, q_rmse / 2, episodes=20,
                  eval_cost=3.0)


def publish(root, out, *flags):
    return main(["leaderboard", "--results", str(root), "--out", str(out), *flags])


def files(out):
    return {name: (out / name).read_bytes() for name in ("leaderboard.csv", "leaderboard.md")}


@pytest.fixture
def published(tmp_path):
    """A leaderboard of tables A and B published to a folder, and a fresh store with B'."""
    first = tmp_path / "first" / "runs"
    table_a(first)
    table_b(first, 0.8)
    references(first)
    out = tmp_path / "published"
    assert publish(first, out) == 0
    second = tmp_path / "second" / "runs"
    table_b(second, 1.4)
    references(second)
    return out, second


def after_rule(markdown):
    """The markdown from the note under its provenance lines on: the tables."""
    return markdown.split("`q RMSE / oracle`: greedy", 1)[1]


def test_update_replaces_the_stores_table_and_keeps_every_other_byte_for_byte(
        published, tmp_path, caplog):
    out, second = published
    before = files(out)
    assert publish(second, out, "--update") == 0
    assert caplog.messages == []  # the same reference rows in both stores
    after = files(out)
    old, new = (before["leaderboard.csv"].decode().splitlines(),
                after["leaderboard.csv"].decode().splitlines())
    # A (every table but B) unchanged line for line, B replaced by B'
    assert [x for x in new if not x.startswith(B_TABLE)] == [
        x for x in old if not x.startswith(B_TABLE)]
    assert publish(second, tmp_path / "alone") == 0
    alone = (tmp_path / "alone" / "leaderboard.csv").read_text().splitlines()
    replaced = [x for x in new if x.startswith(B_TABLE)]
    assert replaced == [x for x in alone if x.startswith(B_TABLE)]
    assert replaced != [x for x in old if x.startswith(B_TABLE)]
    # the same files, tables and order as a full publish of a store with A and B'
    combined = tmp_path / "combined" / "runs"
    table_a(combined)
    table_b(combined, 1.4)
    references(combined)
    assert publish(combined, tmp_path / "full") == 0
    full = files(tmp_path / "full")
    assert after["leaderboard.csv"] == full["leaderboard.csv"]
    markdown = after["leaderboard.md"].decode()
    assert after_rule(markdown) == after_rule(full["leaderboard.md"].decode())
    assert "Incomplete runs (not averaged): `t100__lti-thesis__q-learning__qpf__seed9`" in (
        sections(markdown, "lti-thesis")[0])  # a kept table keeps its notes
    # the provenance of both: the first publish and the update
    head = markdown.split("`q RMSE / oracle`: greedy")[0]
    assert f"Aggregated from `{out.parent / 'first' / 'runs'}`" in head
    assert f"Updated from `{second}`" in head and "20-episode protocol" in head


def test_the_updated_markdown_shows_the_csvs_numbers(published):
    out, second = published
    assert publish(second, out, "--update") == 0
    with open(out / "leaderboard.csv") as fh:
        cells = {(r["backend"], r["table_episodes"], r["rank"]): r for r in csv.DictReader(fh)
                 if r["metric"] == "greedy q RMSE (deg/s)"}
    markdown = (out / "leaderboard.md").read_text()
    shown = 0
    for backend in ("jsbsim", "lti-thesis"):
        for index, section in enumerate(sections(markdown, backend)):
            episodes = section.split(" — ")[1].split("-episode")[0]
            for row in table_rows(markdown, backend, index):
                rank = row[0].strip("| ")
                r = cells[(backend, episodes, rank)]
                expected = Cell(float(r["mean"]), float(r["ci_low"]), float(r["ci_high"]),
                                int(r["seeds"]))
                assert row[TABLE_COLUMNS.index(Q_RMSE)] == expected.format()
                shown += 1
    assert shown == 1 + 4 + 4  # jsbsim's qpf; lti-thesis's A and B', each with two references


def test_publishing_a_store_that_would_drop_tables_is_refused_without_update(
        published, tmp_path, capsys, monkeypatch):
    out, second = published
    before = files(out)
    capsys.readouterr()
    assert publish(second, out) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert str(out / "leaderboard.csv") in line and "--update" in line
    assert "jsbsim — 900 ft/s @ 20000 ft — 100-episode protocol" in line
    assert "lti-thesis — 900 ft/s @ 20000 ft — 100-episode protocol" in line
    assert files(out) == before
    # --publish: the committed folder, the same refusal
    monkeypatch.chdir(tmp_path)
    (tmp_path / "results").mkdir()
    for name, body in before.items():
        (tmp_path / "results" / name).write_bytes(body)
    assert main(["leaderboard", "--results", str(second), "--publish"]) == 2
    assert "--replace-all" in capsys.readouterr().err
    assert files(tmp_path / "results") == before
    # asked for: the store alone
    assert publish(second, out, "--replace-all") == 0
    rows = (out / "leaderboard.csv").read_text().splitlines()[1:]
    assert rows and all(x.startswith(B_TABLE) for x in rows)


def test_an_update_without_the_references_a_table_needs_is_refused(published, tmp_path, capsys):
    out, _ = published
    before = files(out)
    third = tmp_path / "third" / "runs"
    table_b(third, 1.4)
    for seed in (0, 1):  # hold-trim, no oracle: the ratio column would have no denominator
        write_run(third, "lti-thesis", "none", seed, 0.0, 2.5, episodes=1, agent="hold-trim",
                  kind="reference", controller="hold-trim")
    capsys.readouterr()
    assert publish(third, out, "--update") == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "lti-thesis × 900 ft/s @ 20000 ft lacks oracle/none" in line
    assert "hold-trim" not in line
    assert files(out) == before


def test_an_update_needs_a_published_leaderboard(published, tmp_path, capsys):
    _, second = published
    assert publish(second, tmp_path / "empty", "--update") == 2
    assert "does not exist" in capsys.readouterr().err
    assert not (tmp_path / "empty").exists()


def drop_a_metric(text):
    return "\n".join(x for x in text.splitlines() if ",greedy return," not in x) + "\n"


@pytest.mark.parametrize(("edit", "named"), [
    (lambda t: "a,b\n1,2\n", "header a, b"),
    (lambda t: t.replace("lti-thesis,900.0,", "lti-thesis,fast,", 1), "vt_fps='fast'"),
    (lambda t: t.replace(",True,,", ",yes,,", 1), "reference='yes'"),
    (lambda t: t.replace(",benchmark,q-learning,qpf,False,100,", ",benchmark,q-learning,qpf,"
                         "False,100,x", 1), "rank="),
    (drop_a_metric, "lacks greedy return"),
    (lambda t: t.replace("\n", ",extra\n", 2).replace(",extra", "", 1),
     "more fields than the header")])
def test_a_leaderboard_csv_that_is_not_one_is_refused_naming_it(published, capsys, edit, named):
    out, second = published
    csv_path = out / "leaderboard.csv"
    csv_path.write_text(edit(csv_path.read_text()))
    before = files(out)
    capsys.readouterr()
    for flags in (["--update"], []):  # merged, or checked for the tables it would drop
        assert publish(second, out, *flags) == 2
        (line,) = capsys.readouterr().err.strip().splitlines()
        assert str(csv_path) in line and named in line and "not a leaderboard csv" in line
    assert files(out) == before


def test_an_update_refuses_a_markdown_that_disagrees_with_its_csv(published, capsys):
    out, second = published
    md = out / "leaderboard.md"
    text = md.read_text()
    assert "| q-learning | qpf | 100 | 3 |" in text
    md.write_text(text.replace("| q-learning | qpf | 100 | 3 |", "| q-learning | qpf | 100 | 4 |"))
    before = files(out)
    assert publish(second, out, "--update") == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert str(md) in line and "seeds is '4', leaderboard.csv says '3'" in line
    assert files(out) == before


def test_the_regeneration_script_publishes_with_the_flag_it_needs():
    from scenarios.cli import build_parser

    (command,) = [x.split() for x in (REPO / "results" / "regenerate.sh").read_text()
                  .splitlines() if x.strip().startswith("flightbench leaderboard")]
    args = build_parser().parse_args(command[1:])
    assert args.publish and args.replace_all and not args.update


def test_the_committed_leaderboard_reads_back_into_the_same_two_files(tmp_path):
    """What an update of the committed leaderboard starts from: both files, byte for byte."""
    from scenarios.report.leaderboard.render import write
    from scenarios.report.leaderboard.update import read_leaderboard

    results = REPO / "results"
    board = read_leaderboard(results / "leaderboard.csv", results / "leaderboard.md")
    assert len(board.tables) > 1 and board.history
    write(board, tmp_path)
    assert files(tmp_path) == files(results)


def test_a_published_leaderboard_reads_back_into_the_same_two_files(published, tmp_path):
    from scenarios.report.leaderboard.render import write
    from scenarios.report.leaderboard.update import read_leaderboard

    out, _ = published
    board = read_leaderboard(out / "leaderboard.csv", out / "leaderboard.md")
    write(board, tmp_path / "again")
    assert files(tmp_path / "again") == files(out)


def test_an_update_whose_references_differ_from_the_kept_tables_says_so(
        published, tmp_path, caplog):
    out, _ = published
    fourth = tmp_path / "fourth" / "runs"
    table_b(fourth, 1.4)
    for seed in (0, 1):
        write_run(fourth, "lti-thesis", "none", seed, 0.0, 0.35, episodes=1, agent="oracle",
                  kind="reference", controller="oracle")
        write_run(fourth, "lti-thesis", "none", seed, 0.0, 2.5, episodes=1, agent="hold-trim",
                  kind="reference", controller="hold-trim", eval_cost=5.0)
    assert publish(fourth, out, "--update") == 0
    assert caplog.messages == [
        "warning: lti-thesis × 900 ft/s @ 20000 ft: the store's oracle/none q RMSE is 0.35 "
        "[0.35, 0.35], the kept tables show 0.3 [0.3, 0.3] (only the replaced tables show the "
        "store's)"]


def test_learner_steps_and_env_steps_are_separate_columns_each_for_its_trainer(tmp_path):
    """The batched trainer's learner steps/s never share a column with env steps/s."""
    from scenarios.config.schema import validate
    from scenarios.report.leaderboard.model import ENV_RATE, LEARNER_RATE
    from scenarios.run.runner import run_scenarios

    def tiny(name, trainer):
        return validate({
            "name": name, "backends": ["lti-thesis"], "task": {"duration_s": 2.0},
            "agents": [{"name": f"q-{trainer}", "kind": "tabular", "safety": ["pure"]}],
            "protocol": {"episodes": 3, "greedy_every": 0, "greedy_last": 1, "decay_at": [],
                         "train_seeds": [0], "eval_seeds": [7], "trainer": trainer},
            "log": {"telemetry": "none"}})

    root = tmp_path / "runs"
    quiet = Console(file=io.StringIO(), width=120)
    assert run_scenarios([tiny("a", "auto"), tiny("b", "gymnasium")], root, 1, quiet)[0] == 0
    (table,) = leaderboard_tables(root)
    assert table.columns.index(LEARNER_RATE) != table.columns.index(ENV_RATE)
    rates = {row.agent: (row.cells[LEARNER_RATE].mean, row.cells[ENV_RATE].mean)
             for row in table.rows}
    lockstep, gymnasium = rates["q-auto"], rates["q-gymnasium"]
    assert lockstep[0] > 0 and lockstep[1] is None  # the lock-step batched trainer
    assert gymnasium[0] is None and gymnasium[1] > 0  # the Gymnasium trainer


def two_rates(root):
    """jsbsim at 120 and at 60 Hz: the same agent, and an oracle at each rate."""
    for seed in range(2):
        write_run(root, "jsbsim", "qpf", seed, 15.0, 0.9)
        write_run(root, "jsbsim", "qpf", seed, 11.0, 0.8, rate_hz=60.0)
    write_run(root, "jsbsim", "none", 0, 0.0, 0.3, episodes=1, agent="oracle",
              kind="reference", controller="oracle")
    write_run(root, "jsbsim", "none", 0, 0.0, 0.2, episodes=1, agent="oracle",
              kind="reference", controller="oracle", rate_hz=60.0)


def test_a_jsbsim_rate_other_than_120_hz_is_a_protocol_of_its_own(tmp_path):
    """Runs at 60 Hz are never averaged with 120 Hz ones, and rank beside the reference rows
    flown at their rate, in a table whose title names the rate."""
    root = tmp_path / "runs"
    two_rates(root)
    out = tmp_path / "out"
    assert publish(root, out) == 0
    markdown = (out / "leaderboard.md").read_text()
    default, slow = sections(markdown, "jsbsim")[:2]
    assert default.startswith("900 ft/s @ 20000 ft — 100-episode protocol\n")
    assert slow.startswith("900 ft/s @ 20000 ft — 100-episode protocol, JSBSim at 60 Hz\n")
    rows = {title: [line.split(" | ")[1:3] for line in section.splitlines()
                    if line.startswith("| ") and line[2].isdigit()]
            for title, section in (("120", default), ("60", slow))}
    assert rows == {"120": [["oracle", "none"], ["q-learning", "qpf"]],
                    "60": [["oracle", "none"], ["q-learning", "qpf"]]}
    # each table's ratio is to the oracle of its own rate: 0.9 / 0.3 and 0.8 / 0.2
    assert "| 3.00 |" in default and "| 4.00 |" in slow
    table = read_csv(out / "leaderboard.csv")
    assert {key[5] for key in table} == {None, 60.0}
    board = read_leaderboard(out / "leaderboard.csv", out / "leaderboard.md")
    write(board, tmp_path / "again")
    assert files(tmp_path / "again") == files(out)


def test_a_leaderboard_csv_from_before_the_rate_column_reads_as_the_default_rate(published,
                                                                                 tmp_path):
    out, _ = published
    lines = (out / "leaderboard.csv").read_text().splitlines()
    earlier = tmp_path / "earlier.csv"
    earlier.write_text("\n".join(line.rsplit(",", 1)[0] for line in lines) + "\n")
    assert lines[0].endswith(",table_rate_hz")
    old, new = read_csv(earlier), read_csv(out / "leaderboard.csv")
    assert old == new
    assert all(key[5] is None for key in old)


def test_updating_the_same_tables_again_leaves_one_provenance_line_for_them(published):
    out, second = published
    assert publish(second, out, "--update") == 0
    assert publish(second, out, "--update") == 0
    head = (out / "leaderboard.md").read_text().split("`q RMSE / oracle`: greedy")[0]
    assert head.count("Updated from ") == 1 and head.count("Aggregated from ") == 1


def test_the_gap_column_takes_the_stores_own_transfer_study_before_the_committed_one(
        store, tmp_path):
    """`flightbench transfer` writes reports/fidelity/ beside the store: the leaderboard of
    that store reads it there first."""
    def gap_of():
        out = tmp_path / "out"
        assert publish(store, out) == 0
        rows = table_rows((out / "leaderboard.md").read_text(), "lti-thesis")
        return {r[2]: r[-1].rstrip(" |") for r in rows}["qpf"]

    row = {"vt_fps": 900.0, "h_ft": 20000.0, "agent": "q-learning", "safety": "qpf",
           "episodes": 100, "trained_on": "lti-thesis", "scored_on": "jsbsim", "seeds": 3,
           "q_rmse_home_deg_s": 0.7, "q_rmse_away_deg_s": 1.0}
    write_transfer(tmp_path / "fidelity" / "transfer.json", [row])
    assert gap_of() == "+0.3"
    write_transfer(tmp_path / "reports" / "fidelity" / "transfer.json",
                   [{**row, "q_rmse_away_deg_s": 1.2}])
    assert gap_of() == "+0.5"
