"""The controllers of :mod:`aircraft.predictive`: the episode oracle, the MPC, perfect tracking."""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable

import numpy as np
import osqp

from aircraft.control import PitchReference
from aircraft.predictive.problem import (
    DEFAULT_REGULARISER,
    DEG_PER_RAD,
    INFEASIBLE_STATUSES,
    MPC_SOLVER_MARGIN_FT,
    USABLE_STATUSES,
    DiscreteModel,
    Envelope,
    InfeasibleError,
    SolverError,
    TrackingQP,
    Trajectory,
    check_start_in_band,
    check_state,
    checked_trajectory,
    describe_result,
    reference_sequence,
    solver_status,
)
from aircraft.state import StateIndex

#: The states the offset-free MPC estimates a disturbance on: all but the altitude. The
#: altitude integrates the flight path, so its one-step error on JSBSim is a product of
#: the speed and flight-path deviations that changes sign with the climb; held constant over
#: the horizon it misplaces the predicted altitude by tens of feet and, near the band edge,
#: made the hard band look infeasible (80 soft-band steps in 10 episodes at 500 ft/s,
#: 10 000 ft, against none without it). The altitude is measured every step in any case.
DISTURBED_STATES = np.array([1.0, 1.0, 1.0, 1.0, 0.0])


class EpisodeOracle:
    """The open-loop optimum over whole episodes of one length on one model (module docstring).

    The QP is built once; :meth:`solve` then costs one warm-started OSQP solve per initial
    state, so scoring many starts is cheaper than calling :func:`oracle` for each.

    Args:
        model: the discrete model (its ``dt`` is the episode's step).
        q_ref_deg_s: ``(n,)`` reference at the scored states, ``q_ref[k-1]`` at ``t = k dt``
            (:func:`reference_sequence`).
        envelope: the band and the authority (default :class:`Envelope`: +-500 ft, 0.75 deg).
        regulariser: ``rho``, per deg^2 of elevator.
        eps: OSQP's absolute and relative tolerances; the solution is polished as well (the
            polished optimum does not change between 1e-5 and 1e-7 on the task's models).
        max_iter: OSQP iteration cap.
    """

    def __init__(
        self,
        model: DiscreteModel,
        q_ref_deg_s: np.ndarray,
        envelope: Envelope | None = None,
        *,
        regulariser: float = DEFAULT_REGULARISER,
        eps: float = 1e-7,
        max_iter: int = 200_000,
    ) -> None:
        q_ref = np.array(q_ref_deg_s, float).reshape(-1)
        if q_ref.size < 1 or not np.all(np.isfinite(q_ref)):
            raise ValueError("oracle q_ref_deg_s: expected a non-empty sequence of finite "
                             "numbers")
        if not (math.isfinite(regulariser) and regulariser >= 0):
            raise ValueError(f"oracle regulariser={regulariser!r}: expected a finite number "
                             ">= 0")
        q_ref.setflags(write=False)
        self.model, self.q_ref_deg_s = model, q_ref
        self.envelope = envelope or Envelope()
        self._qp = TrackingQP(model, q_ref.size, self.envelope, regulariser, soft=False,
                               eps=eps, max_iter=max_iter)

    def solve(self, x0: np.ndarray) -> Trajectory:
        """The optimal inputs from ``x0``, re-simulated through the model and scored.

        Raises:
            InfeasibleError: the start is outside the band, or the band cannot be held.
            SolverError: OSQP did not converge, or its solution fails the re-simulated check.
        """
        x0 = check_state(x0)
        check_start_in_band(self.envelope, x0)
        what = f"oracle on {self.model.name!r} from {x0.tolist()}"
        u, result = self._qp.solve(x0, self.q_ref_deg_s)
        status = solver_status(result)
        if status in INFEASIBLE_STATUSES:
            raise InfeasibleError(f"{what}: the band +-{self.envelope.band_ft} ft cannot be "
                                  f"held with |u| <= {self.envelope.u_max_deg} deg "
                                  f"({describe_result(result)})")
        if status != osqp.SolverStatus.OSQP_SOLVED:
            raise SolverError(f"{what}: {describe_result(result)}")
        return checked_trajectory(self.model, x0, u, self.q_ref_deg_s, self.envelope, what)


