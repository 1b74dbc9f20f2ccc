"""flightbench plot on a real store: one figure per backend x condition x protocol length."""

from __future__ import annotations

import csv

import pytest
from rich.console import Console

from scenarios.cli import main
from scenarios.config.schema import validate
from scenarios.report.plots import _runs, figure_groups, plot_pareto, plot_store
from scenarios.run.runner import run_scenarios


def tiny(name: str, episodes: int) -> dict:
    return {
        "name": name, "backends": ["lti-thesis"], "task": {"duration_s": 2.0},
        "agents": [{"name": "q", "kind": "tabular", "safety": ["pure", "qpf"]}],
        "protocol": {"episodes": episodes, "greedy_every": 0, "greedy_last": 1, "decay_at": [],
                     "train_seeds": [0, 1], "eval_seeds": [7]},
        "log": {"telemetry": "eval"},
    }


def test_protocols_of_different_length_get_separate_figures(tmp_path):
    root = tmp_path / "runs"
    quiet = Console(file=open("/dev/null", "w"), width=200)  # noqa: SIM115
    scenarios = [validate(tiny("short", 4)), validate(tiny("long", 6))]
    assert run_scenarios(scenarios, root, 1, quiet)[0] == 0
    groups = figure_groups(_runs(root))
    assert sorted(groups) == [("lti-thesis", 900.0, 20000.0, 4, "benchmark", None),
                              ("lti-thesis", 900.0, 20000.0, 6, "benchmark", None)]
    assert all(len(members) == 4 for members in groups.values())  # 2 integrations x 2 seeds
    written = plot_store(root, tmp_path / "figures")
    assert sorted(p.name for p in written) == [
        f"{kind}-lti-thesis-vt900-h20000-{n}ep.png" for kind in ("learning", "response")
        for n in (4, 6)]
    assert all(p.stat().st_size > 0 for p in written)


def references(name: str, controllers: tuple[str, ...]) -> dict:
    raw = tiny(name, 1)
    raw["agents"] = [{"name": c, "kind": "reference", "params": {"controller": c}}
                     for c in controllers]
    raw["protocol"] = {**raw["protocol"], "train_seeds": [0], "eval_seeds": [7, 8]}
    raw["log"] = {"telemetry": "none"}
    return raw


@pytest.fixture(scope="module")
def small_store(tmp_path_factory):
    """Two integrations x two seeds of one protocol, and two reference rows."""
    root = tmp_path_factory.mktemp("store") / "runs"
    quiet = Console(file=open("/dev/null", "w"), width=200)  # noqa: SIM115
    scenarios = [validate(tiny("short", 4)), validate(references("refs", ("hold-trim", "oracle")))]
    assert run_scenarios(scenarios, root, 1, quiet)[0] == 0
    return root


def test_the_pareto_figure_has_one_point_per_agent_and_safety(small_store, tmp_path):
    written = plot_pareto(small_store, tmp_path / "figures")
    assert sorted(p.name for p in written) == ["pareto-lti-thesis-vt900-h20000-4ep.csv",
                                               "pareto-lti-thesis-vt900-h20000-4ep.png"]
    assert all(p.stat().st_size > 0 for p in written)
    with open(next(p for p in written if p.suffix == ".csv")) as fh:
        points = list(csv.DictReader(fh))
    rows = sorted({(p["agent"], p["safety"], p["reference"]) for p in points})
    assert rows == [("hold-trim", "none", "True"), ("oracle", "none", "True"),
                    ("q", "pure", "False"), ("q", "qpf", "False")]
    for agent, safety, _ in rows:  # one point: each metric once, with its seeds
        mine = [p for p in points if (p["agent"], p["safety"]) == (agent, safety)]
        assert sorted(p["metric"] for p in mine) == sorted(
            ["greedy out-of-band rate", "greedy q RMSE (deg/s)", "training cost / episode"])
        seeds = {p["metric"]: p["seeds"] for p in mine}
        assert seeds["greedy q RMSE (deg/s)"] == ("1" if agent in ("hold-trim", "oracle") else "2")
    learner = [p for p in points if p["agent"] == "q" and p["metric"].startswith("greedy q")]
    assert all(float(p["ci_low"]) <= float(p["mean"]) <= float(p["ci_high"]) for p in learner)


