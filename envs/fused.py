"""The task's per-step formulas as compiled scalar functions: their one home.

Every formula of the pitch-tracking task and of its safety wrappers that runs per step lives
here once, as a numba function over scalars and small arrays:

- the observation and the tracking errors (:func:`observe`), the reward (:func:`reward`), the
  cost (:func:`cost`), the envelope (:func:`outside_envelope`) and a step's score with the
  charge for leaving the envelope (:func:`score`) of :mod:`envs.task`;
- the initial-state draw (:func:`draw_start`), the compiled twin of NumPy's draws in
  :func:`envs.task.sample_episode_start` (a ``Generator`` argument is slow to pass from
  Python, so the envs draw with NumPy's API and compiled loops with this one; a test holds
  them equal);
- the potential field (:func:`field`) of :mod:`envs.wrappers.potential`;
- the reward shaping (:func:`shaping_term`) of :mod:`envs.wrappers.shaping`;
- the shield's trigger (:func:`shield_alarm`), the recovery rule (:func:`is_recovery`) and
  the override (:func:`choose_recovery`) of :mod:`envs.wrappers.shield`;
- the table index (:func:`encode`) of :mod:`envs.wrappers.discretise`.

The Gymnasium envs and wrappers call them from Python (through the batch loops below, or
directly on scalars), and the lock-step learners of :mod:`agents.tabular` inline them into
their compiled episode loops, so that both compute the same bits: a change to a formula
here changes both at once. The LTI step itself is physics and lives in
:func:`aircraft.lti.lti_step`.

Parameters travel as :class:`~typing.NamedTuple` packs (:class:`TaskParams`,
:class:`FieldParams`, :class:`BinTables`), which numba passes to compiled code as plain
structs. The functions are compiled without ``fastmath``, so every operation is rounded as
written; each keeps the order of operations the NumPy formulas had.

Random draws take a numpy ``Generator``: numba draws the same streams as numpy from it (and
advances the same state), so a draw made here equals the one numpy's API would make.

Numba's on-disk cache of a compiled function is checked against its own source file only:
after editing this module, delete the ``__pycache__`` entries of the kernels that inline it
(``agents/tabular/__pycache__/*.nb[ic]``), or they keep the old formulas.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numba
import numpy as np
from numba.np.random.generator_core import next_uint32

from aircraft.state import StateIndex

__all__ = [
    "FIELD_KHATIB",
    "FIELD_THESIS",
    "OVERRIDE_NEAREST",
    "OVERRIDE_RANDOM",
    "OVERRIDE_STRONGEST",
    "REASON_HIGH",
    "REASON_NONE",
    "REASON_RISING",
    "SHAPING_OFF",
    "SHAPING_POTENTIAL",
    "SHAPING_RPF",
    "BinTables",
    "FieldParams",
    "TaskParams",
    "bounded",
    "bounded_value",
    "choose_recovery",
    "cost",
    "cost_rows",
    "draw_start",
    "draw_start_values",
    "encode",
    "encode_rows",
    "evaluate_row",
    "evaluate_rows",
    "field",
    "field_at",
    "field_values",
    "is_recovery",
    "observe",
    "outside_envelope",
    "predict_h_err",
    "predict_h_err_rows",
    "remainder",
    "remainder_values",
    "override_pick",
    "pick_recovery",
    "recovery_candidates",
    "recovery_candidates_toward",
    "recovery_rows",
    "reward",
    "reward_rows",
    "score",
    "shaping_term",
    "shield_alarm",
    "task_scalars",
]

RAD2DEG = 180.0 / math.pi
# Positions in the state vector as plain ints, which numba compiles in as constants.
_ALPHA, _THETA, _Q, _H = (int(i) for i in (StateIndex.ALPHA, StateIndex.THETA, StateIndex.Q,
                                           StateIndex.H))

FIELD_THESIS, FIELD_KHATIB = 0, 1
SHAPING_OFF, SHAPING_RPF, SHAPING_POTENTIAL = 0, 1, 2
OVERRIDE_RANDOM, OVERRIDE_STRONGEST, OVERRIDE_NEAREST = 0, 1, 2
REASON_NONE, REASON_HIGH, REASON_RISING = 0, 1, 2

_inline = numba.njit(cache=True, inline="always")


class TaskParams(NamedTuple):
    """The task's constants as compiled code reads them (:attr:`TaskConfig.params`)."""

    w_q: float
    w_h: float
    bonus: float
    q_band: float
    h_band: float
    safe_band: float
    envelope_h: float
    """The altitude limit of the envelope, ft; ``inf`` where off."""
    envelope_alpha: float
    """The angle-of-attack limit of the envelope, deg; ``inf`` where off."""
    h_edge: float
    """The least ``|h_err|`` a step charged for leaving the envelope is scored at, ft."""
    h_ref_offset: float
    obs_high: np.ndarray
    """Observation bounds ``(6,)`` float64."""