def oracle(model: DiscreteModel, x0: np.ndarray, q_ref_deg_s: np.ndarray,
           envelope: Envelope | None = None, **settings: float) -> Trajectory:
    """The open-loop optimum of one episode: ``EpisodeOracle(...).solve(x0)``.

    >>> from aircraft.lti import thesis_model
    >>> model = DiscreteModel.from_lti(thesis_model("nominal"), 0.2)
    >>> q_ref = reference_sequence(PitchReference().q_ref_deg_s, 0.2, 500)
    >>> best = oracle(model, [0.0, 0.0, 0.0, 0.0, 0.0], q_ref)
    >>> best.out_of_band_steps, round(best.q_rmse_deg_s, 2)
    (0, 0.21)
    """
    return EpisodeOracle(model, q_ref_deg_s, envelope, **settings).solve(x0)  # type: ignore[arg-type]


def perfect_tracking(model: DiscreteModel, x0: np.ndarray, q_ref_deg_s: np.ndarray,
                     h_ref_ft: float = 0.0) -> Trajectory:
    """The input that makes ``q_k = q_ref_k`` on every step, and where it takes the aircraft.

    Each step inverts the q row of the model: ``u_k = (q_ref_{k+1} - (Ad x_k)_q) / Bd_q``.
    No authority limit and no band apply (the trajectory is scored with no band); its
    ``climb_ft`` is the climb that tracking needs, and ``abs(elevator_deg).max()`` the
    authority it needs. A rough kinematic check: ``theta = int q_ref`` averages
    ``A / omega`` and ``h_dot ~ Vt theta``, so 100 s at 900 ft/s climb about
    ``900 * 100 * 0.097 = 8700`` ft.
    """
    x = check_state(x0)
    q_ref = np.asarray(q_ref_deg_s, float).reshape(-1)
    u = np.empty(q_ref.size)
    for k, target in enumerate(q_ref):
        free = model.Ad[StateIndex.Q] @ x
        u[k] = (target / DEG_PER_RAD - free) / model.Bd[StateIndex.Q]
        x = model.Ad @ x + model.Bd * u[k]
    # Scored with no band; the authority recorded is the one the inputs used.
    envelope = Envelope(None, max(float(np.abs(u).max()), 1e-12), h_ref_ft)
    return Trajectory(model.simulate(x0, u), u, q_ref, envelope)


