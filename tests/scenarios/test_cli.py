import statistics
import subprocess
import sys

import pytest

from scenarios.bench.timing import run_aircraft_benchmarks
from scenarios.cli import main


def test_trim_prints_both_pitch_modes(capsys):
    assert main(["trim", "--vt", "500", "--h", "10000"]) == 0
    out = capsys.readouterr().out
    assert "direct" in out and "fbw" in out
    assert "3.2497" in out  # the refined trim alpha at 500 ft/s, 10 000 ft (FGTrim: 3.2514)


def test_linearize_shows_the_thesis_model_and_its_quirks(capsys):
    assert main(["linearize", "--vt", "500", "--h", "10000"]) == 0
    out = capsys.readouterr().out
    assert "thesis eq. (6-1)" in out
    assert "quirk: altitude row uses 900 ft/s" in out


def test_linearize_elsewhere_says_there_is_no_thesis_model(capsys):
    assert main(["linearize", "--vt", "700", "--h", "15000"]) == 0
    assert "no model at 700 ft/s @ 15000 ft" in capsys.readouterr().out


def test_impossible_trim_is_a_clean_user_error():
    proc = subprocess.run(
        [sys.executable, "-m", "scenarios.cli", "trim", "--vt", "100", "--h", "45000"],
        capture_output=True, text=True, check=False,
    )
    assert proc.returncode == 2
    assert "100 ft/s @ 45000 ft" in proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""


def test_negative_airspeed_names_the_value(capsys):
    assert main(["trim", "--vt", "-3"]) == 2
    assert "vt_fps=-3.0" in capsys.readouterr().err


def test_bench_measures_every_row_against_raw_jsbsim():
    results = run_aircraft_benchmarks(repeats=1, batch_sizes=(1, 8))
    names = [r.name for r in results]
    assert names[0].startswith("jsbsim raw") and len(results) == 4
    raw, backend = results[0], results[1]
    # No bound on the ratio itself: it is a timing, and the compiled frames can outrun the
    # raw loop's Python ``for``. One repeat makes the median ratio the plain quotient.
    assert backend.reference == raw.name and backend.ratio > 0
    assert backend.ratio == pytest.approx(backend.rate * 24 / raw.rate)
    assert all(r.rate > 0 for r in results)


def test_jsbsim_env_bench_measures_the_bare_env_against_raw_jsbsim_at_each_rate():
    from scenarios.bench.timing import run_jsbsim_env_benchmarks

    results = run_jsbsim_env_benchmarks(repeats=1, episode_steps=10)
    labels = ["120 Hz", "120 Hz, moderate turbulence", "60 Hz", "60 Hz, moderate turbulence"]
    assert [r.name for r in results] == [name for label, substeps in zip(
        labels, (24, 24, 12, 12), strict=True) for name in (
            f"jsbsim raw fdm.run() at {label} (env's model)",
            f"jsbsim raw fdm.run() at {label}, elevator command set each step",
            f"jsbsim backend step alone at {label}",
            f"jsbsim env, bare, {label} ({substeps} frames a step)")]
    for first, substeps in zip(range(0, 16, 4), (24, 24, 12, 12), strict=True):
        raw, commanded, backend, env = results[first:first + 4]
        assert commanded.reference == raw.name and commanded.unit == "iterations/s"
        assert backend.reference == raw.name and backend.unit == "iterations/s"
        assert backend.ratio == pytest.approx(backend.rate / raw.rate)
        assert env.reference == raw.name and env.unit == "env steps/s"
        assert env.ratio == pytest.approx(env.rate * substeps / raw.rate) and env.ratio > 0


def test_the_jsbgym_rows_are_left_out_without_jsbgym_and_timed_with_it(monkeypatch):
    """jsbgym is no dependency: without it ``bench`` has no rows for it, and with it (where
    installed) the same ratio as the bare env's, against its own raw loop."""
    import importlib.util

    from scenarios.bench import timing

    find_spec = importlib.util.find_spec
    monkeypatch.setattr(timing.importlib.util, "find_spec",
                        lambda name, *a: None if name == "jsbgym" else find_spec(name, *a))
    assert timing.run_jsbgym_benchmarks(repeats=1, episode_steps=5) == []
    monkeypatch.undo()
    if find_spec("jsbgym") is None:
        return
    raw, env = timing.run_jsbgym_benchmarks(repeats=1, episode_steps=5)
    assert env.reference == raw.name and env.unit == "env steps/s"
    assert env.ratio == pytest.approx(env.rate * 12 / raw.rate) and env.ratio > 0


