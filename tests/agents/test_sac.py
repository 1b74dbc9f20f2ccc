"""SAC agent: learning on the continuous F-16 task, storage, resume, executed actions, config."""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
import yaml
from stable_baselines3.common.env_checker import check_env

from agents import Agent, SACConfig, SB3AlgorithmAgent, Schedule
from agents.sac.algorithm import ActionScaling, NormalisedActions
from envs import F16PitchTrackEnv
from envs.wrappers import PotentialFieldWrapper, RewardShaping

LIMIT = 0.75  # the continuous env's elevator bound, degrees about trim
#: Cheap settings for tests that need a trained network but not a good one.
QUICK = dict(learning_starts=30, batch_size=16, buffer_size=2000, net_arch=(16, 16))


def f16(duration_s: float = 20.0) -> F16PitchTrackEnv:
    return F16PitchTrackEnv(backend="lti-thesis", task={"duration_s": duration_s},
                            continuous=True)


def schedule(n: int, greedy_last: int = 0, greedy_every: int = 0) -> Schedule:
    return Schedule(n_episodes=n, greedy_every=greedy_every, greedy_last=greedy_last, decay_at=())


def greedy_q_rmse(policy, seeds=range(1000, 1005)) -> float:
    """Mean over episodes of the RMS pitch-rate error (obs[2], deg/s) of ``policy``."""
    env = f16()
    rmse = []
    for seed in seeds:
        obs, info = env.reset(seed=seed)
        errors = []
        while True:
            obs, _, terminated, truncated, info = env.step(policy(obs, info))
            errors.append(obs[2])
            if terminated or truncated:
                break
        rmse.append(float(np.sqrt(np.mean(np.square(errors)))))
    return float(np.mean(rmse))


# ----------------------------------------------------------------------------- learning


def test_sac_beats_random_and_holding_trim_on_the_lti_task():
    # Measured (lti-thesis, 900 ft/s, 20 000 ft, 20 s episodes, eval seeds 1000-1004): the
    # uniformly random elevator gives a greedy q RMSE of 2.01 deg/s, holding trim 1.24. After
    # these 15 episodes (1500 steps, 300 of them random warm-up) SAC's greedy policy scored
    # 0.12, 0.18, 0.18 deg/s for training seeds 0, 1, 2. The threshold, half of holding trim
    # (0.62), leaves 0.5 deg/s of slack for seed 0; an agent that does not learn fails it
    # (checked with learning_rate = 1e-9: 1.26 deg/s, no better than holding trim).
    agent = SB3AlgorithmAgent(SACConfig(learning_starts=300))
    history = agent.train(f16(), schedule(15, greedy_last=1), seed=0)
    assert len(history) == 15 and all(m.length == 100 for m in history)
    rng = np.random.default_rng(0)
    random_policy = greedy_q_rmse(lambda o, i: rng.uniform(-LIMIT, LIMIT, 1))
    hold_trim = greedy_q_rmse(lambda o, i: np.zeros(1))
    trained = greedy_q_rmse(lambda o, i: agent.act(o))
    assert trained < 0.5 * hold_trim < random_policy, (trained, hold_trim, random_policy)


def test_training_runs_the_schedule_and_is_an_agent():
    agent = SB3AlgorithmAgent(SACConfig(**QUICK))
    history = agent.train(f16(2.0), schedule(4, greedy_last=1, greedy_every=2), seed=0)
    assert isinstance(agent, Agent)
    assert [(m.episode, m.greedy, m.length) for m in history] == [
        (0, False, 10), (1, True, 10), (2, False, 10), (3, True, 10)]
    # Stochastic episodes record the entropy coefficient alpha (SB3's learnt one starts at 1).
    assert history[0].epsilon == 1.0 and history[1].epsilon == 0.0
    assert agent.model.num_timesteps == 20  # greedy episodes store and learn nothing


def test_same_seed_gives_identical_actions_and_other_seeds_differ():
    obs = f16().reset(seed=3)[0]

    def trained(seed: int) -> SB3AlgorithmAgent:
        agent = SB3AlgorithmAgent(SACConfig(**QUICK))
        agent.train(f16(2.0), schedule(6), seed=seed)
        return agent

    a, b, c = trained(0), trained(0), trained(1)
    assert np.array_equal(a.act(obs), b.act(obs))
    assert not np.array_equal(a.act(obs), c.act(obs))


