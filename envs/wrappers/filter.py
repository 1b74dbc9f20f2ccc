"""A predictive safety filter: admit an action only if a backup can still hold the band.

The backtracking shield (:mod:`envs.wrappers.shield`) is a heuristic on the potential field:
any elevator of the right sign counts as recovery, and it ignores where the flight path is
already heading. This filter instead asks the backend's linear model at trim
(``env.unwrapped.linear_model()``) whether, after the proposed action, a fixed *backup*
controller could keep ``|h_err|`` inside the safe band (less ``margin_ft``) for ever.

The backup and its admissible set
    The backup is an LQR state feedback ``u = -K x`` on the discrete model
    ``x+ = Ad x + Bd u`` (:func:`lqr_gain`, weights :data:`LQR_STATE_WEIGHTS` and
    :data:`LQR_INPUT_WEIGHT`). Its *admissible set* ``O`` is the maximal output-admissible
    set of the closed loop ``Acl = Ad - Bd K`` (Gilbert and Tan, 1991): the states from which
    the backup's trajectory keeps ``|h - h_ref| <= band - margin`` *and* its own input
    inside the authority ``|K x| <= max_elevator_deg``, at every future step. With
    ``Acl`` stable, ``O`` is a polytope ``{x : G x <= g}`` determined by the first ``k*``
    steps: :func:`admissible_set` adds the rows of step ``k`` until every row of step
    ``k + 1`` is implied by those already kept (one LP per row, SciPy's HiGHS), so the
    horizon is exactly long enough to arrest any climb or descent the backup can arrest
    within the authority, and no longer. On the task's models ``k*`` is 10 to 30 s.

    For a Discrete env the backup's action must itself be a level: it executes the level
    nearest ``-K x``, which departs from ``-K x`` by at most half the level spacing ``w``.
    ``O`` is then computed robustly: the rows of step ``k`` are tightened by
    ``w sum_{j<k} |c Acl^j Bd|`` (Kolmanovsky and Gilbert, 1998), so it is invariant under
    the *quantised* backup. For a Box env ``w = 0``.

The filter
    At state ``x`` (read from ``info["state"]``, the public deviation state of
    :mod:`envs.f16`), an action ``u`` is admissible iff ``Ad x + Bd u`` is in ``O``. The
    rows are linear in ``u``, so the admissible actions form one interval ``[lo, hi]``,
    computed by one matrix-vector product (:func:`admissible_interval`, compiled). A
    Discrete env executes the proposal if it lies in the interval, else the admissible
    level nearest to it; a Box env executes the proposal, else the minimal change: the
    solution of the QP ``min (u - u_proposed)^2`` over the admissible rows. In one variable
    that QP's solution is the proposal clipped to ``[lo, hi]``, exact and about a
    microsecond (``qp_solver="interval"``, the default). ``qp_solver="osqp"`` solves the
    same QP with OSQP instead (set up once; each step updates its vectors): the route to a
    multi-input filter, and the cross-check of the closed form in the tests. It is far
    slower: the admissible set of the task's models has 200 to 320 facets, none redundant,
    and ADMM takes a few hundred iterations over them (about 0.6 to 2.5 ms per replaced
    action, against one matrix-vector product).

What is guaranteed, on the model, and why
    *Recursive feasibility.* If the executed action ``u`` was admitted at ``x``, then
    ``x1 = Ad x + Bd u`` is in ``O``. ``O`` is (robustly) invariant under the backup, so
    the backup's own next action (``-K x1``, or the level nearest it) takes ``x1`` into
    ``O`` again: it is admissible at the next step. The admissible interval is therefore
    never empty after an admitted step, and the filter never runs out of admissible actions
    on its model. *Safety.* Every state in ``O`` satisfies the band constraint (``k = 0``
    rows), so every state reached is inside ``band - margin``. Both need the episode to
    start in ``O``; the task's initial box (``init_*``) lies inside it at the thesis
    conditions and at 700 ft/s, 15 000 ft (checked by the tests). On ``lti-thesis`` and
    ``lti-jsbsim`` the model is the plant, so the guarantee holds on the plant up to
    rounding (the margin covers it); on ``jsbsim`` the model is JSBSim's linearisation, and
    the guarantee holds only as far as the linearisation does: the margin is the knob.

    Measured (``flightbench safety-check``, the random, bang-bang and adversary policies of
    :mod:`scenarios.studies.safety_check`, Discrete actions, margin 1 ft): on
    ``lti-thesis`` (900 ft/s at 20 000 ft, 500 ft/s at 10 000 ft) and ``lti-jsbsim`` (those
    and 700 ft/s at 15 000 ft), 100 episodes each, no step left the band and no step lacked
    an admissible action. On ``jsbsim``, 20 episodes each, the random policy stays inside at
    900 and 500 ft/s with the 1 ft margin; at 700 ft/s, 15 000 ft, where the linearisation
    under-predicts JSBSim's pitch response several-fold, it leaves on 4.1 % of the steps at
    1 ft, 1.1 % at 100 ft, 0.74 % at 150 ft and none at 200 ft. Sustained full deflection
    (bang-bang) is where the linearisation is worst: 7 to 33 % of the steps outside at
    1 ft, still 0.6 % (500 ft/s) and 6.7 % (900 ft/s) at 100 ft.

    Where no action is admissible (off the model only, or a start outside ``O``), the
    filter executes the backup's action, clipped to the authority (the nearest level on a
    Discrete env), and reports ``reason="no admissible action"``.

    Any trim works: the backup is designed on whatever ``linear_model()`` returns,
    including a short period with two real roots and ``M_alpha > 0`` (JSBSim's
    linearisation at 700 ft/s, 15 000 ft); a model whose backup has no admissible set
    (an authority too small to stabilise it) is refused at construction.

Telemetry: ``info["filter"]``
    At every step (and at reset) a dict with the shield's columns and one more:

    - ``proposed``, ``executed``: action indices (Discrete) or elevator degrees (Box);
      ``-1`` / ``nan`` at reset;
    - ``intervened``: whether ``executed`` differs from ``proposed`` because of the filter;
    - ``reason``: ``None``, ``"would leave the band"`` (the proposal was not admissible) or
      ``"no admissible action"`` (the backup's action was executed);
    - ``penalty``: the penalty to charge the proposed action when intervened, else 0.0;
    - ``predicted_max_abs_h_err_ft``: the largest ``|h_err|`` the model predicts over the
      backup's nominal trajectory after the executed action (``k = 1 .. k*`` steps ahead);
      at reset, over ``k = 0 .. k* - 1`` from the reset state.

>>> import gymnasium as gym
>>> import envs  # registers flightbench/*
>>> env = PredictiveSafetyFilter(gym.make("flightbench/F16PitchTrack-v0", backend="lti-thesis"))
>>> _, info = env.reset(seed=0)
>>> _, _, _, _, info = env.step(0)
>>> sorted(info["filter"])
['executed', 'intervened', 'penalty', 'predicted_max_abs_h_err_ft', 'proposed', 'reason']
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numba
import numpy as np
import osqp
import scipy.linalg
import scipy.sparse as sp
from scipy.optimize import linprog

from aircraft.lti import LTIModel, discretise_zoh
from aircraft.state import N_STATES, StateIndex
from envs.task import TaskConfig

__all__ = [
    "DEFAULT_FILTER_MARGIN_FT",
    "DEFAULT_FILTER_PENALTY",
    "LQR_INPUT_WEIGHT",
    "LQR_STATE_WEIGHTS",
    "QP_SOLVERS",
    "REASON_INADMISSIBLE",
    "REASON_NO_ADMISSIBLE",
    "AdmissibleSet",
    "PredictiveSafetyFilter",
    "admissible_interval",
    "admissible_set",
    "lqr_gain",
]

#: Default distance inside the band edge at which the band is imposed, ft: covers rounding
#: on the linear backends (the model is the plant there); raise it for ``jsbsim``.
DEFAULT_FILTER_MARGIN_FT = 1.0
#: Default penalty reported for an overridden action (the shield's default, for comparison).
DEFAULT_FILTER_PENALTY = 10.0
#: LQR state weights per state in units of its typical excursion (10 ft/s, 1 deg, 1 deg,
#: 1 deg/s, 500 ft): mostly altitude, some pitch-rate damping, a little airspeed (which
#: the JSBSim linearisations couple to altitude through the phugoid); alpha and theta are
#: left free, the backup only has to hold the band.
LQR_STATE_WEIGHTS = (1e-2, 0.0, 0.0, 0.1, 1.0)
#: LQR input weight per deg^2 of elevator. Measured on the five linear models of the tests
#: (thesis 900/500 ft/s, JSBSim 900/500/700 ft/s): a weight of 1 gives gains whose input
#: hits the authority sooner (a smaller admissible set), 100 a sluggish backup whose set is
#: determined only after 40 to 65 s (k* of 200 to 325 steps); 10 needs 11 to 28 s and keeps
#: the task's initial box inside the set at every one.
LQR_INPUT_WEIGHT = 10.0
#: What ``info["filter"]["reason"]`` says when the proposal was replaced.
REASON_INADMISSIBLE = "would leave the band"
#: ... and when nothing was admissible, so the backup's own action was executed.
REASON_NO_ADMISSIBLE = "no admissible action"
#: How a Box env's minimal change is solved (module docstring).
QP_SOLVERS = ("interval", "osqp")
#: Longest horizon :func:`admissible_set` looks for ``k*`` over, steps.
MAX_HORIZON_STEPS = 2000
_STATE_SCALE = np.array([0.1, 180.0 / math.pi, 180.0 / math.pi, 180.0 / math.pi, 1.0 / 500.0])
#: A row of step k+1 counts as implied when the LP's maximum is this close to its bound.
_REDUNDANCY_TOLERANCE = 1e-9


def lqr_gain(Ad: np.ndarray, Bd: np.ndarray) -> np.ndarray:
    """The discrete LQR gain ``K`` (5,) of the backup ``u = -K x`` (weights above)."""
    scale = np.diag(_STATE_SCALE)
    Q = scale @ np.diag(LQR_STATE_WEIGHTS) @ scale
    R = np.array([[LQR_INPUT_WEIGHT]])
    P = scipy.linalg.solve_discrete_are(Ad, Bd[:, None], Q, R)
    return (Bd @ P @ Ad) / (LQR_INPUT_WEIGHT + Bd @ P @ Bd)


@dataclass(frozen=True)
class AdmissibleSet:
    """The backup's admissible set ``O = {x : rows x <= bounds}`` and what it predicts.

    Attributes:
        Ad, Bd: the discrete model the set is computed on.
        gain: the backup's LQR gain ``K``.
        rows, bounds: the kept half-spaces of ``O``.
        horizon: ``k*``, the steps whose constraints determine ``O``.
        h_rows: ``e_h Acl^k`` for ``k = 0 .. k* - 1``: the backup's nominal altitude prediction.
        disturbance_deg: the input disturbance ``O`` is robust to (half the level spacing).
    """

    Ad: np.ndarray
    Bd: np.ndarray
    gain: np.ndarray
    rows: np.ndarray
    bounds: np.ndarray
    horizon: int
    h_rows: np.ndarray
    disturbance_deg: float

    def contains(self, x: np.ndarray) -> bool:
        """Whether the deviation state ``x`` (5,) lies in ``O``."""
        return bool(np.all(self.rows @ np.asarray(x, float) <= self.bounds))


def admissible_set(model: LTIModel, task: TaskConfig, margin_ft: float,
                   disturbance_deg: float) -> AdmissibleSet:
    """The backup's (robust) maximal output-admissible set on ``model`` (module docstring).

    Computing it costs one LP per candidate row (about a second); the result is cached per
    model matrices, task constraints, margin and disturbance, so many envs at one condition
    share it.

    Raises:
        ValueError: the backup cannot hold the band within the authority from any state
            (the tightened bounds become empty), or ``O`` is not determined within
            :data:`MAX_HORIZON_STEPS` (an unstable closed loop).
    """
    key = (model.A.tobytes(), model.B.tobytes(), float(task.dt), float(task.safe_band_ft),
           float(task.h_ref_offset_ft), float(task.max_elevator_deg), float(margin_ft),
           float(disturbance_deg))
    if key not in _SETS:
        _SETS[key] = _compute_admissible_set(model, task, margin_ft, disturbance_deg)
    return _SETS[key]


_SETS: dict[tuple[Any, ...], AdmissibleSet] = {}


def _compute_admissible_set(model: LTIModel, task: TaskConfig, margin_ft: float,
                            disturbance_deg: float) -> AdmissibleSet:
    Ad, Bd = discretise_zoh(model.A, model.B, task.dt)
    gain = lqr_gain(Ad, Bd)
    closed = Ad - np.outer(Bd, gain)
    if np.max(np.abs(np.linalg.eigvals(closed))) >= 1.0:
        raise ValueError(f"model {model.name!r}: the LQR backup does not stabilise it")
    outputs = np.vstack([np.eye(N_STATES)[StateIndex.H], gain])  # h and the backup's -u
    half = task.safe_band_ft - margin_ft
    upper = np.array([task.h_ref_offset_ft + half, task.max_elevator_deg])
    lower = np.array([task.h_ref_offset_ft - half, -task.max_elevator_deg])
    kept_rows: list[np.ndarray] = []
    kept_bounds: list[float] = []
    h_rows: list[np.ndarray] = []
    power = np.eye(N_STATES)
    tightening = np.zeros(2)
    for k in range(MAX_HORIZON_STEPS):
        step_rows = outputs @ power
        hi, lo = upper - tightening, lower + tightening
        if np.any(hi <= lo):
            raise ValueError(f"model {model.name!r}: the backup cannot hold the band "
                             f"+-{half:g} ft within +-{task.max_elevator_deg:g} deg")
        candidates = [(s * step_rows[i], b) for i in range(2)
                      for s, b in ((1.0, hi[i]), (-1.0, -lo[i]))]
        new = [(row, bound) for row, bound in candidates
               if not kept_rows or not _implied(row, bound, kept_rows, kept_bounds)]
        if k > 0 and not new:
            return AdmissibleSet(Ad, Bd, gain, np.array(kept_rows), np.array(kept_bounds), k,
                                 np.array(h_rows), float(disturbance_deg))
        for row, bound in new:
            kept_rows.append(row)
            kept_bounds.append(bound)
        h_rows.append(step_rows[0])
        tightening = tightening + disturbance_deg * np.abs(outputs @ power @ Bd)
        power = closed @ power
    raise ValueError(f"model {model.name!r}: the backup's admissible set is not determined "
                     f"within {MAX_HORIZON_STEPS} steps")


def _implied(row: np.ndarray, bound: float, rows: list[np.ndarray], bounds: list[float]) -> bool:
    """Whether ``row x <= bound`` holds wherever the kept rows do (an LP)."""
    result = linprog(-row, A_ub=np.array(rows), b_ub=np.array(bounds),
                     bounds=[(None, None)] * N_STATES, method="highs")
    return bool(result.status == 0 and result.fun is not None
                and -float(result.fun) <= bound + _REDUNDANCY_TOLERANCE)


@numba.njit(cache=True)
def admissible_interval(rows_ad: np.ndarray, rows_bd: np.ndarray, bounds: np.ndarray,
                        x: np.ndarray, u_max: float) -> tuple[float, float]:
    """The admissible inputs ``[lo, hi]`` at ``x``: those with ``Ad x + Bd u`` in ``O``.

    ``rows_ad = G Ad`` and ``rows_bd = G Bd`` are precomputed, so this is one
    matrix-vector product. The interval is empty (``lo > hi``) where no input is admissible.
    """
    lo, hi = -u_max, u_max
    for i in range(rows_ad.shape[0]):
        free = 0.0
        for j in range(rows_ad.shape[1]):
            free += rows_ad[i, j] * x[j]
        slack = bounds[i] - free
        b = rows_bd[i]
        if b > 0.0:
            hi = min(hi, slack / b)
        elif b < 0.0:
            lo = max(lo, slack / b)
        elif slack < 0.0:
            return 1.0, -1.0
    return lo, hi


@numba.njit(cache=True)
def _max_abs_prediction(h_ad: np.ndarray, h_bd: np.ndarray, x: np.ndarray, u: float,
                        offset: float) -> float:
    """``max_k |h_k - h_ref|`` over the backup's nominal prediction after input ``u``."""
    worst = 0.0
    for i in range(h_ad.shape[0]):
        h = -offset + u * h_bd[i]
        for j in range(h_ad.shape[1]):
            h += h_ad[i, j] * x[j]
        worst = max(worst, abs(h))
    return worst