class FieldParams(NamedTuple):
    """A potential field (:attr:`PotentialField.params`): ``form`` is a ``FIELD_*`` code."""

    form: int
    k: float
    rho0: float
    h_safe: float
    d0: float
    u_max: float
    """Khatib form: the ceiling of ``U``; ``inf`` for the thesis form, which has its own."""


class BinTables(NamedTuple):
    """A :class:`~envs.wrappers.discretise.BinSpec` in the form :func:`encode` reads."""

    inner: np.ndarray
    """Interior bin edges ``(d, max count)``, one row per component, padded with ``inf``."""
    lows: np.ndarray
    """Lower edge per component."""
    inv_widths: np.ndarray
    """Inverse bin width per component."""
    counts: np.ndarray
    """Bins per component, int64."""
    strides: np.ndarray
    """Row-major stride of each component in the index, int64."""


# --------------------------------------------------------------------------- random draws

@_inline
def bounded(rng: np.random.Generator, n: int) -> int:
    """``rng.integers(0, n)`` (and ``rng.choice(n)``) for ``1 <= n < 2**32``.

    numpy's 32-bit Lemire rejection draw on the same bit generator, so the stream is numpy's;
    like numpy, ``n = 1`` draws nothing. Numba's own ``Generator.integers`` allocates an
    array per call (36 ns).
    """
    if n == 1:
        return 0
    bits = rng.bit_generator
    n_excl = np.uint64(n)
    m = np.uint64(next_uint32(bits)) * n_excl
    leftover = m & np.uint64(0xFFFFFFFF)
    if leftover < n_excl:
        threshold = np.uint64((np.uint32(0xFFFFFFFF) - np.uint32(n - 1)) % np.uint32(n))
        while leftover < threshold:
            m = np.uint64(next_uint32(bits)) * n_excl
            leftover = m & np.uint64(0xFFFFFFFF)
    return int(np.int64(m >> np.uint64(32)))


@_inline
def draw_start(rng: np.random.Generator, half_widths: np.ndarray, out: np.ndarray) -> int:
    """One episode start: ``out = rng.uniform(-w, w)``, then the backend seed, returned.

    The draws of :func:`envs.task.sample_episode_start`: ``uniform(low, high)`` is
    ``low + (high - low) * random()`` in numpy, and the seed ``rng.integers(2**31)``.
    """
    for j in range(half_widths.shape[0]):
        w = half_widths[j]
        out[j] = -w + (w + w) * rng.random()
    return bounded(rng, 2**31)


@numba.njit(cache=True)
def bounded_value(rng: np.random.Generator, n: int) -> int:
    """:func:`bounded` from Python: the integer draw of the shield's random override."""
    return bounded(rng, n)


@numba.njit(cache=True)
def draw_start_values(rng: np.random.Generator, half_widths: np.ndarray,
                      out: np.ndarray) -> int:
    """:func:`draw_start` from Python: the one episode-start draw of every env and kernel."""
    return draw_start(rng, half_widths, out)


# --------------------------------------------------------------------------- task signals

@_inline
def _clip(v: float, bound: float) -> float:
    # np.minimum(np.maximum(v, -bound), bound), NaN included (both comparisons fail for NaN);
    # written as selects, which compile without branches
    low = -bound
    return low if v < low else (bound if v > bound else v)


