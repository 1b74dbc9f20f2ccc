"""``B`` tabular learners trained in lock-step on the batched LTI pitch-tracking task.

A sweep (seeds x hyperparameter points x integrations) is one :class:`LockstepTabular`: it
holds ``B`` independent Q-tables and advances every learner by the same episodes of the same
:class:`~agents.schedule.Schedule`, in one process. The physics comes from a
:class:`~envs.vector.BatchedLTIVectorEnv` (:meth:`~envs.vector.BatchedLTIVectorEnv.packed_physics`:
its discrete model, its task and its action levels); the loop itself is the fused numba kernel
:func:`agents.tabular.batched.run_learner_episodes`, which reproduces, step for step, the
Gymnasium stack :meth:`EnvStack.wrap` builds around
:class:`~envs.f16.F16PitchTrackEnv` and the :class:`~agents.tabular.TabularAgent` driving it.

Equivalence and seeding
    Learner ``b`` with seed ``seeds[b]`` and config ``configs[b]`` ends with the same Q-table
    and the same episode metrics as ``TabularAgent(configs[b]).train(stack.wrap(env),
    schedule, seed=seeds[b])`` on the single env: the seed is split the same way, and the
    kernel draws from numpy ``Generator`` objects (numba draws the same streams) in the same
    order as the agent, the env and the shield, and computes the env's half of each step with
    the functions of :mod:`envs.fused` that the env and the wrappers call. Each learner owns
    its generators, so learner
    ``b`` does not depend on ``B``, on the other learners, or on how the run is chunked.
    The exception is the softmax policies: their exponentials and sums are computed in a
    different order from numpy's, so their probabilities agree to rounding only.

Memory layout
    ``q`` is ``(B, S, A)`` float64, C-contiguous: each learner's table is one block, and the
    kernel runs a learner for whole episodes, so that block stays in cache while it learns.

The seed split, the ε table, the parameter packing and the history records are those of
:mod:`agents.tabular.lockstep_base`, shared with the finite-MDP learners.

>>> from agents.schedule import Schedule
>>> from envs import BatchedLTIVectorEnv
>>> env = BatchedLTIVectorEnv(1, task={"duration_s": 2.0})
>>> learners = LockstepTabular(env, TabularConfig(), seeds=[0, 1, 2])
>>> history = learners.train(Schedule(n_episodes=4, greedy_every=0, greedy_last=1,
...                                   decay_at=()))
>>> learners.q.shape, history.cost.shape
((3, 20000, 11), (3, 4))
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from agents.schedule import Schedule
from agents.tabular import batched
from agents.tabular.agent import TabularConfig
from agents.tabular.lockstep_base import (
    SHAPINGS,
    BatchHistory,
    LockstepLearners,
    episode_epsilons,
    stack_params,
)
from envs.task import OBS_HIGH, AltitudePredictor
from envs.vector import BatchedLTIVectorEnv
from envs.wrappers import (
    BacktrackingShield,
    PotentialFieldWrapper,
    RewardShaping,
    TableDiscretisation,
)
from envs.wrappers.discretise import THESIS_TABLE1, BinSpec
from envs.wrappers.potential import DEFAULT_LOOKAHEAD_S, PotentialField
from envs.wrappers.shield import DEFAULT_PENALTY, DEFAULT_U_HIGH, OVERRIDES

__all__ = ["EnvStack", "LockstepTabular", "PitchBatchHistory"]


@dataclass(frozen=True)
class EnvStack:
    """The env-side integrations every learner of a batch sees (the wrapper stack).

    Attributes:
        field: the potential field (published as ``info["apf"]``).
        lookahead_s: horizon of the per-action field the softmax policies read.
        shaping: ``"off"``, ``"rpf"`` (``r - k U(s')``) or ``"potential"`` (Ng et al.).
        k_shaping: gain of the shaping.
        shaping_gamma: discount of ``"potential"`` shaping.
        shield: put the backtracking shield in the stack.
        u_high: the shield's "field high" threshold.
        penalty: the penalty the shield reports for a vetoed action.
        override: how the shield picks the executed recovery action.
    """

    field: PotentialField = PotentialField()
    lookahead_s: float = DEFAULT_LOOKAHEAD_S
    shaping: str = "off"
    k_shaping: float = 1.0
    shaping_gamma: float = 0.99
    shield: bool = False
    u_high: float = DEFAULT_U_HIGH
    penalty: float = DEFAULT_PENALTY
    override: str = "random"

    def __post_init__(self) -> None:
        if self.shaping not in SHAPINGS:
            raise ValueError(f"shaping={self.shaping!r}: expected one of {SHAPINGS}")
        if self.override not in OVERRIDES:
            raise ValueError(f"override={self.override!r}: expected one of {OVERRIDES}")
        for name in ("lookahead_s", "u_high"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}={value!r}: expected a finite value > 0")
        for name in ("k_shaping", "penalty"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name}={value!r}: expected a finite value >= 0")
        if not 0.0 <= self.shaping_gamma <= 1.0:
            raise ValueError(f"shaping_gamma={self.shaping_gamma!r}: expected a value in [0, 1]")

    def wrap(self, env: gym.Env, bins: BinSpec = THESIS_TABLE1) -> gym.Env:
        """The equivalent Gymnasium stack around a single env, for a :class:`TabularAgent`."""
        env = PotentialFieldWrapper(env, self.field, self.lookahead_s)
        if self.shaping != "off":
            env = RewardShaping(env, self.shaping, self.k_shaping, self.shaping_gamma)  # type: ignore[arg-type]
        if self.shield:
            env = BacktrackingShield(env, self.u_high, self.penalty, self.override)  # type: ignore[arg-type]
        return TableDiscretisation(env, bins)

    def params(self) -> batched.StackParams:
        """The stack as the kernel reads it (the shield, when present, acts in every episode)."""
        return stack_params(self.shaping, self.k_shaping, self.shaping_gamma, self.shield,
                            self.u_high, self.penalty, self.override, shield_in_greedy=True)


@dataclass(frozen=True)
class PitchBatchHistory(BatchHistory):
    """:class:`~agents.tabular.lockstep_base.BatchHistory` of the pitch-tracking task.

    Attributes:
        terminated: the episode left the fatal band (else it ran out of time).
        mean_abs_q_err: mean ``|q_err|`` over the episode's steps, deg/s.
        mean_abs_h_err: mean ``|h_err|``, ft.
        max_abs_h_err: largest ``|h_err|``, ft.
        return_raw: the task's own return, before any reward shaping.
        q_rmse: RMS of ``q_err`` over the episode's steps, deg/s.
        h_rmse: RMS of ``h_err``, ft.

    ``cost`` counts the steps outside the safe band.
    """

    terminated: np.ndarray
    mean_abs_q_err: np.ndarray
    mean_abs_h_err: np.ndarray
    max_abs_h_err: np.ndarray
    return_raw: np.ndarray
    q_rmse: np.ndarray
    h_rmse: np.ndarray

    @classmethod
    def _from_stats(cls, greedy: np.ndarray, eps: np.ndarray,
                    stats: np.ndarray) -> PitchBatchHistory:
        col = {name: stats[..., i] for i, name in enumerate(batched.STATS)}
        length = col["length"].astype(np.int64)
        return cls(greedy, eps, col["return"], length, col["cost"],
                   col["interventions"].astype(np.int64), col["terminated"].astype(bool),
                   col["sum_abs_q_err"] / length, col["sum_abs_h_err"] / length,
                   col["max_abs_h_err"], col["return_raw"],
                   np.sqrt(col["sum_sq_q_err"] / length), np.sqrt(col["sum_sq_h_err"] / length))

    def ending(self, b: int, e: int) -> tuple[bool, bool, str]:
        """Terminated on leaving the fatal band ("envelope"), else truncated ("time")."""
        terminated = bool(self.terminated[b, e])
        return terminated, not terminated, "envelope" if terminated else "time"


class LockstepTabular(LockstepLearners):
    """``B`` Q-table learners on the batched LTI task (see the module docstring).

    Args:
        env: the batched LTI vector env whose aircraft and task the learners fly (any
            ``num_envs``: only its model, task and levels are used).
        configs: one :class:`TabularConfig` per learner, or one for all.
        seeds: one seed per learner; ``B = len(seeds)``.
        stack: the env-side integrations (field, shaping, shield), shared by the batch.
        bins: the table discretisation.

    Attributes:
        q: the tables, ``(B, S, A)`` float64.
    """

    def __init__(
        self,
        env: BatchedLTIVectorEnv,
        configs: TabularConfig | Sequence[TabularConfig],
        seeds: Sequence[int],
        stack: EnvStack = EnvStack(),
        bins: BinSpec = THESIS_TABLE1,
    ) -> None:
        if not isinstance(env, BatchedLTIVectorEnv) or env.continuous:
            raise ValueError(f"env={env!r}: expected a discrete-action BatchedLTIVectorEnv")
        if len(bins.counts) > OBS_HIGH.shape[0]:
            raise ValueError(f"bins over {len(bins.counts)} components: the observation has "
                             f"{OBS_HIGH.shape[0]}")
        super().__init__(configs, seeds, bins.n_states, env.task.n_levels)
        self.env, self.stack, self.bins = env, stack, bins
        self._physics = env.packed_physics()
        a_row, b_h = AltitudePredictor(env.aircraft.model).rows(stack.lookahead_s)
        self._look = batched.Lookahead(np.array(a_row), float(b_h))
        self._stack = stack.params()
        # the env's first reset seeds both its own generator and the shield's
        self._rngs = [(agent_rng, np.random.default_rng(env_seed), np.random.default_rng(env_seed))
                      for agent_rng, env_seed in zip(self._agent_rngs, self._env_seeds,
                                                     strict=True)]
        self.episodes_done = 0
        #: The steps the last :meth:`train` recorded (its ``trace_steps``), ``(B, steps, 6)``.
        self.trace = np.zeros((self.n_learners, 0, 6))

    def train(
        self,
        schedule: Schedule,
        chunk_episodes: int | None = None,
        callback: Callable[[int, PitchBatchHistory], None] | None = None,
        trace_steps: int = 0,
    ) -> PitchBatchHistory:
        """Run the whole ``schedule`` for every learner, from the current tables.

        Args:
            schedule: the protocol (greedy episodes, ε decay).
            chunk_episodes: episodes per kernel call and learner (default: all at once).
                Results do not depend on it; ``callback`` runs after each chunk.
            callback: called with ``(episodes done, history so far)`` after each chunk.
            trace_steps: record the first ``trace_steps`` steps of each learner in
                :attr:`trace` (``(B, trace_steps, 6)``: state, proposed, executed, reward,
                cost, next state), for equivalence checks.

        Returns:
            The metrics of every learner and episode.
        """
        n_ep = schedule.n_episodes
        chunk = n_ep if chunk_episodes is None else int(chunk_episodes)
        if chunk < 1:
            raise ValueError(f"chunk_episodes={chunk_episodes!r}: expected an integer >= 1")
        greedy, eps = episode_epsilons(schedule, self.configs)
        stats = np.zeros((self.n_learners, n_ep, batched.N_STATS))
        self.trace = np.zeros((self.n_learners, int(trace_steps), 6))
        bins, field = self.bins.tables, self.stack.field.params
        for start in range(0, n_ep, chunk):
            stop = min(start + chunk, n_ep)
            for b in range(self.n_learners):
                agent_rng, env_rng, shield_rng = self._rngs[b]
                trace = self.trace[b] if start == 0 else self.trace[b, :0]
                batched.run_learner_episodes(
                    self.q[b], self._learners[b], self._stack, self._physics, bins, field,
                    self._look, agent_rng, env_rng, shield_rng, eps[b, start:stop],
                    greedy[start:stop], stats[b, start:stop], trace,
                )
            self.episodes_done += stop - start
            if callback is not None:
                callback(stop, PitchBatchHistory._from_stats(greedy[:stop], eps[:, :stop],
                                                             stats[:, :stop]))
        return PitchBatchHistory._from_stats(greedy, eps, stats)