class PredictiveSafetyFilter(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Execute the proposal if a backup can still hold the band after it, else the nearest.

    "The nearest" is the admissible action closest to the proposal; the module docstring
    gives the design, the guarantee and ``info["filter"]``.

    Example (Box actions: the minimal change, a QP):
        >>> import gymnasium as gym
        >>> import envs  # registers flightbench/*
        >>> env = PredictiveSafetyFilter(gym.make("flightbench/F16PitchTrackContinuous-v0",
        ...                                       backend="lti-jsbsim", vt_fps=700.0,
        ...                                       h_ft=15000.0))
        >>> _, info = env.reset(seed=0)
        >>> info["filter"]["intervened"]
        False
    """

    def __init__(self, env: gym.Env, margin_ft: float = DEFAULT_FILTER_MARGIN_FT,
                 penalty: float = DEFAULT_FILTER_PENALTY, enabled: bool = True,
                 qp_solver: str = "interval"):
        """Wrap ``env``.

        Args:
            env: an env whose ``unwrapped`` offers ``linear_model()``, ``task`` (a
                :class:`~envs.task.TaskConfig`) and ``action_levels_deg``, whose ``info``
                carries ``"state"``, with a ``Discrete`` (level index) or ``Box`` (one
                elevator deviation, deg) action space.
            margin_ft: how far inside the band edge the band is imposed, ``>= 0`` and below
                the band.
            penalty: penalty reported for an overridden action, ``>= 0``.
            enabled: start switched on (off: actions pass, the dict still comes).
            qp_solver: Box actions only: how the minimal change is solved, one of
                :data:`QP_SOLVERS` (module docstring).
        """
        margin_ft, penalty = float(margin_ft), float(penalty)
        base = env.unwrapped
        task = getattr(base, "task", None)
        linear_model = getattr(base, "linear_model", None)
        if not isinstance(task, TaskConfig) or not callable(linear_model):
            raise ValueError(f"env {base!r}: the filter needs its task and linear_model()")
        if not (math.isfinite(margin_ft) and 0.0 <= margin_ft < task.safe_band_ft):
            raise ValueError(f"margin_ft={margin_ft!r}: expected a finite value >= 0 and below "
                             f"the safe band {task.safe_band_ft:g} ft")
        if not (math.isfinite(penalty) and penalty >= 0):
            raise ValueError(f"penalty={penalty!r}: expected a finite value >= 0")
        if qp_solver not in QP_SOLVERS:
            raise ValueError(f"qp_solver={qp_solver!r}: expected one of {QP_SOLVERS}")
        space = env.action_space
        self.discrete = isinstance(space, gym.spaces.Discrete)
        if not self.discrete and not (isinstance(space, gym.spaces.Box) and space.shape == (1,)):
            raise ValueError(f"action_space={space!r}: the filter needs Discrete levels or a "
                             "Box of one elevator deviation")
        raw_levels = np.asarray(getattr(base, "action_levels_deg", ()), dtype=np.float64)
        levels: np.ndarray = np.sort(raw_levels)
        n_actions = int(space.n) if isinstance(space, gym.spaces.Discrete) else 1
        if self.discrete and levels.shape != (n_actions,):
            raise ValueError(f"action_levels_deg has shape {levels.shape}: expected one level "
                             f"per action ({n_actions},)")
        gym.utils.RecordConstructorArgs.__init__(self, margin_ft=margin_ft, penalty=penalty,
                                                 enabled=bool(enabled), qp_solver=qp_solver)
        gym.Wrapper.__init__(self, env)
        self.margin_ft, self.penalty, self.enabled = margin_ft, penalty, bool(enabled)
        self.task = task
        self._levels: np.ndarray = raw_levels
        spacing = float(np.max(np.diff(levels))) if self.discrete else 0.0
        #: The backup's admissible set on the env's linear model.
        self.admissible = admissible_set(linear_model(), task, margin_ft, spacing / 2.0)
        adm = self.admissible
        self._rows_ad = np.ascontiguousarray(adm.rows @ adm.Ad)
        self._rows_bd = np.ascontiguousarray(adm.rows @ adm.Bd)
        self._bounds = np.ascontiguousarray(adm.bounds)
        # predictions k = 1 .. k* steps ahead of the state before the action
        self._h_ad = np.ascontiguousarray(adm.h_rows @ adm.Ad)
        self._h_bd = np.ascontiguousarray(adm.h_rows @ adm.Bd)
        self._u_max = float(task.max_elevator_deg)
        self._qp = (_MinimalChangeQP(self._rows_bd, self._u_max)
                    if qp_solver == "osqp" and not self.discrete else None)
        self._state: np.ndarray | None = None

    def _require_state(self) -> np.ndarray:
        if self._state is None:
            raise gym.error.ResetNeeded("PredictiveSafetyFilter: call reset() before step()")
        return self._state

    def interval(self) -> tuple[float, float]:
        """The admissible elevator interval ``[lo, hi]`` (deg) at the current state."""
        return admissible_interval(self._rows_ad, self._rows_bd, self._bounds,
                                   self._require_state(), self._u_max)

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        """Reset, and read the state the filter predicts from off ``info["state"]``."""
        obs, info = self.env.reset(seed=seed, options=options)
        self._state = _read_state(info)
        worst = _max_abs_prediction(self.admissible.h_rows, np.zeros(len(self.admissible.h_rows)),
                                    self._state, 0.0, self.task.h_ref_offset_ft)
        info["filter"] = self._report(-1 if self.discrete else math.nan,
                                      -1 if self.discrete else math.nan, None, worst)
        return obs, info

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        """Step with the proposal if admissible, else with the admissible action nearest it."""
        if self.discrete:
            index = int(action)
            if not self.action_space.contains(np.int64(index)):
                raise ValueError(f"action={action!r}: expected an index in {self.action_space}")
            proposed: int | float = index
            u_proposed = float(self._levels[index])
        else:
            value = np.asarray(action, float).reshape(-1)
            if value.shape != (1,) or not np.isfinite(value[0]):
                raise ValueError(f"action={action!r}: expected one finite elevator deviation")
            proposed = float(value[0])
            u_proposed = min(max(proposed, -self._u_max), self._u_max)
        lo, hi = self.interval()
        executed, u_executed, reason = proposed, u_proposed, None
        if self.enabled and not lo <= u_proposed <= hi:
            executed, u_executed, reason = self._replacement(u_proposed, lo, hi)
        worst = _max_abs_prediction(self._h_ad, self._h_bd, self._require_state(), u_executed,
                                    self.task.h_ref_offset_ft)
        sent = np.int64(executed) if self.discrete else np.array([executed], np.float32)
        obs, reward, terminated, truncated, info = self.env.step(sent)
        self._state = _read_state(info)
        info["filter"] = self._report(proposed, executed, reason, worst)
        return obs, reward, terminated, truncated, info

    def _replacement(self, u_proposed: float, lo: float,
                     hi: float) -> tuple[int | float, float, str]:
        """``(action, elevator, reason)`` to execute instead of an inadmissible proposal."""
        if self.discrete:
            distance = np.abs(self._levels - u_proposed)
            inside = (self._levels >= lo) & (self._levels <= hi)
            if inside.any():
                index = int(np.argmin(np.where(inside, distance, np.inf)))
                return index, float(self._levels[index]), REASON_INADMISSIBLE
            backup = self._backup_deg()
            index = int(np.argmin(np.abs(self._levels - backup)))
            return index, float(self._levels[index]), REASON_NO_ADMISSIBLE
        if lo <= hi:
            u = min(max(u_proposed, lo), hi)
            if self._qp is not None:
                slack = self._bounds - self._rows_ad @ self._require_state()
                u = self._qp.solve(u_proposed, slack, lo, hi)
            return u, u, REASON_INADMISSIBLE
        backup = self._backup_deg()
        return backup, backup, REASON_NO_ADMISSIBLE

    def _backup_deg(self) -> float:
        """The backup's own action at the current state, clipped to the authority."""
        u = -float(self.admissible.gain @ self._require_state())
        return min(max(u, -self._u_max), self._u_max)

    def _report(self, proposed: int | float, executed: int | float, reason: str | None,
                worst: float) -> dict[str, Any]:
        intervened = reason is not None
        return {"proposed": proposed, "executed": executed, "intervened": intervened,
                "reason": reason, "penalty": self.penalty if intervened else 0.0,
                "predicted_max_abs_h_err_ft": float(worst)}


def _read_state(info: dict[str, Any]) -> np.ndarray:
    """The deviation state from ``info["state"]``, the filter's only view of the env."""
    if "state" not in info:
        raise KeyError('PredictiveSafetyFilter needs info["state"] (the deviation state of '
                       "envs.f16) from the env it wraps")
    state = np.ascontiguousarray(info["state"], dtype=float).reshape(-1)
    if state.shape != (N_STATES,):
        raise ValueError(f'info["state"] has shape {state.shape}: expected ({N_STATES},)')
    return state


class _MinimalChangeQP:
    """``min (u - u_proposed)^2`` s.t. ``G Bd u <= g - G Ad x`` and ``|u| <= u_max`` (OSQP).

    Set up once; a step updates the linear cost and the upper bounds. The solution is
    polished (an active-set step, exact up to rounding) and then kept inside the admissible
    interval ``[lo, hi]``, which the same rows define, so that a solver tolerance never
    admits an input the rows refuse.
    """

    def __init__(self, rows_bd: np.ndarray, u_max: float) -> None:
        m = rows_bd.size
        self._A = sp.csc_matrix(np.concatenate([rows_bd, [1.0]])[:, None])
        self._lower = np.concatenate([np.full(m, -np.inf), [-u_max]])
        self._upper = np.concatenate([np.zeros(m), [u_max]])
        self.solver = osqp.OSQP()
        self.solver.setup(sp.csc_matrix([[2.0]]), np.zeros(1), self._A, self._lower,
                          self._upper.copy(), eps_abs=1e-6, eps_rel=1e-6, polishing=True,
                          verbose=False, warm_starting=True)

    def solve(self, u_proposed: float, slack: np.ndarray, lo: float, hi: float) -> float:
        """The admissible input nearest ``u_proposed``; ``slack = g - G Ad x``."""
        self._upper[:-1] = slack
        self.solver.update(q=np.array([-2.0 * u_proposed]), u=self._upper)
        result = self.solver.solve(raise_error=False)
        u = float(result.x[0]) if np.all(np.isfinite(result.x)) else u_proposed
        return min(max(u, lo), hi)
