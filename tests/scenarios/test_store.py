"""The results store under damage and concurrency: locks, classification, checksums."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from rich.console import Console

from scenarios.config.schema import expand, validate
from scenarios.report.leaderboard.render import build_leaderboard
from scenarios.results import store
from scenarios.run.configs import resolve
from scenarios.run.runner import execute_run, run_scenarios

REPO = Path(__file__).resolve().parents[2]
ENV = {"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"}

#: Two runs on the lock-step kernel (about a second each): a store to damage.
SMALL = {
    "name": "small", "backends": ["lti-thesis"], "task": {"duration_s": 4.0},
    "agents": [{"name": "q", "kind": "tabular", "safety": ["pure"]}],
    "protocol": {"episodes": 6, "greedy_every": 0, "greedy_last": 1, "decay_at": [],
                 "train_seeds": [0, 1], "eval_seeds": [100], "checkpoint_every": 2},
    "log": {"telemetry": "none"},
}


def console() -> Console:
    return Console(record=True, width=300, file=open(os.devnull, "w"))  # noqa: SIM115


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    root = tmp_path_factory.mktemp("pristine")
    assert run_scenarios([validate(SMALL)], root, 1, console())[0] == 0
    return root


@pytest.fixture
def small(pristine, tmp_path):
    """A copy of the two-run store, and its runs (the one to damage first)."""
    root = tmp_path / "runs"
    shutil.copytree(pristine, root)
    return root, sorted(p for p in root.iterdir())


def stamps(runs):
    return {run: (run / "summary.json").stat().st_mtime_ns for run in runs}


# --------------------------------------------------------------------------- classification

def test_a_finished_run_is_complete_and_its_summary_checks_every_file(small):
    _, runs = small
    state = store.inspect_run(runs[0])
    assert state.complete and state.reason is None and state.run_id == runs[0].name
    summary = state.summary
    named = {name for name in summary["files"].values() if name}
    assert set(summary["sha256"]) == named == {"config.json", "episodes.jsonl", "eval.jsonl",
                                                "agent.npz"}
    for name, digest in summary["sha256"].items():
        assert digest == store.sha256_of(runs[0] / name)


@pytest.mark.parametrize(("damage", "reason"), [
    (lambda run: (run / "summary.json").write_bytes(b"\xff\xfe{"), "summary.json is unreadable"),
    (lambda run: (run / "summary.json").write_text('{"status": "compl'),
     "summary.json is unreadable (JSONDecodeError"),
    (lambda run: (run / "summary.json").write_text("[1, 2]"),
     "summary.json holds a JSON list, expected an object"),
    (lambda run: (run / "summary.json").write_text(
        '{"status": "complete", "grid": {}, "train": {}, "eval": {}}'),
     "summary.json: grid.backend is None, expected str"),
    (lambda run: (run / "config.json").write_text("{"), "config.json is unreadable"),
    (lambda run: (run / "agent.npz").unlink(), "agent.npz is missing"),
    (lambda run: (run / "episodes.jsonl").write_text(""),
     "episodes.jsonl changed after the run completed (sha256 mismatch)"),
])
def test_damaged_files_make_a_run_corrupt_with_a_reason(small, damage, reason):
    _, runs = small
    damage(runs[0])
    state = store.inspect_run(runs[0])
    assert state.status == store.CORRUPT and reason in state.reason
    assert store.inspect_run(runs[1]).complete


def test_a_summary_without_checksums_is_trusted_as_older_versions_wrote_it(small):
    _, runs = small
    summary = store.read_json(runs[0] / "summary.json")
    del summary["sha256"]
    store.write_json(runs[0] / "summary.json", summary)
    assert store.inspect_run(runs[0]).complete


def test_started_runs_are_incomplete(tmp_path):
    (tmp_path / "empty").mkdir()
    assert store.inspect_run(tmp_path / "empty").reason == "no config.json"
    (tmp_path / "started").mkdir()
    store.write_json(tmp_path / "started" / "config.json",
                     {"grid": {"backend": "jsbsim", "vt_fps": 900, "h_ft": 2e4, "agent": "q",
                               "safety": "pure"}})
    state = store.inspect_run(tmp_path / "started")
    assert state.status == store.INCOMPLETE and state.config["grid"]["backend"] == "jsbsim"
    assert [s.run_id for s in store.scan_runs(tmp_path)] == ["empty", "started"]


# --------------------------------------------------------------------------- corrupt files

def test_run_redoes_a_run_with_a_malformed_summary_and_keeps_the_others(small, caplog):
    """Regression: a malformed summary.json crashed run and leaderboard for the whole store."""
    root, runs = small
    (runs[0] / "summary.json").write_text("[]")
    markdown = build_leaderboard(root, None)
    assert f"Corrupt runs (not averaged): `{runs[0].name}` (summary.json holds a JSON list" \
        in markdown
    assert "1 complete runs, 0 incomplete, 1 corrupt" in markdown
    before = stamps(runs[1:])
    status, summaries = run_scenarios([validate(SMALL)], root, 1, console())
    assert status == 0 and len(summaries) == 2
    (line,) = [r.getMessage() for r in caplog.records]
    assert line.startswith(f"warning: {runs[0]}: summary.json holds a JSON list")
    assert store.inspect_run(runs[0]).complete and stamps(runs[1:]) == before


def test_run_redoes_a_run_with_a_bad_config_and_goes_on(small, caplog):
    """Regression: a bad config.json crashed run for the whole scenario."""
    root, runs = small
    (runs[0] / "config.json").write_text('{"format": ')
    (runs[0] / "episodes.jsonl").write_text("{}\n")  # with files of unknown origin
    before = stamps(runs[1:])
    status, _ = run_scenarios([validate(SMALL)], root, 1, console())
    assert status == 0
    assert any(f"{runs[0]}: config.json is unreadable" in r.getMessage() for r in caplog.records)
    state = store.inspect_run(runs[0])
    assert state.complete and len(store.read_jsonl(runs[0] / "episodes.jsonl")) == 6
    assert stamps(runs[1:]) == before


def test_leaderboard_flags_a_run_whose_eval_changed_and_run_redoes_it(small):
    root, runs = small
    rows = store.read_jsonl(runs[0] / "eval.jsonl")
    rows[0]["q_rmse_deg_s"] = 0.0  # a flattering edit after completion
    store.write_jsonl(runs[0] / "eval.jsonl", rows)
    proc = subprocess.run(
        [sys.executable, "-m", "scenarios.cli", "leaderboard", "--results", str(root),
         "--out", str(root.parent / "lb")],
        capture_output=True, text=True, env=ENV, check=False, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.splitlines() == [  # one warning line, naming the run and the file
        f"warning: {runs[0]}: eval.jsonl changed after the run completed (sha256 mismatch): "
        "not averaged"]
    markdown = (root.parent / "lb" / "leaderboard.md").read_text()
    assert "| 1 |" in markdown.split("Corrupt runs")[0]  # only the intact run is averaged
    assert f"`{runs[0].name}` (eval.jsonl changed" in markdown
    assert run_scenarios([validate(SMALL)], root, 1, console())[0] == 0
    assert store.inspect_run(runs[0]).complete
    assert store.read_jsonl(runs[0] / "eval.jsonl")[0]["q_rmse_deg_s"] > 0.0


# --------------------------------------------------------------------------- locks

HOLD = """
import sys, time
from scenarios.results import store
with store.run_lock(sys.argv[1]):
    print("held", flush=True)
    time.sleep(600)