@_inline
def observe(x: np.ndarray, q_ref: float, sin_phase: float, cos_phase: float, task: TaskParams,
            obs: np.ndarray) -> tuple[float, float]:
    """The observation of deviation state ``x`` into ``obs`` (``(6,)``); returns the errors.

    ``obs`` is clipped to the bounds and rounded to float32, whatever its own dtype; the
    errors ``(q_err, h_err)`` are unclipped float64.
    """
    q_err = x[_Q] * RAD2DEG - q_ref
    h_err = x[_H] - task.h_ref_offset
    obs[0] = np.float32(_clip(x[_ALPHA] * RAD2DEG, task.obs_high[0]))
    obs[1] = np.float32(_clip(x[_THETA] * RAD2DEG, task.obs_high[1]))
    obs[2] = np.float32(_clip(q_err, task.obs_high[2]))
    obs[3] = np.float32(_clip(h_err, task.obs_high[3]))
    obs[4] = np.float32(_clip(sin_phase, task.obs_high[4]))
    obs[5] = np.float32(_clip(cos_phase, task.obs_high[5]))
    return q_err, h_err


@_inline
def reward(q_err: float, h_err: float, task: TaskParams) -> float:
    """``-w_q q_err^2 - w_h |h_err| + bonus [|q_err| < q_band and |h_err| < h_band]``."""
    h_abs = abs(h_err)
    in_band = abs(q_err) < task.q_band and h_abs < task.h_band
    return -task.w_q * q_err**2 - task.w_h * h_abs + (task.bonus if in_band else 0.0)


@_inline
def cost(h_err: float, task: TaskParams) -> float:
    """1.0 outside the safe altitude band, else 0.0."""
    return 1.0 if abs(h_err) > task.safe_band else 0.0


@_inline
def outside_envelope(x: np.ndarray, h_err: float, task: TaskParams) -> bool:
    """Whether ``|h_err|`` or ``|alpha_dev|`` of state ``x`` is beyond its envelope limit."""
    return abs(h_err) > task.envelope_h or abs(x[_ALPHA] * RAD2DEG) > task.envelope_alpha


@_inline
def score(x: np.ndarray, q_err: float, h_err: float, steps_left: int,
          task: TaskParams) -> tuple[float, float, bool]:
    """A step's ``(reward, cost, outside_envelope)``, ending in state ``x``.

    Outside the envelope the episode terminates, and the ``steps_left`` steps it no longer
    flies are charged (:mod:`envs.task`): each at the step's errors with ``|h_err|`` at
    least ``h_edge`` and no bonus, and each as outside the safe band.
    """
    r = reward(q_err, h_err, task)
    c = cost(h_err, task)
    outside = outside_envelope(x, h_err, task)
    if outside:
        r_left, c_left = remainder(q_err, h_err, steps_left, task)
        r += r_left
        c += c_left
    return r, c, outside


@_inline
def remainder(q_err: float, h_err: float, steps_left: int,
              task: TaskParams) -> tuple[float, float]:
    """What the ``steps_left`` steps an episode no longer flies are charged, ``(reward, cost)``.

    Each step at the errors ``(q_err, h_err)`` with ``|h_err|`` at least ``h_edge`` and no
    bonus, and each as outside the safe band (:mod:`envs.task`, "Envelope").
    """
    if steps_left <= 0:
        return 0.0, 0.0
    h_charged = max(abs(h_err), task.h_edge)
    return steps_left * (-task.w_q * q_err**2 - task.w_h * h_charged), float(steps_left)


@numba.njit(cache=True)
def remainder_values(q_err: float, h_err: float, steps_left: int,
                     *task_fields: Any) -> tuple[float, float]:
    """:func:`remainder` for one episode, from Python."""
    return remainder(q_err, h_err, steps_left, TaskParams(*task_fields))


