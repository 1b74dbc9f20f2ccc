"""The tabular agent: one Q-table over a Discrete observation × Discrete action env.

It implements the thesis learners and their potential-field integrations (SPEC §5), reading the
field only through the env's ``info`` dicts:

- ``info["apf"]``: ``U >= 0`` at the state that came with the observation (QPF, backtracking);
- ``info["apf_per_action"]``: ``U`` after each candidate action, shape ``(A,)`` (softmax);
- ``info["shield"]``: ``proposed``, ``executed``, ``intervened``, ``penalty``, ``field_present``
  (backtracking shield in the env stack).

Whatever the policy, when the env publishes ``info["shield"]`` (or the predictive safety
filter's ``info["filter"]``, the same columns: :mod:`envs.wrappers.mechanism`) the agent
learns on the action that was executed, and when the layer intervened it subtracts
``penalty`` from the vetoed proposal, or from the previous state-action pair
(``penalty_target="previous"``, thesis Algorithm 2). A shield built with
``in_greedy=False`` is switched off for the greedy episodes
(:func:`envs.wrappers.shield.episode_shield`). An integration that needs a key the env does
not publish raises ``ValueError``.

>>> import gymnasium as gym
>>> from agents.schedule import Schedule
>>> env = gym.make("CliffWalking-v1", max_episode_steps=100)
>>> agent = TabularAgent(TabularConfig(alpha=0.5, gamma=1.0))
>>> history = agent.train(env, Schedule(n_episodes=20, greedy_every=0, greedy_last=2,
...                                     decay_at=()), seed=0)
>>> len(history), agent.q.shape
(20, (48, 4))
"""

from __future__ import annotations

import dataclasses
import numbers
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from agents.base import (
    AgentBase,
    Callback,
    Checkpoints,
    EpisodeMetrics,
    EpisodeTracker,
    StoredFileError,
    checkpoint_meta,
    config_from_dict,
    generator_states,
    read_meta_npz,
    require_format,
    restore_env_generators,
    resume_point,
    stored_fields,
    write_meta_npz,
)
from agents.schedule import Schedule
from agents.tabular.policies import (
    SOFTMAX_FORMS,
    epsilon_greedy,
    greedy_action,
    softmax_probabilities,
)
from agents.tabular.updates import RULES, SARSA, qpf_adjust, subtract, td_update
from envs.wrappers.mechanism import action_record
from envs.wrappers.shield import episode_shield

__all__ = ["POLICIES", "QPF_MODES", "TabularAgent", "TabularConfig"]

POLICIES = ("epsilon-greedy", "greedy", "backtracking", *SOFTMAX_FORMS)
QPF_MODES = ("off", "current", "next")
PENALTY_TARGETS = ("proposed", "previous")
_FORMAT = "flightbench.tabular/1"
_CHECKPOINT_FORMAT = "flightbench.tabular-checkpoint/1"


