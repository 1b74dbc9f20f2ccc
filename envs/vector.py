"""Vector envs of the pitch-tracking task.

:class:`BatchedLTIVectorEnv` flies ``B`` aircraft on one LTI model in a single process: a step
is one compiled pass of :func:`aircraft.lti.lti_step` over the batch plus the shared task
math of :mod:`envs.task`, so thousands of aircraft step about as fast as one. Its
:meth:`~BatchedLTIVectorEnv.packed_physics` hands the same model and task to compiled
episode loops (the lock-step learners of :mod:`agents.tabular.lockstep`). JSBSim flies one
airframe per instance, so :func:`make_jsbsim_vector_env` runs one
:class:`~envs.f16.F16PitchTrackEnv` per sub-env instead (in worker processes by default).

Seeding and equivalence
    ``reset(seed=s)`` seeds env ``i`` with ``s + i`` exactly as a single env's
    ``reset(seed=s + i)`` does, and both draw each episode's start with
    :func:`envs.task.sample_episode_start` from that generator. Env ``i`` of the batch
    therefore reproduces a single env seeded with ``s + i``, episode after episode.

Autoreset
    Gymnasium's next-step mode, as :class:`gymnasium.vector.SyncVectorEnv` does by default:
    the step after an episode ended returns the new episode's first observation, reward 0 and
    ``terminated = truncated = False``; the action passed for that env is ignored.

Infos
    A dict of arrays of length ``B``, each key with its ``_key`` mask (all True), as
    :class:`~gymnasium.vector.SyncVectorEnv` builds them from the single env's info:
    ``cost``, ``h_err_ft``, ``q_err_deg_s``, ``q_ref_deg_s``, ``elevator_deg``, ``time_s``
    (float64), ``termination`` (object array of ``None``, ``"time"`` or ``"envelope"``, with
    the single env's charge for the remaining steps on an ``"envelope"`` step; an LTI model
    never diverges) and ``state``, the ``(B, 5)`` deviation states (the single
    env's ``info["state"]``, documented in :mod:`envs.f16`).

Randomness
    Each sub-env draws its initial states from its own generator; they are the env's
    resumable random state through :class:`envs.layers.RandomStateful` (``rng_state``,
    ``set_rng_state``; labels ``start0`` ... ``start{B-1}``).
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv, VectorEnv
from gymnasium.vector.utils import batch_space

from aircraft import LTIAircraft
from aircraft.lti import LTIModel
from aircraft.state import StateIndex
from envs import task as task_math
from envs.f16 import (
    LTI_BACKENDS,
    F16PitchTrackEnv,
    PitchTrackArgs,
    check_backend,
    observation_space,
    single_action_space,
)
from envs.fused import TaskParams
from envs.layers import generator_from_state
from envs.task import AltitudePredictor

__all__ = ["LTI_BACKENDS", "BatchedLTIVectorEnv", "PackedPhysics", "make_jsbsim_vector_env"]


class PackedPhysics(NamedTuple):
    """One aircraft of :class:`BatchedLTIVectorEnv` and its task, as compiled loops read them.

    Everything time-dependent is tabulated per step index ``0..max_steps``, by the same NumPy
    calls the env makes (:func:`envs.task.reference_phase`), so a compiled loop that steps
    with :func:`aircraft.lti.lti_step` and scores with :mod:`envs.fused` reproduces the env
    bit for bit.
    """

    ad: np.ndarray
    """Discrete state matrix ``(5, 5)``."""
    bd: np.ndarray
    """Discrete input column ``(5,)``, per degree."""
    init_widths: np.ndarray
    """Initial-noise half-widths ``(5,)`` (:attr:`TaskConfig.init_half_widths`)."""
    levels: np.ndarray
    """Elevator level per action, deg."""
    q_ref: np.ndarray
    """Pitch-rate reference per step index, deg/s."""
    sin_phase: np.ndarray
    """``sin(omega t)`` per step index."""
    cos_phase: np.ndarray
    """``cos(omega t)`` per step index."""
    max_steps: int
    """Steps per episode."""
    task: TaskParams
    """Reward, cost and observation constants."""


class BatchedLTIVectorEnv(VectorEnv):
    """``num_envs`` pitch-tracking tasks on one batched LTI aircraft, in one process.

    Args:
        num_envs: number of aircraft ``B``.
        backend: ``lti-thesis`` (default) or ``lti-jsbsim``.
        **kwargs: the other arguments of :class:`~envs.f16.PitchTrackArgs` (trim
            condition, ``continuous``: Box actions ``(B, 1)`` in degrees instead of level
            indices ``(B,)``, task, the JSBSim settings of ``lti-jsbsim``'s linearisation);
            not ``lateral_hold``, which only JSBSim flies, and no disturbances (refused:
            they are flown by :class:`~envs.f16.F16PitchTrackEnv`).

    >>> envs = BatchedLTIVectorEnv(3, task={"duration_s": 0.4})
    >>> obs, infos = envs.reset(seed=1)
    >>> obs.shape, envs.action_space
    ((3, 6), MultiDiscrete([11 11 11]))
    >>> for _ in range(2):
    ...     obs, rewards, terminated, truncated, infos = envs.step(np.array([5, 5, 5]))
    >>> truncated.tolist(), infos["termination"].tolist()
    ([True, True, True], ['time', 'time', 'time'])
    """

    metadata: dict[str, Any] = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs: int, backend: str = "lti-thesis", **kwargs: Any) -> None:
        if isinstance(num_envs, bool) or int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs={num_envs!r}: expected an integer >= 1")
        check_backend(backend, LTI_BACKENDS)
        if "lateral_hold" in kwargs:
            raise TypeError("lateral_hold: the LTI backends have no lateral axis to hold")
        settings = PitchTrackArgs(backend, **kwargs)
        if settings.disturbances().active or settings.noise().active:
            raise ValueError("turbulence, gust and sensor_noise: the batched LTI env flies still "
                             "air without sensor noise; use F16PitchTrackEnv (or Gymnasium's "
                             "SyncVectorEnv of it) for disturbances")
        self.num_envs = int(num_envs)
        self.settings = settings
        self.task = settings.task_config()
        self.backend = backend
        self.continuous = settings.continuous
        aircraft = settings.make_aircraft(self.task.dt, batch_size=self.num_envs)
        assert isinstance(aircraft, LTIAircraft)
        self.aircraft = aircraft
        self.action_levels_deg = np.array(self.task.action_levels_deg)
        self.single_observation_space = observation_space()
        self.single_action_space = single_action_space(self.task, self.continuous)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.metadata = {**self.metadata, "render_fps": 1.0 / self.task.dt}
        self._predictor = AltitudePredictor(aircraft.model)
        self._rngs: list[np.random.Generator] | None = None
        self._steps = np.zeros(self.num_envs, dtype=np.int64)
        self._autoreset = np.zeros(self.num_envs, dtype=bool)

    # ------------------------------------------------------------------ API
    def reset(
        self, *, seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every env; ``seed`` is an int (env ``i`` gets ``seed + i``) or one per env.

        ``options={"deviation": x}`` starts every env at ``x``, shape ``(5,)`` or ``(B, 5)``.
        """
        seeds = self._per_env_seeds(seed)
        if self._rngs is None or seed is not None:
            old = self._rngs
            self._rngs = [
                seeding.np_random(s)[0] if (s is not None or old is None) else old[i]
                for i, s in enumerate(seeds)
            ]
            if isinstance(seed, int):
                self._np_random, self._np_random_seed = seeding.np_random(seed)
        everyone = np.ones(self.num_envs, dtype=bool)
        deviation = self._draw_starts(everyone)
        options = options or {}
        unknown = sorted(set(options) - {"deviation"})
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}: expected only 'deviation'")
        if "deviation" in options:
            deviation = np.asarray(options["deviation"], float)
            if deviation.shape not in ((5,), (self.num_envs, 5)) or not np.all(
                np.isfinite(deviation)
            ):
                raise ValueError(f"reset option deviation of shape {deviation.shape}: expected "
                                 f"finite values of shape (5,) or ({self.num_envs}, 5)")
            deviation = np.broadcast_to(deviation, (self.num_envs, 5))
        self.aircraft.reset(deviation)
        self._steps[:] = 0
        self._autoreset[:] = False
        signals = task_math.evaluate(self.task, self.aircraft.state, np.zeros(self.num_envs))
        termination = np.full(self.num_envs, None, dtype=object)
        return signals.obs, self._infos(signals, np.zeros(self.num_envs), termination,
                                        np.zeros(self.num_envs))

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every env; envs whose episode ended on the previous step start a new one."""
        if self._rngs is None:
            raise RuntimeError("call reset() before step()")
        elevator = self._elevator_deg(actions)
        restart = self._autoreset
        elevator[restart] = 0.0
        self.aircraft.step(elevator)
        self._steps += 1
        if restart.any():
            self.aircraft.reset_where(restart, self._draw_starts(restart))
            self._steps[restart] = 0
        t = self._steps * self.task.dt
        signals = task_math.evaluate(self.task, self.aircraft.state, t,
                                     steps_left=self.task.max_steps - self._steps)
        terminated = signals.outside_envelope & ~restart
        truncated = (self._steps >= self.task.max_steps) & ~terminated & ~restart
        termination = np.full(self.num_envs, None, dtype=object)
        termination[truncated] = "time"
        termination[terminated] = "envelope"
        rewards = np.where(restart, 0.0, signals.reward)
        cost = np.where(restart, 0.0, signals.cost)
        self._autoreset = terminated | truncated
        infos = self._infos(signals, elevator, termination, cost)
        return signals.obs, rewards, terminated, truncated, infos

    def packed_physics(self) -> PackedPhysics:
        """The model and the task of every aircraft here, for compiled episode loops."""
        task = self.task
        q_ref, sin_phase, cos_phase = task_math.reference_phase(
            task, np.arange(task.max_steps + 1) * task.dt
        )
        return PackedPhysics(
            np.ascontiguousarray(self.aircraft.Ad), np.ascontiguousarray(self.aircraft.Bd),
            np.array(task.init_half_widths), np.array(self.action_levels_deg), q_ref,
            sin_phase, cos_phase, task.max_steps, task.params,
        )

    # ------------------------------------------------------- wrapper contract
    def linear_model(self) -> LTIModel:
        """The continuous linear model every sub-env flies (see ``F16PitchTrackEnv``)."""
        return self.aircraft.model

    def rng_state(self) -> dict[str, Any]:
        """The state of each sub-env's start generator (``start<i>``); empty before reset."""
        return {f"start{i}": rng.bit_generator.state for i, rng in enumerate(self._rngs or ())}

    def set_rng_state(self, state: Mapping[str, Any]) -> None:
        """Restore what :meth:`rng_state` returned."""
        labels = [f"start{i}" for i in range(self.num_envs)]
        if sorted(state) != sorted(labels):
            raise ValueError(f"BatchedLTIVectorEnv owns the generators {labels}; got the "
                             f"labels {sorted(state)}")
        self._rngs = [generator_from_state(state[label]) for label in labels]

    def predict_h_err(self, horizon_s: float) -> np.ndarray:
        """Predicted ``h_err`` (ft) after holding each level for ``horizon_s``, ``(B, n)``."""
        return self._predictor.predict_h_err(
            self.task, self.aircraft.state, self.action_levels_deg, horizon_s
        )

    def recovery_actions(self) -> np.ndarray:
        """Boolean mask ``(B, n_levels)`` of the levels that point back toward ``h_ref``."""
        h_err = self.aircraft.state[:, StateIndex.H] - self.task.h_ref_offset_ft
        return task_math.recovery_actions(h_err, self.action_levels_deg)

    # -------------------------------------------------------------- helpers
    def _per_env_seeds(self, seed: int | Sequence[int | None] | None) -> list[int | None]:
        if seed is None:
            return [None] * self.num_envs
        expected = f"seed={seed!r}: expected an int or {self.num_envs} seeds"
        if isinstance(seed, bool):
            raise ValueError(expected)
        if isinstance(seed, int | np.integer):
            return [int(seed) + i for i in range(self.num_envs)]
        seeds = list(seed)
        if len(seeds) != self.num_envs:
            raise ValueError(expected)
        return seeds

    def _draw_starts(self, mask: np.ndarray) -> np.ndarray:
        assert self._rngs is not None
        return np.array([task_math.sample_episode_start(self.task, self._rngs[i])[0]
                         for i in np.flatnonzero(mask)]).reshape(-1, 5)

    def _elevator_deg(self, actions: np.ndarray) -> np.ndarray:
        actions = np.asarray(actions)
        if self.continuous:
            values = actions.astype(float).reshape(-1)
            if values.shape != (self.num_envs,) or not np.all(np.isfinite(values)):
                raise ValueError(f"actions of shape {actions.shape}: expected ({self.num_envs}, "
                                 "1) finite elevator deviations in degrees")
            limit = self.task.max_elevator_deg
            return np.clip(values, -limit, limit)
        if (actions.shape != (self.num_envs,) or not np.issubdtype(actions.dtype, np.integer)
                or actions.min() < 0 or actions.max() >= self.task.n_levels):
            raise ValueError(f"actions={actions!r}: expected {self.num_envs} integer level "
                             f"indices in [0, {self.task.n_levels})")
        return self.action_levels_deg[actions]

    def _infos(self, signals: task_math.TaskSignals, elevator: np.ndarray,
               termination: np.ndarray, cost: np.ndarray) -> dict[str, Any]:
        values = {
            "cost": cost,
            "h_err_ft": signals.h_err_ft,
            "q_err_deg_s": signals.q_err_deg_s,
            "q_ref_deg_s": signals.q_ref_deg_s,
            "elevator_deg": np.array(elevator, dtype=float),
            "time_s": self._steps * self.task.dt,
            "termination": termination,
            "state": self.aircraft.state,  # a new (B, 5) array
        }
        infos: dict[str, Any] = {}
        for key, value in values.items():
            infos[key] = value
            infos[f"_{key}"] = np.ones(self.num_envs, dtype=bool)
        return infos