def test_a_ratio_is_taken_within_each_repeat_so_a_slow_moment_falls_on_both_loops():
    """The machine runs at half speed from the fourth repeat on, and in two repeats before
    that the env loop met a slow moment its raw loop did not. Three repeats' own ratios are
    0.9; the ratio of the two medians sets slow env loops against fast raw ones.
    """
    from scenarios.bench.timing import median_ratio

    raw = [100.0, 100.0, 100.0, 50.0, 50.0]
    env = [90.0, 45.0, 45.0, 45.0, 45.0]
    assert median_ratio(env, raw) == pytest.approx(0.9)
    assert statistics.median(env) / statistics.median(raw) == pytest.approx(0.45)
    with pytest.raises(ValueError):
        median_ratio([1.0], [1.0, 2.0])


def test_env_bench_compares_the_full_stack_with_the_bare_env():
    from scenarios.bench.timing import run_env_benchmarks

    results = run_env_benchmarks(repeats=1, backends=("lti-thesis",), vector_batch=8)
    bare, stacked, vector = results
    assert stacked.reference == bare.name and stacked.ratio == stacked.rate / bare.rate
    assert vector.unit == "aircraft-steps/s" and vector.rate > 0


def test_learner_bench_times_early_learning_and_the_whole_protocol():
    from agents.schedule import Schedule
    from scenarios.bench.learners import run_learner_benchmarks

    protocol = Schedule(n_episodes=3, greedy_every=2, greedy_last=1, decay_at=(1,))
    gym, early, protocol_rate, wall = run_learner_benchmarks(
        batch_sizes=(2,), episodes_per_repeat=1, gym_episodes=1, repeats=1,
        protocol_learners=2, protocol_repeats=1, protocol=protocol)
    assert early.reference == gym.name and early.ratio == early.rate / gym.rate
    assert wall.unit == "s" and "3-episode thesis protocol x 2 learners" in wall.name
    # one repeat: the rate is the protocol's learner-steps over its wall, a whole number of
    # steps, at most 2 learners x 3 x 500 (an episode that leaves the envelope is shorter)
    steps = protocol_rate.rate * wall.rate
    assert abs(steps - round(steps)) < 1e-6 and 0 < round(steps) <= 2 * 3 * 500


def test_bench_rejects_a_repeat_count_below_one(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["bench", "--repeats", "0"])
    assert exit_info.value.code == 2
    assert "--repeats: '0': expected an integer >= 1" in capsys.readouterr().err


def _out_defaults():
    """(command, --out default) of every sub-command that has an --out option."""
    import argparse

    from scenarios.cli import build_parser

    parser = build_parser()
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    for name, command in sub.choices.items():
        for action in command._actions:
            if "--out" in action.option_strings:
                yield name, action.default


@pytest.mark.parametrize("command, default", list(_out_defaults()))
def test_no_command_writes_into_the_committed_results_by_default(command, default):
    """Without --out or --publish every report goes beside its store (results/reports).

    ``None``: the command puts it beside the store it read (``reports/`` there); a fixed
    default must be under ``results/reports`` (git-ignored), never a committed folder.
    """
    from pathlib import Path

    if command == "site":  # --out is required: there is no default to go astray
        assert default is None
        return
    assert default is None or Path(default).is_relative_to("results/reports"), default


def test_each_command_is_routed_to_the_module_that_registers_it():
    import argparse
    import importlib

    from scenarios.cli import COMMAND_MODULES

    registered = {}
    for module in set(COMMAND_MODULES.values()):
        sub = argparse.ArgumentParser().add_subparsers()
        importlib.import_module(module).register(sub)
        registered.update(dict.fromkeys(sub.choices, module))
    assert registered == COMMAND_MODULES


@pytest.mark.parametrize(("argv", "loaded", "not_loaded"), [
    (["run", "missing.yaml"], "scenarios.run.runner", "scenarios.report.site"),
    (["trim", "--vt", "-3"], None, "scenarios.run.runner"),
])
def test_a_command_loads_its_own_module_and_no_other_command(argv, loaded, not_loaded, tmp_path):
    """``flightbench run bad.yaml`` answers without importing every command's libraries; the
    check runs in a fresh interpreter, where nothing is imported yet."""
    script = (f"import sys\nfrom scenarios.cli import main\nstatus = main({argv!r})\n"
              f"print(status, {loaded!r} in sys.modules if {loaded!r} else True, "
              f"{not_loaded!r} in sys.modules)")
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          cwd=tmp_path, check=False)
    assert proc.stdout.split() == ["2", "True", "False"], proc.stderr


def test_help_and_an_unknown_command_list_every_command(capsys):
    from scenarios.cli import COMMAND_MODULES

    with pytest.raises(SystemExit):
        main(["no-such-command"])
    err = capsys.readouterr().err
    assert all(command in err for command in [*COMMAND_MODULES, "trim", "bench"])
