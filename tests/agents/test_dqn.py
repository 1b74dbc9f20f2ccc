"""DQN agent: learning on the F-16 task, shield replay, Q-value modifier, storage, config."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th

from agents import Agent, DQNConfig, SB3AlgorithmAgent, Schedule
from agents.base import StoredFileError
from agents.dqn.policies import ModifiedDQNPolicy
from envs import F16PitchTrackEnv
from envs.wrappers import BacktrackingShield, PotentialFieldWrapper, RewardShaping

N_ACTIONS = 11


def f16(duration_s: float = 20.0) -> F16PitchTrackEnv:
    return F16PitchTrackEnv(backend="lti-thesis", task={"duration_s": duration_s})


def schedule(n: int, greedy_last: int = 0, greedy_every: int = 0) -> Schedule:
    return Schedule(n_episodes=n, greedy_every=greedy_every, greedy_last=greedy_last, decay_at=())


def greedy_return(policy, seeds=range(1000, 1010), duration_s: float = 20.0) -> np.ndarray:
    env = f16(duration_s)
    returns = []
    for seed in seeds:
        obs, info = env.reset(seed=seed)
        total = 0.0
        while True:
            obs, r, terminated, truncated, info = env.step(policy(obs, info))
            total += r
            if terminated or truncated:
                break
        returns.append(total)
    return np.array(returns)


#: Cheap settings for tests that need a trained network but not a good one.
QUICK = dict(learning_starts=50, batch_size=16, target_update_interval=50)


# ----------------------------------------------------------------------------- learning


def test_dqn_beats_random_and_holding_trim_on_the_lti_task():
    # Measured (lti-thesis, 900 ft/s, 20 000 ft, 20 s episodes, eval seeds 1000-1009): the
    # uniformly random policy scores -654 per episode; holding trim, the best constant level,
    # -209 (levels 4 and 6: -613, -689); the untrained network's greedy policy -385 to -3025
    # over training seeds 0-4. After these 150 episodes (15 000 steps) DQN's greedy policy
    # scored -121, -120, -98 for training seeds 0, 1, 2. The thresholds leave 230 and 88 of
    # slack for seed 0; an agent that does not learn fails both (checked with lr = 1e-9).
    cfg = DQNConfig(learning_rate=3e-3, gamma=0.98, learning_starts=500,
                    target_update_interval=250, exploration_fraction=0.3)
    agent = SB3AlgorithmAgent(cfg)
    history = agent.train(f16(), schedule(150), seed=0)
    assert len(history) == 150 and all(m.length == 100 for m in history)
    rng = np.random.default_rng(0)
    random_policy = greedy_return(lambda o, i: int(rng.integers(N_ACTIONS))).mean()
    hold_trim = greedy_return(lambda o, i: N_ACTIONS // 2).mean()
    trained = greedy_return(lambda o, i: agent.act(o)).mean()
    assert trained > random_policy + 300.0, (trained, random_policy)
    assert trained > hold_trim, (trained, hold_trim)


def test_training_runs_the_schedule_episode_by_episode():
    agent = SB3AlgorithmAgent(DQNConfig(**QUICK))
    seen = []
    sched = schedule(6, greedy_last=1, greedy_every=3)  # greedy: episodes 2 and 5
    history = agent.train(f16(2.0), sched, seed=3, callback=seen.append)
    assert seen == history
    assert [m.episode for m in history] == list(range(6))
    assert [m.greedy for m in history] == [False, False, True, False, False, True]
    assert all(m.length == 10 and m.truncated and m.termination == "time" for m in history)
    assert all(m.epsilon == 0.0 for m in history if m.greedy)
    # Only the training episodes step SB3 or fill its buffer; greedy ones learn nothing.
    assert agent.model.num_timesteps == 40 and agent.model.replay_buffer.pos == 40
    # The default linear schedule: eps falls over the first 30 % of the episodes.
    eps = [m.epsilon for m in history if not m.greedy]
    assert eps[0] == 1.0 and eps[-1] == pytest.approx(0.05)
    assert isinstance(agent, Agent)


def test_thesis_exploration_schedule_uses_the_schedule_decays():
    agent = SB3AlgorithmAgent(DQNConfig(**QUICK, exploration_schedule="thesis",
                               exploration_initial_eps=0.1))
    sched = Schedule(n_episodes=4, greedy_every=0, greedy_last=0, decay_at=(2,))
    history = agent.train(f16(1.0), sched, seed=0)
    assert [m.epsilon for m in history] == [0.1, 0.1, 0.05, 0.05]


def test_same_seed_gives_identical_greedy_actions_and_other_seeds_differ():
    probes = [f16().reset(seed=s)[0] for s in range(20)]

    def actions(seed: int) -> list[int]:
        agent = SB3AlgorithmAgent(DQNConfig(**QUICK))
        agent.train(f16(4.0), schedule(6), seed=seed)
        return [agent.act(o) for o in probes], agent.q_values(probes[0])

    (a, qa), (b, qb), (_, qc) = actions(5), actions(5), actions(6)
    assert a == b and np.array_equal(qa, qb)
    assert not np.array_equal(qa, qc)


# ----------------------------------------------------------------------------- shield


class Recorder(gym.Wrapper):
    """Outermost runner layer: remembers the reward and the shield report of every step."""

    def __init__(self, env):
        super().__init__(env)
        self.steps = []

    def step(self, action):
        out = self.env.step(action)
        self.steps.append((out[1], dict(out[4]["shield"])))
        return out


def test_replay_buffer_stores_executed_actions_and_penalty_rows():
    env = Recorder(BacktrackingShield(PotentialFieldWrapper(f16(30.0)), penalty=7.5))
    # learning_starts beyond the run: every action is a uniform draw, so the aircraft wanders
    # off and the shield has work; 3 episodes of 150 steps.
    agent = SB3AlgorithmAgent(DQNConfig(integration="shield", learning_starts=10_000))
    history = agent.train(env, schedule(4, greedy_last=1), seed=1)
    n_train = sum(m.length for m in history if not m.greedy)
    train_steps = env.steps[:n_train]  # the greedy episode came last and stored nothing

    expected_actions, expected_rewards, is_penalty = [], [], []
    for reward, shield in train_steps:
        expected_actions.append(shield["executed"])
        expected_rewards.append(reward)
        is_penalty.append(False)
        if shield["intervened"]:
            expected_actions.append(shield["proposed"])
            expected_rewards.append(reward - 7.5)
            is_penalty.append(True)
    interventions = sum(s["intervened"] for _, s in train_steps)
    assert interventions >= 10  # measured 40 for this seed
    assert interventions == sum(m.interventions for m in history if not m.greedy)
    assert any(s["executed"] != s["proposed"] for _, s in train_steps)

    buf = agent.model.replay_buffer
    n = buf.pos
    assert n == n_train + interventions == len(expected_actions)
    assert agent.model.penalty_rows == interventions
    np.testing.assert_array_equal(buf.actions[:n, 0, 0], expected_actions)
    np.testing.assert_allclose(buf.rewards[:n, 0], np.float32(expected_rewards), rtol=1e-6)
    # A penalty row repeats the (s, s', done) of the executed row before it.
    penalty_rows = np.flatnonzero(is_penalty)
    for k in penalty_rows:
        np.testing.assert_array_equal(buf.observations[k], buf.observations[k - 1])
        np.testing.assert_array_equal(buf.next_observations[k], buf.next_observations[k - 1])
        assert buf.dones[k, 0] == buf.dones[k - 1, 0]
    # Consecutive ordinary rows chain: s' of one is s of the next (within an episode).
    ordinary = np.setdiff1d(np.arange(n), penalty_rows)
    for k0, k1 in zip(ordinary[:20], ordinary[1:21], strict=True):
        np.testing.assert_array_equal(buf.next_observations[k0], buf.observations[k1])


@pytest.mark.parametrize("in_greedy", [True, False])
def test_a_shield_off_in_greedy_episodes_never_intervenes_there(in_greedy: bool):
    shield = BacktrackingShield(PotentialFieldWrapper(f16(30.0)), in_greedy=in_greedy)
    agent = SB3AlgorithmAgent(DQNConfig(integration="shield", learning_starts=10_000))
    history = agent.train(shield, schedule(6, greedy_last=1, greedy_every=2), seed=1)
    greedy = [m.interventions for m in history if m.greedy]
    exploring = [m.interventions for m in history if not m.greedy]
    assert len(greedy) >= 2 and sum(exploring) > 0
    assert history[-2].greedy is False and history[-2].interventions > 0  # back on after
    if in_greedy:
        assert sum(greedy) > 0  # the untrained greedy policy does need the shield
    else:
        assert greedy == [0] * len(greedy)
    assert shield.enabled


def test_shield_integration_needs_a_shield_in_the_env():
    agent = SB3AlgorithmAgent(DQNConfig(integration="shield", **QUICK))
    with pytest.raises(ValueError, match="shield"):
        agent.train(PotentialFieldWrapper(f16(1.0)), schedule(1), seed=0)
    agent = SB3AlgorithmAgent(DQNConfig(integration="rpf", **QUICK))
    with pytest.raises(ValueError, match="shaping"):
        agent.train(f16(1.0), schedule(1), seed=0)
    shaped = RewardShaping(PotentialFieldWrapper(f16(1.0)), mode="rpf", k=0.1)
    assert len(agent.train(shaped, schedule(1), seed=0)) == 1


# ----------------------------------------------------------------------------- Q-modifier


def test_modified_network_subtracts_exactly_k_q_times_the_field():
    n_state = 6
    space = gym.spaces.Box(-np.inf, np.inf, shape=(n_state + N_ACTIONS,), dtype=np.float32)
    th.manual_seed(0)
    policy = ModifiedDQNPolicy(space, gym.spaces.Discrete(N_ACTIONS), lambda _: 1e-3,
                               net_arch=[16], k_q=0.7)
    rng = np.random.default_rng(0)
    state = rng.normal(size=(4, n_state))
    field = rng.uniform(0.0, 40.0, size=(4, N_ACTIONS))
    obs = th.as_tensor(np.hstack([state, field]), dtype=th.float32)
    net = policy.q_net
    with th.no_grad():
        raw, modified = net.raw(obs), net(obs)
        np.testing.assert_allclose((raw - modified).numpy(), 0.7 * field, rtol=1e-5, atol=1e-5)
        # Q_theta does not see the field; the target network is modified the same way.
        other = th.as_tensor(np.hstack([state, 2 * field]), dtype=th.float32)
        np.testing.assert_array_equal(net.raw(other).numpy(), raw.numpy())
        target = policy.q_net_target
        np.testing.assert_allclose((target.raw(obs) - target(obs)).numpy(), 0.7 * field,
                                   rtol=1e-5, atol=1e-5)
        with net.modifier_off():
            np.testing.assert_array_equal(net(obs).numpy(), raw.numpy())
        # Greedy actions follow Q~: vetoing each state's raw favourite moves the choice.
        best = raw.argmax(dim=1)
        veto = np.zeros_like(field)
        veto[np.arange(4), best.numpy()] = 1000.0
        vetoed = th.as_tensor(np.hstack([state, veto]), dtype=th.float32)
        chosen = policy._predict(vetoed)
        second = raw.clone()
        second[th.arange(4), best] = -th.inf
        assert th.equal(chosen, second.argmax(dim=1))
        assert not th.equal(chosen, best)


def test_q_modifier_agent_reads_the_field_from_info_and_changes_its_action():
    env = PotentialFieldWrapper(f16(2.0))
    agent = SB3AlgorithmAgent(DQNConfig(integration="q-modifier", k_q=0.5, **QUICK))
    agent.train(env, schedule(3), seed=0)
    obs, info = env.reset(seed=9)
    zero = {"apf_per_action": np.zeros(N_ACTIONS)}
    u = np.linspace(0.0, 20.0, N_ACTIONS)
    shifted = agent.q_values(obs, zero) - agent.q_values(obs, {"apf_per_action": u})
    np.testing.assert_allclose(shifted, 0.5 * u, rtol=1e-5, atol=1e-4)
    free = agent.act(obs, info=zero)
    veto = np.zeros(N_ACTIONS)
    veto[free] = 1e3
    assert agent.act(obs, info={"apf_per_action": veto}) != free
    with pytest.raises(ValueError, match="apf_per_action"):
        agent.act(obs)
    with pytest.raises(ValueError, match="apf_per_action"):
        SB3AlgorithmAgent(DQNConfig(integration="q-modifier", **QUICK)).train(f16(1.0),
                                                                               schedule(1), 0)


# ----------------------------------------------------------------------------- storage


@pytest.mark.parametrize("integration", ["none", "q-modifier"])
def test_save_and_load_reproduce_greedy_actions(tmp_path: Path, integration: str):
    env = PotentialFieldWrapper(f16(4.0))
    agent = SB3AlgorithmAgent(DQNConfig(integration=integration, k_q=0.3, **QUICK))
    agent.train(env, schedule(4), seed=2)
    probes = []
    for s in range(15):
        obs, info = env.reset(seed=s)
        for _ in range(s % 5):
            obs, _, _, _, info = env.step(s % N_ACTIONS)
        probes.append((obs, info))
    path = tmp_path / "dqn.zip"
    agent.save(path)
    assert [p.name for p in tmp_path.iterdir()] == ["dqn.zip"]  # no temporary left behind
    loaded = SB3AlgorithmAgent.load(path)
    assert loaded.config == agent.config
    assert [loaded.act(o, info=i) for o, i in probes] == [agent.act(o, info=i) for o, i in probes]
    np.testing.assert_array_equal(loaded.q_values(*probes[3]), agent.q_values(*probes[3]))


def test_load_rejects_a_foreign_file(tmp_path: Path):
    path = tmp_path / "x.zip"
    path.write_bytes(b"not a zip")
    with pytest.raises(StoredFileError, match=f"{path} is not a SB3 agent file"):
        SB3AlgorithmAgent.load(path)
    write_npz(path, x=np.zeros(2))
    with pytest.raises(StoredFileError, match="lacks the members"):
        SB3AlgorithmAgent.load(path)
    with pytest.raises(ValueError, match="no model"):
        SB3AlgorithmAgent(DQNConfig()).act(np.zeros(6, dtype=np.float32))


def write_npz(path: Path, **arrays: np.ndarray) -> None:
    with open(path, "wb") as fh:  # np.savez would add ".npz" to the name
        np.savez(fh, **arrays)


def stored_members(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as npz:
        return {name: npz[name] for name in npz.files}


def model_snapshot(agent: SB3AlgorithmAgent) -> dict:
    """What SB3 learns and counts, as comparable values."""
    model = agent.model
    optimizer = model.policy.optimizer.state_dict()
    return {
        "params": [p.detach().clone() for p in model.policy.state_dict().values()],
        "moments": [t.clone() for s in optimizer["state"].values() for t in s.values()],
        "counters": (model.num_timesteps, model._n_calls, model._n_updates, model._episode_num,
                     model.exploration_rate, model.penalty_rows),
    }


def assert_same_model(a: SB3AlgorithmAgent, b: SB3AlgorithmAgent) -> None:
    sa, sb = model_snapshot(a), model_snapshot(b)
    assert sa["counters"] == sb["counters"]
    for key in ("params", "moments"):
        assert len(sa[key]) == len(sb[key]) > 0
        assert all(th.equal(x, y) for x, y in zip(sa[key], sb[key], strict=True))


def test_load_restores_the_stored_model_and_leaves_the_process_generators(tmp_path: Path):
    agent = SB3AlgorithmAgent(DQNConfig(**{**QUICK, "learning_starts": 10}))
    agent.train(f16(2.0), schedule(3), seed=1)
    path = tmp_path / "agent.zip"
    agent.save(path)
    before = (th.get_rng_state(), np.random.get_state()[1].copy())
    loaded = SB3AlgorithmAgent.load(path)
    assert th.equal(th.get_rng_state(), before[0])
    assert np.array_equal(np.random.get_state()[1], before[1])
    assert_same_model(agent, loaded)
    assert loaded.model.observation_space == agent.model.observation_space
    assert loaded.model.action_space == agent.model.action_space


def test_load_refuses_a_file_that_does_not_fit_its_network(tmp_path: Path):
    agent = SB3AlgorithmAgent(DQNConfig(**QUICK))
    agent.train(f16(2.0), schedule(1), seed=1)
    path = tmp_path / "agent.zip"
    agent.save(path)
    clean = stored_members(path)
    meta = json.loads(str(clean["meta"]))
    for change, message in [
        ({"config": {**meta["config"], "params": {**meta["config"]["params"],
                                                   "policy_kwargs": {"net_arch": [16]}}}},
         "size mismatch"),
        ({"obs_scale": [1.0, 2.0, 3.0]}, "obs_scale of 3 entries"),
        ({"config": {**meta["config"], "mechanisms": {"q-modifier": {}}}},
         "n_apf=11 do not fit"),
        ({"model": {**meta["model"], "num_timesteps": "many"}}, "num_timesteps"),
        ({"format": "flightbench.dqn/2"}, "has format 'flightbench.dqn/2'"),
    ]:
        write_npz(path, **{**clean, "meta": np.array(json.dumps({**meta, **change}))})
        with pytest.raises(StoredFileError, match=message):
            SB3AlgorithmAgent.load(path)
    write_npz(path, **{**clean, "observation_low": clean["observation_low"].astype(np.float64)})
    with pytest.raises(StoredFileError, match="float32"):
        SB3AlgorithmAgent.load(path)


def test_checkpoint_restores_sb3_s_counters_optimiser_and_buffer_exactly(tmp_path: Path):
    path = tmp_path / "checkpoint.npz"
    cfg = DQNConfig(**{**QUICK, "buffer_size": 50})  # 4 x 30 steps: the buffer wraps
    whole = SB3AlgorithmAgent(cfg)
    history = whole.train(f16(6.0), schedule(4), seed=2, checkpoint_path=path)
    resumed = SB3AlgorithmAgent(cfg)  # the checkpoint of the finished protocol: nothing left to run
    assert resumed.train(f16(6.0), schedule(4), seed=2, checkpoint_path=path) == history
    assert_same_model(whole, resumed)
    a, b = whole.model.replay_buffer, resumed.model.replay_buffer
    assert a.full and b.full and a.pos == b.pos
    for name in ("observations", "next_observations", "actions", "rewards", "dones"):
        assert np.array_equal(getattr(a, name), getattr(b, name))


# ----------------------------------------------------------------------------- config


def test_config_round_trip_and_unknown_keys():
    cfg = DQNConfig(net_arch=[32, 32], obs_scale=[1, 2, 3, 4, 5, 6], integration="shield")
    assert cfg.net_arch == (32, 32) and cfg.obs_scale == (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
    assert DQNConfig.from_dict(cfg.to_dict()) == cfg
    assert DQNConfig.from_dict(DQNConfig(obs_scale=None).to_dict()).obs_scale is None
    with pytest.raises(ValueError, match="learning_rat"):
        DQNConfig.from_dict({"learning_rat": 1e-3})


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("learning_rate", 0.0),
        ("gamma", 1.5),
        ("buffer_size", 0),
        ("batch_size", True),
        ("train_freq", 2.5),
        ("learning_starts", -1),
        ("exploration_fraction", 0.0),
        ("exploration_final_eps", float("nan")),
        ("integration", "qpf"),
        ("exploration_schedule", "cosine"),
        ("k_q", -1.0),
        ("apf_cap", float("inf")),
        ("net_arch", (64, 0)),
        ("obs_scale", (1.0, -2.0)),
        ("torch_threads", 0),
        ("field_epsilon_factor", 1.5),
    ],
)
def test_bad_config_values_raise_naming_the_value(field: str, value: object):
    with pytest.raises(ValueError, match=field) as err:
        DQNConfig(**{field: value})
    assert repr(value) in str(err.value) or str(value) in str(err.value)


def test_obs_scale_must_match_the_observation():
    agent = SB3AlgorithmAgent(DQNConfig(obs_scale=(1.0, 2.0), **QUICK))
    with pytest.raises(ValueError, match="obs_scale"):
        agent.train(f16(1.0), schedule(1), seed=0)


def test_learn_steps_is_sb3s_step_budget_protocol():
    agent = SB3AlgorithmAgent(DQNConfig(**QUICK, exploration_fraction=0.5))
    seen = []
    history = agent.learn_steps(f16(2.0), 205, seed=0, callback=seen.append)
    assert seen == history and len(history) == 20  # the unfinished 21st is not reported
    # SB3 collects whole train_freq rollouts: 205 rounds up to 52 x 4 steps.
    assert agent.model.num_timesteps == 208 and not any(m.greedy for m in history)
    eps = [m.epsilon for m in history]
    assert eps[0] == 1.0 and eps == sorted(eps, reverse=True) and eps[-1] == pytest.approx(0.05)
    with pytest.raises(ValueError, match="total_timesteps"):
        agent.learn_steps(f16(2.0), 0, seed=0)


class AlternatingField(gym.Env):
    """Constant observation; the field is present on odd steps. Records (field, action)."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = gym.spaces.Discrete(7)

    def __init__(self) -> None:
        self.t, self.log = 0, []

    def _info(self) -> dict:
        return {"apf": float(self.t % 2)}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(2, np.float32), self._info()

    def step(self, action):
        self.log.append((self._info()["apf"] > 0, int(action)))
        self.t += 1
        return np.zeros(2, np.float32), 0.0, False, self.t >= 300, self._info()