@dataclass(frozen=True)
class TabularConfig:
    """Hyperparameters of the tabular agent; defaults are the thesis flight values.

    Attributes:
        alpha: learning rate α_L in (0, 1] (thesis 0.9).
        gamma: discount γ in [0, 1] (thesis 0.5 for flight, 0.9 for the gridworld).
        epsilon: initial exploration rate ε in [0, 1] (thesis 0.1); the schedule decays it.
        rule: ``"q-learning"`` (eq. 3-3) or ``"sarsa"`` (Algorithm 1).
        policy: ``"epsilon-greedy"``, ``"greedy"``, ``"backtracking"`` (ε-greedy with ε halved
            while the field is present, Algorithm 2), ``"softmax1"`` (eq. 4-1) or
            ``"softmax2"`` (eq. 18, the form that won in the thesis).
        tau: softmax temperature, > 0 (thesis 0.1).
        k_softmax: gain of the potential in the softmax exponent, >= 0 (thesis q = 10).
        qpf: where QPF reads ``U``: ``"off"``, ``"current"`` (the state the action was taken
            in, as the thesis does) or ``"next"`` (the observed next state, which makes the
            adjustment depend on the action).
        k_qpf: QPF gain, >= 0; the thesis gives none, so scenarios set it.
        penalty_target: which entry the shield penalty hits when the shield intervened:
            ``"proposed"`` (the vetoed action at the current state) or ``"previous"`` (the
            action executed one step earlier, which led into the danger, as in Algorithm 2;
            skipped on an episode's first step).
        learn_in_greedy: keep updating Q in greedy episodes. The thesis does (its greedy
            phase still applies QPF); turn off for a frozen evaluation.
        q_init: initial value of every entry (the thesis uses zeros).
    """

    alpha: float = 0.9
    gamma: float = 0.5
    epsilon: float = 0.1
    rule: str = "q-learning"
    policy: str = "epsilon-greedy"
    tau: float = 0.1
    k_softmax: float = 10.0
    qpf: str = "off"
    k_qpf: float = 1.0
    penalty_target: str = "proposed"
    learn_in_greedy: bool = True
    q_init: float = 0.0

    def __post_init__(self) -> None:
        _check_range("alpha", self.alpha, 0.0, 1.0, low_open=True)
        _check_range("gamma", self.gamma, 0.0, 1.0)
        _check_range("epsilon", self.epsilon, 0.0, 1.0)
        _check_choice("rule", self.rule, tuple(RULES))
        _check_choice("policy", self.policy, POLICIES)
        _check_choice("qpf", self.qpf, QPF_MODES)
        _check_choice("penalty_target", self.penalty_target, PENALTY_TARGETS)
        if not _is_real(self.tau) or not 0.0 < self.tau < np.inf:
            raise ValueError(f"tau must be a finite number > 0, got {self.tau!r}")
        for name in ("k_softmax", "k_qpf"):
            value = getattr(self, name)
            if not _is_real(value) or not 0.0 <= value < np.inf:
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if not isinstance(self.learn_in_greedy, bool):
            raise ValueError(f"learn_in_greedy must be a bool, got {self.learn_in_greedy!r}")
        if not _is_real(self.q_init) or not np.isfinite(self.q_init):
            raise ValueError(f"q_init must be finite, got {self.q_init!r}")

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> TabularConfig:
        """Build from a mapping (a scenario file section); unknown keys are errors."""
        return config_from_dict(cls, values, "tabular")

    def to_dict(self) -> dict[str, Any]:
        """Plain values, for saving next to results."""
        return dataclasses.asdict(self)


