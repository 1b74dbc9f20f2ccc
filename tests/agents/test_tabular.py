"""Tabular learners: learning on known MDPs, the APF integrations, schedule and storage."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from agents import Agent, Schedule, TabularAgent, TabularConfig
from agents.tabular.policies import softmax_probabilities
from agents.tabular.updates import Q_LEARNING, SARSA, td_update

# ----------------------------------------------------------------------------- test envs


class ChainEnv(gym.Env):
    """Deterministic chain 0..6, start 3; both ends are terminal.

    Reaching 0 pays +1, reaching 6 pays +10, every other move costs 0.1. With γ = 0.5 the far
    +10 is worth less than the near +1 only from state 1, so the optimal policy is "left in
    state 1, right in 2..5": the learner must get the discounting right, not only the sign.
    """

    n = 7

    def __init__(self) -> None:
        self.observation_space = gym.spaces.Discrete(self.n)
        self.action_space = gym.spaces.Discrete(2)
        self._s = 3

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._s = 3
        return self._s, {}

    def transition(self, s: int, a: int) -> tuple[int, float, bool]:
        s2 = s - 1 if a == 0 else s + 1
        if s2 == 0:
            return s2, 1.0, True
        if s2 == self.n - 1:
            return s2, 10.0, True
        return s2, -0.1, False

    def step(self, action):
        self._s, r, term = self.transition(self._s, int(action))
        return self._s, r, term, False, {}


def value_iteration(env: ChainEnv, gamma: float) -> np.ndarray:
    q = np.zeros((env.n, 2))
    for _ in range(500):
        new = np.zeros_like(q)
        for s in range(1, env.n - 1):
            for a in range(2):
                s2, r, term = env.transition(s, a)
                new[s, a] = r + (0.0 if term else gamma * q[s2].max())
        q = new
    return q


class StubEnv(gym.Env):
    """States 0..horizon, one per step; publishes the infos a test scripts.

    ``info_fn(t, action)`` gives the info of step ``t`` (1-based) for the received action. The
    actions the agent sent are logged in ``self.actions``.
    """

    def __init__(
        self,
        horizon: int = 1,
        n_actions: int = 3,
        reward: float = 1.0,
        reset_info: dict | None = None,
        info_fn: Callable[[int, int], dict] | None = None,
    ) -> None:
        self.observation_space = gym.spaces.Discrete(horizon + 1)
        self.action_space = gym.spaces.Discrete(n_actions)
        self.horizon, self.reward = horizon, reward
        self.reset_info = reset_info or {}
        self.info_fn = info_fn or (lambda t, a: {})
        self.actions: list[int] = []
        self._t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._t = 0
        return 0, dict(self.reset_info)

    def step(self, action):
        self._t += 1
        self.actions.append(int(action))
        info = self.info_fn(self._t, int(action))
        return self._t, self.reward, self._t == self.horizon, False, info


def fixed_eps(n_episodes: int) -> Schedule:
    """Constant ε, no greedy episodes: the exploration the classic comparisons use."""
    return Schedule(n_episodes=n_episodes, greedy_every=0, greedy_last=0, decay_at=())


# ----------------------------------------------------------------------------- learning


def test_q_learning_matches_value_iteration_on_chain():
    env = gym.wrappers.TimeLimit(ChainEnv(), max_episode_steps=50)
    q_star = value_iteration(ChainEnv(), gamma=0.5)
    agent = TabularAgent(TabularConfig(alpha=0.9, gamma=0.5, epsilon=0.5))
    agent.train(env, fixed_eps(300), seed=1)

    inner = slice(1, ChainEnv.n - 1)  # terminal states are never updated
    err = np.abs(agent.q[inner] - q_star[inner]).max()
    assert err < 1e-3, f"max |Q - Q*| = {err}"
    policy = [agent.act(s) for s in range(1, ChainEnv.n - 1)]
    assert policy == [0, 1, 1, 1, 1]
    assert policy == list(q_star[inner].argmax(axis=1))


def greedy_cliff_path(agent: TabularAgent, env: gym.Env) -> list[tuple[int, int]]:
    base = env.unwrapped
    s, path = base.start_state_index, []
    for _ in range(100):
        path.append(np.unravel_index(s, base.shape))
        if s == 47:
            break
        _, s, _, _ = base.P[s][agent.act(s)][0]
    return [(int(r), int(c)) for r, c in path]


def test_cliff_walking_sarsa_safe_q_learning_optimal():
    # Sutton & Barto's example 6.6: fixed ε = 0.1, α = 0.1, γ = 1, five seeds per rule.
    paths, online = {}, {}
    for rule in ("q-learning", "sarsa"):
        paths[rule], online[rule] = [], []
        for seed in range(5):
            env = gym.make("CliffWalking-v1", max_episode_steps=1000)
            agent = TabularAgent(TabularConfig(rule=rule, alpha=0.1, gamma=1.0, epsilon=0.1))
            history = agent.train(env, fixed_eps(1000), seed=seed)
            paths[rule].append(greedy_cliff_path(agent, env))
            online[rule].append(np.mean([m.episode_return for m in history[-200:]]))

    # Off-policy Q-learning learns the optimal path along the cliff edge: 13 steps on row 2.
    for path in paths["q-learning"]:
        assert len(path) - 1 == 13 and {r for r, c in path if 0 < c < 11} == {2}, path

    # On-policy SARSA prices in its own exploration and keeps a row away from the edge.
    # Measured: 5/5 seeds here (18/20 over seeds 0..19), 15-step paths on row 1.
    def safe(path):
        middle = [r for r, c in path if 0 < c < 11]
        return path[-1] == (3, 11) and len(path) - 1 > 13 and max(middle) <= 1

    assert sum(safe(p) for p in paths["sarsa"]) >= 4, paths["sarsa"]
    # While exploring, the safe path pays off: measured -21 (SARSA) against -52 (Q-learning).
    assert np.mean(online["sarsa"]) > np.mean(online["q-learning"]) + 15, online


def test_same_seed_same_table_different_seed_differs():
    def run(seed):
        agent = TabularAgent(TabularConfig(alpha=0.5, gamma=1.0))
        agent.train(gym.make("CliffWalking-v1", max_episode_steps=200), fixed_eps(30), seed)
        return agent.q

    a, b, c = run(7), run(7), run(8)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


# ----------------------------------------------------------------------------- update maths


def test_td_update_targets():
    q = np.array([[0.0, 0.0], [2.0, 4.0]])
    for rule, a_next, expected in [(Q_LEARNING, 0, 0.5 * (1 + 0.9 * 4)), (SARSA, 0, 0.5 * 2.8)]:
        qq = q.copy()
        delta = td_update(qq, 0, 1, 1.0, 1, a_next, False, 0.5, 0.9, rule)
        assert qq[0, 1] == pytest.approx(expected)
        assert delta == pytest.approx(expected / 0.5)
    qq = q.copy()
    td_update(qq, 0, 1, 1.0, 1, 0, True, 0.5, 0.9, Q_LEARNING)
    assert qq[0, 1] == pytest.approx(0.5)  # terminal: no bootstrap


@pytest.mark.parametrize("mode, u_used", [("current", 2.0), ("next", 3.0)])
def test_qpf_subtracts_k_u_right_after_td_update(mode, u_used):
    env = StubEnv(n_actions=1, reset_info={"apf": 2.0}, info_fn=lambda t, a: {"apf": 3.0})
    alpha, k, r = 0.5, 0.1, 1.0
    agent = TabularAgent(TabularConfig(alpha=alpha, qpf=mode, k_qpf=k))
    agent.train(env, fixed_eps(3), seed=0)
    expected = 0.0
    for _ in range(3):
        expected = expected + alpha * (r - expected) - k * u_used
    assert agent.q[0, 0] == pytest.approx(expected, abs=1e-12)
    assert np.all(agent.q[1:] == 0.0)


def test_qpf_without_apf_key_raises():
    agent = TabularAgent(TabularConfig(qpf="current"))
    with pytest.raises(ValueError, match=r"info\['apf'\]"):
        agent.train(StubEnv(), fixed_eps(1), seed=0)


# ----------------------------------------------------------------------------- softmax


def test_softmax_probabilities_match_both_formulas():
    q = np.array([0.3, 0.1, -0.2])
    u = np.array([0.0, 0.05, 0.02])
    tau, k = 0.1, 10.0
    for form, logits in [("softmax1", (q - k * u) / tau), ("softmax2", q / tau - k * u)]:
        expected = np.exp(logits) / np.exp(logits).sum()
        np.testing.assert_allclose(softmax_probabilities(q, tau, k, u, form), expected, rtol=1e-12)
    p1 = softmax_probabilities(q, tau, k, u, "softmax1")
    p2 = softmax_probabilities(q, tau, k, u, "softmax2")
    assert not np.allclose(p1, p2)  # τ ≠ 1: the forms differ
    # Danger lowers the probability: same Q, more U, less likely.
    p = softmax_probabilities(np.zeros(2), 1.0, 1.0, np.array([0.0, 1.0]), "softmax2")
    assert p[0] / p[1] == pytest.approx(np.e)
    # A field equal for every action cancels.
    np.testing.assert_allclose(
        softmax_probabilities(q, tau, k, np.full(3, 0.7), "softmax2"),
        softmax_probabilities(q, tau, 0.0, np.zeros(3), "softmax2"),
    )


@pytest.mark.parametrize("form", ["softmax1", "softmax2"])
def test_agent_samples_softmax_distribution(form):
    agent = TabularAgent(TabularConfig(policy=form, tau=0.5, k_softmax=2.0))
    agent.q = np.array([[0.2, 0.0, 0.1]])
    info = {"apf_per_action": np.array([0.3, 0.0, 0.1])}
    expected = softmax_probabilities(agent.q[0], 0.5, 2.0, info["apf_per_action"], form)
    counts = np.bincount([agent.act(0, greedy=False, info=info) for _ in range(20000)], minlength=3)
    np.testing.assert_allclose(counts / counts.sum(), expected, atol=0.015)
    with pytest.raises(ValueError, match="apf_per_action"):
        agent.act(0, greedy=False, info={})


# ----------------------------------------------------------------------------- backtracking


def shield_info(proposed, executed, intervened, penalty=5.0):
    return {
        "shield": {
            "proposed": proposed,
            "executed": executed,
            "intervened": intervened,
            "penalty": penalty,
            "field_present": True,
        },
        "apf": 1.0,
    }


def test_shield_learns_executed_action_and_penalises_proposed():
    env = StubEnv(
        n_actions=3,
        reset_info={"apf": 1.0},
        info_fn=lambda t, a: shield_info(a, (a + 1) % 3, True),
    )
    agent = TabularAgent(TabularConfig(alpha=1.0, policy="backtracking"))
    history = agent.train(env, fixed_eps(1), seed=0)
    proposed = env.actions[0]
    executed = (proposed + 1) % 3
    other = 3 - proposed - executed
    assert agent.q[0, executed] == pytest.approx(1.0)  # TD update on the executed action
    assert agent.q[0, proposed] == pytest.approx(-5.0)  # penalty on the vetoed one
    assert agent.q[0, other] == 0.0
    assert history[0].interventions == 1


def test_shield_penalty_on_previous_action():
    # Step 1 passes; at step 2 the shield intervenes, and the penalty hits step 1's action.
    def info_fn(t, a):
        return shield_info(a, a if t == 1 else (a + 1) % 3, t == 2)

    env = StubEnv(horizon=2, n_actions=3, reset_info={"apf": 0.0}, info_fn=info_fn)
    agent = TabularAgent(
        TabularConfig(alpha=1.0, gamma=0.5, policy="backtracking", penalty_target="previous")
    )
    agent.train(env, fixed_eps(1), seed=0)
    a0, a1 = env.actions
    assert agent.q[0, a0] == pytest.approx(1.0 - 5.0)
    assert agent.q[1, (a1 + 1) % 3] == pytest.approx(1.0)
    assert agent.q[1, a1] == 0.0


def test_backtracking_halves_epsilon_where_the_field_is_present():
    agent = TabularAgent(TabularConfig(policy="backtracking", epsilon=0.5))
    agent.q = np.array([[1.0, 0.0, 0.0, 0.0]])
    n = 20000

    def off_greedy(info):
        return np.mean([agent.act(0, greedy=False, info=info) != 0 for _ in range(n)])

    # A uniform random action misses the greedy one with probability 3/4.
    assert off_greedy({"apf": 0.0}) == pytest.approx(0.5 * 0.75, abs=0.015)
    assert off_greedy({"apf": 2.0}) == pytest.approx(0.25 * 0.75, abs=0.015)
    field = shield_info(0, 0, False)["shield"]
    assert off_greedy({"shield": field}) == pytest.approx(0.25 * 0.75, abs=0.015)
    with pytest.raises(ValueError, match="backtracking"):
        agent.act(0, greedy=False, info={"cost": 0.0})


def test_episode_metrics_from_info():
    def info_fn(t, a):
        info = shield_info(a, a, t == 2)
        info["cost"] = 1.0 if t >= 2 else 0.0
        if t == 3:
            info["termination"] = "goal"
        return info

    env = StubEnv(horizon=3, reset_info={"apf": 0.0}, info_fn=info_fn, reward=-2.0)
    seen = []
    history = TabularAgent().train(env, fixed_eps(2), seed=0, callback=seen.append)
    assert seen == history
    m = history[0]
    assert (m.episode_return, m.length, m.cost, m.interventions) == (-6.0, 3, 2.0, 1)
    assert (m.terminated, m.truncated, m.termination, m.greedy) == (True, False, "goal", False)


# ----------------------------------------------------------------------------- schedule


def test_schedule_thesis_protocol_boundaries():
    s = Schedule()
    greedy = [k for k in range(s.n_episodes) if s.is_greedy(k)]
    periodic = [k for k in greedy if k < 2700]
    assert periodic == list(range(49, 2700, 50))  # the 50th, 100th, ... episode
    assert [k for k in greedy if k >= 2700] == list(range(2700, 3000))
    assert not s.is_greedy(0) and not s.is_greedy(50) and not s.is_greedy(2698)
    assert s.is_greedy(2700) and s.is_greedy(2999)
    eps = {k: s.epsilon(k, 0.1) for k in (0, 499, 500, 999, 1000, 2999)}
    assert eps == {0: 0.1, 499: 0.1, 500: 0.05, 999: 0.05, 1000: 0.025, 2999: 0.025}


def test_schedule_gridworld_and_validation():
    g = Schedule.gridworld()
    assert [k for k in range(350) if g.is_greedy(k)] == list(range(300, 350))
    assert g.epsilon(349, 0.1) == 0.1
    with pytest.raises(ValueError, match="greedy_last"):
        Schedule(n_episodes=10, greedy_last=11)
    with pytest.raises(ValueError, match="decay_at"):
        Schedule(decay_at=(1000, 500))
    with pytest.raises(ValueError, match="decay_factor"):
        Schedule(decay_factor=0.0)
    with pytest.raises(ValueError, match="3000"):
        Schedule().is_greedy(3000)


def test_greedy_episodes_use_no_exploration():
    history = TabularAgent().train(
        StubEnv(), Schedule(n_episodes=10, greedy_every=4, greedy_last=2, decay_at=(5,)), seed=0
    )
    assert [m.greedy for m in history] == [k in (3, 7, 8, 9) for k in range(10)]
    assert [m.epsilon for m in history] == [0.1] * 3 + [0.0] + [0.1] + [0.05] * 2 + [0.0] * 3


# ----------------------------------------------------------------------------- config, storage


def test_config_validation_names_the_value():
    with pytest.raises(ValueError, match="alpha.*1.5"):
        TabularConfig(alpha=1.5)
    with pytest.raises(ValueError, match="'softmax3'"):
        TabularConfig(policy="softmax3")
    with pytest.raises(ValueError, match="lr"):
        TabularConfig.from_dict({"lr": 0.1})
    with pytest.raises(ValueError, match="Discrete observation"):
        TabularAgent().train(gym.make("CartPole-v1"), fixed_eps(1), seed=0)


def test_save_load_round_trip(tmp_path: Path):
    agent = TabularAgent(TabularConfig(rule="sarsa", alpha=0.5, gamma=1.0, qpf="off"))
    env = gym.make("CliffWalking-v1", max_episode_steps=200)
    agent.train(env, fixed_eps(40), seed=2)
    path = tmp_path / "agent.npz"
    agent.save(path)
    loaded = TabularAgent.load(path)
    assert isinstance(loaded, Agent)
    assert loaded.config == agent.config
    assert np.array_equal(loaded.q, agent.q)
    assert [loaded.act(s) for s in range(48)] == [agent.act(s) for s in range(48)]
    assert [p.name for p in tmp_path.iterdir()] == ["agent.npz"]  # no temp file left over
    agent.save(path)  # overwriting works too
    bad = tmp_path / "bad.npz"
    np.savez(bad, x=np.zeros(2))
    with pytest.raises(ValueError, match="not a tabular agent"):
        TabularAgent.load(bad)
