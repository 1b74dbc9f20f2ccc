"""flightbench plot on a real store: one figure per backend x condition x protocol length."""

from __future__ import annotations

from rich.console import Console

from scenarios.config.schema import validate
from scenarios.report.plots import _runs, figure_groups, plot_store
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
    assert sorted(groups) == [("lti-thesis", 900.0, 20000.0, 4), ("lti-thesis", 900.0, 20000.0, 6)]
    assert all(len(members) == 4 for members in groups.values())  # 2 integrations x 2 seeds
    written = plot_store(root, tmp_path / "figures")
    assert sorted(p.name for p in written) == [
        f"{kind}-lti-thesis-vt900-h20000-{n}ep.png" for kind in ("learning", "response")
        for n in (4, 6)]
    assert all(p.stat().st_size > 0 for p in written)