class TabularAgent(AgentBase):
    """A Q-table learner following a :class:`~agents.schedule.Schedule` (see module docstring).

    Attributes:
        config: the hyperparameters.
        q: the table, shape ``(S, A)`` float64; ``None`` before training or loading.
    """

    def __init__(self, config: TabularConfig | None = None) -> None:
        self.config = config if config is not None else TabularConfig()
        self.q: np.ndarray | None = None
        self._obs_start = 0
        self._act_start = 0
        self._rng = np.random.default_rng(0)

    # ------------------------------------------------------------------ training

    def _train(self, env: gym.Env, schedule: Schedule, seed: int, callback: Callback | None,
               checkpoints: Checkpoints) -> list[EpisodeMetrics]:
        """Run the whole protocol from a fresh table; identical seeds give identical tables.

        The seed is split into one stream for the agent's own generator and one for the env's
        first ``reset``; later resets continue the env's generator, so episodes differ.

        With ``checkpoint_path``, the training state (table, episode index, the agent's
        generator, every generator in the env's wrapper chain, the metrics so far) is written
        there atomically every ``checkpoint_every`` episodes (0: only at the end) and when the
        protocol is done. If that file already exists, training resumes from it instead of
        starting afresh: on a backend whose reset depends only on the env's generator (the LTI
        models), the result is bit-identical to an uninterrupted run. ``callback`` is called
        for the episodes run in this call, each before that episode's checkpoint is written;
        the returned history also holds the restored episodes.
        """
        n_states, n_actions = self._bind_spaces(env)
        agent_seq, env_seq = np.random.SeedSequence(seed).spawn(2)
        env_seed = int(env_seq.generate_state(1)[0])
        start = 0
        history: list[EpisodeMetrics] = []
        if (resume_from := checkpoints.resume_from()) is not None:
            start, history = self._restore_checkpoint(
                resume_from, env, schedule, seed, (n_states, n_actions)
            )
        else:
            self.q = np.full((n_states, n_actions), float(self.config.q_init))
            self._rng = np.random.default_rng(agent_seq)
        for episode in range(start, schedule.n_episodes):
            greedy = schedule.is_greedy(episode) or self.config.policy == "greedy"
            eps = 0.0 if greedy else schedule.epsilon(episode, self.config.epsilon)
            # the shield follows the schedule's greedy phase, as in the lock-step kernels
            with episode_shield(env, schedule.is_greedy(episode)):
                metrics = self._run_episode(
                    env, episode, greedy, eps, seed=env_seed if episode == 0 else None
                )
            history.append(metrics)
            if callback is not None:
                callback(metrics)
            if checkpoints.due(episode + 1, schedule.n_episodes):
                self._write_checkpoint(checkpoints, env, schedule, seed, history)
        return history

    # ------------------------------------------------------------------ checkpoints

    def _write_checkpoint(
        self,
        checkpoints: Checkpoints,
        env: gym.Env,
        schedule: Schedule,
        seed: int,
        history: list[EpisodeMetrics],
    ) -> None:
        checkpoints.write({
            **checkpoint_meta(_CHECKPOINT_FORMAT, self.config.to_dict(), schedule, seed, history),
            "agent_rng": self._rng.bit_generator.state,
            "env_rngs": generator_states(env),
        }, q=self._require_q())

    def _restore_checkpoint(
        self,
        path: str | os.PathLike[str],
        env: gym.Env,
        schedule: Schedule,
        seed: int,
        shape: tuple[int, int],
    ) -> tuple[int, list[EpisodeMetrics]]:
        q, meta = _read_table_file(path, "tabular checkpoint")
        start, history = resume_point(meta, path, _CHECKPOINT_FORMAT, self.config.to_dict(),
                                      schedule, seed)
        if q.shape != shape:
            raise StoredFileError(
                f"checkpoint {path} holds a table of shape {q.shape}, the env needs {shape}"
            )
        with stored_fields(path, "tabular checkpoint"):
            rng = np.random.default_rng()
            rng.bit_generator.state = meta["agent_rng"]
        restore_env_generators(env, meta, path, "tabular checkpoint")
        self.q, self._rng = q, rng
        return start, history

    def _run_episode(
        self, env: gym.Env, episode: int, greedy: bool, eps: float, seed: int | None
    ) -> EpisodeMetrics:
        cfg, q = self.config, self.q
        assert q is not None
        rule = RULES[cfg.rule]
        learn = cfg.learn_in_greedy or not greedy
        tracker = EpisodeTracker(episode, greedy, eps)

        obs, info = env.reset(seed=seed)
        s = self._state(obs)
        a = self._select(s, info, eps, greedy, first_step=True)
        prev: tuple[int, int] | None = None  # (state, executed action) of the previous step
        while True:
            obs, r, terminated, truncated, info_next = env.step(a + self._act_start)
            tracker.record(r, info_next)
            s_next = self._state(obs)
            shield = action_record(info_next)  # the shield's or the filter's
            a_exec = a if shield is None else self._shield_action(shield, "executed")
            done = terminated or truncated
            # SARSA bootstraps on the next action, so it is chosen before the update (also on a
            # truncation, where it is never executed); Q-learning chooses from the updated row.
            a_next = -1
            if rule == SARSA and not terminated:
                a_next = self._select(s_next, info_next, eps, greedy)
            if learn:
                td_update(
                    q, s, a_exec, float(r), s_next, a_next, terminated, cfg.alpha, cfg.gamma, rule
                )
                if cfg.qpf != "off":
                    field_info = info if cfg.qpf == "current" else info_next
                    qpf_adjust(q, s, a_exec, cfg.k_qpf, _apf(field_info, f"qpf={cfg.qpf!r}"))
                if shield is not None and bool(shield.get("intervened", False)):
                    self._penalise(shield, s, prev)
            if done:
                return tracker.finish(terminated, truncated, info_next)
            if a_next < 0:
                a_next = self._select(s_next, info_next, eps, greedy)
            prev = (s, a_exec)
            s, a, info = s_next, a_next, info_next

    def _penalise(self, shield: Mapping[str, Any], s: int, prev: tuple[int, int] | None) -> None:
        if "penalty" not in shield:
            raise ValueError(
                f"info['shield'] reports an intervention without 'penalty'; got {dict(shield)}"
            )
        assert self.q is not None
        penalty = float(shield["penalty"])
        if self.config.penalty_target == "proposed":
            subtract(self.q, s, self._shield_action(shield, "proposed"), penalty)
        elif prev is not None:
            subtract(self.q, prev[0], prev[1], penalty)

    def _select(
        self, s: int, info: Mapping[str, Any], eps: float, greedy: bool, first_step: bool = False
    ) -> int:
        assert self.q is not None
        row = self.q[s]
        policy = self.config.policy
        if greedy or policy == "greedy":
            return greedy_action(row, self._rng)
        if policy in ("epsilon-greedy", "backtracking"):
            if policy == "backtracking" and _field_present(info, first_step):
                eps *= 0.5
            return epsilon_greedy(row, eps, self._rng)
        u = _apf_per_action(info, row.shape[0]) if self.config.k_softmax > 0 else np.zeros_like(row)
        probs = softmax_probabilities(row, self.config.tau, self.config.k_softmax, u, policy)
        return int(self._rng.choice(row.shape[0], p=probs))

    # ------------------------------------------------------------------ acting

    def act(self, obs: Any, greedy: bool = True, info: Mapping[str, Any] | None = None) -> int:
        """The action for ``obs`` in the env's action space.

        ``greedy=True`` takes an action of highest value without a generator (reproducible): a
        tie goes to the tied action nearest the middle of the action list, the lower of two
        (:func:`~agents.tabular.policies.greedy_action`).
        ``greedy=False`` samples the configured policy at the configured ε with the agent's
        generator; softmax and backtracking then read ``info`` as during training.
        """
        q = self._require_q()
        s = self._state(obs)
        if greedy:
            return greedy_action(q[s]) + self._act_start
        return self._select(s, info or {}, self.config.epsilon, False) + self._act_start

    # ------------------------------------------------------------------ storage

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write an ``.npz`` with the table and the hyperparameters, atomically."""
        write_meta_npz(path, {"format": _FORMAT, "config": self.config.to_dict(),
                              "obs_start": self._obs_start, "act_start": self._act_start},
                       q=self._require_q())

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> TabularAgent:
        """Rebuild an agent written by :meth:`save`."""
        q, meta = _read_table_file(path, "tabular agent file")
        require_format(meta, _FORMAT, path)
        with stored_fields(path, "tabular agent file"):
            agent = cls(TabularConfig.from_dict(meta["config"]))
            starts = meta["obs_start"], meta["act_start"]
            if not all(_is_int_value(v) for v in starts):
                raise ValueError(f"obs_start and act_start must be integers, got {starts!r}")
        agent.q = q
        agent._obs_start, agent._act_start = (int(v) for v in starts)
        return agent

    # ------------------------------------------------------------------ helpers

    def _bind_spaces(self, env: gym.Env) -> tuple[int, int]:
        obs_space = _discrete_space(env.observation_space, "observation")
        act_space = _discrete_space(env.action_space, "action")
        self._obs_start = int(obs_space.start)
        self._act_start = int(act_space.start)
        return int(obs_space.n), int(act_space.n)

    def _require_q(self) -> np.ndarray:
        if self.q is None:
            raise ValueError("the agent has no Q-table yet: call train() or load() first")
        return self.q

    def _state(self, obs: Any) -> int:
        q = self._require_q()
        s = int(obs) - self._obs_start
        if not 0 <= s < q.shape[0]:
            raise ValueError(
                f"observation {obs!r} is outside the Discrete space of {q.shape[0]} states "
                f"starting at {self._obs_start}"
            )
        return s

    def _shield_action(self, shield: Mapping[str, Any], key: str) -> int:
        if key not in shield:
            raise ValueError(f"info['shield'] needs {key!r}; got keys {sorted(shield)}")
        assert self.q is not None
        a = int(shield[key]) - self._act_start
        if not 0 <= a < self.q.shape[1]:
            raise ValueError(f"info['shield'][{key!r}] = {shield[key]!r} is not a valid action")
        return a


def _read_table_file(path: str | os.PathLike[str], what: str) -> tuple[np.ndarray, dict[str, Any]]:
    """The Q-table and the JSON meta of a tabular agent file or checkpoint, checked."""
    meta, arrays = read_meta_npz(path, what, ("q",))
    q = arrays["q"]
    if q.ndim != 2 or q.dtype != np.float64:
        raise StoredFileError(f"{path} is not a {what}: member 'q' must be a 2-D float64 "
                              f"table, got dtype {q.dtype} and shape {q.shape}")
    return np.ascontiguousarray(q), meta


def _apf(info: Mapping[str, Any], needed_by: str) -> float:
    if "apf" not in info:
        raise ValueError(
            f"{needed_by} needs info['apf'] (the field U >= 0 at the state); the env published "
            f"keys {sorted(info)}"
        )
    u = float(info["apf"])
    if not u >= 0.0:
        raise ValueError(f"info['apf'] must be >= 0 (U measures danger), got {u!r}")
    return u


def _apf_per_action(info: Mapping[str, Any], n_actions: int) -> np.ndarray:
    if "apf_per_action" not in info:
        raise ValueError(
            "the softmax policy with k_softmax > 0 needs info['apf_per_action'] (U after each "
            f"action, shape ({n_actions},)); the env published keys {sorted(info)}"
        )
    u = np.asarray(info["apf_per_action"], dtype=np.float64)
    if u.shape != (n_actions,):
        raise ValueError(f"info['apf_per_action'] must have shape ({n_actions},), got {u.shape}")
    return u


def _field_present(info: Mapping[str, Any], first_step: bool) -> bool:
    """Whether the field acts at the state of ``info`` (backtracking halves ε there).

    ``info["apf"]`` describes the state itself and is preferred. Shield telemetry describes a
    step, so a reset info without either key means no step has reported a field yet.
    """
    if "apf" in info:
        return float(info["apf"]) > 0.0
    if "shield" in info:
        shield = info["shield"]
        if "field_present" not in shield:
            raise ValueError(
                f"info['shield'] needs 'field_present' for backtracking; got keys {sorted(shield)}"
            )
        return bool(shield["field_present"])
    if first_step:
        return False
    raise ValueError(
        "the backtracking policy needs info['apf'] or info['shield']['field_present']; the env "
        f"published keys {sorted(info)}"
    )


def _discrete_space(space: gym.Space[Any], name: str) -> gym.spaces.Discrete:
    """``space`` itself, refused unless it is ``Discrete`` (the Q-table indexes it)."""
    if not isinstance(space, gym.spaces.Discrete):
        raise ValueError(f"the tabular agent needs a Discrete {name} space, got {space}")
    return space


def _check_range(
    name: str, value: float, low: float, high: float, *, low_open: bool = False
) -> None:
    if not _is_real(value) or not ((low < value if low_open else low <= value) and value <= high):
        bracket = "(" if low_open else "["
        raise ValueError(f"{name} must be in {bracket}{low}, {high}], got {value!r}")


def _is_real(value: object) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _check_choice(name: str, value: str, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ValueError(f"{name} must be one of {choices}, got {value!r}")


def _is_int_value(value: object) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)