"""


@pytest.fixture
def holder():
    """Start a process that holds a run's lock until it is killed (``kill -9``)."""
    procs = []

    def hold(run_dir: Path) -> subprocess.Popen:
        run_dir.mkdir(parents=True, exist_ok=True)
        proc = subprocess.Popen([sys.executable, "-c", HOLD, str(run_dir)], env=ENV,
                                stdout=subprocess.PIPE, text=True)
        procs.append(proc)
        assert proc.stdout.readline().strip() == "held"
        return proc

    yield hold
    for proc in procs:
        proc.kill()
        proc.wait()


def test_a_run_held_by_another_process_is_skipped_then_taken_over(tmp_path, holder, caplog):
    scenario = validate({**SMALL, "protocol": {**SMALL["protocol"], "train_seeds": [0]}})
    config = resolve(scenario, expand(scenario)[0])
    run = tmp_path / "runs" / config["run_id"]
    proc = holder(run)
    stale = run / ".episodes.jsonl.abc123.tmp"
    stale.write_bytes(b"x" * 1000)  # as a kill -9 in the middle of a write leaves it
    with pytest.raises(store.RunHeld, match="held by another process"):
        execute_run(config, run, {}, wait=False)
    out = console()
    status, summaries = run_scenarios([scenario], tmp_path / "runs", 1, out)
    assert status == 0 and summaries == []
    assert f"skipped: {run}: held by another process" in out.export_text()
    assert stale.exists()  # the holder may still be writing it
    proc.kill()  # the kernel releases the lock of a killed holder
    proc.wait()
    assert run_scenarios([scenario], tmp_path / "runs", 1, console())[0] == 0
    assert store.inspect_run(run).complete and not stale.exists()
    assert f"{run}: removed 1 temporary file(s) an interrupted writer left " \
        "(.episodes.jsonl.abc123.tmp)" in caplog.text


