"""``B`` tabular learners trained in lock-step on the batched LTI pitch-tracking task.

A sweep (seeds x hyperparameter points x integrations) is one :class:`LockstepTabular`: it
holds ``B`` independent Q-tables and advances every learner by the same episodes of the same
:class:`~agents.schedule.Schedule`, in one process. The physics comes from a
:class:`~envs.vector.BatchedLTIVectorEnv` (its aircraft's ``Ad``/``Bd``, its task and its
action levels); the loop itself is the fused numba kernel
:func:`agents.tabular.batched.run_learner_episodes`, which reproduces, step for step, the
Gymnasium stack :meth:`EnvStack.wrap` builds around
:class:`~envs.f16.F16PitchTrackEnv` and the :class:`~agents.tabular.TabularAgent` driving it.

Equivalence and seeding
    Learner ``b`` with seed ``seeds[b]`` and config ``configs[b]`` ends with the same Q-table
    and the same episode metrics as ``TabularAgent(configs[b]).train(stack.wrap(env),
    schedule, seed=seeds[b])`` on the single env: the seed is split the same way, and the
    kernel draws from numpy ``Generator`` objects (numba draws the same streams) in the same
    order as the agent, the env and the shield. Each learner owns its generators, so learner
    ``b`` does not depend on ``B``, on the other learners, or on how the run is chunked.
    The exception is the softmax policies: their exponentials and sums are computed in a
    different order from numpy's, so their probabilities agree to rounding only.

Memory layout
    ``q`` is ``(B, S, A)`` float64, C-contiguous: each learner's table is one block, and the
    kernel runs a learner for whole episodes, so that block stays in cache while it learns.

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

from agents.base import EpisodeMetrics
from agents.schedule import Schedule
from agents.tabular import batched
from agents.tabular.agent import POLICIES, QPF_MODES, TabularAgent, TabularConfig
from agents.tabular.updates import RULES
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

__all__ = ["BatchHistory", "EnvStack", "LockstepTabular"]

SHAPINGS = ("off", "rpf", "potential")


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

    def _packed(self) -> tuple[np.ndarray, np.ndarray]:
        f = self.field
        form = batched.FIELD_THESIS if f.form == "thesis" else batched.FIELD_KHATIB
        ff = np.array([form, f.k, f.rho0, f.h_safe, f.d0], dtype=float)
        sf = np.array([SHAPINGS.index(self.shaping), self.k_shaping, self.shaping_gamma,
                       float(self.shield), self.u_high, self.penalty,
                       OVERRIDES.index(self.override)], dtype=float)
        return ff, sf


@dataclass(frozen=True)
class BatchHistory:
    """Per-learner, per-episode metrics of a lock-step run; arrays are ``(B, n_episodes)``.

    Attributes:
        greedy: ``(n_episodes,)`` whether each episode ran without exploration.
        epsilon: the ε each learner used (0 in greedy episodes).
        episode_return: undiscounted sum of the rewards the learner saw (shaped if shaping).
        length: steps.
        cost: steps outside the safe band.
        interventions: steps the shield overrode.
        terminated: the episode left the fatal band.
        mean_abs_q_err: mean ``|q_err|`` over the episode's steps, deg/s.
        mean_abs_h_err: mean ``|h_err|``, ft.
        max_abs_h_err: largest ``|h_err|``, ft.
        return_raw: the task's own return, before any reward shaping.
        q_rmse: RMS of ``q_err`` over the episode's steps, deg/s.
        h_rmse: RMS of ``h_err``, ft.
    """

    greedy: np.ndarray
    epsilon: np.ndarray
    episode_return: np.ndarray
    length: np.ndarray
    cost: np.ndarray
    interventions: np.ndarray
    terminated: np.ndarray
    mean_abs_q_err: np.ndarray
    mean_abs_h_err: np.ndarray
    max_abs_h_err: np.ndarray
    return_raw: np.ndarray
    q_rmse: np.ndarray
    h_rmse: np.ndarray

    @classmethod
    def _from_stats(cls, greedy: np.ndarray, eps: np.ndarray, stats: np.ndarray) -> BatchHistory:
        col = {name: stats[..., i] for i, name in enumerate(batched.STATS)}
        length = col["length"].astype(np.int64)
        return cls(greedy, eps, col["return"], length, col["cost"],
                   col["interventions"].astype(np.int64), col["terminated"].astype(bool),
                   col["sum_abs_q_err"] / length, col["sum_abs_h_err"] / length,
                   col["max_abs_h_err"], col["return_raw"],
                   np.sqrt(col["sum_sq_q_err"] / length), np.sqrt(col["sum_sq_h_err"] / length))

    def metrics(self, b: int) -> list[EpisodeMetrics]:
        """Learner ``b``'s episodes as the records :meth:`TabularAgent.train` returns."""
        return [
            EpisodeMetrics(
                episode=e, greedy=bool(self.greedy[e]), epsilon=float(self.epsilon[b, e]),
                episode_return=float(self.episode_return[b, e]), length=int(self.length[b, e]),
                cost=float(self.cost[b, e]), interventions=int(self.interventions[b, e]),
                terminated=bool(self.terminated[b, e]), truncated=not self.terminated[b, e],
                termination="envelope" if self.terminated[b, e] else "time",
            )
            for e in range(self.greedy.shape[0])
        ]