@pytest.mark.parametrize("factor", [0.0, 1.0])
def test_field_epsilon_factor_scales_exploration_only_inside_the_field(factor: float):
    # ε = 1 throughout and no gradient step within the episode: outside the field every
    # action is random; inside it, factor 0 leaves only the (fixed) greedy action.
    env = AlternatingField()
    cfg = DQNConfig(obs_scale=None, learning_starts=0, train_freq=1000,
                    exploration_schedule="thesis", exploration_initial_eps=1.0,
                    field_epsilon_factor=factor)
    agent = SB3AlgorithmAgent(cfg)
    agent.train(env, schedule(1), seed=0)
    inside = {a for present, a in env.log if present}
    outside = {a for present, a in env.log if not present}
    assert len(env.log) == 300 and len(outside) == 7
    assert len(inside) == (1 if factor == 0.0 else 7)
    # act() reads the field from the info it is given
    obs = np.zeros(2, np.float32)
    acted = {agent.act(obs, greedy=False, info={"apf": 2.0}) for _ in range(60)}
    assert len(acted) == (1 if factor == 0.0 else 7)
    assert len({agent.act(obs, greedy=False, info={"apf": 0.0}) for _ in range(60)}) == 7


def test_field_epsilon_factor_needs_the_field_in_info():
    cfg = DQNConfig(field_epsilon_factor=0.5, learning_starts=0)
    with pytest.raises(ValueError, match="apf"):
        SB3AlgorithmAgent(cfg).train(f16(2.0), schedule(1), seed=0)