def test_an_interrupted_run_loses_its_temporaries_when_it_resumes(tmp_path, caplog):
    scenario = validate({**SMALL, "protocol": {**SMALL["protocol"], "trainer": "gymnasium",
                                               "train_seeds": [0]}})
    config = resolve(scenario, expand(scenario)[0])
    run = tmp_path / config["run_id"]

    class Interrupt(Exception):
        pass

    def stop_at_3(row):
        if row["episode"] == 3:
            raise Interrupt

    with pytest.raises(Interrupt):
        execute_run(config, run, {}, on_episode=stop_at_3)
    leftovers = [run / ".checkpoint.npz.k9x1.tmp", run / ".agent.npz.q2w3.tmp"]
    for path in leftovers:
        path.write_bytes(os.urandom(2048))
    execute_run(config, run, {})
    assert not any(p.exists() for p in leftovers)
    assert sorted(p.name for p in run.iterdir()) == [
        ".lock", "agent.npz", "config.json", "episodes.jsonl", "eval.jsonl", "summary.json"]
    assert "removed 2 temporary file(s)" in caplog.text


#: Six checkpointed runs of short episodes: long enough for two commands to overlap.
RACE = {
    "name": "race", "backends": ["lti-thesis"], "task": {"duration_s": 4.0},
    "agents": [{"name": "q", "kind": "tabular", "safety": ["pure", "qpf-backtracking"]}],
    "protocol": {"episodes": 40, "greedy_every": 0, "greedy_last": 2, "decay_at": [],
                 "train_seeds": [0, 1, 2], "eval_seeds": [100, 101], "checkpoint_every": 3,
                 "trainer": "gymnasium"},
    "log": {"telemetry": "none"},
}


def test_two_commands_on_one_store_leave_every_run_whole(tmp_path):
    """Regression: two concurrent commands left a complete run with 133 of its 150 rows."""
    scenario = tmp_path / "race.yaml"
    scenario.write_text(yaml.safe_dump(RACE))
    root = tmp_path / "runs"
    command = [sys.executable, "-m", "scenarios.cli", "run", str(scenario), "--workers", "1",
               "--results", str(root)]
    procs = [subprocess.Popen(command, cwd=tmp_path, env=ENV, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True) for _ in range(2)]
    # While both run, a run the store calls complete must already be whole (the old race
    # rewrote the rows of a finished run from a second, stale attempt).
    torn = set()
    while any(proc.poll() is None for proc in procs):
        torn |= {s.run_id for s in store.scan_runs(root) if s.complete
                 and len(store.read_jsonl(s.path / "episodes.jsonl")) != 40}
        time.sleep(0.02)  # leave the cores to the commands
    outputs = [proc.communicate(timeout=600)[0] for proc in procs]
    assert not torn
    assert [proc.returncode for proc in procs] == [0, 0], outputs
    states = store.scan_runs(root)
    assert len(states) == 6
    for state in states:
        assert state.complete, state.reason
        run, summary = state.path, state.summary
        rows = store.read_jsonl(run / "episodes.jsonl")
        assert [r["episode"] for r in rows] == list(range(40))
        band = summary["config"]["task"]["safe_band_ft"]
        train = dict(summary["train"])
        assert train.pop("final_greedy") == store.aggregate(rows[-2:], band)
        assert train == store.aggregate(rows, band)
        evals = store.read_jsonl(run / "eval.jsonl")
        assert summary["eval"] == {mode: store.aggregate([r for r in evals if r["shield"] == mode],
                                                         band)
                                   for mode in {r["shield"] for r in evals}}
        assert json.loads((run / "config.json").read_text()) == summary["config"]
        assert not (run / "checkpoint.npz").exists()
        assert not list(run.glob(".*.tmp"))