def test_acts_in_the_env_units_within_its_bounds():
    agent = SB3AlgorithmAgent(SACConfig(**QUICK))
    agent.train(f16(2.0), schedule(3), seed=0)
    env = f16()
    obs, _ = env.reset(seed=0)
    for greedy in (True, False):
        action = agent.act(obs, greedy=greedy)
        assert action.shape == (1,) and env.action_space.contains(action.astype(np.float32))
    assert agent.model.action_space == gym.spaces.Box(-1.0, 1.0, (1,), np.float32)


@pytest.mark.parametrize("normalise", [True, False])
def test_sac_flies_either_action_space_and_needs_a_box(normalise: bool):
    agent = SB3AlgorithmAgent(SACConfig(**QUICK, normalise_actions=normalise))
    agent.train(f16(2.0), schedule(2), seed=0)
    expected = (gym.spaces.Box(-1.0, 1.0, (1,), np.float32) if normalise
                else f16().action_space)
    assert agent.model.action_space == expected
    discrete = F16PitchTrackEnv(backend="lti-thesis", task={"duration_s": 2.0})
    with pytest.raises(ValueError, match="Box action space.*Continuous"):
        SB3AlgorithmAgent(SACConfig(**QUICK)).train(discrete, schedule(1), seed=0)


def test_action_scaling_maps_the_unit_box_onto_the_env_bounds_and_back():
    scaling = ActionScaling.of(f16().action_space)
    agent = np.array([-1.0, -0.5, 0.0, 1.0])
    env = scaling.to_env(agent)
    np.testing.assert_allclose(env, [-LIMIT, -LIMIT / 2, 0.0, LIMIT])
    np.testing.assert_allclose(scaling.to_agent(env), agent)
    np.testing.assert_allclose(scaling.to_env([2.0]), [LIMIT])  # clipped to [-1, 1] first
    with pytest.raises(ValueError, match="bounded Box"):
        ActionScaling.of(gym.spaces.Discrete(3))


def test_check_env_accepts_the_normalised_env_without_warnings():
    # Unnormalised, SB3's checker asks for a symmetric, normalised Box: [-0.75, 0.75] is not.
    with pytest.warns(UserWarning, match="normali"):
        check_env(f16(2.0))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(NormalisedActions(f16(2.0)))


# ----------------------------------------------------------------------------- executed actions


class ClampingFilter(gym.Wrapper):
    """A stand-in safety filter: flies the elevator clamped to ``[-bound, bound]`` and says so."""

    def __init__(self, env: gym.Env, bound: float) -> None:
        super().__init__(env)
        self.bound = bound

    def step(self, action: Any):
        proposed = np.asarray(action, dtype=np.float64).reshape(-1)
        executed = np.clip(proposed, -self.bound, self.bound)
        obs, r, term, trunc, info = self.env.step(executed.astype(np.float32))
        info["filter"] = {"proposed": proposed.tolist(), "executed": executed.tolist(),
                          "intervened": bool(not np.array_equal(proposed, executed))}
        return obs, r, term, trunc, info


@pytest.mark.parametrize("normalise", [True, False])
def test_replay_buffer_stores_the_executed_action(normalise: bool):
    bound = 0.3
    agent = SB3AlgorithmAgent(SACConfig(**QUICK, normalise_actions=normalise))
    agent.train(ClampingFilter(f16(2.0), bound), schedule(5), seed=0)
    model = agent.model
    stored = model.replay_buffer.actions[:model.replay_buffer.pos].reshape(-1)
    # SB3 stores actions in [-1, 1] either way; the env's bound 0.3 deg is 0.4 there.
    edge = bound / LIMIT
    assert np.abs(stored).max() <= edge + 1e-6
    assert np.isclose(np.abs(stored), edge, atol=1e-6).any()  # clamped proposals were stored
    assert model.replaced_actions > 0
    plain = SB3AlgorithmAgent(SACConfig(**QUICK, normalise_actions=normalise))
    plain.train(f16(2.0), schedule(5), seed=0)
    assert plain.model.replaced_actions == 0
    assert np.abs(plain.model.replay_buffer.actions).max() > edge  # without it they are not


# ----------------------------------------------------------------------------- storage


