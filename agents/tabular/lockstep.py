"""``B`` tabular learners trained in lock-step on the batched LTI pitch-tracking task.

A sweep (seeds x hyperparameter points x integrations) is one :class:`LockstepTabular`: it
holds ``B`` independent Q-tables and advances every learner by the same episodes of the same
:class:`~agents.schedule.Schedule`, in one process. The physics comes from a
:class:`~envs.vector.BatchedLTIVectorEnv` (:meth:`~envs.vector.BatchedLTIVectorEnv.packed_physics`:
its discrete model, its task and its action levels); the loop itself is the fused numba kernel
:func:`agents.tabular.batched.run_learner_episodes`, which reproduces, step for step, the
Gymnasium stack :meth:`WrapperStack.wrap <envs.wrappers.stack.WrapperStack.wrap>` builds
around :class:`~envs.f16.F16PitchTrackEnv` and the :class:`~agents.tabular.TabularAgent`
driving it.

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

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from agents.schedule import Schedule
from agents.tabular import batched
from agents.tabular.agent import TabularConfig
from agents.tabular.lockstep_base import BatchHistory, LockstepLearners, episode_epsilons
from envs.task import OBS_HIGH, AltitudePredictor
from envs.vector import BatchedLTIVectorEnv
from envs.wrappers import THESIS_TABLE1, PotentialField, WrapperStack

__all__ = ["THESIS_STACK", "LockstepTabular", "PitchBatchHistory"]

#: The default stack of the lock-step learners: the thesis field and Table-1 bins, no
#: shaping, no shield.
THESIS_STACK = WrapperStack(field=PotentialField(), bins=THESIS_TABLE1)
#: Policies that read the field (``info["apf"]``, ``info["apf_per_action"]``).
_FIELD_POLICIES = ("backtracking", "softmax1", "softmax2")


@dataclass(frozen=True)
class PitchBatchHistory(BatchHistory):
    """:class:`~agents.tabular.lockstep_base.BatchHistory` of the pitch-tracking task.

    Attributes:
        terminated: the episode left the envelope (else it ran out of time).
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
        """Terminated on leaving the envelope ("envelope"), else truncated ("time")."""
        terminated = bool(self.terminated[b, e])
        return terminated, not terminated, "envelope" if terminated else "time"


class LockstepTabular(LockstepLearners):
    """``B`` Q-table learners on the batched LTI task (see the module docstring).

    Args:
        env: the batched LTI vector env whose aircraft and task the learners fly (any
            ``num_envs``: only its model, task and levels are used).
        configs, seeds: as for :class:`~agents.tabular.lockstep_base.LockstepLearners`, which
            also holds the tables ``q``.
        stack: the env-side integrations (field, shaping, shield, bins), shared by the
            batch; it must have bins, and a field wherever a layer or a learner reads one.
    """

    def __init__(
        self,
        env: BatchedLTIVectorEnv,
        configs: TabularConfig | Sequence[TabularConfig],
        seeds: Sequence[int],
        stack: WrapperStack = THESIS_STACK,
    ) -> None:
        if not isinstance(env, BatchedLTIVectorEnv) or env.continuous:
            raise ValueError(f"env={env!r}: expected a discrete-action BatchedLTIVectorEnv")
        bins = stack.bins
        if bins is None:
            raise ValueError("stack.bins=None: the Q-tables need a TableDiscretisation")
        if len(bins.counts) > OBS_HIGH.shape[0]:
            raise ValueError(f"bins over {len(bins.counts)} components: the observation has "
                             f"{OBS_HIGH.shape[0]}")
        super().__init__(configs, seeds, bins.n_states, env.task.n_levels)
        if stack.field is None:
            # The kernel always knows the field; the Gymnasium stack would find no info["apf"].
            readers = [f"qpf={c.qpf!r}, policy={c.policy!r}" for c in self.configs
                       if c.qpf != "off" or c.policy in _FIELD_POLICIES]
            if stack.shaping != "off" or stack.shield:
                readers.insert(0, f"shaping={stack.shaping!r}, shield={stack.shield!r}")
            if readers:
                raise ValueError(f"{readers[0]} need the potential field, but the stack has "
                                 "no PotentialFieldWrapper (field=None)")
        self.env, self.stack = env, stack
        self._physics = env.packed_physics()
        a_row, b_h = AltitudePredictor(env.aircraft.model).rows(stack.lookahead_s)
        self._look = batched.Lookahead(np.array(a_row), float(b_h))
        packed = stack.packed()
        assert packed.bins is not None  # stack.bins is checked above
        self._stack_params, self._field, self._bins = packed.params, packed.field, packed.bins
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
        params, field, bins = self._stack_params, self._field, self._bins
        for start in range(0, n_ep, chunk):
            stop = min(start + chunk, n_ep)
            for b in range(self.n_learners):
                agent_rng, env_rng, shield_rng = self._rngs[b]
                trace = self.trace[b] if start == 0 else self.trace[b, :0]
                batched.run_learner_episodes(
                    self.q[b], self._learners[b], params, self._physics, bins, field,
                    self._look, agent_rng, env_rng, shield_rng, eps[b, start:stop],
                    greedy[start:stop], stats[b, start:stop], trace,
                )
            self.episodes_done += stop - start
            if callback is not None:
                callback(stop, PitchBatchHistory._from_stats(greedy[:stop], eps[:, :stop],
                                                             stats[:, :stop]))
        return PitchBatchHistory._from_stats(greedy, eps, stats)