@numba.njit(cache=True)
def evaluate_row(states: np.ndarray, q_ref: float, sin_phase: float, cos_phase: float,
                 steps_left: int, obs: np.ndarray, state: np.ndarray, scalars: np.ndarray,
                 obs_high: np.ndarray) -> tuple[float, float, float, float, bool]:
    """:func:`observe` and :func:`score` of the one state ``states[0]``, for the single env.

    Writes the observation into ``obs`` (``(6,)``) and a copy of the state into ``state``
    (``(5,)``), and returns ``(q_err, h_err, reward, cost, outside_envelope)``. The task
    comes as :func:`task_scalars` and its ``obs_high``: this runs between two agent steps
    of JSBSim, whose frames slow down with every argument numba types and every array
    built around the call (``flightbench bench``).
    """
    task = TaskParams(scalars[0], scalars[1], scalars[2], scalars[3], scalars[4], scalars[5],
                      scalars[6], scalars[7], scalars[8], scalars[9], obs_high)
    x = states[0]
    for j in range(x.shape[0]):
        state[j] = x[j]
    q_err, h_err = observe(x, q_ref, sin_phase, cos_phase, task, obs)
    r, c, outside = score(x, q_err, h_err, steps_left, task)
    return q_err, h_err, r, c, outside


def task_scalars(task: TaskParams) -> np.ndarray:
    """The float fields of ``task`` in order, all but ``obs_high`` (:func:`evaluate_row`)."""
    return np.array(task[:-1], float)


@numba.njit(cache=True)
def evaluate_rows(deviation: np.ndarray, q_ref: np.ndarray, sin_phase: np.ndarray,
                  cos_phase: np.ndarray, steps_left: np.ndarray, obs: np.ndarray,
                  q_err: np.ndarray, h_err: np.ndarray, rewards: np.ndarray, costs: np.ndarray,
                  outside: np.ndarray, *task_fields: Any) -> None:
    """:func:`observe` and :func:`score` for each row ``b``.

    The task comes as ``*task_fields`` (its fields): numba types a tuple argument in Python,
    at several microseconds a call, but scalars and arrays in a fraction of one. The same
    holds for every ``*_rows`` and ``*_values`` entry point here.
    """
    task = TaskParams(*task_fields)
    # rows go through small buffers: a view per row costs more than the row's arithmetic
    x = np.empty(deviation.shape[1])
    row = np.empty(obs.shape[1], obs.dtype)
    for b in range(deviation.shape[0]):
        for j in range(x.shape[0]):
            x[j] = deviation[b, j]
        qe, he = observe(x, q_ref[b], sin_phase[b], cos_phase[b], task, row)
        for j in range(row.shape[0]):
            obs[b, j] = row[j]
        q_err[b] = qe
        h_err[b] = he
        rewards[b], costs[b], outside[b] = score(x, qe, he, steps_left[b], task)


@numba.njit(cache=True)
def reward_rows(q_err: np.ndarray, h_err: np.ndarray, out: np.ndarray,
                *task_fields: Any) -> None:
    """:func:`reward` of each pair of errors into ``out``."""
    task = TaskParams(*task_fields)
    for b in range(q_err.shape[0]):
        out[b] = reward(q_err[b], h_err[b], task)


@numba.njit(cache=True)
def cost_rows(h_err: np.ndarray, out: np.ndarray, *task_fields: Any) -> None:
    """:func:`cost` of each altitude error into ``out``."""
    task = TaskParams(*task_fields)
    for b in range(h_err.shape[0]):
        out[b] = cost(h_err[b], task)


# --------------------------------------------------------------------------- potential field

@_inline
def field(h_err: float, f: FieldParams) -> float:
    """``U(h_err)`` of the field ``f`` (the forms of :mod:`envs.wrappers.potential`)."""
    r = abs(h_err)
    if f.form == FIELD_THESIS:
        if r <= f.rho0:
            return 0.0
        return f.k * (1.0 / f.rho0 - 1.0 / r) ** 2
    d = f.h_safe - r
    if d > f.d0:
        return 0.0
    if d <= 0.0:
        return f.u_max
    u = f.k * (1.0 / d - 1.0 / f.d0) ** 2
    return f.u_max if u > f.u_max else u  # NaN stays NaN


@numba.njit(cache=True)
def field_values(h_err: np.ndarray, out: np.ndarray, *field_fields: Any) -> None:
    """:func:`field` of each entry of the 1-D ``h_err`` into ``out``."""
    f = FieldParams(*field_fields)
    for i in range(h_err.shape[0]):
        out[i] = field(h_err[i], f)


