"""The runner and results store: run directories, skipping, resuming, atomic files."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from rich.console import Console

from agents.base import atomic_write
from scenarios.config.schema import expand, validate
from scenarios.results import store
from scenarios.run.configs import resolve
from scenarios.run.runner import execute_run, run_scenarios

REPO = Path(__file__).resolve().parents[2]

TINY = {
    "name": "tiny",
    "backends": ["lti-thesis"],
    "task": {"duration_s": 4.0},
    "agents": [{"name": "q", "kind": "tabular", "params": {"k_qpf": 0.05},
                "safety": ["pure", "qpf-backtracking"]}],
    "protocol": {"episodes": 10, "greedy_every": 4, "greedy_last": 2, "decay_at": [5],
                 "train_seeds": [0, 1], "eval_seeds": [100, 101], "checkpoint_every": 3},
    "log": {"telemetry": "eval"},
}
ROW_KEYS = {"phase", "episode", "seed", "shield", "greedy", "epsilon", "return", "return_raw",
            "length", "q_rmse_deg_s", "h_rmse_ft", "max_abs_h_err_ft", "cost", "interventions",
            "terminated", "truncated", "termination", "wall_s"}


def quiet() -> Console:
    return Console(file=open("/dev/null", "w"), width=200)  # noqa: SIM115


def without_wall(rows):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


def test_atomic_write_leaves_no_partial_file(tmp_path):
    target = tmp_path / "episodes.jsonl"
    store.write_jsonl(target, [{"episode": 0}])

    def half_then_fail(fh):
        fh.write(b'{"episode": 0}\n{"epi')
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        atomic_write(target, half_then_fail)
    assert store.read_jsonl(target) == [{"episode": 0}]  # the old file, whole
    with pytest.raises(TypeError):
        store.write_json(tmp_path / "summary.json", {"bad": object()})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["episodes.jsonl"]  # no temp files


def test_each_integration_sets_where_the_field_enters():
    """Regression: a scenario-wide qpf=current leaked into the pure and RPF runs."""
    scenario = validate({**TINY, "agents": [{
        "name": "q", "kind": "tabular", "params": {"qpf": "current", "policy": "softmax2"},
        "safety": ["pure", "rpf", "qpf", "qpf-backtracking", "qpf-softmax"]}]})
    params = {spec.safety: resolve(scenario, spec)["agent"]["params"]
              for spec in expand(scenario) if spec.seed == 0}
    assert {k: (p["qpf"], p["policy"]) for k, p in params.items()} == {
        "pure": ("off", "epsilon-greedy"), "rpf": ("off", "epsilon-greedy"),
        "qpf": ("current", "epsilon-greedy"), "qpf-backtracking": ("current", "backtracking"),
        "qpf-softmax": ("current", "softmax2")}


def test_lockstep_trainer_gives_the_gymnasium_trainer_s_results(tmp_path):
    """The fast path for tabular LTI runs is an optimisation, not another result."""
    outcomes = {}
    for trainer in ("auto", "gymnasium"):
        scenario = validate({**TINY, "protocol": {**TINY["protocol"], "trainer": trainer}})
        status, _ = run_scenarios([scenario], tmp_path / trainer, 1, quiet())
        assert status == 0
        outcomes[trainer] = tmp_path / trainer
    for run in sorted(p.name for p in outcomes["auto"].iterdir()):
        fast, slow = outcomes["auto"] / run, outcomes["gymnasium"] / run
        for name in ("episodes.jsonl", "eval.jsonl"):
            assert without_wall(store.read_jsonl(fast / name)) == without_wall(
                store.read_jsonl(slow / name))
        np.testing.assert_array_equal(np.load(fast / "agent.npz")["q"],
                                      np.load(slow / "agent.npz")["q"])


def test_small_scenario_writes_the_documented_run_directories_and_reruns_skip(tmp_path):
    scenario = validate(TINY)
    status, summaries = run_scenarios([scenario], tmp_path, 1, quiet())
    assert status == 0 and len(summaries) == 4
    dirs = sorted(p.name for p in tmp_path.iterdir())
    assert dirs == sorted(r.run_id for r in expand(scenario))
    for name in dirs:
        run = tmp_path / name
        files = sorted(p.name for p in run.iterdir())
        assert files == [".lock", "agent.npz", "config.json", "episodes.jsonl", "eval.jsonl",
                         "summary.json", "telemetry.mcap"]
        rows = store.read_jsonl(run / "episodes.jsonl")
        assert [r["episode"] for r in rows] == list(range(10))
        assert all(set(r) == ROW_KEYS and r["length"] == 20 for r in rows)
        assert [r["greedy"] for r in rows] == [False, False, False, True, False, False, False,
                                              True, True, True]
        summary = store.read_json(run / "summary.json")
        assert summary["status"] == "complete" and summary["format"] == store.SUMMARY_FORMAT
        assert summary["config"] == store.read_json(run / "config.json")
        assert summary["seeds"] == {"train": summary["grid"]["seed"], "eval": [100, 101]}
        prov = summary["provenance"]
        assert len(prov["git_commit"]) == 40 and prov["cpu"] and prov["cpu_count"] >= 1
        assert set(prov["packages"]) >= {"jsbsim", "gymnasium", "stable-baselines3", "torch",
                                         "numpy"}
        assert all(prov["packages"][p] for p in ("jsbsim", "gymnasium", "numpy"))
        assert summary["wall_time_s"] > 0 and summary["train"]["episodes"] == 10
        assert summary["train"]["final_greedy"]["episodes"] == 2
        evals = store.read_jsonl(run / "eval.jsonl")
        shielded = summary["grid"]["safety"] == "qpf-backtracking"
        assert [r["shield"] for r in evals] == (["on", "on", "off", "off"] if shielded
                                                else ["none", "none"])
        assert [r["seed"] for r in evals] == [100, 101] * (2 if shielded else 1)
        assert sorted(summary["eval"]) == (["off", "on"] if shielded else ["none"])
        if shielded:
            assert summary["train"]["interventions"] > 0  # the shield acted while learning
            assert summary["eval"]["off"]["interventions"] == 0
            layers = [w["wrapper"] for w in summary["config"]["wrappers"]]
            assert layers == ["PotentialFieldWrapper", "BacktrackingShield",
                              "TableDiscretisation"]
            assert summary["config"]["agent"]["params"]["policy"] == "backtracking"
    # The same eval seeds give the same initial states in every run.
    first = [store.read_jsonl(tmp_path / d / "eval.jsonl") for d in dirs]
    assert len({r[0]["seed"] for r in first}) == 1

    stamps = {d: (tmp_path / d / "summary.json").stat().st_mtime_ns for d in dirs}
    console = Console(record=True, width=200, file=open("/dev/null", "w"))  # noqa: SIM115
    status, again = run_scenarios([scenario], tmp_path, 1, console)
    assert status == 0 and len(again) == 4
    assert "4 already complete, 0 to run" in console.export_text()
    assert stamps == {d: (tmp_path / d / "summary.json").stat().st_mtime_ns for d in dirs}


class Interrupt(Exception):
    pass


def test_resumed_tabular_run_is_bit_identical_to_an_uninterrupted_one(tmp_path):
    # The checkpointed trainer (the lock-step one repeats an interrupted run instead).
    scenario = validate({**TINY, "protocol": {**TINY["protocol"], "trainer": "gymnasium"}})
    spec = next(r for r in expand(scenario) if r.safety == "qpf-backtracking" and r.seed == 1)
    config = resolve(scenario, spec)
    whole = execute_run(config, tmp_path / "whole", {})

    def stop_at_7(row):  # checkpoints after episodes 3 and 6: resume from 6, redo 7..10
        if row["episode"] == 7:
            raise Interrupt

    broken = tmp_path / "broken"
    with pytest.raises(Interrupt):
        execute_run(config, broken, {}, on_episode=stop_at_7)
    assert not (broken / "summary.json").exists() and (broken / "checkpoint.npz").exists()
    assert [r["episode"] for r in store.read_jsonl(broken / "episodes.jsonl")] == list(range(6))
    seen = []
    resumed = execute_run(config, broken, {}, on_episode=lambda r: seen.append(r["episode"]))
    assert seen == [6, 7, 8, 9] and resumed["resumed_from_episode"] == 6
    assert not (broken / "checkpoint.npz").exists()

    def q_of(run):
        with np.load(run / "agent.npz") as npz:
            return npz["q"]

    assert np.array_equal(q_of(tmp_path / "whole"), q_of(broken))
    for name in ("episodes.jsonl", "eval.jsonl"):
        assert without_wall(store.read_jsonl(tmp_path / "whole" / name)) == without_wall(
            store.read_jsonl(broken / name))
    assert whole["train"] == resumed["train"] and whole["eval"] == resumed["eval"]


def test_a_resumed_runs_wall_time_counts_the_episodes_its_earlier_attempt_flew(tmp_path):
    """Also for a summary written before it did: the store adds them from the rows."""
    scenario = validate({**TINY, "protocol": {**TINY["protocol"], "trainer": "gymnasium"}})
    spec = next(r for r in expand(scenario) if r.safety == "pure" and r.seed == 0)
    config = resolve(scenario, spec)

    def stop_at_7(row):
        if row["episode"] == 7:
            raise Interrupt

    run = tmp_path / "run"
    with pytest.raises(Interrupt):
        execute_run(config, run, {}, on_episode=stop_at_7)
    resumed = execute_run(config, run, {})
    rows = store.read_jsonl(run / "episodes.jsonl")
    earlier = sum(r["wall_s"] for r in rows[:6])
    assert resumed["resumed_from_episode"] == 6 and earlier > 0
    assert resumed["resumed_wall_time_s"] == pytest.approx(earlier)
    assert resumed["wall_time_s"] > earlier
    assert store.inspect_run(run).summary == store.read_json(run / "summary.json")
    # as an older version wrote it: the completing attempt's time alone
    older = {k: v for k, v in resumed.items() if k != "resumed_wall_time_s"}
    older["wall_time_s"] = resumed["wall_time_s"] - earlier
    store.write_json(run / "summary.json", older)
    read = store.inspect_run(run).summary
    assert read["wall_time_s"] == pytest.approx(resumed["wall_time_s"])
    assert read["resumed_wall_time_s"] == pytest.approx(earlier)
    whole = execute_run(config, tmp_path / "whole", {})
    assert whole["resumed_wall_time_s"] == 0.0


def test_a_changed_config_in_the_same_store_is_an_error(tmp_path):
    scenario = validate({**TINY, "agents": [{"name": "q", "kind": "tabular"}],
                         "protocol": {**TINY["protocol"], "train_seeds": [0]}})
    assert run_scenarios([scenario], tmp_path, 1, quiet())[0] == 0
    changed = validate({**TINY, "agents": [{"name": "q", "kind": "tabular"}],
                        "protocol": {**TINY["protocol"], "train_seeds": [0], "episodes": 11}})
    from scenarios.config.schema import ScenarioError

    with pytest.raises(ScenarioError, match="another config"):
        run_scenarios([changed], tmp_path, 1, quiet())


def test_cli_runs_a_scenario_file_in_a_process_pool(tmp_path):
    other = validate({**TINY, "name": "other", "log": {"telemetry": "none"},
                      "agents": [{"name": "q-other", "kind": "tabular", "safety": ["pure"]}],
                      "protocol": {**TINY["protocol"], "train_seeds": [0], "episodes": 4,
                                   "greedy_last": 1, "decay_at": []}})
    assert run_scenarios([other], tmp_path / "res", 1, quiet())[0] == 0  # another scenario
    scenario = tmp_path / "pool.yaml"
    scenario.write_text(yaml.safe_dump({**TINY, "name": "pool", "log": {"telemetry": "none"}}))
    proc = subprocess.run(
        [sys.executable, "-m", "scenarios.cli", "run", str(scenario), "--workers", "2",
         "--results", str(tmp_path / "res"), "--set", "protocol.episodes=4",
         "--set", "protocol.greedy_last=1", "--set", "protocol.decay_at=[]"],
        capture_output=True, text=True, cwd=tmp_path, check=False, timeout=120,
        env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"},
    )
    assert proc.returncode == 0, proc.stderr + proc.stdout
    runs = sorted(p for p in (tmp_path / "res").iterdir() if p.name.startswith("pool"))
    assert len(runs) == 4
    for run in runs:
        summary = json.loads((run / "summary.json").read_text())
        assert summary["config"]["schedule"]["n_episodes"] == 4
        assert summary["files"]["telemetry"] is None
    assert "qpf-backtracking" in proc.stdout  # the final table: this scenario's runs only
    assert "q-other" not in proc.stdout
    # the output is a pipe: a plain progress line at every finished run
    lines = proc.stdout.splitlines()
    for finished in range(1, 5):
        assert any(line.startswith("episodes ") and f"runs {finished}/4" in line
                   for line in lines), proc.stdout


def test_plain_progress_prints_a_line_while_nothing_finishes():
    """Off a terminal, a log shows a long run is alive: the timer prints between runs."""
    import io
    import time

    from scenarios.run.progress import PlainProgress

    buffer = io.StringIO()
    progress = PlainProgress(Console(file=buffer, width=120), interval_s=0.05)
    with progress:
        task = progress.add_task("episodes", total=10, unit="runs", runs="0/2")
        progress.advance(task, 3)
        deadline = time.monotonic() + 30.0
        while not buffer.getvalue() and time.monotonic() < deadline:
            time.sleep(0.01)
        ticked = buffer.getvalue()
        progress.update(task, runs="1/2")
    assert ticked.startswith("episodes 3/10 (30 %), runs 0/2")
    lines = buffer.getvalue().splitlines()
    assert any("runs 1/2" in line for line in lines)


def tiny_dqn(name, safety, episodes=3, duration_s=2.0, learning_starts=5, buffer_size=100,
             net_arch=(8,), **protocol):
    """A validated one-seed DQN scenario on lti-thesis, small enough for a test."""
    pytest.importorskip("agents.dqn")
    return validate({
        "name": name, "backends": ["lti-thesis"], "task": {"duration_s": duration_s},
        "agents": [{"name": "d", "kind": "dqn",
                    "params": {"learning_starts": learning_starts, "batch_size": 8,
                               "buffer_size": buffer_size, "net_arch": list(net_arch)},
                    "safety": safety}],
        "protocol": {"episodes": episodes, "greedy_every": 0, "greedy_last": 1, "decay_at": [],
                     "train_seeds": [0], "eval_seeds": [5], **protocol},
        "log": {"telemetry": "none"},
    })


def test_dqn_grid_point_runs_end_to_end(tmp_path):
    scenario = tiny_dqn("dqn", ["shield", "q-modifier", "backtracking"])
    status, summaries = run_scenarios([scenario], tmp_path, 1, quiet())
    assert status == 0 and len(summaries) == 3
    by_safety = {s["grid"]["safety"]: s for s in summaries}
    params = {k: s["config"]["agent"]["params"] for k, s in by_safety.items()}
    assert params["shield"]["integration"] == params["backtracking"]["integration"] == "shield"
    assert params["shield"]["field_epsilon_factor"] == 1.0
    assert params["backtracking"]["field_epsilon_factor"] == 0.5
    assert by_safety["backtracking"]["config"]["wrappers"] == by_safety["shield"]["config"][
        "wrappers"]
    assert sorted(by_safety["shield"]["eval"]) == ["off", "on"]
    assert sorted(by_safety["q-modifier"]["eval"]) == ["none"]
    assert (tmp_path / by_safety["shield"]["run_id"] / "agent.zip").exists()


def test_resumed_dqn_run_equals_an_uninterrupted_one(tmp_path):
    scenario = tiny_dqn("dqn-resume", ["shield"], episodes=6, duration_s=4.0, learning_starts=10,
                        buffer_size=500, net_arch=(16,), train_seeds=[3], checkpoint_every=2)
    config = resolve(scenario, next(iter(expand(scenario))))
    whole = execute_run(config, tmp_path / "whole", {})

    def stop_at_3(row):  # checkpoint after episode 1: resume from 2
        if row["episode"] == 3:
            raise Interrupt

    broken = tmp_path / "broken"
    with pytest.raises(Interrupt):
        execute_run(config, broken, {}, on_episode=stop_at_3)
    assert (broken / "checkpoint.npz").exists() and not (broken / "summary.json").exists()
    seen = []
    resumed = execute_run(config, broken, {}, on_episode=lambda r: seen.append(r["episode"]))
    assert seen == [2, 3, 4, 5] and resumed["resumed_from_episode"] == 2
    assert not (broken / "checkpoint.npz").exists()
    for name in ("episodes.jsonl", "eval.jsonl"):
        assert without_wall(store.read_jsonl(tmp_path / "whole" / name)) == without_wall(
            store.read_jsonl(broken / name))
    assert whole["train"] == resumed["train"] and whole["eval"] == resumed["eval"]


def test_a_run_written_before_an_agent_parameter_existed_still_counts(tmp_path):
    scenario = tiny_dqn("dqn-old", ["none"], episodes=2)
    assert run_scenarios([scenario], tmp_path, 1, quiet())[0] == 0
    (run,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    stored = json.loads((run / "config.json").read_text())
    del stored["agent"]["params"]["field_epsilon_factor"]  # as an older version wrote it,
    (run / "config.json").write_text(json.dumps(stored))
    summary = json.loads((run / "summary.json").read_text())
    del summary["sha256"]  # with a summary of no checksums
    (run / "summary.json").write_text(json.dumps(summary))
    stamp = (run / "summary.json").stat().st_mtime_ns
    assert run_scenarios([scenario], tmp_path, 1, quiet())[0] == 0
    assert (run / "summary.json").stat().st_mtime_ns == stamp  # complete: skipped, not redone
    stored["agent"]["params"]["learning_rate"] = 0.5  # a real difference is still refused
    (run / "config.json").write_text(json.dumps(stored))
    from scenarios.config.schema import ScenarioError

    with pytest.raises(ScenarioError, match="another config"):
        run_scenarios([scenario], tmp_path, 1, quiet())


def test_scenario_bins_reach_both_trainers_alike(tmp_path):
    bins = {"lows": [-3.0, -3.0, -1.5, -400.0], "highs": [3.0, 3.0, 1.5, 400.0],
            "counts": [5, 5, 4, 6]}
    tables = {}
    for trainer in ("auto", "gymnasium"):  # auto: the lock-step kernel on lti-thesis
        scenario = validate({
            **TINY, "agents": [{"name": "q", "kind": "tabular", "bins": bins,
                                "safety": ["qpf-backtracking"]}],
            "protocol": {**TINY["protocol"], "train_seeds": [2], "trainer": trainer},
            "log": {"telemetry": "none"},
        })
        assert run_scenarios([scenario], tmp_path / trainer, 1, quiet())[0] == 0
        (run,) = [p for p in (tmp_path / trainer).iterdir() if p.is_dir()]
        config = json.loads((run / "config.json").read_text())
        assert config["wrappers"][-1]["kwargs"]["bins"]["counts"] == [5, 5, 4, 6]
        with np.load(run / "agent.npz") as npz:
            tables[trainer] = npz["q"]
    assert tables["auto"].shape == (5 * 5 * 4 * 6, 11)
    assert np.array_equal(tables["auto"], tables["gymnasium"])
    assert np.any(tables["auto"] != 0.0)


def test_bad_bins_are_a_scenario_error_naming_the_component():
    from scenarios.config.schema import ScenarioError

    with pytest.raises(ScenarioError, match=r"bins: range of obs\[0\] \[-4.0, -5.0\]"):
        validate({**TINY, "agents": [{"name": "q", "kind": "tabular",
                                      "bins": {"lows": [-4], "highs": [-5], "counts": [3]}}]})


# --------------------------------------------------------------------------- rows and checkpoints

GYM = {**TINY, "protocol": {**TINY["protocol"], "trainer": "gymnasium"}}
#: Summary fields that differ between two runs of one config: wall times and the checksums
#: of the files that hold wall times (and of the agent archive, which holds its write time).
UNREPRODUCIBLE = {"wall_time_s", "resumed_wall_time_s", "train_wall_time_s", "sha256"}


def shielded_config():
    scenario = validate(GYM)
    spec = next(r for r in expand(scenario) if r.safety == "qpf-backtracking" and r.seed == 1)
    return resolve(scenario, spec)


def interrupted_at_7(config, run):
    """A run stopped in episode 7: its checkpoint (after episode 6) covers rows 0..5."""
    def stop_at_7(row):
        if row["episode"] == 7:
            raise Interrupt

    with pytest.raises(Interrupt):
        execute_run(config, run, {}, on_episode=stop_at_7)
    assert (run / "checkpoint.npz").exists()


def assert_same_run(whole_dir, whole, other_dir, other):
    """Bit for bit in rows, table and summary, wall times aside."""
    for name in ("episodes.jsonl", "eval.jsonl"):
        assert without_wall(store.read_jsonl(whole_dir / name)) == without_wall(
            store.read_jsonl(other_dir / name))
    with np.load(whole_dir / "agent.npz") as a, np.load(other_dir / "agent.npz") as b:
        assert np.array_equal(a["q"], b["q"])
    assert {k: v for k, v in whole.items() if k not in UNREPRODUCIBLE} == {
        k: v for k, v in other.items() if k not in UNREPRODUCIBLE}
    assert not (other_dir / "checkpoint.npz").exists()


def test_rows_cut_behind_the_checkpoint_redo_the_run_exactly(tmp_path, caplog):
    """Regression: a resume with rows missing exited 0 with those rows' metrics null."""
    config = shielded_config()
    whole = execute_run(config, tmp_path / "whole", {})
    broken = tmp_path / "broken"
    interrupted_at_7(config, broken)
    rows = store.read_jsonl(broken / "episodes.jsonl")
    store.write_jsonl(broken / "episodes.jsonl", rows[:4])  # the checkpoint covers 6
    resumed = execute_run(config, broken, {})
    assert "episodes.jsonl lacks 2 of the 6 rows its checkpoint covers" in caplog.text
    assert resumed["resumed_from_episode"] == 0  # trained again from the start
    assert all(r["q_rmse_deg_s"] is not None for r in store.read_jsonl(broken / "episodes.jsonl"))
    assert_same_run(tmp_path / "whole", whole, broken, resumed)