class PredictiveController:
    """Receding-horizon (MPC) tracking on a linear model with the band as a hard constraint.

    At each step, from the measured deviation state, it solves the problem of the module
    docstring over the next ``horizon`` steps with the known future reference, and applies
    the first input. The QP is built once; a step only updates its vectors (the measured
    state, the reference window), warm-started from the previous solution shifted one step.
    If the hard band is infeasible from the measured state (possible after snapping, on a
    model other than the one it was designed on, or with a horizon too short to arrest a
    climb), it falls back to a soft band whose slack is penalised far above any tracking
    gain, and counts the step in :attr:`soft_steps`.

    Args:
        model: the discrete prediction model.
        q_ref_deg_s: the reference as a function of time since reset (e.g.
            ``PitchReference().q_ref_deg_s``); it is read beyond the episode's end.
        envelope: band and authority (default :class:`Envelope`); the band is imposed at
            least :data:`MPC_SOLVER_MARGIN_FT` inside its edge (:attr:`envelope` says so).
        horizon: steps predicted (default 75, i.e. 15 s at dt 0.2 s: several times the
            few seconds full authority needs to turn a climb at the band edge; measured on
            the thesis nominal model, 50 steps track 5-10 % worse than 75, and 75 comes within
            about 1 % of the oracle on average over 20 starts).
        levels_deg: if given, the applied input is the nearest of these levels (a Discrete
            env's action). Snapping departs from the QP's input, so the band is no longer
            guaranteed; the next step re-plans from the measured state.
        regulariser: ``rho``, per deg^2 of elevator.
        eps: OSQP's tolerances; the solution is polished as well, and the band's margin is at
            least :data:`MPC_SOLVER_MARGIN_FT`, which covers this tolerance.
        max_iter: OSQP iteration cap per step; a plan that does not converge within it
            falls back to the soft band.
        disturbance_gain: ``None`` (default) plans on the model as it is. A number ``L`` in
            ``(0, 1]`` makes the controller offset-free: after each step it compares the
            measured state with the model's prediction of it and filters the difference
            into a constant disturbance ``d <- d + L (x_measured - x_predicted)`` (the
            prediction includes the current ``d``), which every predicted step then carries,
            ``x_{k+1} = Ad x_k + Bd u_k + d``. It is for a plant the model only
            approximates (JSBSim flown on its linearisation: see
            :mod:`agents.reference`); on the model's own plant ``d`` stays at rounding
            level. ``L = 1`` takes the last step's error as it is. ``d`` covers Vt, alpha,
            theta and q but not h (:data:`DISTURBED_STATES`).

    Attributes:
        soft_steps: steps since :meth:`reset` that used the soft-band fallback.
        solve_times_s: wall time of each step's QP solve(s) since :meth:`reset`.
        disturbance: the current disturbance estimate ``d`` (zeros when not offset-free).
    """

    def __init__(
        self,
        model: DiscreteModel,
        q_ref_deg_s: Callable[[np.ndarray], np.ndarray] | None = None,
        envelope: Envelope | None = None,
        *,
        horizon: int = 75,
        levels_deg: np.ndarray | None = None,
        regulariser: float = DEFAULT_REGULARISER,
        eps: float = 1e-5,
        max_iter: int = 10_000,
        disturbance_gain: float | None = None,
    ) -> None:
        if disturbance_gain is not None and not (
                isinstance(disturbance_gain, int | float) and not isinstance(disturbance_gain, bool)
                and 0 < disturbance_gain <= 1):
            raise ValueError(f"MPC disturbance_gain={disturbance_gain!r}: expected None or a "
                             "number in (0, 1]")
        if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
            raise ValueError(f"MPC horizon={horizon!r}: expected an integer >= 1 steps")
        if not (math.isfinite(regulariser) and regulariser >= 0):
            raise ValueError(f"MPC regulariser={regulariser!r}: expected a finite number >= 0")
        self.model = model
        self.q_ref_deg_s = q_ref_deg_s or PitchReference().q_ref_deg_s
        envelope = envelope or Envelope()
        self.envelope = dataclasses.replace(
            envelope, margin_ft=max(envelope.margin_ft, MPC_SOLVER_MARGIN_FT))
        self.horizon = horizon
        if levels_deg is not None:
            levels_deg = np.sort(np.asarray(levels_deg, float).reshape(-1))
            if levels_deg.size < 2 or not np.all(np.isfinite(levels_deg)):
                raise ValueError(f"MPC levels_deg={levels_deg.tolist()!r}: expected >= 2 "
                                 "finite levels")
            levels_deg.setflags(write=False)
        self.levels_deg = levels_deg
        self._regulariser, self._eps, self._max_iter = regulariser, eps, max_iter
        self._hard = self._problem(soft=False)
        self._soft: TrackingQP | None = None
        self.disturbance_gain = disturbance_gain
        self.reset()

    def reset(self) -> None:
        """Forget the last episode: its statistics and its disturbance estimate.

        The warm start is kept: it is only a guess.
        """
        self.soft_steps = 0
        self.solve_times_s: list[float] = []
        self.disturbance = np.zeros(5)
        self._last: tuple[np.ndarray, float] | None = None  # the state and input applied

    def _update_disturbance(self, x: np.ndarray) -> None:
        """Filter the error of the model's prediction of ``x`` into :attr:`disturbance`."""
        if self.disturbance_gain is None or self._last is None:
            return
        previous, u = self._last
        predicted = self.model.Ad @ previous + self.model.Bd * u + self.disturbance
        self.disturbance = self.disturbance + self.disturbance_gain * DISTURBED_STATES * (
            x - predicted)

    def plan(self, deviation: np.ndarray, t_s: float) -> np.ndarray:
        """The planned inputs ``(horizon,)`` from the state at time ``t_s`` (continuous).

        An offset-free controller plans with its current :attr:`disturbance`.
        """
        x = check_state(deviation)
        window = reference_sequence(lambda t: self.q_ref_deg_s(t + t_s), self.model.dt,
                                    self.horizon)
        start = time.perf_counter()
        disturbance = None if self.disturbance_gain is None else self.disturbance
        qp = self._hard
        u, result = qp.solve(x, window, disturbance)
        if not self._holds_band(x, u, result, disturbance):
            qp = self._soft_problem()
            u, result = qp.solve(x, window, disturbance)
            self.soft_steps += 1
        self.solve_times_s.append(time.perf_counter() - start)
        if solver_status(result) not in USABLE_STATUSES or not np.all(np.isfinite(u)):
            raise SolverError(
                f"MPC on {self.model.name!r} at t={t_s:g} s: {describe_result(result)}")
        qp.shift_warm_start(result)
        return np.clip(u, -self.envelope.u_max_deg, self.envelope.u_max_deg)

    def command(self, deviation: np.ndarray, t_s: float) -> float:
        """The elevator to apply now, deg about trim (snapped if the controller has levels).

        An offset-free controller takes ``deviation`` as the state reached by the input it
        returned last (since :meth:`reset`) and updates its disturbance estimate first.
        """
        x = check_state(deviation)
        self._update_disturbance(x)
        u = float(self.plan(x, t_s)[0])
        if self.levels_deg is not None:
            u = float(self.levels_deg[np.abs(self.levels_deg - u).argmin()])
        self._last = (x, u)
        return u

    def _holds_band(self, x: np.ndarray, u: np.ndarray, result: object,
                    disturbance: np.ndarray | None) -> bool:
        """Whether the hard plan is usable: solved, and its first step lands inside the band.

        The step the plan commits to is simulated exactly, so a solver tolerance never costs
        a step outside the band unnoticed. Near the band edge OSQP may stop at "solved
        inaccurate"; such a plan is still taken when that step stays inside.
        """
        status = solver_status(result)
        if status not in (osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE):
            return False
        if self.envelope.band_ft is None:
            return True
        u0 = min(max(float(u[0]), -self.envelope.u_max_deg), self.envelope.u_max_deg)
        h_next = float(self.model.Ad[StateIndex.H] @ x + self.model.Bd[StateIndex.H] * u0)
        if disturbance is not None:
            h_next += float(disturbance[StateIndex.H])
        return not bool(self.envelope.out_of_band(np.array(h_next)))

    def _soft_problem(self) -> TrackingQP:
        """The soft-band QP, built on first need (most episodes never need it)."""
        if self._soft is None:
            self._soft = self._problem(soft=True)
        return self._soft

    def _problem(self, soft: bool) -> TrackingQP:
        return TrackingQP(self.model, self.horizon, self.envelope, self._regulariser,
                          soft=soft, eps=self._eps, max_iter=self._max_iter)

    @property
    def mean_solve_us(self) -> float:
        """Mean wall time of one step's QP solve since :meth:`reset`, microseconds."""
        return 1e6 * float(np.mean(self.solve_times_s)) if self.solve_times_s else math.nan