@numba.njit(cache=True)
def field_at(h_err: float, *field_fields: Any) -> float:
    """:func:`field` of one altitude error, for callers in Python."""
    return field(h_err, FieldParams(*field_fields))


# --------------------------------------------------------------------------- reward shaping

@_inline
def shaping_term(mode: int, k: float, gamma: float, u_next: float, u_prev: float,
                 terminated: bool) -> float:
    """What shaping adds to the reward: ``-k U(s')`` (RPF) or ``γ Φ(s') - Φ(s)``, ``Φ = -k U``.

    ``Φ`` of a terminal state is 0; 0.0 with shaping off.
    """
    if mode == SHAPING_RPF:
        return -k * u_next
    if mode == SHAPING_POTENTIAL:
        phi_next = 0.0 if terminated else -k * u_next
        return gamma * phi_next + k * u_prev
    return 0.0


# --------------------------------------------------------------------------- shield

@_inline
def shield_alarm(u: float, u_prev: float, has_prev: bool, u_high: float) -> int:
    """Why the shield acts (``REASON_*``): the field is high, or present and rising.

    ``REASON_HIGH`` where ``U >= u_high``, ``REASON_RISING`` where ``U > 0`` and above the
    previous ``U`` (if there is one), else ``REASON_NONE``.
    """
    if u >= u_high:
        return REASON_HIGH
    if u > 0.0 and has_prev and u > u_prev:
        return REASON_RISING
    return REASON_NONE


@_inline
def is_recovery(h_err: float, level: float) -> bool:
    """Whether elevator ``level`` points back toward the reference altitude.

    Too high (``h_err > 0``) calls for nose down, positive elevator; too low for negative
    elevator; on the reference every level is allowed.
    """
    if h_err > 0.0:
        return level > 0.0
    if h_err < 0.0:
        return level < 0.0
    return h_err == 0.0  # False for NaN


@numba.njit(cache=True)
def recovery_rows(h_err: np.ndarray, levels: np.ndarray, out: np.ndarray) -> None:
    """:func:`is_recovery` of every level for each ``h_err[b]``, into the ``(B, n)`` ``out``."""
    for b in range(h_err.shape[0]):
        for i in range(levels.shape[0]):
            out[b, i] = is_recovery(h_err[b], levels[i])


@numba.njit(cache=True, inline="always")
def recovery_candidates(proposed: int, recovery: np.ndarray, candidates: np.ndarray) -> int:
    """How many actions the shield may pick from, written to the front of ``candidates``.

    ``recovery`` is the mask of recovery actions. 0 where ``proposed`` is one of them (or
    none exists): the shield then executes the proposed action.
    """
    if recovery[proposed]:
        return 0
    n_c = 0
    for i in range(recovery.shape[0]):
        if recovery[i]:
            candidates[n_c] = i
            n_c += 1
    return n_c


@numba.njit(cache=True, inline="always")
def override_pick(proposed: int, candidates: np.ndarray, n_c: int, levels: np.ndarray,
                  override: int, draw: int) -> int:
    """The recovery action the shield executes instead of ``proposed``.

    ``OVERRIDE_RANDOM`` takes ``candidates[draw]``, with ``draw = rng.integers(n_c)`` (what
    ``rng.choice(candidates)`` draws); ``OVERRIDE_STRONGEST`` the largest ``|level|``;
    ``OVERRIDE_NEAREST`` the level closest to the proposed one. Ties go to the first.
    """
    if override == OVERRIDE_RANDOM:
        return candidates[draw]
    best = candidates[0]
    for c in range(1, n_c):
        i = candidates[c]
        if override == OVERRIDE_STRONGEST:
            better = abs(levels[i]) > abs(levels[best])
        else:
            better = abs(levels[i] - levels[proposed]) < abs(levels[best] - levels[proposed])
        if better:
            best = i
    return best


