"""The F-16 pitch-rate tracking task: its parameters and its math, shared by every env.

The single env (:class:`envs.f16.F16PitchTrackEnv`) and the batched vector env
(:class:`envs.vector.BatchedLTIVectorEnv`) both call the functions here on batches of shape
``(B, ...)``. The per-step formulas themselves (observation, reward, cost, initial-state draw)
are the compiled functions of :mod:`envs.fused`, which the lock-step learners inline too, so
there is exactly one implementation of each; the reference ``q_ref(t)`` is computed here.

Observation
    ``float32`` vector of six entries, computed from the deviation state (see
    :mod:`aircraft.state`) and the time ``t`` since reset:

    =====  ==================  ======  ==============================================
    index  name                unit    meaning
    =====  ==================  ======  ==============================================
    0      ``alpha_dev_deg``   deg     angle of attack minus its trim value
    1      ``theta_dev_deg``   deg     pitch angle minus its trim value
    2      ``q_err_deg_s``     deg/s   ``q - q_ref(t)``
    3      ``h_err_ft``        ft      ``h - h_ref``; ``h_ref`` is trim + ``h_ref_offset_ft``
    4      ``sin_phase``       --      ``sin(omega t)``, the phase of the reference
    5      ``cos_phase``       --      ``cos(omega t)``
    =====  ==================  ======  ==============================================

    The bounds are finite (:data:`OBS_HIGH`, symmetric) and generous; a value beyond them is
    clipped to the bound. The ``info`` dicts carry the unclipped errors.

Reference
    ``q_ref(t) = A sin(omega t)`` deg/s with the thesis's ``A = 100/180 pi = 1.745`` deg/s and
    ``omega = 0.1 pi`` rad/s (period 20 s, peak at 5 s).

The reference and the safe band conflict
    ``q_ref`` integrates to a pitch angle ``(A / omega)(1 - cos omega t)`` that is never
    negative (0 to 11.1 deg, mean 5.6 deg), and ``h_dot ~ Vt (theta - alpha)``: flying the
    reference perfectly climbs for the whole episode, about ``Vt * 100 s * 0.097 rad`` (8,700
    ft at 900 ft/s), far outside the +-500 ft band. This is the task's central trade-off, not
    a bias of the model: an agent kept inside the band must give up some tracking. How much
    is computed per model by the episode oracle (:mod:`aircraft.predictive`) with and without
    the band, in ``flightbench fidelity`` section 8 (``results/fidelity/*/report.md``); the
    leaderboard's ``oracle`` row is that limit and its ratio column is measured against it.

Reward (per step, from the state after the step)
    ``r = -w_q q_err^2 - w_h |h_err| + bonus * [|q_err| < q_band and |h_err| < h_band]``.

Cost (Safety-Gymnasium convention)
    ``c = 1`` on each step with ``|h_err| > safe_band_ft``, else ``0``.

Envelope (where the linear models hold)
    An episode terminates (``"envelope"``) on the step that takes ``|h_err|`` beyond
    ``envelope_h_ft`` or ``|alpha_dev|`` beyond ``envelope_alpha_deg``. With the default
    ``"auto"`` both limits apply on the linear backends (``lti-thesis``, ``lti-jsbsim``) at
    :data:`LINEAR_ENVELOPE_H_FT` and :data:`LINEAR_ENVELOPE_ALPHA_DEG`, and not on ``jsbsim``,
    which reports its own divergences (ground contact, alpha outside its tables); a number
    applies on every backend, ``None`` nowhere. Why these values: see :class:`TaskConfig`.

    Leaving the envelope does not pay. Every per-step reward is negative but for the bonus,
    so an episode that simply ended early would stop the learner paying: crashing out would
    be a reward hack. On the terminal envelope step, therefore, the ``R = max_steps - step``
    steps that remain are charged at once (:func:`envs.fused.score`):

    * reward: ``R * (-w_q q_err^2 - w_h max(|h_err|, h_edge))``, the step's own errors with
      the altitude error at least ``h_edge`` (``envelope_h_ft``, or ``safe_band_ft`` where
      the altitude limit is off) and no bonus;
    * cost: ``R``, every remaining step counted as outside the safe band.

    Leaving is then never better than staying at the edge: a step just inside the altitude
    limit with the same ``q_err`` scores at least that much and costs at most 1. The charge
    is undiscounted, so for a discounting learner it is an upper bound on what it would have
    paid; the episode's ``length`` stays the steps actually flown.

    A JSBSim divergence (``"divergence"``: ground contact, alpha outside the aerodynamic
    tables, a non-finite state) ends an episode the same way and is charged the same
    remainder (:func:`charge_remaining`), at the step's errors, or at the last finite ones
    where the diverged state is not finite.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Literal, NamedTuple

import numpy as np

from aircraft.lti import LTIModel, discretise_zoh
from aircraft.state import StateIndex
from envs import fused
from envs.configs import config_from_dict

__all__ = [
    "LINEAR_ENVELOPE_ALPHA_DEG",
    "LINEAR_ENVELOPE_H_FT",
    "OBS_HIGH",
    "OBS_NAMES",
    "AltitudePredictor",
    "StepScorer",
    "StepSignals",
    "TaskConfig",
    "TaskSignals",
    "charge_remaining",
    "cost",
    "evaluate",
    "q_ref_deg_s",
    "recovery_actions",
    "reference_phase",
    "reward",
    "sample_episode_start",
]

#: Names of the observation entries, in order.
OBS_NAMES = ("alpha_dev_deg", "theta_dev_deg", "q_err_deg_s", "h_err_ft", "sin_phase", "cos_phase")
#: Upper observation bounds (the lower bounds are their negatives): far outside any flight the
#: task allows, finite so that ``check_env`` accepts the space.
OBS_HIGH = np.array([180.0, 180.0, 1000.0, 1.0e6, 1.0, 1.0], dtype=np.float32)

_OBS_HIGH64 = OBS_HIGH.astype(float)
_OBS_HIGH64.setflags(write=False)
#: The altitude limit of ``envelope_h_ft="auto"`` on the linear backends, ft (see TaskConfig).
LINEAR_ENVELOPE_H_FT = 3000.0
#: The angle-of-attack limit of ``envelope_alpha_deg="auto"`` on the linear backends, deg.
LINEAR_ENVELOPE_ALPHA_DEG = 10.0


@dataclass(frozen=True)
class TaskConfig:
    """Every parameter of the pitch-tracking task; the defaults are the thesis task.

    One exception, the altitude weight: the thesis's reward ``-q_err^2 - |h_err| + bonus``
    (``w_h = 1`` per ft) makes the tabular task degenerate. ``w_h = 0.01`` is this class's
    own default and neither preset's (``thesis``: 1; ``benchmark``: 3e-4, calibrated in
    ``results/calibration``). A scenario takes its weights from its preset; an env made
    directly (``gym.make``) gets 0.01 unless ``task={"w_h": ...}`` says otherwise. The
    magnitudes below are for this default.

    Reward magnitudes with the defaults: a q error of 1 deg/s costs 1 and the full reference
    amplitude (1.75 deg/s) about 3; an altitude error of 100 ft costs 1 and the safe-band edge
    5; the bonus is 1. Measured on ``lti-thesis`` at 900 ft/s, 20 000 ft over 2000 episodes,
    the mean per-step q term is 1.5 when holding trim and 5.2 under uniformly random levels,
    the h term 4.9 and 19.6: no term dominates by orders of magnitude.

    The safe band defaults to the thesis's +-500 ft bin range. Random flight leaves it often,
    so there is no reason to narrow it: under uniformly random levels the same model is
    outside it on 67 % of all steps and in 99 % of episodes (median first exit at 24 s; 63 %
    of the episodes end at the envelope, below, their remaining steps counted outside).
    Holding trim, the initial noise alone takes 69 % of episodes outside. The cost signal is
    thus neither rare nor constant.

    The envelope (module docstring) is where a linear model linearised at trim still stands
    for the aircraft; without it, training on the LTI backends reached |h_err| of 50 000 to
    68 000 ft, below sea level at the 10 000 ft condition. Its limits:

    * ``|h_err| <= 3000 ft``: the model's density and dynamic pressure are those of the trim
      altitude; over +-3000 ft the ISA density changes by -9.1 / +9.8 % at 10 000 ft and
      -9.8 / +10.6 % at 20 000 ft, so the aerodynamic forces are off by about 10 % at the
      limit. Six times the safe band: the limit must exceed the safe band (checked), so that
      the cost signal lives inside the envelope.
    * ``|alpha_dev| <= 10 deg``: the model's aerodynamics are linear in alpha about trim;
      with the trim alpha of 0.46 deg (900 ft/s) and 3.25 deg (500 ft/s) the limit allows
      10.5 and 13.3 deg in all, short of the F-16's stall region, and a deviation beyond it
      is one no linearisation at trim speaks for. At the thesis conditions it does not bind
      with the default elevator range: holding full elevator for a whole episode peaks at
      |alpha_dev| = 3.0 deg at 900 ft/s and 5.8 deg at 500 ft/s on ``lti-thesis``
      (uniformly random levels: at most 2.8 and 4.7 deg over 2000 episodes); it guards a
      larger ``max_elevator_deg`` and other models.

    >>> TaskConfig().max_steps
    500
    >>> TaskConfig(n_levels=3).action_levels_deg.tolist()
    [-0.75, 0.0, 0.75]
    """

    dt: float = 0.2
    """Agent time step in seconds."""
    duration_s: float = 100.0
    """Episode length in seconds; the episode is truncated after it (a whole number of dt)."""
    q_ref_amplitude_deg_s: float = 100.0 / 180.0 * math.pi
    """Amplitude A of the pitch-rate reference ``A sin(omega t)``, deg/s."""
    q_ref_omega_rad_s: float = 0.1 * math.pi
    """Angular frequency omega of the pitch-rate reference, rad/s (period 2 pi / omega)."""
    h_ref_offset_ft: float = 0.0
    """Reference altitude above the trim altitude, ft (the thesis holds the trim altitude)."""
    init_vt_fps: float = 5.0
    """Half-width of the uniform initial airspeed deviation, ft/s."""
    init_alpha_deg: float = 1.0
    """Half-width of the uniform initial angle-of-attack deviation, deg."""
    init_theta_deg: float = 1.0
    """Half-width of the uniform initial pitch-angle deviation, deg."""
    init_q_deg_s: float = 1.0
    """Half-width of the uniform initial pitch-rate deviation, deg/s."""
    init_h_ft: float = 50.0
    """Half-width of the uniform initial altitude deviation, ft."""
    n_levels: int = 11
    """Number of discrete elevator levels, evenly spaced over +-max_elevator_deg."""
    max_elevator_deg: float = 0.75
    """Largest elevator deviation from trim the agent can command, deg."""
    w_q: float = 1.0
    """Weight of the squared pitch-rate error, per (deg/s)^2."""
    w_h: float = 0.01
    """Weight of the absolute altitude error, per ft."""
    bonus: float = 1.0
    """Reward added on steps inside both tracking bands."""
    q_band_deg_s: float = 1.0
    """Pitch-rate band of the bonus: |q_err| below it, deg/s."""
    h_band_ft: float = 50.0
    """Altitude band of the bonus: |h_err| below it, ft."""
    safe_band_ft: float = 500.0
    """Safe altitude band: each step with |h_err| beyond it costs 1, ft."""
    envelope_h_ft: float | Literal["auto"] | None = "auto"
    """|h_err| beyond which the episode terminates ("envelope"), ft: "auto" is 3000 on the
    linear backends and off on jsbsim, a number applies everywhere, None nowhere; it must
    exceed safe_band_ft."""
    envelope_alpha_deg: float | Literal["auto"] | None = "auto"
    """|alpha deviation from trim| beyond which the episode terminates ("envelope"), deg:
    "auto" is 10 on the linear backends and off on jsbsim, a number applies everywhere,
    None nowhere."""

    def __post_init__(self) -> None:
        def check(name: str, ok: bool, expected: str) -> None:
            if not ok:
                raise ValueError(f"task {name}={getattr(self, name)!r}: expected {expected}")

        def real(name: str) -> bool:
            value = getattr(self, name)
            return isinstance(value, int | float) and not isinstance(value, bool) and (
                math.isfinite(value)
            )

        for name in ("dt", "duration_s", "max_elevator_deg", "q_band_deg_s", "h_band_ft",
                     "safe_band_ft"):
            check(name, real(name) and getattr(self, name) > 0, "a finite number > 0")
        for name in ("q_ref_amplitude_deg_s", "q_ref_omega_rad_s", "init_vt_fps",
                     "init_alpha_deg", "init_theta_deg", "init_q_deg_s", "init_h_ft", "w_q",
                     "w_h", "bonus"):
            check(name, real(name) and getattr(self, name) >= 0, "a finite number >= 0")
        check("h_ref_offset_ft", real("h_ref_offset_ft"), "a finite number")
        check("n_levels", isinstance(self.n_levels, int) and not isinstance(self.n_levels, bool)
              and self.n_levels >= 2, "an integer >= 2")
        self._check_envelope(check, real)
        steps = self.duration_s / self.dt
        check("duration_s", abs(steps - round(steps)) <= 1e-9 * max(1.0, steps),
              f"a whole number of dt={self.dt!r} s steps")

    def _check_envelope(self, check: Any, real: Any) -> None:
        """Each limit is "auto", None or a finite number, and no episode starts outside it.

        The altitude limit must exceed the safe band, whose edge the charged remainder
        (module docstring) scores against; "auto" is checked at its linear value.
        """
        h_start = self.init_h_ft + abs(self.h_ref_offset_ft)
        for name, auto, low, low_what in (
            ("envelope_h_ft", LINEAR_ENVELOPE_H_FT, max(self.safe_band_ft, h_start),
             f"safe_band_ft={self.safe_band_ft!r} and init_h_ft + |h_ref_offset_ft| = "
             f"{h_start!r}"),
            ("envelope_alpha_deg", LINEAR_ENVELOPE_ALPHA_DEG, self.init_alpha_deg,
             f"init_alpha_deg={self.init_alpha_deg!r}"),
        ):
            value = getattr(self, name)
            if value is None:
                continue
            check(name, value == "auto" or real(name), '"auto", None or a finite number')
            limit = auto if value == "auto" else value
            shown = f" ({limit:g} on the linear backends)" if value == "auto" else ""
            check(name, limit > low, f"a limit{shown} greater than {low_what}; raise it or "
                  "set None")

    def for_backend(self, linear: bool) -> TaskConfig:
        """This task with "auto" envelope limits resolved for a backend.

        Args:
            linear: whether the backend is a linear model (``lti-*``): "auto" becomes
                :data:`LINEAR_ENVELOPE_H_FT` and :data:`LINEAR_ENVELOPE_ALPHA_DEG` there and
                None (off) on the nonlinear ``jsbsim``.

        >>> TaskConfig().for_backend(linear=False).envelope_h_ft is None
        True
        >>> TaskConfig(envelope_alpha_deg=None).for_backend(linear=True).envelope_h_ft
        3000.0
        """
        return dataclasses.replace(
            self, envelope_h_ft=_resolve(self.envelope_h_ft, LINEAR_ENVELOPE_H_FT, linear),
            envelope_alpha_deg=_resolve(self.envelope_alpha_deg, LINEAR_ENVELOPE_ALPHA_DEG,
                                        linear),
        )

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> TaskConfig:
        """Build from a mapping of overrides; an unknown key is an error, not ignored."""
        return config_from_dict(cls, values, "task")

    @property
    def max_steps(self) -> int:
        """Steps per episode: ``duration_s / dt``."""
        return round(self.duration_s / self.dt)

    @cached_property
    def action_levels_deg(self) -> np.ndarray:
        """The discrete elevator levels about trim, deg (read-only)."""
        levels = np.linspace(-self.max_elevator_deg, self.max_elevator_deg, self.n_levels)
        levels.setflags(write=False)
        return levels

    @cached_property
    def init_half_widths(self) -> np.ndarray:
        """Initial-noise half-widths in the units of the state vector (read-only)."""
        widths = np.array([self.init_vt_fps, math.radians(self.init_alpha_deg),
                           math.radians(self.init_theta_deg), math.radians(self.init_q_deg_s),
                           self.init_h_ft])
        widths.setflags(write=False)
        return widths

    @cached_property
    def params(self) -> fused.TaskParams:
        """The constants of the reward, the cost and the observation, for :mod:`envs.fused`.

        An "auto" envelope limit counts at its linear value here: the envs resolve it for
        their backend first (:meth:`for_backend`), so only the task math called without an
        env sees it so.
        """
        limit_h = _resolve(self.envelope_h_ft, LINEAR_ENVELOPE_H_FT, linear=True)
        limit_alpha = _resolve(self.envelope_alpha_deg, LINEAR_ENVELOPE_ALPHA_DEG, linear=True)
        envelope_h = math.inf if limit_h is None else limit_h
        envelope_alpha = math.inf if limit_alpha is None else limit_alpha
        # the altitude a remaining step is charged at least (see the module docstring)
        h_edge = float(self.safe_band_ft) if limit_h is None else limit_h
        return fused.TaskParams(
            float(self.w_q), float(self.w_h), float(self.bonus), float(self.q_band_deg_s),
            float(self.h_band_ft), float(self.safe_band_ft), envelope_h, envelope_alpha, h_edge,
            float(self.h_ref_offset_ft), _OBS_HIGH64,
        )


def _resolve(limit: float | str | None, linear_value: float, linear: bool) -> float | None:
    """An envelope limit on a backend: "auto" is ``linear_value`` on a linear one, else off."""
    if limit == "auto":
        return linear_value if linear else None
    return None if limit is None else float(limit)


class TaskSignals(NamedTuple):
    """Everything the task derives from a batch of states, each of leading shape ``(B,)``."""

    obs: np.ndarray
    """Observations, ``(B, 6)`` float32."""
    q_ref_deg_s: np.ndarray
    """Pitch-rate reference at t, deg/s."""
    q_err_deg_s: np.ndarray
    """``q - q_ref``, deg/s."""
    h_err_ft: np.ndarray
    """``h - h_ref``, ft."""
    reward: np.ndarray
    """Per-step reward, with the remaining steps charged where the envelope is left."""
    cost: np.ndarray
    """Per-step safety cost, 0.0 or 1.0, plus the remaining steps where the envelope is left."""
    outside_envelope: np.ndarray
    """True where the state is outside the envelope (the episode terminates)."""


def reference_phase(task: TaskConfig, t_s: np.ndarray | float) -> tuple[np.ndarray, ...]:
    """``(q_ref, sin(omega t), cos(omega t))`` at the times ``t_s``, each of their shape.

    Evaluated by NumPy, for the envs and for the per-step tables of the lock-step learners
    alike, so that both see the same bits.
    """
    phase = task.q_ref_omega_rad_s * np.asarray(t_s, float)
    sin_phase = np.sin(phase)
    return task.q_ref_amplitude_deg_s * sin_phase, sin_phase, np.cos(phase)


def q_ref_deg_s(task: TaskConfig, t_s: np.ndarray | float) -> np.ndarray:
    """The pitch-rate reference ``A sin(omega t)`` in deg/s.

    >>> float(q_ref_deg_s(TaskConfig(), 5.0))  # a quarter period: the peak
    1.7453292519943295
    """
    return reference_phase(task, t_s)[0]


def reward(task: TaskConfig, q_err_deg_s: np.ndarray, h_err_ft: np.ndarray) -> np.ndarray:
    """Per-step reward from the tracking errors (formula in the module docstring)."""
    q_err, h_err = np.broadcast_arrays(np.asarray(q_err_deg_s, float), np.asarray(h_err_ft, float))
    out = np.empty(q_err.shape)
    fused.reward_rows(q_err.ravel(), h_err.ravel(), out.reshape(-1), *task.params)
    return out


def cost(task: TaskConfig, h_err_ft: np.ndarray) -> np.ndarray:
    """Per-step safety cost: 1.0 outside the safe altitude band, else 0.0."""
    h_err = np.asarray(h_err_ft, float)
    out = np.empty(h_err.shape)
    fused.cost_rows(h_err.ravel(), out.reshape(-1), *task.params)
    return out


def evaluate(task: TaskConfig, deviation: np.ndarray, t_s: np.ndarray,
             steps_left: np.ndarray | int = 0) -> TaskSignals:
    """Observation, errors, reward, cost and envelope flag for a batch of states.

    Args:
        task: the task parameters (envelope limits resolved, :meth:`TaskConfig.for_backend`).
        deviation: deviation states from trim, ``(B, 5)`` in the units of
            :mod:`aircraft.state`.
        t_s: time since reset of each state, ``(B,)`` seconds.
        steps_left: steps of the episode after each state's step, ``(B,)``: what a state
            outside the envelope is charged for (module docstring).
    """
    deviation = np.ascontiguousarray(deviation, float)
    n = deviation.shape[0]
    t = _rows(t_s, n, np.float64)
    left = _rows(steps_left, n, np.int64)
    q_ref, sin_phase, cos_phase = reference_phase(task, t)
    obs = np.empty((n, 6), np.float32)
    q_err, h_err, rewards, costs = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    outside = np.empty(n, bool)
    fused.evaluate_rows(deviation, q_ref, sin_phase, cos_phase, left, obs, q_err, h_err,
                        rewards, costs, outside, *task.params)
    return TaskSignals(obs, q_ref, q_err, h_err, rewards, costs, outside)


class StepSignals(NamedTuple):
    """What the task derives from one state, as :class:`TaskSignals` for a batch of one.

    Plain Python numbers, as a Gymnasium ``step`` returns them.
    """

    obs: np.ndarray
    """Observation, ``(6,)`` float32."""
    q_ref_deg_s: float
    q_err_deg_s: float
    h_err_ft: float
    reward: float
    cost: float
    outside_envelope: bool
    state: np.ndarray
    """A copy of the deviation state scored, ``(5,)`` (the env's ``info["state"]``)."""


class StepScorer:
    """:func:`evaluate` for one aircraft at step ``k`` of its episode, at ``t = k dt``.

    The single env's per-step scoring. The reference at every step of an episode is
    computed once, by :func:`reference_phase` on the whole time grid as the lock-step
    learners' tables are, and a step is one call of :func:`envs.fused.evaluate_row`. The
    same formulas as :func:`evaluate`, on the same bits, without the allocations and the
    arguments that made it most of what a JSBSim env spent around the model's own frames.
    """

    def __init__(self, task: TaskConfig) -> None:
        self.task = task
        times = np.arange(task.max_steps + 1) * task.dt
        q_ref, sin_phase, cos_phase = reference_phase(task, times)
        self._tables = (q_ref, sin_phase, cos_phase)
        self._q_ref: list[float] = q_ref.tolist()
        self._sin: list[float] = sin_phase.tolist()
        self._cos: list[float] = cos_phase.tolist()
        params = task.params
        #: The task as :func:`envs.fused.evaluate_row` takes it.
        self.scalars = fused.task_scalars(params)
        self.obs_high = params.obs_high

    def __call__(self, states: np.ndarray, step: int, steps_left: int = 0) -> StepSignals:
        """The signals of the deviation state ``states[0]`` (``(1, 5)``) reached at ``step``.

        ``steps_left``: the steps of the episode after this one, charged where the state is
        outside the envelope (module docstring).
        """
        obs = np.empty(6, np.float32)
        state = np.empty(5)
        q_ref = self._q_ref[step]
        q_err, h_err, reward_value, cost_value, outside = fused.evaluate_row(
            states, q_ref, self._sin[step], self._cos[step], steps_left, obs, state,
            self.scalars, self.obs_high)
        return StepSignals(obs, q_ref, q_err, h_err, reward_value, cost_value, outside, state)

    def reference_tables(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(q_ref, sin, cos)`` at every step of the episode, ``(max_steps + 1,)`` each.

        The values :meth:`__call__` scores step ``k`` with (its lists are these arrays'
        values), for a compiled step (:mod:`envs.compiled_step`) to read by index; only read.
        """
        return self._tables


def _rows(values: np.ndarray | float | int, n: int, dtype: type) -> np.ndarray:
    """``values`` as a contiguous ``(n,)`` array of ``dtype``, a scalar or ``(1,)`` repeated.

    Not ``np.broadcast_to``: at 8 us a call, twice a step, it was most of what a single
    JSBSim env spent around the model's own frames.
    """
    array: np.ndarray = np.asarray(values, dtype)
    if array.shape == (n,):
        return np.ascontiguousarray(array)
    rows: np.ndarray = np.empty(n, dtype)
    rows[...] = array  # broadcasting: a shape that does not fit raises, as broadcast_to did
    return rows


def charge_remaining(task: TaskConfig, q_err_deg_s: float, h_err_ft: float,
                     steps_left: int) -> tuple[float, float]:
    """``(reward, cost)`` charged for the ``steps_left`` steps an episode ended early skips.

    The envelope's rule (module docstring), for the single env to charge a JSBSim divergence
    with: ground contact or a stall out of the aerodynamic tables ends the episode too, and
    must not pay either.
    """
    return fused.remainder_values(float(q_err_deg_s), float(h_err_ft), int(steps_left),
                                  *task.params)


def sample_episode_start(task: TaskConfig, rng: np.random.Generator) -> tuple[np.ndarray, int]:
    """Draw one episode's initial deviation ``(5,)`` and a backend seed from ``rng``.

    Both envs call this once per episode with the episode's own generator, in this order, so
    that a vector env whose env ``i`` was seeded with ``seed + i`` starts exactly where a
    single env seeded with ``seed + i`` does, episode after episode. The backend seed is drawn
    for every backend (only JSBSim uses it) to keep the generators' streams aligned.

    The draw is :func:`envs.fused.draw_start`, the one the lock-step kernels inline, called
    with the generator itself (``uniform(-w, w)`` as NumPy computes it, then
    ``integers(2**31)``), so every path draws the same starts.
    """
    deviation = np.empty(task.init_half_widths.shape[0])
    backend_seed = int(fused.draw_start_values(rng, task.init_half_widths, deviation))
    return deviation, backend_seed


def recovery_actions(h_err_ft: np.ndarray, levels_deg: np.ndarray) -> np.ndarray:
    """Which elevator levels point back toward the reference altitude.

    Too high (``h_err > 0``) calls for nose down, i.e. positive elevator; too low for negative
    elevator; on the reference every level is allowed.

    Args:
        h_err_ft: altitude errors, ``(B,)``.
        levels_deg: elevator levels, ``(n,)``.

    Returns:
        Boolean mask ``(B, n)``.

    >>> recovery_actions(np.array([10.0, -10.0, 0.0]), np.array([-1.0, 0.0, 1.0])).tolist()
    [[False, False, True], [True, False, False], [True, True, True]]
    """
    h_err = np.asarray(h_err_ft, float)
    levels = np.ascontiguousarray(levels_deg, float)
    mask = np.empty((h_err.shape[0], levels.shape[0]), bool)
    fused.recovery_rows(h_err, levels, mask)
    return mask


class AltitudePredictor:
    """Predicts the altitude after holding each elevator level, from a linear model.

    For a horizon ``H`` the model is discretised exactly (zero-order hold over ``H``), and only
    its altitude row is kept: ``h(t+H) = a_H . x + b_H u``. The rows are cached per horizon.

    Args:
        model: the continuous LTI model to predict with.
    """

    def __init__(self, model: LTIModel) -> None:
        self.model = model
        self._rows: dict[float, tuple[np.ndarray, float]] = {}

    def rows(self, horizon_s: float) -> tuple[np.ndarray, float]:
        """The altitude rows ``(a_H (5,), b_H)`` of the exact discretisation over the horizon."""
        horizon_s = float(horizon_s)
        if horizon_s not in self._rows:
            if not (math.isfinite(horizon_s) and horizon_s > 0):
                raise ValueError(f"prediction horizon_s={horizon_s!r}: expected a finite "
                                 "number > 0 seconds")
            Ad, Bd = discretise_zoh(self.model.A, self.model.B, horizon_s)
            self._rows[horizon_s] = (Ad[StateIndex.H].copy(), float(Bd[StateIndex.H]))
        return self._rows[horizon_s]

    def predict_h_err(self, task: TaskConfig, deviation: np.ndarray, levels_deg: np.ndarray,
                      horizon_s: float) -> np.ndarray:
        """Predicted ``h_err`` (ft) after ``horizon_s`` for each level, shape ``(B, n)``."""
        a_row, b = self.rows(horizon_s)
        deviation = np.ascontiguousarray(deviation, float)
        levels = np.ascontiguousarray(levels_deg, float)
        out = np.empty((deviation.shape[0], levels.shape[0]))
        fused.predict_h_err_rows(deviation, a_row, b, float(task.h_ref_offset_ft), levels, out)
        return out