@pytest.mark.parametrize("config", [dict(), dict(normalise_actions=False),
                                    dict(ent_coef=0.2)])
def test_save_and_load_act_identically(tmp_path: Path, config: dict):
    agent = SB3AlgorithmAgent(SACConfig(**QUICK, **config))
    agent.train(f16(2.0), schedule(5), seed=0)
    path = tmp_path / "agent.npz"
    agent.save(path)
    assert [p.name for p in tmp_path.iterdir()] == ["agent.npz"]  # no temporary left behind
    state = np.random.get_state()[1].copy(), th.get_rng_state()
    loaded = SB3AlgorithmAgent.load(path)
    assert np.array_equal(np.random.get_state()[1], state[0])
    assert th.equal(th.get_rng_state(), state[1])
    env = f16()
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        assert np.array_equal(loaded.act(obs), agent.act(obs))
    for a, b in zip(agent.model.policy.parameters(), loaded.model.policy.parameters(),
                    strict=True):
        assert th.equal(a, b)
    assert loaded.entropy_coefficient() == agent.entropy_coefficient()
    assert loaded.model.num_timesteps == agent.model.num_timesteps


def test_one_loader_reads_dqn_and_sac_files_and_refuses_a_foreign_one(tmp_path: Path):
    from agents import DQNConfig
    from agents.base import StoredFileError

    dqn = SB3AlgorithmAgent(DQNConfig(learning_starts=5, batch_size=8, net_arch=(8,)))
    dqn.train(F16PitchTrackEnv(backend="lti-thesis", task={"duration_s": 1.0}), schedule(1),
              seed=0)
    path = tmp_path / "agent.npz"
    dqn.save(path)
    loaded = SB3AlgorithmAgent.load(path)  # the same class stores both presets
    assert loaded.config == dqn.config and loaded.config.algo == "DQN"
    path.write_bytes(b"not a zip")
    with pytest.raises(StoredFileError, match=str(path)):
        SB3AlgorithmAgent.load(path)


class Interrupt(Exception):
    pass


def test_resumed_sac_run_is_bit_identical_to_an_uninterrupted_one(tmp_path: Path):
    # Potential-based shaping over the field, greedy episodes in between, learning from the
    # second episode on: every generator the run owns must resume (NumPy's replay sampling,
    # torch's policy noise, the action space's warm-up, the env's resets).
    cfg = SACConfig(**{**QUICK, "learning_starts": 50}, integration="potential")
    sched = schedule(8, greedy_last=1, greedy_every=3)

    def stack():
        return RewardShaping(PotentialFieldWrapper(f16(6.0)), mode="potential", k=0.1,
                             gamma=cfg.gamma)

    whole = SB3AlgorithmAgent(cfg)
    expected = whole.train(stack(), sched, seed=4)

    def stop_at_5(m):  # checkpoints after episodes 1 and 3: resume from 4, redo 4..7
        if m.episode == 5:
            raise Interrupt

    path = tmp_path / "checkpoint.npz"
    with pytest.raises(Interrupt):
        SB3AlgorithmAgent(cfg).train(stack(), sched, seed=4, callback=stop_at_5,
                                     checkpoint_path=path, checkpoint_every=2)
    seen = []
    resumed = SB3AlgorithmAgent(cfg)
    history = resumed.train(stack(), sched, seed=4, callback=lambda m: seen.append(m.episode),
                            checkpoint_path=path, checkpoint_every=2)
    assert seen == [4, 5, 6, 7]
    assert history == expected
    assert len({m.episode_return for m in expected}) == len(expected)  # nothing degenerate
    for a, b in zip(whole.model.policy.parameters(), resumed.model.policy.parameters(),
                    strict=True):
        assert th.equal(a, b)
    assert th.equal(whole.model.log_ent_coef, resumed.model.log_ent_coef)
    assert whole.model.replay_buffer.pos == resumed.model.replay_buffer.pos
    assert whole.model.num_timesteps == resumed.model.num_timesteps
    assert whole.model._n_updates == resumed.model._n_updates > 0


def test_sac_checkpoint_of_another_config_is_refused(tmp_path: Path):
    path = tmp_path / "checkpoint.npz"
    SB3AlgorithmAgent(SACConfig(**QUICK)).train(f16(2.0), schedule(2), seed=0, checkpoint_path=path)
    with pytest.raises(ValueError, match="config="):
        SB3AlgorithmAgent(SACConfig(**{**QUICK, "tau": 0.5})).train(f16(2.0), schedule(2), seed=0,
                                                          checkpoint_path=path)