def test_a_changed_row_behind_the_checkpoint_redoes_the_run(tmp_path, caplog):
    config = shielded_config()
    whole = execute_run(config, tmp_path / "whole", {})
    broken = tmp_path / "broken"
    interrupted_at_7(config, broken)
    rows = store.read_jsonl(broken / "episodes.jsonl")
    rows[2]["return"] += 1.0
    store.write_jsonl(broken / "episodes.jsonl", rows)
    resumed = execute_run(config, broken, {})
    assert "does not hold the checkpoint's row of episode 2" in caplog.text
    assert_same_run(tmp_path / "whole", whole, broken, resumed)


def test_rows_lost_after_the_final_checkpoint_redo_the_run(tmp_path, monkeypatch, caplog):
    """The gap between the last checkpoint and the final write: no episode is left to run."""
    from agents.tabular import TabularAgent

    config = shielded_config()
    whole = execute_run(config, tmp_path / "whole", {})
    broken = tmp_path / "broken"
    save = TabularAgent.save

    def killed(self, path):
        raise Interrupt

    monkeypatch.setattr(TabularAgent, "save", killed)
    with pytest.raises(Interrupt):  # training done, its final checkpoint written
        execute_run(config, broken, {})
    monkeypatch.setattr(TabularAgent, "save", save)
    assert len(store.read_jsonl(broken / "episodes.jsonl")) == 10  # rows precede it
    store.write_jsonl(broken / "episodes.jsonl", store.read_jsonl(broken / "episodes.jsonl")[:9])
    resumed = execute_run(config, broken, {})
    assert "does not hold the checkpoint's row of episode 9" in caplog.text
    assert_same_run(tmp_path / "whole", whole, broken, resumed)