def test_plot_and_leaderboard_without_out_write_beside_the_store_only(small_store, tmp_path,
                                                                       monkeypatch):
    work = tmp_path / "work"
    (work / "results" / "figures").mkdir(parents=True)
    monkeypatch.chdir(work)
    store = str(small_store)
    assert main(["plot", "--what", "pareto", "--results", store]) == 0
    assert main(["plot", "--what", "runs", "--results", store]) == 0
    assert main(["leaderboard", "--results", store]) == 0
    assert [p for p in (work / "results").rglob("*") if p.is_file()] == []  # nothing committed
    reports = small_store.parent / "reports"
    assert {"leaderboard.md", "leaderboard.csv", "figures"} == {p.name for p in reports.iterdir()}
    figures = sorted(p.name for p in (reports / "figures").iterdir())
    assert "pareto-lti-thesis-vt900-h20000-4ep.png" in figures
    assert "learning-lti-thesis-vt900-h20000-4ep.png" in figures
    assert main(["plot", "--what", "pareto", "--results", store, "--out",
                 str(tmp_path / "chosen")]) == 0
    assert (tmp_path / "chosen" / "pareto-lti-thesis-vt900-h20000-4ep.png").exists()


def test_the_response_figure_keeps_the_band_in_view_and_colours_each_field_as_its_run(
        small_store, tmp_path, monkeypatch):
    from scenarios.report import plots

    figures = []
    monkeypatch.setattr(plots, "_save", lambda fig, path: figures.append(fig) or path)
    runs = [r for r in _runs(small_store) if r[1]["config"]["agent"]["kind"] == "tabular"]
    plots.plot_responses("t", runs, tmp_path / "response.png")
    (fig,) = figures
    ax_h, ax_u, ax_q = fig.axes  # the field on a panel of its own, between h and q
    assert ax_h.get_position().y0 > ax_u.get_position().y0 > ax_q.get_position().y0
    band = runs[0][1]["config"]["task"]["safe_band_ft"]
    low, high = ax_h.get_ylim()
    assert low <= -1.1 * band and high >= 1.1 * band  # room beyond both band lines
    solid = {line.get_label(): line.get_color() for line in ax_h.get_lines()
             if line.get_linestyle() == "-"}
    dotted = [line.get_color() for line in ax_u.get_lines()]
    assert dotted == [solid["q / qpf"]]  # only qpf has a field, drawn in its colour
    assert not any(ax.get_legend() for ax in fig.axes)  # no legend over the curves
    (legend,) = fig.legends
    labels = [text.get_text() for text in legend.get_texts()]
    assert {"q / pure", "q / qpf", "q_ref", "safe band"} <= set(labels)
    assert any(label.startswith("potential field U") for label in labels)


def test_the_reference_rows_get_no_learning_figure(small_store, tmp_path):
    """hold-trim and the oracle score one episode each: no curve, no empty figure."""
    assert sorted(figure_groups(_runs(small_store))) == [
        ("lti-thesis", 900.0, 20000.0, 4, "benchmark", None)]
    written = plot_store(small_store, tmp_path / "figures")
    assert sorted(p.name for p in written) == ["learning-lti-thesis-vt900-h20000-4ep.png",
                                               "response-lti-thesis-vt900-h20000-4ep.png"]


def test_on_jsbsim_the_oracle_s_bound_is_drawn_beside_its_flown_plan(tmp_path, monkeypatch):
    """The ratio's denominator on jsbsim is the bound, not the plan flown: both are shown."""
    from scenarios.report import plots
    from scenarios.report.leaderboard.model import (
        BOUND_METRIC,
        OOB,
        Q_RMSE,
        TRAIN_COST,
        LeaderboardRow,
        LeaderboardTable,
    )
    from scenarios.results.stats import Cell

    def row(rank, agent, q, bound=None, reference=True):
        cells = {OOB: Cell(0.0), TRAIN_COST: Cell(None if reference else 5.0), Q_RMSE: Cell(q)}
        if bound is not None:
            cells[BOUND_METRIC] = Cell(bound)
        return LeaderboardRow(rank, agent, "none", reference, None if reference else 20, 1,
                              cells, {})

    table = LeaderboardTable("jsbsim", 500.0, 10000.0, 20, "benchmark", False, "t", "", (),
                             (row(1, "mpc", 0.14), row(2, "oracle", 0.154, bound=0.133),
                              row(3, "q", 1.1, reference=False)), ())
    figures = []
    monkeypatch.setattr(plots, "_save", lambda fig, path: figures.append(fig) or path)
    _, points = plots.plot_pareto_table(table, tmp_path / "pareto.png")
    (fig,) = figures
    for ax in fig.axes:
        dotted = [line.get_ydata()[0] for line in ax.get_lines() if line.get_linestyle() == ":"]
        assert dotted == [0.133]
    labels = [text.get_text() for text in fig.legends[0].get_texts()]
    assert sum(label.startswith("oracle bound") for label in labels) == 1
    with points.open() as fh:
        assert any(r["metric"] == BOUND_METRIC and r["mean"] == "0.133"
                   for r in csv.DictReader(fh))


def test_a_short_protocol_s_learning_curve_is_a_rolling_mean_over_a_fifth_of_it():
    from scenarios.report.plots import rolling_window

    assert [rolling_window(n) for n in (3000, 250, 100, 20, 4)] == [50, 50, 20, 4, 1]