class Interrupt(Exception):
    pass


def test_resumed_dqn_run_is_bit_identical_to_an_uninterrupted_one(tmp_path: Path):
    # The shield with random overrides and a halved ε in the field: every generator the run
    # owns (NumPy's, torch's, the action space's, the env's and the shield's) must resume.
    cfg = DQNConfig(integration="shield", field_epsilon_factor=0.5, learning_starts=30,
                    batch_size=8, train_freq=2, target_update_interval=25, buffer_size=2000,
                    exploration_schedule="thesis", exploration_initial_eps=0.6)
    sched = schedule(8, greedy_last=1, greedy_every=3)

    def stack():
        return BacktrackingShield(PotentialFieldWrapper(f16(30.0)), override="random")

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
    assert sum(m.interventions for m in expected) > 0  # the shield's generator was used
    for a, b in zip(whole.model.policy.parameters(), resumed.model.policy.parameters(),
                    strict=True):
        assert th.equal(a, b)
    assert whole.model.replay_buffer.pos == resumed.model.replay_buffer.pos
    assert whole.model.num_timesteps == resumed.model.num_timesteps


def test_dqn_checkpoint_of_another_config_is_refused(tmp_path: Path):
    path = tmp_path / "checkpoint.npz"
    agent = SB3AlgorithmAgent(DQNConfig(**QUICK))
    agent.train(f16(2.0), schedule(2), seed=0, checkpoint_path=path)
    with pytest.raises(ValueError, match="seed=0.*seed=1"):
        agent.train(f16(2.0), schedule(2), seed=1, checkpoint_path=path)
