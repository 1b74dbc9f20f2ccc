"""Any agent on the leaderboard: ``kind: external``, ``kind: sb3`` and ``flightbench evaluate``.

The external agent is tests/external_agent_example.py (the README's example); the SB3
algorithm is A2C, a few one-second episodes on lti-thesis.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from agents.base import missing_methods
from scenarios.cli import main
from scenarios.config.schema import ScenarioError, validate
from scenarios.report.leaderboard.aggregate import leaderboard_tables
from scenarios.report.leaderboard.model import Q_RMSE, TRAIN_COST
from tests.external_agent_example import NoSave, ProportionalAgent

pytest.importorskip("stable_baselines3")

EXAMPLE = "tests.external_agent_example:make_agent"
PROTOCOL = {"episodes": 4, "greedy_every": 0, "greedy_last": 1, "decay_at": [],
            "train_seeds": [0], "eval_seeds": [10, 11], "checkpoint_every": 2}


def scenario(agents, name="any"):
    """A tiny scenario mapping: lti-thesis, one-second episodes, one seed."""
    return {"name": name, "backends": ["lti-thesis"], "task": {"duration_s": 1.0},
            "agents": agents, "protocol": PROTOCOL, "log": {"telemetry": "none"}}


def write(tmp_path, agents, name="any"):
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(scenario(agents, name)))
    return path


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """One store holding a tabular, the external and an A2C agent, run through the CLI."""
    tmp = tmp_path_factory.mktemp("any")
    agents = [{"name": "q", "kind": "tabular"},
              {"name": "prop", "kind": "external", "entry_point": EXAMPLE,
               "params": {"gain": 0.5}, "safety": ["none", "backtracking"]},
              {"name": "a2c", "kind": "sb3", "algo": "A2C",
               "params": {"n_steps": 8, "policy_kwargs": {"net_arch": [8]}},
               "safety": ["none", "shaping", "filter"]}]
    path = write(tmp, agents)
    root = tmp / "res"
    assert main(["run", str(path), "--results", str(root), "--workers", "1"]) == 0
    return path, root


def test_external_and_sb3_agents_are_rows_like_the_built_in_ones(store):
    _, root = store
    (table,) = [t for t in leaderboard_tables(root) if t.episodes == 4]
    rows = {(row.agent, row.safety): row for row in table.rows if not row.reference}
    assert set(rows) == {("q", "pure"), ("prop", "none"), ("prop", "backtracking"),
                         ("a2c", "none"), ("a2c", "shaping"), ("a2c", "filter")}
    for key, row in rows.items():
        assert set(row.text) == set(table.columns), key  # every column, like the built-ins
        assert row.episodes == 4, key
        assert row.cells[TRAIN_COST].mean is not None, key
        assert row.cells[Q_RMSE].mean is not None, key
    # With the shield the agent is scored with the mechanism on and off.
    assert rows[("prop", "backtracking")].cells["greedy q RMSE, shield on"].mean is not None
    assert rows[("prop", "none")].cells["greedy q RMSE, shield on"].mean is None


def test_sb3_runs_train_the_algorithm_and_store_it_without_pickle(store):
    _, root = store
    run = root / "any__lti-thesis__vt900-h20000__a2c__none__seed0"
    config = json.loads((run / "config.json").read_text())
    assert config["agent"]["params"] == {  # as written: SB3 adds to its own copy
        "algo": "A2C", "params": {"n_steps": 8, "policy_kwargs": {"net_arch": [8]}},
        "mechanisms": {}, "integration": "none"}
    assert "continuous" not in config["env"]  # A2C takes the discrete levels
    from agents.sb3_generic import SB3AlgorithmAgent

    agent = SB3AlgorithmAgent.load(run / "agent.npz")
    rows = [json.loads(line) for line in (run / "episodes.jsonl").read_text().splitlines()]
    trained = sum(r["length"] for r in rows if not r["greedy"])
    assert agent.model.num_timesteps == trained  # the greedy episode is not learnt from
    assert agent.model._n_updates == trained // 8  # one update per full rollout of n_steps


def test_evaluate_writes_an_evaluated_only_row_without_training_cost(store):
    path, root = store
    run = root / "any__lti-thesis__vt900-h20000__prop__backtracking__seed0"
    assert main(["evaluate", "--run", str(run)]) == 0
    evaluated = root / (run.name + "__evaluated")
    summary = json.loads((evaluated / "summary.json").read_text())
    assert summary["evaluated_only"] is True
    assert summary["train"]["mean_cost"] is None and summary["train_wall_time_s"] is None
    trained = json.loads((run / "summary.json").read_text())
    assert summary["eval"] == trained["eval"]  # the runner's own evaluation, same seeds
    (table,) = [t for t in leaderboard_tables(root) if t.episodes == 4]
    rows = {(row.text["agent"], row.safety): row for row in table.rows}
    row = rows[("prop (evaluated only)", "backtracking")]
    # no training episodes, no training cost: the same greedy scores
    assert row.text["episodes"] == "—" and row.cells[TRAIN_COST].mean is None
    assert row.cells[Q_RMSE].mean == rows[("prop", "backtracking")].cells[Q_RMSE].mean

    # The scenario form: the external agent loaded by its own load from what it saved.
    other = root.parent / "res-eval"
    assert main(["evaluate", str(path), "--agent", "prop", "--checkpoint",
                 str(run / "agent.external"), "--results", str(other)]) == 0
    names = sorted(p.name for p in other.iterdir())
    assert names == ["any__lti-thesis__vt900-h20000__prop__backtracking__seed0__evaluated",
                     "any__lti-thesis__vt900-h20000__prop__none__seed0__evaluated"]


@pytest.mark.parametrize(("entry_point", "says"), [
    ("tests.no_such_module:make_agent", "module 'tests.no_such_module' cannot be imported"),
    ("tests.external_agent_example:no_such_factory", "has no attribute 'no_such_factory'"),
    ("tests.external_agent_example:Q_ERR", "is a int, not callable"),
    ("tests.external_agent_example:make_incomplete_agent", "without method(s) save"),
    ("not an entry point", "expected 'package.module:factory'"),
])
def test_a_bad_entry_point_is_refused_before_anything_is_written(tmp_path, capsys,
                                                                  entry_point, says):
    path = write(tmp_path, [{"name": "mine", "kind": "external", "entry_point": entry_point}])
    assert main(["run", str(path), "--results", str(tmp_path / "res")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and says in err
    assert "agents[0].entry_point" in err and str(path) in err
    if "save" in says:
        assert "'mine'" in err and entry_point in err
    assert not (tmp_path / "res").exists()


def test_a_bad_sb3_argument_or_algorithm_is_refused_before_training(tmp_path, capsys):
    path = write(tmp_path, [{"name": "ppo", "kind": "sb3", "algo": "PPO",
                             "params": {"n_stpes": 64}}])
    assert main(["run", str(path), "--results", str(tmp_path / "res")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "agents[0].params.n_stpes" in err and "n_steps" in err
    assert not (tmp_path / "res").exists()
    path = write(tmp_path, [{"name": "x", "kind": "sb3", "algo": "PPOO"}])
    assert main(["run", str(path), "--results", str(tmp_path / "res")]) == 2
    err = capsys.readouterr().err
    assert "agents[0].algo" in err and "PPO" in err and "A2C" in err and "SAC" in err
    assert not (tmp_path / "res").exists()


def test_mechanisms_that_need_internals_are_refused_where_the_algorithm_lacks_them():
    def check(algo, safety):
        validate(scenario([{"name": "a", "kind": "sb3", "algo": algo, "safety": [safety]}]))

    check("DQN", "shield")  # DQN replays the shield's rows
    check("PPO", "backtracking")  # the shield as a wrapper: any discrete algorithm
    check("SAC", "filter")
    check("DQN", "q-modifier")  # the modifier subclasses DQN's Q-network
    with pytest.raises(ScenarioError, match=r"agents\[0\]\.safety\[0\].*internals.*PPO"):
        check("PPO", "shield")
    with pytest.raises(ScenarioError, match=r"agents\[0\]\.safety\[0\].*q-modifier.*A2C"):
        check("A2C", "q-modifier")
    with pytest.raises(ScenarioError, match="discrete levels"):
        check("SAC", "backtracking")  # SAC flies continuous actions
    with pytest.raises(ScenarioError, match="continuous actions"):
        validate(scenario([{"name": "e", "kind": "external", "entry_point": EXAMPLE,
                            "actions": "continuous", "safety": ["backtracking"]}]))


def test_a_mechanism_the_algorithm_lacks_is_refused_naming_file_key_and_fit(tmp_path, capsys):
    path = write(tmp_path, [{"name": "ppo", "kind": "sb3", "algo": "PPO",
                             "mechanisms": {"episode-epsilon": {"schedule": "thesis"}}}])
    assert main(["run", str(path), "--results", str(tmp_path / "res")]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and "agents[0].mechanisms.episode-epsilon" in err
    assert "ε-greedy algorithms" in err and "DQN" in err and "not for PPO" in err
    assert not (tmp_path / "res").exists()
    for mechanisms, message in [({"episode-epsilon": {"schedule": "cosine"}}, "cosine"),
                                ({"field-epsilon": {"facter": 0.5}}, "facter"),
                                ({"replay": {}}, "unknown")]:
        with pytest.raises(ScenarioError, match=message):
            validate(scenario([{"name": "dqn", "kind": "sb3", "algo": "DQN",
                                "mechanisms": mechanisms}]))


@pytest.mark.parametrize(("kind", "safety"), [("dqn", "q-modifier"), ("dqn", "backtracking"),
                                              ("sac", "filter")])
def test_the_dqn_and_sac_kinds_are_presets_of_sb3(kind, safety):
    # kind: sb3 with the preset's algorithm, arguments and mechanisms written out is the
    # same agent, run for run: the same config reaches the one agent, and the same rows.
    from agents.dqn import DQNConfig
    from agents.sac import SACConfig
    from agents.schedule import Schedule
    from scenarios.config.schema import expand
    from scenarios.run.configs import build_agent, build_env, resolve

    params = {"learning_starts": 15, "batch_size": 8, "buffer_size": 300}
    preset = (DQNConfig if kind == "dqn" else SACConfig)(**params).to_sb3()
    mechanisms = {**preset.mechanisms, "q-modifier": {"k_q": 0.5}}
    if safety == "backtracking":
        mechanisms["field-epsilon"] = {"factor": 0.5}  # what kind dqn's backtracking sets
    if kind == "sac":
        mechanisms.pop("q-modifier")
    s = validate(scenario([
        {"name": "preset", "kind": kind, "safety": [safety],
         "params": {**params, **({"k_q": 0.5} if kind == "dqn" else {})}},
        {"name": "written", "kind": "sb3", "algo": preset.algo, "safety": [safety],
         "params": preset.params, "mechanisms": mechanisms}]))
    histories, configs = [], []
    for spec in expand(s):
        config = resolve(s, spec)
        agent = build_agent(config)
        configs.append(agent.config)
        histories.append(agent.train(build_env(config), Schedule(4, 2, 1, ()), seed=5))
    # the integrations name the same wrappers; kind: sb3's backtracking has no replay of its
    # own, so the preset's shield rows come from its mechanisms either way
    assert configs[0].mechanisms == configs[1].mechanisms
    assert configs[0].params == configs[1].params and configs[0].algo == configs[1].algo
    assert histories[0] == histories[1]
    assert sum(m.length for m in histories[0]) > 0


def test_the_readme_table_of_mechanisms_is_the_one_the_declarations_give():
    pytest.importorskip("sb3_contrib")  # the README lists sb3-contrib's algorithms too
    from agents.sb3_algorithms import mechanism_table

    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text(encoding="utf-8")
    begin, end = "<!-- mechanism-table: begin -->\n", "\n<!-- mechanism-table: end -->"
    assert readme[readme.index(begin) + len(begin):readme.index(end)] == mechanism_table()


def test_continuous_algorithms_fly_the_continuous_env():
    from scenarios.config.schema import expand
    from scenarios.run.configs import resolve

    s = validate(scenario([{"name": "td3", "kind": "sb3", "algo": "TD3"},
                           {"name": "ppo", "kind": "sb3", "algo": "PPO",
                            "actions": "continuous"},
                           {"name": "a2c", "kind": "sb3", "algo": "A2C"}]))
    continuous = {spec.agent: resolve(s, spec)["env"].get("continuous", False)
                  for spec in expand(s)}
    assert continuous == {"td3": True, "ppo": True, "a2c": False}


def test_a_zoo_params_file_is_read_as_data(tmp_path):
    zoo = tmp_path / "a2c.yml"
    zoo.write_text("F16PitchTrack-v0:\n  n_timesteps: 1e6\n  n_envs: 1\n  normalize: false\n"
                   "  n_steps: 16\n  policy_kwargs: \"dict(net_arch=[8, 8], ortho_init=False)\"\n")
    path = tmp_path / "s.yaml"
    agent = {"name": "a2c", "kind": "sb3", "algo": "A2C", "params_file": "a2c.yml",
             "params": {"n_steps": 8}}
    path.write_text(yaml.safe_dump(scenario([agent])))
    from scenarios.config.schema import load_scenario

    params = load_scenario(path).agents[0].params
    assert params == {"n_steps": 8, "policy_kwargs": {"net_arch": [8, 8], "ortho_init": False}}
    zoo.write_text("F16PitchTrack-v0:\n  policy_kwargs: \"dict(activation_fn=nn.ReLU)\"\n")
    with pytest.raises(ScenarioError, match=r"params_file.*activation_fn is not a literal"):
        load_scenario(path)


def test_the_protocol_check_names_what_is_missing():
    assert missing_methods(ProportionalAgent()) == []
    assert missing_methods(NoSave()) == ["save"]
    assert missing_methods(object()) == ["train", "act", "save", "load"]


def test_an_interrupted_on_policy_run_resumes_to_the_same_history(tmp_path):
    from agents.sb3_generic import SB3AlgorithmAgent, SB3AlgorithmConfig
    from agents.schedule import Schedule
    from envs import F16PitchTrackEnv

    schedule = Schedule(n_episodes=5, greedy_every=2, greedy_last=1, decay_at=())
    config = SB3AlgorithmConfig("PPO", {"n_steps": 16, "batch_size": 8, "n_epochs": 2})

    def train(checkpoint: Path, stop_at: int | None = None):
        env = F16PitchTrackEnv(backend="lti-thesis", task={"duration_s": 1.0})

        def interrupt(m):
            if m.episode == stop_at:
                raise KeyboardInterrupt

        return SB3AlgorithmAgent(config).train(env, schedule, 3, interrupt,
                                               checkpoint_path=checkpoint, checkpoint_every=1)

    whole = train(tmp_path / "whole.npz")
    with pytest.raises(KeyboardInterrupt):
        train(tmp_path / "cut.npz", stop_at=3)  # after the checkpoint of episodes 0-2
    assert train(tmp_path / "cut.npz") == whole


def test_the_shield_integration_replays_the_shield_rows_in_an_off_policy_algorithm():
    from scenarios.config.schema import expand
    from scenarios.run.configs import build_agent, build_env, resolve

    s = validate(scenario([{"name": "dqn", "kind": "sb3", "algo": "DQN",
                            "params": {"learning_starts": 3, "buffer_size": 200},
                            "safety": ["shield"]}]))
    config = resolve(s, expand(s)[0])
    assert config["agent"]["params"]["mechanisms"] == {"shield-replay": {}}
    agent = build_agent(config)
    from agents.schedule import Schedule

    history = agent.train(build_env(config), Schedule(6, 0, 1, ()), 0)
    learnt = sum(m.interventions for m in history if not m.greedy)
    assert learnt > 0  # the test must see the shield act
    # One penalty row per intervention of the learning episodes (DQN's shield-aware rows).
    assert agent.model.penalty_rows == learnt


def test_a_value_the_algorithm_refuses_is_reported_before_training(tmp_path, capsys):
    path = write(tmp_path, [{"name": "ppo", "kind": "sb3", "algo": "PPO",
                             "params": {"n_steps": 8, "batch_size": 1}}])
    assert main(["run", str(path), "--results", str(tmp_path / "res")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "agents[0].params" in err and "PPO refused" in err
    assert not (tmp_path / "res").exists()


@pytest.mark.parametrize("method", ["train", "act", "save", "load"])
def test_the_sb3_agent_and_the_example_take_the_protocols_parameters(method):
    import inspect

    from agents.base import Agent
    from agents.sb3_generic import SB3AlgorithmAgent

    def parameters(function):
        return [(p.name, p.kind, p.default) for p in
                inspect.signature(function).parameters.values() if p.name not in ("self", "cls")]

    for cls in (SB3AlgorithmAgent, ProportionalAgent):
        assert parameters(getattr(cls, method)) == parameters(getattr(Agent, method)), cls