def test_shaping_integration_needs_shaping_in_the_env():
    with pytest.raises(ValueError, match="shaping"):
        SB3AlgorithmAgent(SACConfig(**QUICK, integration="potential")).train(f16(2.0), schedule(1),
                                                                    seed=0)


# ----------------------------------------------------------------------------- config


def test_config_round_trip_and_unknown_keys():
    cfg = SACConfig(tau=0.02, net_arch=[32], ent_coef=0.1)
    assert SACConfig.from_dict(cfg.to_dict()) == cfg
    assert cfg.net_arch == (32,)
    with pytest.raises(ValueError, match="unknown SAC config keys"):
        SACConfig.from_dict({"taus": 0.1})


@pytest.mark.parametrize(("field", "value"), [
    ("learning_rate", 0.0), ("tau", 0.0), ("tau", 1.5), ("gamma", 1.1), ("batch_size", 0),
    ("buffer_size", True), ("learning_starts", -1), ("ent_coef", "auto_0.1"),
    ("ent_coef", -1.0), ("target_entropy", float("nan")), ("normalise_actions", "yes"),
    ("net_arch", [0]), ("obs_scale", [0.0]), ("integration", "shield"), ("torch_threads", 0),
])
def test_bad_config_values_raise_naming_the_value(field: str, value: object):
    with pytest.raises(ValueError, match=field):
        SACConfig(**{field: value})


# ----------------------------------------------------------------------------- scenarios


def sac_scenario(**params: Any) -> dict:
    return {
        "name": "sac", "backends": ["lti-thesis"], "task": {"duration_s": 1.0},
        "agents": [{"name": "s", "kind": "sac", "params": params,
                    "safety": ["none", "shaping"]}],
        "protocol": {"episodes": 2, "greedy_every": 0, "greedy_last": 1, "decay_at": [],
                     "train_seeds": [0], "eval_seeds": [5], "checkpoint_every": 1},
        "log": {"telemetry": "none"},
    }


def test_a_sac_run_resolves_to_the_continuous_env_and_its_integration():
    from scenarios.config.schema import expand, validate
    from scenarios.run.configs import build_agent, build_env, resolve

    scenario = validate(sac_scenario(learning_starts=5, batch_size=8))
    configs = {spec.safety: resolve(scenario, spec) for spec in expand(scenario)}
    assert set(configs) == {"none", "shaping"}
    for safety, config in configs.items():
        assert config["env"]["continuous"] is True
        assert config["agent"]["params"]["integration"] == {"none": "none",
                                                            "shaping": "potential"}[safety]
        assert isinstance(build_agent(config), SB3AlgorithmAgent)
        assert isinstance(build_env(config).action_space, gym.spaces.Box)
    layers = [layer["wrapper"] for layer in configs["shaping"]["wrappers"]]
    assert layers == ["PotentialFieldWrapper", "RewardShaping"]
    assert configs["shaping"]["wrappers"][1]["kwargs"]["mode"] == "potential"
    assert configs["none"]["wrappers"] == []


def test_the_shipped_sac_scenario_validates():
    from scenarios.config.schema import expand, load_scenario

    scenario = load_scenario(Path(__file__).resolve().parents[2]
                             / "scenarios" / "sac-nominal.yaml")
    assert scenario.preset == "benchmark"
    kinds = {(spec.kind, spec.safety) for spec in expand(scenario)}
    assert {("sac", "none"), ("sac", "shaping")} <= kinds


@pytest.mark.parametrize(("params", "text"), [
    ({"tau": 2.0}, "tau"), ({"normalise_actions": "maybe"}, "normalise_actions"),
    ({"taus": 0.1}, "taus"), ({"buffer_size": 10**11}, "buffer_size"),
])
def test_flightbench_run_refuses_a_bad_sac_value_in_one_line(tmp_path, capsys, params, text):
    from scenarios import cli

    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(sac_scenario(**params)))
    status = cli.main(["run", str(path), "--results", str(tmp_path / "res")])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1, err
    assert "bad.yaml" in err[0] and text in err[0] and "Traceback" not in err[0]
    assert not (tmp_path / "res").exists()
