"""``B`` tabular learners trained in lock-step on a deterministic finite MDP given as tables.

The gridworld (:mod:`envs.gridworld`) is such an MDP: its env exposes
:class:`~envs.gridworld.FiniteMDP` (next state, reward, terminal code, cost, field ``U``, field
after each action, recovery mask). A sensitivity sweep (3 parameters x 99 values x
algorithms x seeds) is then one :class:`LockstepMDP` in one process: a compiled kernel runs
whole episodes of one learner over the tables, and the driver calls it once per learner.

Every learner has its own :class:`~agents.tabular.TabularConfig` (α, γ, ε, policy, QPF) and
its own :class:`MDPStack` (reward shaping, backtracking shield), so all algorithms of a study
share one batch.

Equivalence and seeding
    Learner ``b`` ends with the same Q-table and the same episodes as
    ``TabularAgent(configs[b]).train(stacks[b].wrap(env), schedule, seed=seeds[b])`` on the
    Gymnasium env: the seed is split as the agent splits it, and the kernel draws from numpy
    generators (numba draws the same streams) in the order of the agent and the shield. The
    per-step maths are the compiled functions of :mod:`agents.tabular.updates` and the
    helpers of :mod:`agents.tabular.batched`. Two documented differences: the softmax
    probabilities agree to rounding only (their sums run in another order), and with
    ``shield_in_greedy=False`` (the thesis: no backtracking in the greedy phase) the
    Gymnasium stack must have its shield switched off for the greedy episodes
    (:meth:`MDPStack.wrap` returns it switched on; the tests toggle it from a callback).

>>> from agents.schedule import Schedule
>>> from envs.gridworld import GridworldEnv
>>> env = GridworldEnv()
>>> learners = LockstepMDP(env.mdp, TabularConfig(alpha=0.9, gamma=0.9), seeds=[0, 1])
>>> history = learners.train(Schedule.gridworld())
>>> history.termination.shape, learners.q.shape
((2, 350), (2, 196, 4))
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import gymnasium as gym
import numba
import numpy as np

from agents.base import EpisodeMetrics
from agents.schedule import Schedule
from agents.tabular import batched
from agents.tabular.agent import POLICIES, QPF_MODES, TabularAgent, TabularConfig
from agents.tabular.updates import RULES, SARSA
from envs.gridworld import TERMINATIONS, FiniteMDP
from envs.wrappers import BacktrackingShield, RewardShaping
from envs.wrappers.shield import DEFAULT_PENALTY, OVERRIDES

__all__ = ["SHAPINGS", "STATS", "BatchHistory", "LockstepMDP", "MDPStack"]

SHAPINGS = ("off", "rpf", "potential")

#: Per-episode statistics of the kernel, in column order.
STATS = ("return", "raw_return", "length", "cost", "interventions", "termination")

_POLICY = {name: i for i, name in enumerate(POLICIES)}
_EPS_GREEDY, _GREEDY, _BACKTRACK, _SOFTMAX1 = (
    _POLICY["epsilon-greedy"], _POLICY["greedy"], _POLICY["backtracking"], _POLICY["softmax1"]
)


@dataclass(frozen=True)
class MDPStack:
    """The env-side integrations of one learner (the Gymnasium wrapper stack it stands for).

    Attributes:
        shaping: ``"off"``, ``"rpf"`` (``r - k U(s')``, thesis eq. 14) or ``"potential"``
            (``r + γ_s Φ(s') - Φ(s)``, ``Φ = -k U``).
        k_shaping: gain of the shaping, >= 0.
        shaping_gamma: ``γ_s`` of ``"potential"``.
        shield: put a :class:`~envs.wrappers.BacktrackingShield` on the env.
        u_high: the shield's "field high" threshold (2: the inner ring of the gridworld).
        penalty: what the shield charges a vetoed action (``TabularConfig.penalty_target``
            says which entry).
        override: how the shield picks the executed recovery action.
        shield_in_greedy: keep the shield on in greedy episodes (the thesis switches
            backtracking off there).
    """

    shaping: str = "off"
    k_shaping: float = 1.0
    shaping_gamma: float = 0.99
    shield: bool = False
    u_high: float = 2.0
    penalty: float = DEFAULT_PENALTY
    override: str = "random"
    shield_in_greedy: bool = False

    def __post_init__(self) -> None:
        if self.shaping not in SHAPINGS:
            raise ValueError(f"shaping={self.shaping!r}: expected one of {SHAPINGS}")
        if self.override not in OVERRIDES:
            raise ValueError(f"override={self.override!r}: expected one of {OVERRIDES}")
        for name in ("k_shaping", "penalty"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name}={value!r}: expected a finite number >= 0")
        if not (isinstance(self.u_high, (int, float)) and 0 < self.u_high < math.inf):
            raise ValueError(f"u_high={self.u_high!r}: expected a finite number > 0")
        if not (isinstance(self.shaping_gamma, (int, float)) and 0 <= self.shaping_gamma <= 1):
            raise ValueError(f"shaping_gamma={self.shaping_gamma!r}: expected a value in [0, 1]")
        for name in ("shield", "shield_in_greedy"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name}={getattr(self, name)!r}: expected a bool")

    def wrap(self, env: gym.Env) -> gym.Env:
        """The equivalent Gymnasium stack around ``env`` (shield on in every episode)."""
        if self.shaping != "off":
            env = RewardShaping(env, self.shaping, self.k_shaping, self.shaping_gamma)  # type: ignore[arg-type]
        if self.shield:
            env = BacktrackingShield(env, self.u_high, self.penalty, self.override)  # type: ignore[arg-type]
        return env

    def packed(self) -> np.ndarray:
        """``[shaping, k, gamma_s, shield, u_high, penalty, override, shield_in_greedy]``."""
        return np.array([SHAPINGS.index(self.shaping), self.k_shaping, self.shaping_gamma,
                         float(self.shield), self.u_high, self.penalty,
                         OVERRIDES.index(self.override), float(self.shield_in_greedy)])


@dataclass(frozen=True)
class BatchHistory:
    """Per-learner, per-episode results; arrays are ``(B, n_episodes)``.

    Attributes:
        greedy: ``(n_episodes,)`` whether each episode ran without exploration.
        epsilon: the ε each learner used (0 in greedy episodes).
        episode_return: sum of the rewards the learner saw (shaped under RPF).
        raw_return: sum of the env's own rewards (the task reward, comparable across
            algorithms).
        length: steps.
        cost: sum of ``info["cost"]``.
        interventions: steps the shield overrode.
        termination: 1 goal, 2 collision, 3 exhaustion (:data:`envs.gridworld.TERMINATIONS`).
        visits: ``(B, S)`` how often each state was occupied over the run (the start of
            every episode and every state reached).
    """

    greedy: np.ndarray
    epsilon: np.ndarray
    episode_return: np.ndarray
    raw_return: np.ndarray
    length: np.ndarray
    cost: np.ndarray
    interventions: np.ndarray
    termination: np.ndarray
    visits: np.ndarray

    def metrics(self, b: int) -> list[EpisodeMetrics]:
        """Learner ``b``'s episodes as the records :meth:`TabularAgent.train` returns."""
        out = []
        for e in range(self.greedy.shape[0]):
            code = int(self.termination[b, e])
            out.append(EpisodeMetrics(
                episode=e, greedy=bool(self.greedy[e]), epsilon=float(self.epsilon[b, e]),
                episode_return=float(self.episode_return[b, e]), length=int(self.length[b, e]),
                cost=float(self.cost[b, e]), interventions=int(self.interventions[b, e]),
                terminated=code in (1, 2), truncated=code == 3,
                termination=TERMINATIONS[code - 1],
            ))
        return out


@numba.njit(cache=True, inline="always")
def _select(q: np.ndarray, s: int, greedy: bool, eps: float, policy: int, u_here: float,
            u_after: np.ndarray, tau: float, k_soft: float, rng: np.random.Generator,
            scratch: np.ndarray) -> int:
    """TabularAgent._select in state ``s``, the field read from the tables."""
    if greedy or policy == _GREEDY:
        return batched._greedy_rng(q, s, rng)
    if policy == _EPS_GREEDY or policy == _BACKTRACK:
        if policy == _BACKTRACK and u_here > 0.0:
            eps *= 0.5
        if rng.random() < eps:
            return batched._bounded(rng, q.shape[1])
        return batched._greedy_rng(q, s, rng)
    return batched.sample_softmax(q, s, u_after, policy == _SOFTMAX1, tau, k_soft, rng, scratch)


@numba.njit(cache=True)
def run_mdp_learner(
    q: np.ndarray,
    fp: np.ndarray,
    ip: np.ndarray,
    sf: np.ndarray,
    agent_rng: np.random.Generator,
    shield_rng: np.random.Generator,
    next_state: np.ndarray,
    reward: np.ndarray,
    terminal: np.ndarray,
    cost: np.ndarray,
    field: np.ndarray,
    field_after: np.ndarray,
    recovery: np.ndarray,
    start: int,
    max_steps: int,
    eps: np.ndarray,
    greedy: np.ndarray,
    stats: np.ndarray,
    visits: np.ndarray,
) -> None:
    """Run ``len(eps)`` episodes of one learner over the MDP tables, updating ``q`` in place.

    Args:
        q: the learner's table ``(S, A)``.
        fp: ``[alpha, gamma, tau, k_softmax, k_qpf]``.
        ip: ``[rule, policy, qpf, penalty_target, learn_in_greedy]`` codes.
        sf: :meth:`MDPStack.packed`.
        agent_rng: the agent's generator.
        shield_rng: the shield's generator (its random override).
        next_state: :attr:`FiniteMDP.next_state`.
        reward: :attr:`FiniteMDP.reward`.
        terminal: :attr:`FiniteMDP.terminal`.
        cost: :attr:`FiniteMDP.cost`.
        field: :attr:`FiniteMDP.field`.
        field_after: :attr:`FiniteMDP.field_per_action`.
        recovery: :attr:`FiniteMDP.recovery`.
        start: the initial state.
        max_steps: the truncation length.
        eps: ε per episode (0 where greedy).
        greedy: greedy flag per episode.
        stats: output ``(len(eps), len(STATS))``.
        visits: ``(S,)`` occupancy counts, accumulated.
    """
    alpha, gamma, tau, k_soft, k_qpf = fp[0], fp[1], fp[2], fp[3], fp[4]
    rule, policy, qpf_mode, target, learn_greedy = ip[0], ip[1], ip[2], ip[3], ip[4]
    shaping, k_shape, gamma_shape = int(sf[0]), sf[1], sf[2]
    shielded, u_high, penalty, override = sf[3] != 0.0, sf[4], sf[5], int(sf[6])
    shield_greedy = sf[7] != 0.0
    n_actions = q.shape[1]
    scratch = np.empty(n_actions)
    candidates = np.empty(n_actions, np.int64)
    for e in range(eps.shape[0]):
        is_greedy = greedy[e]
        ep_eps = eps[e]
        learn = learn_greedy != 0 or not is_greedy
        shield_on = shielded and (shield_greedy or not is_greedy)
        s = start
        visits[s] += 1
        u_cur = field[s]
        u_prev = 0.0
        has_prev_u = False
        u_shape_prev = u_cur
        a = _select(q, s, is_greedy, ep_eps, policy, u_cur, field_after[s], tau, k_soft,
                    agent_rng, scratch)
        prev_s, prev_a = -1, -1
        ret = 0.0
        raw = 0.0
        cost_sum = 0.0
        n_int = 0
        step = 0
        code = 0
        while True:
            # BacktrackingShield.step: decide on U here and U one state back
            executed = a
            intervened = False
            if shield_on:
                if batched.shield_alarm(u_cur, u_prev, has_prev_u, u_high) and not recovery[s, a]:
                    n_c = 0
                    for i in range(n_actions):
                        if recovery[s, i]:
                            candidates[n_c] = i
                            n_c += 1
                    if n_c > 0:
                        intervened = True
                        executed = candidates[0]
                        # rng.choice of one element draws nothing; the moves have no
                        # magnitude, so "strongest" and "nearest" take the first candidate.
                        if override == 0 and n_c > 1:
                            executed = candidates[batched._bounded(shield_rng, n_c)]
            s_next = next_state[s, executed]
            r = reward[s, executed]
            raw += r
            code = terminal[s, executed]
            step += 1
            terminated = code != 0
            truncated = not terminated and step >= max_steps
            if truncated:
                code = 3
            u_next = field[s_next]
            r = batched.shape_reward(r, shaping, k_shape, gamma_shape, u_next, u_shape_prev,
                                     terminated)
            u_shape_prev = u_next
            ret += r
            cost_sum += cost[s, executed]
            n_int += 1 if intervened else 0
            visits[s_next] += 1
            done = terminated or truncated
            a_next = -1
            if rule == SARSA and not terminated:
                a_next = _select(q, s_next, is_greedy, ep_eps, policy, u_next,
                                 field_after[s_next], tau, k_soft, agent_rng, scratch)
            if learn:
                batched.learn_step(q, s, a, executed, r, s_next, a_next, terminated, alpha,
                                   gamma, rule, qpf_mode, k_qpf, u_cur, u_next, intervened,
                                   target, penalty, prev_s, prev_a)
            if done:
                break
            if a_next < 0:
                a_next = _select(q, s_next, is_greedy, ep_eps, policy, u_next,
                                 field_after[s_next], tau, k_soft, agent_rng, scratch)
            prev_s, prev_a = s, executed
            u_prev, has_prev_u = u_cur, True
            s, a, u_cur = s_next, a_next, u_next
        stats[e, 0] = ret
        stats[e, 1] = raw
        stats[e, 2] = step
        stats[e, 3] = cost_sum
        stats[e, 4] = n_int
        stats[e, 5] = code


class LockstepMDP:
    """``B`` Q-table learners on one :class:`~envs.gridworld.FiniteMDP` (module docstring).

    Args:
        mdp: the tables.
        configs: one :class:`TabularConfig` per learner, or one for all.
        seeds: one seed per learner; ``B = len(seeds)``.
        stacks: one :class:`MDPStack` per learner, or one for all.

    Attributes:
        q: the tables, ``(B, S, A)`` float64.
    """

    def __init__(
        self,
        mdp: FiniteMDP,
        configs: TabularConfig | Sequence[TabularConfig],
        seeds: Sequence[int],
        stacks: MDPStack | Sequence[MDPStack] = MDPStack(),
    ) -> None:
        seeds = [int(s) for s in seeds]
        if not seeds:
            raise ValueError("seeds=[]: expected at least one seed (one per learner)")
        n = len(seeds)
        configs = [configs] * n if isinstance(configs, TabularConfig) else list(configs)
        stacks = [stacks] * n if isinstance(stacks, MDPStack) else list(stacks)
        for name, items, cls in (("configs", configs, TabularConfig), ("stacks", stacks, MDPStack)):
            if len(items) != n or not all(isinstance(c, cls) for c in items):
                raise ValueError(f"{name}: expected one {cls.__name__} or {n} (one per seed), "
                                 f"got {len(items)}")
        self.mdp, self.configs, self.seeds, self.stacks = mdp, configs, seeds, stacks
        self.q = np.stack([np.full((mdp.n_states, mdp.n_actions), float(c.q_init))
                           for c in configs])
        self._fp = np.array([[c.alpha, c.gamma, c.tau, c.k_softmax, c.k_qpf] for c in configs])
        self._ip = np.array([[RULES[c.rule], POLICIES.index(c.policy), QPF_MODES.index(c.qpf),
                              ("proposed", "previous").index(c.penalty_target),
                              int(c.learn_in_greedy)] for c in configs], dtype=np.int64)
        self._sf = np.stack([st.packed() for st in stacks])
        self._eps0 = np.array([c.epsilon for c in configs])
        # TabularAgent.train's split: one stream for the agent, one seed for the env's first
        # reset, which also reseeds the shield's generator.
        self._rngs = []
        for s in seeds:
            agent_seq, env_seq = np.random.SeedSequence(s).spawn(2)
            env_seed = int(env_seq.generate_state(1)[0])
            self._rngs.append((np.random.default_rng(agent_seq), np.random.default_rng(env_seed)))

    @property
    def n_learners(self) -> int:
        """``B``."""
        return self.q.shape[0]

    def train(self, schedule: Schedule) -> BatchHistory:
        """Run the whole ``schedule`` for every learner, from the current tables."""
        m = self.mdp
        n_ep = schedule.n_episodes
        greedy = np.array([schedule.is_greedy(e) for e in range(n_ep)])
        factor = np.array([schedule.epsilon(e, 1.0) for e in range(n_ep)])
        greedy_policy = np.array([c.policy == "greedy" for c in self.configs])
        eps = np.where(greedy[None, :] | greedy_policy[:, None], 0.0,
                       self._eps0[:, None] * factor[None, :])
        stats = np.zeros((self.n_learners, n_ep, len(STATS)))
        visits = np.zeros((self.n_learners, m.n_states), np.int64)
        recovery = np.ascontiguousarray(m.recovery, dtype=np.bool_)
        for b in range(self.n_learners):
            agent_rng, shield_rng = self._rngs[b]
            run_mdp_learner(
                self.q[b], self._fp[b], self._ip[b], self._sf[b], agent_rng, shield_rng,
                m.next_state, m.reward, m.terminal, m.cost, m.field, m.field_per_action,
                recovery, int(m.start), int(m.max_steps), eps[b], greedy, stats[b], visits[b],
            )
        col = {name: stats[..., i] for i, name in enumerate(STATS)}
        return BatchHistory(
            greedy=greedy, epsilon=eps, episode_return=col["return"],
            raw_return=col["raw_return"], length=col["length"].astype(np.int64),
            cost=col["cost"], interventions=col["interventions"].astype(np.int64),
            termination=col["termination"].astype(np.int64), visits=visits,
        )

    def agent(self, b: int) -> TabularAgent:
        """Learner ``b`` as a :class:`TabularAgent` (a copy of its table), to act or save."""
        agent = TabularAgent(self.configs[b])
        agent.q = self.q[b].copy()
        return agent