class LockstepTabular:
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
        seeds = [int(s) for s in seeds]
        if not seeds:
            raise ValueError("seeds=[]: expected at least one seed (one per learner)")
        n = len(seeds)
        configs = [configs] * n if isinstance(configs, TabularConfig) else list(configs)
        if len(configs) != n or not all(isinstance(c, TabularConfig) for c in configs):
            raise ValueError(f"configs: expected one TabularConfig or {n} (one per seed), got "
                             f"{len(configs)}")
        if len(bins.counts) > OBS_HIGH.shape[0]:
            raise ValueError(f"bins over {len(bins.counts)} components: the observation has "
                             f"{OBS_HIGH.shape[0]}")
        self.env, self.configs, self.seeds, self.stack, self.bins = env, configs, seeds, stack, bins
        task = env.task
        self.q = np.stack([np.full((bins.n_states, task.n_levels), float(c.q_init))
                           for c in configs])
        self._fp = np.array([[c.alpha, c.gamma, c.tau, c.k_softmax, c.k_qpf] for c in configs])
        self._ip = np.array([[RULES[c.rule], POLICIES.index(c.policy), QPF_MODES.index(c.qpf),
                              ("proposed", "previous").index(c.penalty_target),
                              int(c.learn_in_greedy)] for c in configs], dtype=np.int64)
        self._eps0 = np.array([c.epsilon for c in configs])
        self._physics = self._pack_physics()
        self._ff, self._sf = stack._packed()
        # TabularAgent.train's split: one stream for the agent, one seed for the env's first
        # reset; the shield is reseeded with that same seed by the reset.
        self._rngs = []
        for s in seeds:
            agent_seq, env_seq = np.random.SeedSequence(s).spawn(2)
            env_seed = int(env_seq.generate_state(1)[0])
            self._rngs.append((np.random.default_rng(agent_seq), np.random.default_rng(env_seed),
                               np.random.default_rng(env_seed)))
        self.episodes_done = 0

    @property
    def n_learners(self) -> int:
        """``B``."""
        return self.q.shape[0]

    def _pack_physics(self) -> tuple:
        env, task, bins = self.env, self.env.task, self.bins
        t = np.arange(task.max_steps + 1) * task.dt
        phase = task.q_ref_omega_rad_s * t
        sinp = np.sin(phase)  # evaluated by numpy, exactly as envs.task.evaluate does
        qref = task.q_ref_amplitude_deg_s * sinp
        d = len(bins.counts)
        inner = np.full((d, max(bins.counts)), np.inf)
        for j in range(d):
            inner[j, : bins.counts[j] - 1] = bins.edges(j)[1:-1]
        lows = np.array(bins.lows)
        counts = np.array(bins.counts, dtype=np.int64)
        inv_widths = counts / (np.array(bins.highs) - lows)
        strides = np.cumprod(np.r_[counts[1:], 1][::-1])[::-1].copy()
        fatal = math.inf if task.fatal_band_ft is None else task.fatal_band_ft
        tf = np.array([task.w_q, task.w_h, task.bonus, task.q_band_deg_s, task.h_band_ft,
                       task.safe_band_ft, fatal, task.h_ref_offset_ft, task.max_steps], float)
        a_row, b_h = AltitudePredictor(env.aircraft.model).rows(self.stack.lookahead_s)
        return (np.ascontiguousarray(env.aircraft.Ad), np.ascontiguousarray(env.aircraft.Bd),
                np.array(task.init_half_widths), np.array(env.action_levels_deg), qref, sinp,
                np.cos(phase), OBS_HIGH.astype(float), inner, lows, inv_widths, counts, strides,
                tf, a_row, float(b_h))

    def train(
        self,
        schedule: Schedule,
        chunk_episodes: int | None = None,
        callback: Callable[[int, BatchHistory], None] | None = None,
        trace_steps: int = 0,
    ) -> BatchHistory:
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
        greedy = np.array([schedule.is_greedy(e) for e in range(n_ep)])
        factor = np.array([schedule.epsilon(e, 1.0) for e in range(n_ep)])
        # schedule.epsilon computes eps0 * factor**n; the same product, per learner
        greedy_policy = np.array([c.policy == "greedy" for c in self.configs])
        eps = np.where(greedy[None, :] | greedy_policy[:, None], 0.0,
                       self._eps0[:, None] * factor[None, :])
        stats = np.zeros((self.n_learners, n_ep, batched.N_STATS))
        self.trace = np.zeros((self.n_learners, int(trace_steps), 6))
        (ad, bd, widths0, levels, qref, sinp, cosp, obs_high, inner, lows, inv_widths, counts,
         strides, tf, a_row, b_h) = self._physics
        for start in range(0, n_ep, chunk):
            stop = min(start + chunk, n_ep)
            for b in range(self.n_learners):
                agent_rng, env_rng, shield_rng = self._rngs[b]
                trace = self.trace[b] if start == 0 else self.trace[b, :0]
                batched.run_learner_episodes(
                    self.q[b], self._fp[b], self._ip[b], agent_rng, env_rng, shield_rng,
                    ad, bd, widths0, levels, qref, sinp, cosp, obs_high, inner, lows, inv_widths,
                    counts, strides, tf, self._ff, self._sf, a_row, b_h, eps[b, start:stop],
                    greedy[start:stop], stats[b, start:stop], trace,
                )
            self.episodes_done += stop - start
            if callback is not None:
                callback(stop, BatchHistory._from_stats(greedy[:stop], eps[:, :stop],
                                                        stats[:, :stop]))
        return BatchHistory._from_stats(greedy, eps, stats)

    def agent(self, b: int) -> TabularAgent:
        """Learner ``b`` as a :class:`TabularAgent` (a copy of its table), to act or save."""
        agent = TabularAgent(self.configs[b])
        agent.q = self.q[b].copy()
        return agent