def make_jsbsim_vector_env(
    n_envs: int, *, asynchronous: bool = True, **kwargs: Any
) -> AsyncVectorEnv | SyncVectorEnv:
    """``n_envs`` JSBSim :class:`~envs.f16.F16PitchTrackEnv` sub-envs in a Gymnasium vector env.

    Args:
        n_envs: number of sub-envs (one JSBSim instance each).
        asynchronous: one worker process per sub-env (``AsyncVectorEnv``); ``False`` steps
            them in this process (``SyncVectorEnv``), which is what tests use.
        **kwargs: passed to :class:`~envs.f16.F16PitchTrackEnv` (``backend`` is fixed).
    """
    if isinstance(n_envs, bool) or int(n_envs) != n_envs or n_envs < 1:
        raise ValueError(f"n_envs={n_envs!r}: expected an integer >= 1")
    backend = kwargs.pop("backend", "jsbsim")
    if backend != "jsbsim":
        raise ValueError(f"backend={backend!r}: make_jsbsim_vector_env flies 'jsbsim'; use "
                         "BatchedLTIVectorEnv for the LTI backends")
    env_fns = [functools.partial(F16PitchTrackEnv, backend="jsbsim", **kwargs)
               for _ in range(int(n_envs))]
    vector_cls = AsyncVectorEnv if asynchronous else SyncVectorEnv
    return vector_cls(env_fns, autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP)
