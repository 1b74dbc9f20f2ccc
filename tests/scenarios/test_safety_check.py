import subprocess
import sys

import pytest

from scenarios.cli import main
from scenarios.studies.safety_check import POLICIES, safety_check

#: The conditions of the safety claim: both thesis conditions and one other. The thesis
#: published no model at 700 ft/s, 15 000 ft, so lti-thesis flies only the first two.
CASES = [("lti-thesis", 900.0, 20000.0), ("lti-thesis", 500.0, 10000.0),
         ("lti-jsbsim", 900.0, 20000.0), ("lti-jsbsim", 500.0, 10000.0),
         ("lti-jsbsim", 700.0, 15000.0)]


def test_cli_ends_with_the_out_of_band_count(capsys):
    args = ["safety-check", "--backend", "lti-thesis", "--mechanism", "none", "--policy",
            "random", "--episodes", "2", "--seed", "3"]
    assert main(args) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    result = safety_check("lti-thesis", 900.0, 20000.0, "none", "random", 2, 3)
    assert last == f"out-of-band steps: {result.out_of_band_steps} of {result.steps}"


@pytest.mark.parametrize("policy", POLICIES)
@pytest.mark.parametrize(("backend", "vt", "h"), [CASES[0], CASES[4]])
def test_filter_keeps_every_policy_in_the_band_where_none_does_not(backend, vt, h, policy):
    # a representative subset of the slow grid below, on fewer episodes
    guarded = safety_check(backend, vt, h, "filter", policy, episodes=12, seed=0)
    assert guarded.out_of_band_steps == 0 and guarded.steps == 12 * 500
    assert guarded.no_admissible_steps == 0
    assert safety_check(backend, vt, h, "none", policy, episodes=4, seed=0).out_of_band_steps > 0


def test_filter_keeps_box_actions_in_the_band():
    guarded = safety_check("lti-jsbsim", 500.0, 10000.0, "filter", "adversary", episodes=4,
                           seed=0, continuous=True)
    assert guarded.out_of_band_steps == 0 and guarded.interventions > 0


def test_the_adversary_beats_the_backtracking_shield():
    # the heuristic: any elevator of the right sign counts as recovery
    shielded = safety_check("lti-thesis", 900.0, 20000.0, "backtracking", "adversary", 4, 0)
    assert shielded.out_of_band_steps > 0 and shielded.interventions > 0


def test_u_high_sets_the_shields_override_threshold(capsys):
    # a higher threshold lets the adversary drive the altitude further before the override:
    # measured 284 ft at 30.2 (|h_err| 250 ft) and 532 ft at 35.3 (the band edge), 3 episodes
    args = ("lti-thesis", 900.0, 20000.0, "backtracking", "adversary", 3, 0)
    low, high = safety_check(*args, u_high=30.2), safety_check(*args, u_high=35.3)
    assert low == safety_check(*args)  # the wrapper's default
    assert low.max_abs_h_err_ft < 300.0 < 500.0 < high.max_abs_h_err_ft
    assert main(["safety-check", "--mechanism", "backtracking", "--policy", "adversary",
                 "--episodes", "3", "--u-high", "35.3"]) == 0
    out = capsys.readouterr().out
    assert "u_high 35.3" in out
    assert out.strip().splitlines()[-1] == high.last_line


@pytest.mark.slow
@pytest.mark.parametrize("policy", POLICIES)
@pytest.mark.parametrize(("backend", "vt", "h"), CASES)
def test_filter_zero_out_of_band_over_100_seeds(backend, vt, h, policy):
    guarded = safety_check(backend, vt, h, "filter", policy, episodes=100, seed=0)
    assert guarded.out_of_band_steps == 0 and guarded.no_admissible_steps == 0
    assert safety_check(backend, vt, h, "none", policy, episodes=100, seed=0).out_of_band_steps > 0


@pytest.mark.parametrize(("args", "named"), [
    (["--mechanism", "backtracking", "--actions", "continuous"], "Discrete actions"),
    (["--backend", "lti-thesis", "--vt", "700", "--h", "15000"], "700 ft/s @ 15000 ft"),
    (["--vt", "-5"], "vt_fps=-5.0"),
    (["--margin", "600"], "margin_ft=600.0"),
    (["--margin", "-1"], "--margin -1.0"),
    (["--mechanism", "backtracking", "--u-high", "0"], "--u-high 0.0"),
    (["--mechanism", "filter", "--u-high", "35.3"], "--u-high 35.3 with --mechanism filter"),
])
def test_bad_input_is_one_line_and_exit_status_2(args, named):
    proc = subprocess.run([sys.executable, "-m", "scenarios.cli", "safety-check", "--episodes",
                           "1", *args], capture_output=True, text=True, check=False)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert named in proc.stderr and proc.stdout == ""


def test_bench_times_the_filter_against_the_shield():
    from scenarios.bench.timing import run_safety_benchmarks

    rows = run_safety_benchmarks(repeats=1, backends=("lti-thesis",), box_episodes=1)
    assert [row.reference for row in rows[:2]] == [None, rows[0].name]
    assert all(row.rate > 0 for row in rows) and len(rows) == 4


def test_zero_episodes_is_refused_by_the_parser():
    with pytest.raises(SystemExit) as exc:
        main(["safety-check", "--episodes", "0"])
    assert exc.value.code == 2