@pytest.mark.parametrize("damage", ["truncated", "empty", "garbage"])
def test_a_damaged_checkpoint_redoes_the_run(tmp_path, caplog, damage):
    """Regression: a truncated checkpoint blocked its run for good."""
    config = shielded_config()
    whole = execute_run(config, tmp_path / "whole", {})
    broken = tmp_path / "broken"
    interrupted_at_7(config, broken)
    data = (broken / "checkpoint.npz").read_bytes()
    (broken / "checkpoint.npz").write_bytes(
        {"truncated": data[: len(data) // 2], "empty": b"", "garbage": b"not an archive"}[damage])
    resumed = execute_run(config, broken, {})
    (line,) = [r.getMessage() for r in caplog.records]
    assert f"{broken}: checkpoint.npz cannot be restored" in line
    assert "training it again from episode 0" in line and "pickle" not in line
    assert_same_run(tmp_path / "whole", whole, broken, resumed)


def test_a_truncated_episodes_file_redoes_the_run(tmp_path, caplog):
    config = shielded_config()
    whole = execute_run(config, tmp_path / "whole", {})
    broken = tmp_path / "broken"
    interrupted_at_7(config, broken)
    text = (broken / "episodes.jsonl").read_text()
    (broken / "episodes.jsonl").write_text(text[: len(text) - 40])  # half a last line
    resumed = execute_run(config, broken, {})
    assert "episodes.jsonl is unreadable (JSONDecodeError" in caplog.text
    assert_same_run(tmp_path / "whole", whole, broken, resumed)


def test_dqn_rows_cut_behind_the_checkpoint_redo_the_run_exactly(tmp_path, caplog):
    scenario = tiny_dqn("dqn-cut", ["shield"], episodes=6, duration_s=4.0, learning_starts=10,
                        buffer_size=500, net_arch=(16,), train_seeds=[3], checkpoint_every=2)
    config = resolve(scenario, next(iter(expand(scenario))))
    whole = execute_run(config, tmp_path / "whole", {})

    def stop_at_5(row):  # checkpoint after episode 4 covers rows 0..3
        if row["episode"] == 5:
            raise Interrupt

    broken = tmp_path / "broken"
    with pytest.raises(Interrupt):
        execute_run(config, broken, {}, on_episode=stop_at_5)
    store.write_jsonl(broken / "episodes.jsonl", store.read_jsonl(broken / "episodes.jsonl")[:1])
    resumed = execute_run(config, broken, {})
    assert "episodes.jsonl lacks 3 of the 4 rows" in caplog.text
    for name in ("episodes.jsonl", "eval.jsonl"):
        assert without_wall(store.read_jsonl(tmp_path / "whole" / name)) == without_wall(
            store.read_jsonl(broken / name))
    assert {k: v for k, v in whole.items() if k not in UNREPRODUCIBLE} == {
        k: v for k, v in resumed.items() if k not in UNREPRODUCIBLE}