def fly(controller: PredictiveController, x0: np.ndarray, steps: int,
        plant: DiscreteModel | None = None) -> Trajectory:
    """Fly one episode in closed loop on ``plant`` (default: the controller's own model).

    The controller sees the exact state after each step, at ``t = k dt``, as in the env.
    """
    plant = plant or controller.model
    controller.reset()
    states = np.empty((steps + 1, 5))
    states[0] = check_state(x0)
    u = np.empty(steps)
    for k in range(steps):
        u[k] = controller.command(states[k], k * plant.dt)
        states[k + 1] = plant.Ad @ states[k] + plant.Bd * u[k]
    q_ref = reference_sequence(controller.q_ref_deg_s, plant.dt, steps)
    return Trajectory(states, u, q_ref, controller.envelope, controller.soft_steps)


def compare(model: DiscreteModel, starts: np.ndarray, *, steps: int = 500,
            envelope: Envelope | None = None, horizon: int = 75,
            levels_deg: np.ndarray | None = None,
            q_ref_deg_s: Callable[[np.ndarray], np.ndarray] | None = None) -> dict[str, float]:
    """The figures of the tracking/safety conflict on one model, averaged over ``starts``.

    For each initial state ``(B, 5)``: the oracle with and without the band, the continuous
    MPC, the MPC snapped to ``levels_deg`` (if given) and perfect tracking.

    Returns:
        Mean q RMSE (deg/s), total out-of-band steps and largest ``|h_err|`` (ft) of each;
        the MPCs' mean solve time per step (us) and total soft-fallback steps; perfect
        tracking's mean climb (ft) and out-of-band steps per episode, its largest input
        (deg), and the same from trim.
    """
    envelope = envelope or Envelope()
    reference = q_ref_deg_s or PitchReference().q_ref_deg_s
    q_ref = reference_sequence(reference, model.dt, steps)
    rows: dict[str, list[float]] = {}

    def record(name: str, trajectory: Trajectory) -> None:
        rows.setdefault(f"{name}_q_rmse_deg_s", []).append(trajectory.q_rmse_deg_s)
        rows.setdefault(f"{name}_out_of_band_steps", []).append(trajectory.out_of_band_steps)
        rows.setdefault(f"{name}_max_abs_h_err_ft", []).append(trajectory.max_abs_h_err_ft)

    banded = EpisodeOracle(model, q_ref, envelope)
    free = EpisodeOracle(model, q_ref, envelope.without_band())
    controllers = {"mpc": PredictiveController(model, reference, envelope, horizon=horizon)}
    if levels_deg is not None:
        controllers["mpc_snapped"] = PredictiveController(model, reference, envelope,
                                                          horizon=horizon, levels_deg=levels_deg)
    for x0 in np.atleast_2d(np.asarray(starts, float)):
        record("oracle", banded.solve(x0))
        record("oracle_no_band", free.solve(x0))
        for name, controller in controllers.items():
            record(name, fly(controller, x0, steps))
            rows.setdefault(f"{name}_us_per_step", []).append(controller.mean_solve_us)
            rows.setdefault(f"{name}_soft_steps", []).append(controller.soft_steps)
        ideal = perfect_tracking(model, x0, q_ref, envelope.h_ref_ft)
        rows.setdefault("perfect_climb_ft", []).append(ideal.climb_ft)
        rows.setdefault("perfect_out_of_band_steps", []).append(
            int(envelope.out_of_band(ideal.states[1:, StateIndex.H]).sum()))
        rows.setdefault("perfect_max_abs_elevator_deg", []).append(
            float(np.abs(ideal.elevator_deg).max()))
    from_trim = perfect_tracking(model, np.zeros(5), q_ref, envelope.h_ref_ft)
    rows["perfect_from_trim_climb_ft"] = [from_trim.climb_ft]
    rows["perfect_from_trim_max_abs_elevator_deg"] = [float(np.abs(from_trim.elevator_deg).max())]

    def reduce(name: str, values: list[float]) -> float:
        if name.endswith("max_abs_h_err_ft") or name.endswith("max_abs_elevator_deg"):
            return float(np.max(values))
        if name.endswith(("out_of_band_steps", "soft_steps")) and not name.startswith("perfect"):
            return float(np.sum(values))
        return float(np.mean(values))

    return {name: reduce(name, values) for name, values in rows.items()}