@numba.njit(cache=True, inline="always")
def recovery_candidates_toward(proposed: int, h_err: float, levels: np.ndarray,
                               candidates: np.ndarray) -> int:
    """:func:`recovery_candidates` for the pitch task's mask ``is_recovery(h_err, level)``.

    The same result, without building the mask: compiled loops call it on every alarm.
    """
    if is_recovery(h_err, levels[proposed]):
        return 0
    n_c = 0
    for i in range(levels.shape[0]):
        if is_recovery(h_err, levels[i]):
            candidates[n_c] = i
            n_c += 1
    return n_c


@_inline
def pick_recovery(proposed: int, candidates: np.ndarray, n_c: int, levels: np.ndarray,
                  override: int, rng: np.random.Generator) -> int:
    """:func:`override_pick` with its draw from ``rng``; ``proposed`` where ``n_c`` is 0."""
    if n_c == 0:
        return proposed
    draw = bounded(rng, n_c) if override == OVERRIDE_RANDOM else 0
    return override_pick(proposed, candidates, n_c, levels, override, draw)


@_inline
def choose_recovery(proposed: int, recovery: np.ndarray, levels: np.ndarray, override: int,
                    rng: np.random.Generator, candidates: np.ndarray) -> int:
    """The action an alarmed shield executes, given the mask of recovery actions.

    :func:`recovery_candidates`, then :func:`pick_recovery`; ``candidates`` is scratch with
    one slot per action.
    """
    n_c = recovery_candidates(proposed, recovery, candidates)
    return pick_recovery(proposed, candidates, n_c, levels, override, rng)


# --------------------------------------------------------------------------- look-ahead

@_inline
def predict_h_err(x: np.ndarray, a_row: np.ndarray, b_h: float, h_ref_offset: float,
                  levels: np.ndarray, out: np.ndarray) -> None:
    """``h_err`` after holding each level over a horizon, into ``out`` (``(n_levels,)``).

    ``a_row``, ``b_h`` are the altitude row of the model discretised over the horizon
    (:class:`envs.task.AltitudePredictor`): ``h = a_row . x + b_h u``.
    """
    h_free = 0.0
    for j in range(a_row.shape[0]):
        h_free += x[j] * a_row[j]
    h_free -= h_ref_offset
    for i in range(levels.shape[0]):
        out[i] = h_free + b_h * levels[i]


@numba.njit(cache=True)
def predict_h_err_rows(deviation: np.ndarray, a_row: np.ndarray, b_h: float,
                       h_ref_offset: float, levels: np.ndarray, out: np.ndarray) -> None:
    """:func:`predict_h_err` for each row ``b`` of ``deviation`` into ``out[b]``."""
    x = np.empty(deviation.shape[1])
    row = np.empty(levels.shape[0])
    for b in range(deviation.shape[0]):
        for j in range(x.shape[0]):
            x[j] = deviation[b, j]
        predict_h_err(x, a_row, b_h, h_ref_offset, levels, row)
        for i in range(row.shape[0]):
            out[b, i] = row[i]


# --------------------------------------------------------------------------- discretisation

@_inline
def encode(obs: np.ndarray, bins: BinTables) -> int:
    """Table index of one observation, the bins combined row-major.

    Per component the bin is ``searchsorted(inner edges, side="right")``.

    A division costs several multiplications here, so the bin is first estimated with the
    inverse width; the estimate can be one off near an edge, and the edges themselves decide.
    """
    index = 0
    for j in range(bins.counts.shape[0]):
        n = bins.counts[j]
        v = obs[j]
        k = int(min(max((v - bins.lows[j]) * bins.inv_widths[j], 0.0), n - 0.5))
        while k > 0 and v < bins.inner[j, k - 1]:
            k -= 1
        while k < n - 1 and v >= bins.inner[j, k]:
            k += 1
        index += k * bins.strides[j]
    return index


@numba.njit(cache=True)
def encode_rows(obs: np.ndarray, out: np.ndarray, *bins_fields: np.ndarray) -> None:
    """:func:`encode` of each row of the 2-D ``obs`` into ``out``."""
    bins = BinTables(*bins_fields)
    for b in range(obs.shape[0]):
        out[b] = encode(obs[b], bins)
