import json

import pytest
import yaml

from scenarios.cli import main
from scenarios.config.gridworld import STUDIES, load_study, parse_study
from scenarios.errors import UserError
from scenarios.studies.gridworld import sweep_values


def write(tmp_path, data, name="study.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path


def test_shipped_studies_load():
    names = {load_study(p).name for p in sorted(STUDIES.glob("*.yaml"))}
    assert names == {"field-integration", "policies", "softmax-nominal", "sensitivity"}
    study = load_study(STUDIES / "policies.yaml")
    assert study.hyper == {"alpha": 0.8, "gamma": 0.95, "epsilon": 0.1}
    assert len(study.seeds) == 20 and study.schedule.n_episodes == 350
    assert [a.label for a in study.algorithms] == ["qpf-epsilon-greedy", "backtracking",
                                                   "softmax1", "softmax2"]


def test_sweep_values_are_the_open_unit_interval_in_hundredths():
    v = sweep_values(0.01)
    assert len(v) == 99 and v[0] == 0.01 and v[-1] == 0.99 and 0.5 in v


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"name": "x", "colour": 1}, "colour: unknown key"),
        ({"name": "x", "algorithms": ["dqn"]}, "algorithms[0].preset: got 'dqn'"),
        ({"name": "x", "hyper": {"alpha": 2.0}}, "alpha must be in (0.0, 1.0]"),
        ({"name": "x", "algorithms": [{"preset": "qpf", "config": {"gamma": 0.5}}]},
         "put alpha, gamma, epsilon in hyper"),
        ({"name": "x", "algorithms": [{"preset": "qpf", "stack": {"shaping": "bad"}}]},
         "shaping='bad'"),
        ({"name": "x", "map": "missing.txt"}, "cannot read the map"),
        ({"name": "x", "seeds": 0}, "seeds: got 0; expected"),
        ({"name": "x", "sweep": {"step": 0.1}}, "sweep is only for kind: sensitivity"),
        ({"name": "x", "algorithms": ["qpf", "qpf"]}, "expected unique labels"),
    ],
)
def test_bad_study_files_are_user_errors(data, message):
    with pytest.raises(UserError) as excinfo:
        parse_study(data, "s.yaml")
    assert message in str(excinfo.value) and str(excinfo.value).startswith("s.yaml: ")


def test_cli_reports_a_bad_config_without_traceback(tmp_path, capsys):
    path = write(tmp_path, {"name": "x", "kind": "survey"})
    assert main(["gridworld", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "kind: got 'survey'; expected" in err and "Traceback" not in err


def test_cli_runs_a_comparison_and_writes_numbers_and_figures(tmp_path):
    path = write(tmp_path, {"name": "tiny", "seeds": 3, "hyper": {"alpha": 0.9, "gamma": 0.9},
                            "schedule": {"n_episodes": 60, "greedy_last": 10},
                            "collisions_after": 20,
                            "algorithms": ["pure", "qpf", "backtracking"]})
    out = tmp_path / "out"
    assert main(["gridworld", str(path), "--out", str(out)]) == 0
    folder = out / "tiny"
    for name in ("results.json", "config.json", "curves.json", "terminations.png",
                 "rewards.png", "steps.png", "heatmaps.png"):
        assert (folder / name).stat().st_size > 0
    assert (out / "map_thesis14.png").exists()
    results = json.loads((folder / "results.json").read_text())["algorithms"]
    assert set(results) == {"pure", "qpf", "backtracking"}
    assert results["backtracking"]["collisions_total"]["mean"] == 0.0
    assert results["pure"]["collisions_total"]["mean"] > 0.0
    counts = results["pure"]["terminations_training"]
    assert sum(c["mean"] for c in counts.values()) == pytest.approx(50.0)


def test_cli_runs_a_small_sensitivity_sweep_only_when_asked(tmp_path):
    path = write(tmp_path, {"name": "sens", "kind": "sensitivity", "seeds": 2,
                            "schedule": {"n_episodes": 20, "greedy_last": 5},
                            "algorithms": ["pure", "softmax2"],
                            "sweep": {"parameters": ["epsilon"], "step": 0.25}})
    out = tmp_path / "out"
    assert main(["gridworld", str(path), "--out", str(out)]) == 0
    assert not (out / "sens").exists()
    assert main(["gridworld", str(path), "--out", str(out), "--sensitivity"]) == 0
    data = json.loads((out / "sens" / "sensitivity.json").read_text())
    assert data["learners"] == 2 * 3 * 2 and data["wall_time_s"] > 0
    entry = data["results"]["softmax2"]["epsilon"]
    assert entry["values"] == [0.25, 0.5, 0.75]
    # softmax does not read epsilon: the same seeds give the same runs at every value
    assert len(set(entry["reward_per_run"])) == 1
    assert (out / "sens" / "sensitivity_reward.png").exists()


def test_without_out_the_study_goes_to_the_reports_folder_not_the_committed_one(
        tmp_path, monkeypatch):
    path = write(tmp_path, {"name": "tiny", "seeds": 2, "schedule": {"n_episodes": 20,
                                                                     "greedy_last": 5},
                            "algorithms": ["pure"]})
    (tmp_path / "results").mkdir()
    monkeypatch.chdir(tmp_path)
    assert main(["gridworld", str(path)]) == 0
    assert [p.name for p in (tmp_path / "results").iterdir()] == ["reports"]
    assert (tmp_path / "results" / "reports" / "gridworld" / "tiny" / "results.json").is_file()
