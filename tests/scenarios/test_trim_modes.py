"""``flightbench modes``: the modes of JSBSim's F-16 at trim points, from its linearisation."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from aircraft.state import TrimCondition
from scenarios.studies.trim_modes import character, point_modes

REPO = Path(__file__).resolve().parents[2]


def cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "scenarios.cli", *args],
                          capture_output=True, text=True, cwd=cwd, check=False,
                          env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"})


def test_at_700_fps_and_15000_ft_the_short_period_splits_into_two_real_roots():
    """Where M_alpha > 0 the short period is two real roots; at the thesis nominal point it is
    an oscillatory pair with M_alpha < 0."""
    unstable = point_modes(TrimCondition(700.0, 15000.0), rate_hz=60.0)
    assert unstable["m_alpha_per_s2"] > 0
    real = [m for m in unstable["modes"] if m["kind"] == "short period (real)"]
    assert len(real) == 2 and all(m["eigenvalue"][1] == 0 for m in real)
    assert unstable["character"].startswith("short period split into two real roots")
    nominal = point_modes(TrimCondition(900.0, 20000.0), rate_hz=60.0)
    assert nominal["m_alpha_per_s2"] < 0
    assert [m["kind"] for m in nominal["modes"]].count("short period") == 1
    assert nominal["character"].startswith("oscillatory short period")


def test_the_character_names_the_unstable_modes():
    def mode(kind, re, im=0.0):
        return {"kind": kind, "eigenvalue": [re, im], "stable": re < 0}

    assert character([mode("short period", -1.0, 2.0), mode("phugoid", 0.01, 0.03)]) == (
        "oscillatory short period; unstable: phugoid")
    assert character([mode("short period (real)", -1.5), mode("short period (real)", -0.5),
                      mode("slow real", -0.002)]) == (
        "short period split into two real roots; every mode stable")


def test_flightbench_modes_writes_the_table_and_the_json(tmp_path):
    out = tmp_path / "modes"
    proc = cli("modes", "--vt", "500", "700", "--h", "10000", "--rate-hz", "60", "--out",
               str(out), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    study = json.loads((out / "modes.json").read_text())
    assert study["format"] == "flightbench.modes/1" and study["rate_hz"] == 60.0
    assert [(p["vt_fps"], p["h_ft"]) for p in study["points"]] == [(500.0, 10000.0),
                                                                   (700.0, 10000.0)]
    table = (out / "modes.md").read_text()
    assert "flightbench modes --vt 500 700 --h 10000 --rate-hz 60" in table
    assert table.count("\n| 500 | 10000 |") == 1 and table.count("\n| 700 | 10000 |") == 1


def test_with_a_store_each_point_gets_the_leaderboards_rows_at_its_rate(tmp_path):
    """A tiny JSBSim run at one point of two: its row beside that point's modes, as the
    leaderboard prints it; a run at another rate is not the point's."""
    from rich.console import Console

    from scenarios.config.schema import validate
    from scenarios.report.leaderboard.aggregate import leaderboard_tables
    from scenarios.run.runner import run_scenarios

    def tiny(name, rate):
        return validate({
            "name": name, "backends": ["jsbsim"], "conditions": [{"vt_fps": 700.0,
                                                                  "h_ft": 10000.0}],
            "task": {"duration_s": 4.0}, "env": {"rate_hz": rate},
            "agents": [{"name": "q", "kind": "tabular", "safety": ["pure"]}],
            "protocol": {"episodes": 2, "greedy_every": 0, "greedy_last": 1, "decay_at": [],
                         "train_seeds": [0], "eval_seeds": [7], "checkpoint_every": 0},
            "log": {"telemetry": "none"}})

    root = tmp_path / "runs"
    status, _ = run_scenarios([tiny("grid", 60.0), tiny("grid-120", 120.0)], root, 1,
                              Console(file=None, quiet=True))
    assert status == 0
    out = tmp_path / "modes"
    proc = cli("modes", "--vt", "500", "700", "--h", "10000", "--rate-hz", "60", "--results",
               str(root), "--out", str(out), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    study = json.loads((out / "modes.json").read_text())
    by_point = {(p["vt_fps"], p["h_ft"]): p["learners"] for p in study["points"]}
    assert by_point[(500.0, 10000.0)] == []
    (row,) = by_point[(700.0, 10000.0)]
    table = next(t for t in leaderboard_tables(root) if t.rate_hz == 60.0)
    (expected,) = table.rows
    assert (row["agent"], row["safety"], row["rank"], row["seeds"]) == ("q", "pure", 1, 1)
    assert row["cells"]["greedy q RMSE (deg/s)"] == expected.text["greedy q RMSE (deg/s)"]
    assert row["table"] == table.title and "JSBSim at 60 Hz" in row["table"]
    text = (out / "modes.md").read_text()
    assert f"--results {root}" in text and "| 500 | 10000 | " in text and "no runs" in text
    assert text.count("| q | pure | 1 |") == 1  # the 120 Hz run is not this grid's


@pytest.mark.parametrize("args", [["--vt", "-500"], ["--h", "nan"], ["--rate-hz", "0"],
                                  ["--results", "no-such-store"]])
def test_flightbench_modes_refuses_bad_input_in_one_line_and_writes_nothing(tmp_path, args):
    proc = cli("modes", *args, "--out", str(tmp_path / "modes"), cwd=tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and args[0] in proc.stderr
    assert not (tmp_path / "modes").exists()
