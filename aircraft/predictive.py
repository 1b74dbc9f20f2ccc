"""Constrained predictive reference controllers on a linear model: the episode oracle and MPC.

The pitch-rate reference of the thesis task integrates to a pitch angle that is never
negative, so tracking it perfectly climbs thousands of feet while the task asks the aircraft
to stay inside a safe altitude band: tracking and safety conflict. This module measures the
conflict on a discrete linear model ``x[k+1] = Ad x[k] + Bd u[k]`` (the states of
:mod:`aircraft.state`, ``u`` the elevator about trim in degrees):

* :func:`oracle` knows the whole episode in advance and solves for the open-loop input
  sequence that tracks best while never leaving the band: a lower bound on the pitch-rate
  RMSE that no policy can beat on that model without leaving the band (to within 1e-6 deg/s:
  see the regulariser and the margin below).
* :class:`PredictiveController` is causal (model predictive control): at every step it
  solves the same problem over a receding horizon from the measured state and applies the
  first input.
* :func:`perfect_tracking` computes what tracking the reference exactly would need (the
  input and the climb), which is what the band forbids.

The problem
    With ``x_0`` the state at reset and ``u_0 .. u_{n-1}`` the inputs, minimise

    ``sum_{k=1..n} (q_k - q_ref_k)^2 + rho sum_{k=0..n-1} u_k^2``

    subject to the dynamics, ``|u_k| <= u_max`` and, with a band, ``|h_k - h_ref| <= band``
    for ``k = 1..n``. Here ``q_k`` is the pitch-rate *state* of ``x_k`` in deg/s, i.e. the
    state reached *after* step ``k``, and ``q_ref_k`` the reference at ``t = k dt``: exactly
    the ``q_err`` that the task reports in ``info`` after each step and averages into its
    per-episode q RMSE (the reset state is not scored), and the band is checked on the same
    states as the task's cost. So ``sqrt(cost / n)`` is directly comparable with an agent's
    q RMSE on the same model and initial state.

    The q term alone already has a unique minimiser: ``q_1 .. q_n`` depend on
    ``u_0 .. u_{n-1}`` through a lower-triangular matrix whose diagonal is the q entry of
    ``Bd`` (non-zero: the elevator moves the pitch rate within one step), so the map is
    invertible and the cost strictly convex in ``u``. The regulariser ``rho`` (default
    :data:`DEFAULT_REGULARISER` per deg^2) only conditions the numerics; it can raise the q
    cost above the true optimum by at most ``rho n u_max^2`` (0.28e-6 (deg/s)^2 summed over
    an episode of 500 steps at the defaults), far below anything reported.

Formulation
    Sparse ("simultaneous"): the decision vector holds the states and the inputs,
    ``z = [x_1 .. x_n, u_0 .. u_{n-1}]``, the dynamics are equality rows and the band and
    authority are bounds on single entries. For ``n = 500`` and 5 states that is 3000
    variables with about 40 non-zeros per step in the constraint matrix; OSQP factorises
    the banded KKT system in time linear in ``n``. The condensed alternative (inputs only)
    has a dense ``n x n`` Hessian and dense band rows built from powers ``Ad^k``, which on
    the JSBSim models (an unstable phugoid) grow over 500 steps and worsen the conditioning.
    The sparse form also makes a receding-horizon step cheap: the measured state enters only
    the bounds of the first dynamics block and the reference only the linear cost, so
    between steps only vectors change (``OSQP.update``) and the factorisation is reused.
    Inside the QP each state is scaled to a unit of its typical excursion (10 ft/s, 1 deg,
    1 deg, 1 deg/s, 500 ft), so q is in deg/s there and the band is of order one.

Feasibility and the margin
    The band is imposed ``margin_ft`` (default :data:`DEFAULT_MARGIN_FT`) inside its edge.
    An optimum that tracks as hard as it can rides the band edge, and a solver tolerance of
    1e-9 ft beyond it would count as a cost step; with the margin, every returned input
    sequence is re-simulated through the exact dynamics and checked to stay within the band
    (:data:`CHECK_TOLERANCE_FT`) and the authority. The margin changes the optimum by a
    negligible amount: measured on the thesis nominal model, the oracle's q RMSE moves by
    2e-7 deg/s between margins of 0 and 1e-3 ft, and by 2e-5 deg/s at the MPC's 0.1 ft
    (:data:`MPC_SOLVER_MARGIN_FT`). A start already outside the band, or a band that the
    authority cannot hold, raises :class:`InfeasibleError`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp

from aircraft.control import PitchReference
from aircraft.lti import LTIModel, discretise_zoh
from aircraft.state import StateIndex

__all__ = [
    "CHECK_TOLERANCE_DEG",
    "CHECK_TOLERANCE_FT",
    "DEFAULT_MARGIN_FT",
    "DEFAULT_REGULARISER",
    "DiscreteModel",
    "Envelope",
    "EpisodeOracle",
    "InfeasibleError",
    "MPC_SOLVER_MARGIN_FT",
    "PredictiveController",
    "SolverError",
    "Trajectory",
    "compare",
    "fly",
    "oracle",
    "perfect_tracking",
    "reference_sequence",
]

_DEG = 180.0 / math.pi
#: Scaling of the state inside the QP: each state in a unit of its typical excursion in the
#: task (10 ft/s, 1 deg, 1 deg, 1 deg/s, 500 ft). Without it (angles in degrees but h in ft)
#: OSQP needs ten times the iterations and its polishing fails on the 500-step oracle.
_STATE_SCALE = np.array([0.1, _DEG, _DEG, _DEG, 1.0 / 500.0])
#: Default input regulariser, per deg^2 of elevator (see the module docstring).
DEFAULT_REGULARISER = 1e-9
#: Default distance inside the band edge at which the band is imposed, ft.
DEFAULT_MARGIN_FT = 1e-3
#: The least margin the MPC imposes its band with: it solves to eps 1e-5 for speed, which on
#: the QP's altitude unit (500 ft) allows errors of about 0.01 ft.
MPC_SOLVER_MARGIN_FT = 0.1
#: How far beyond the band a re-simulated oracle solution may go before it is rejected as a
#: solver failure, ft (its margin keeps it 1e-3 ft inside, so this never counts a cost step).
CHECK_TOLERANCE_FT = 1e-6
#: How far beyond the authority an oracle input may go before it is rejected, deg (within
#: it, the input is clipped to the authority before it is re-simulated).
CHECK_TOLERANCE_DEG = 1e-9
#: Slack penalties of the soft-band fallback, per 500 ft and per (500 ft)^2 of excess (the
#: QP's altitude unit): well above the band's multipliers on the task's models (a whole
#: episode's tracking cost is of order 10), so the fallback leaves the band only as far as
#: the dynamics force, while the QP stays well conditioned.
_SOFT_LINEAR, _SOFT_QUADRATIC = 1e3, 1e3


class InfeasibleError(ValueError):
    """The band cannot be held: the start is outside it, or the authority is too small."""


class SolverError(RuntimeError):
    """OSQP did not solve a feasible problem to the requested accuracy."""


@dataclass(frozen=True)
class DiscreteModel:
    """A discrete longitudinal model ``x[k+1] = Ad x[k] + Bd u[k]`` with step ``dt``.

    Args:
        Ad: 5x5 state transition over one step, in the units of :mod:`aircraft.state`.
        Bd: length-5 input column, per degree of elevator about trim.
        dt: the step, s.
        name: where the model comes from, for reports.
    """

    Ad: np.ndarray
    Bd: np.ndarray
    dt: float
    name: str = ""

    def __post_init__(self) -> None:
        Ad = np.array(self.Ad, dtype=float)
        Bd = np.array(self.Bd, dtype=float).reshape(-1)
        if Ad.shape != (5, 5) or Bd.shape != (5,):
            raise ValueError(f"discrete model {self.name!r}: Ad must be 5x5 and Bd length 5, "
                             f"got {Ad.shape} and {Bd.shape}")
        if not (np.all(np.isfinite(Ad)) and np.all(np.isfinite(Bd))):
            raise ValueError(f"discrete model {self.name!r}: Ad and Bd must be finite")
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"discrete model {self.name!r}: dt={self.dt!r}, expected a "
                             "finite number > 0 seconds")
        if Bd[StateIndex.Q] == 0.0:
            raise ValueError(f"discrete model {self.name!r}: the elevator does not move q "
                             "within one step (Bd[q] = 0), so q tracking has no unique optimum")
        for array in (Ad, Bd):
            array.setflags(write=False)
        object.__setattr__(self, "Ad", Ad)
        object.__setattr__(self, "Bd", Bd)

    @classmethod
    def from_lti(cls, model: LTIModel, dt: float) -> DiscreteModel:
        """Discretise a continuous model exactly (zero-order hold over ``dt``)."""
        Ad, Bd = discretise_zoh(model.A, model.B, dt)
        return cls(Ad, Bd, float(dt), model.name)

    def simulate(self, x0: np.ndarray, elevator_deg: np.ndarray) -> np.ndarray:
        """States ``(n + 1, 5)`` from ``x0`` under the inputs ``(n,)``; row 0 is ``x0``."""
        u = np.asarray(elevator_deg, float).reshape(-1)
        states = np.empty((u.size + 1, 5))
        states[0] = _check_state(x0)
        for k, u_k in enumerate(u):
            states[k + 1] = self.Ad @ states[k] + self.Bd * u_k
        return states


@dataclass(frozen=True)
class Envelope:
    """The constraints: the safe altitude band about ``h_ref`` and the elevator authority.

    Args:
        band_ft: half-width of the band (``|h - h_ref| <= band_ft``), or ``None`` for no band.
        u_max_deg: elevator authority about trim (``|u| <= u_max_deg``), deg.
        h_ref_ft: centre of the band above trim, ft.
        margin_ft: how far inside the edge the band is imposed (see the module docstring).
    """

    band_ft: float | None = 500.0
    u_max_deg: float = 0.75
    h_ref_ft: float = 0.0
    margin_ft: float = DEFAULT_MARGIN_FT

    def __post_init__(self) -> None:
        def finite(name: str) -> bool:
            value = getattr(self, name)
            return isinstance(value, int | float) and not isinstance(value, bool) and (
                math.isfinite(value))

        if self.band_ft is not None and not (finite("band_ft") and self.band_ft > 0):
            raise ValueError(f"envelope band_ft={self.band_ft!r}: expected None or a finite "
                             "number > 0 ft")
        if not (finite("u_max_deg") and self.u_max_deg > 0):
            raise ValueError(f"envelope u_max_deg={self.u_max_deg!r}: expected a finite "
                             "number > 0 deg")
        if not finite("h_ref_ft"):
            raise ValueError(f"envelope h_ref_ft={self.h_ref_ft!r}: expected a finite number")
        if not (finite("margin_ft") and self.margin_ft >= 0
                and (self.band_ft is None or self.margin_ft < self.band_ft)):
            raise ValueError(f"envelope margin_ft={self.margin_ft!r}: expected a finite number "
                             ">= 0 and below band_ft")

    def without_band(self) -> Envelope:
        """The same authority with no altitude band."""
        return Envelope(None, self.u_max_deg, self.h_ref_ft, self.margin_ft)

    def out_of_band(self, h_ft: np.ndarray) -> np.ndarray:
        """Where the task would charge a cost: ``|h - h_ref| > band`` (never without a band)."""
        h_err = np.asarray(h_ft, float) - self.h_ref_ft
        if self.band_ft is None:
            return np.zeros(h_err.shape, dtype=bool)
        return np.abs(h_err) > self.band_ft


@dataclass(frozen=True)
class Trajectory:
    """One episode on a linear model, scored as the task scores it.

    Attributes:
        states: ``(n + 1, 5)`` deviation states; row 0 is the start, row ``k`` the state
            after step ``k``.
        elevator_deg: ``(n,)`` applied inputs about trim.
        q_ref_deg_s: ``(n,)`` reference at the scored states (``t = k dt``, ``k = 1..n``).
        envelope: the constraints the episode is scored against.
        soft_steps: steps on which a controller had to fall back to the soft band.
    """

    states: np.ndarray
    elevator_deg: np.ndarray
    q_ref_deg_s: np.ndarray
    envelope: Envelope
    soft_steps: int = 0

    @property
    def q_err_deg_s(self) -> np.ndarray:
        """``q - q_ref`` after each step, deg/s (the task's ``info["q_err_deg_s"]``)."""
        return self.states[1:, StateIndex.Q] * _DEG - self.q_ref_deg_s

    @property
    def h_err_ft(self) -> np.ndarray:
        """``h - h_ref`` after each step, ft."""
        return self.states[1:, StateIndex.H] - self.envelope.h_ref_ft

    @property
    def q_rmse_deg_s(self) -> float:
        """RMS of ``q_err`` over the steps, deg/s (the task's per-episode q RMSE)."""
        return float(np.sqrt(np.mean(self.q_err_deg_s**2)))

    @property
    def out_of_band_steps(self) -> int:
        """Steps after which ``|h_err|`` exceeds the band (the task's summed cost)."""
        return int(self.envelope.out_of_band(self.states[1:, StateIndex.H]).sum())

    @property
    def max_abs_h_err_ft(self) -> float:
        """Largest ``|h_err|`` after any step, ft."""
        return float(np.abs(self.h_err_ft).max())

    @property
    def climb_ft(self) -> float:
        """Altitude gained from the start to the last state, ft."""
        return float(self.states[-1, StateIndex.H] - self.states[0, StateIndex.H])


def reference_sequence(
    q_ref_deg_s: Callable[[np.ndarray], np.ndarray], dt: float, steps: int, first_step: int = 1
) -> np.ndarray:
    """The reference at the states a sequence of steps scores: ``t = k dt`` from ``first_step``.

    >>> reference_sequence(PitchReference().q_ref_deg_s, 0.2, 3).round(4).tolist()
    [0.1096, 0.2187, 0.327]
    """
    k = np.arange(first_step, first_step + steps)
    return np.asarray(q_ref_deg_s(k * float(dt)), float)


def _check_state(x0: np.ndarray) -> np.ndarray:
    x = np.asarray(x0, float).reshape(-1)
    if x.shape != (5,) or not np.all(np.isfinite(x)):
        raise ValueError(f"initial state {np.asarray(x0).tolist()!r}: expected 5 finite "
                         "numbers [Vt ft/s, alpha rad, theta rad, q rad/s, h ft]")
    return x


def _check_start_in_band(envelope: Envelope, x0: np.ndarray) -> None:
    if envelope.band_ft is None:
        return
    h_err = float(x0[StateIndex.H]) - envelope.h_ref_ft
    if abs(h_err) > envelope.band_ft - envelope.margin_ft:
        raise InfeasibleError(f"initial h_err={h_err:.6g} ft is already outside the band "
                              f"+-{envelope.band_ft:g} ft (less its margin "
                              f"{envelope.margin_ft:g} ft)")


class _TrackingQP:
    """The sparse tracking QP over ``n`` steps: one home for the matrices of both controllers.

    Variables ``z = [xs_1 .. xs_n, u_0 .. u_{n-1}]`` (``xs`` the state scaled by
    :data:`_STATE_SCALE`)
    and, for the soft variant, ``s_1 .. s_n >= 0``: how far each ``h_k`` may leave the band.
    Rows: ``5n`` dynamics equalities, then ``n`` band rows (soft: ``2n`` band rows and ``n``
    slack rows), then ``n`` authority rows. OSQP minimises ``1/2 z'Pz + c'z``; with
    ``P = diag(1 on the q entries, rho on u)`` and ``c = -q_ref`` on the q entries that is half
    the module's cost plus a constant, so it has the same minimiser.
    """

    def __init__(self, model: DiscreteModel, steps: int, envelope: Envelope, regulariser: float,
                 *, soft: bool, eps: float, max_iter: int) -> None:
        n = steps
        self.model, self.n, self.envelope, self.soft = model, n, envelope, soft
        self.n_x = 5 * n
        self.n_var = 6 * n + (n if soft else 0)
        A_s = _STATE_SCALE[:, None] * model.Ad / _STATE_SCALE[None, :]
        B_s = _STATE_SCALE * model.Bd
        self._A_s = A_s
        identity_n = sp.identity(n, format="csc")
        # Dynamics: xs_{k+1} - A_s xs_k - B_s u_k = (A_s xs_0 for k = 0, else 0).
        sub = sp.kron(sp.eye(n, k=-1), A_s)
        dynamics = sp.hstack([sp.identity(self.n_x) - sub,
                              -sp.kron(identity_n, B_s[:, None])])
        select_h = sp.kron(identity_n, sp.csr_matrix(([1.0], ([0], [StateIndex.H])),
                                                     shape=(1, 5)))
        select_u = sp.hstack([sp.csc_matrix((n, self.n_x)), identity_n])
        h_rows = sp.hstack([select_h, sp.csc_matrix((n, n))])
        blocks = [dynamics]
        if soft:
            zeros = sp.csc_matrix((self.n_x, n))
            blocks = [sp.hstack([dynamics, zeros]),
                      sp.hstack([h_rows, identity_n]),     # h + s >= lower
                      sp.hstack([h_rows, -identity_n]),    # h - s <= upper
                      sp.hstack([sp.csc_matrix((n, 6 * n)), identity_n]),  # s >= 0
                      sp.hstack([select_u, sp.csc_matrix((n, n))])]
        else:
            blocks += [h_rows, select_u]
        self.A = sp.vstack(blocks, format="csc")
        weights = np.zeros(self.n_var)
        weights[StateIndex.Q:self.n_x:5] = 1.0
        weights[self.n_x:6 * n] = regulariser
        if soft:
            weights[6 * n:] = _SOFT_QUADRATIC
        self.P = sp.diags(weights, format="csc")
        self._c = np.zeros(self.n_var)
        if soft:
            self._c[6 * n:] = _SOFT_LINEAR
        self._l, self._u = self._constant_bounds()
        self.solver = osqp.OSQP()
        self.solver.setup(self.P, self._c.copy(), self.A, self._l.copy(), self._u.copy(),
                          eps_abs=eps, eps_rel=eps, polishing=True, polish_refine_iter=10,
                          max_iter=max_iter, verbose=False, warm_starting=True)

    def _constant_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        n, env = self.n, self.envelope
        if env.band_ft is None:
            lo, hi = -np.inf, np.inf
        else:
            half = env.band_ft - env.margin_ft
            scale = _STATE_SCALE[StateIndex.H]
            lo, hi = scale * (env.h_ref_ft - half), scale * (env.h_ref_ft + half)
        zeros, inf = np.zeros(self.n_x), np.full(n, np.inf)
        authority = np.full(n, env.u_max_deg)
        if self.soft:
            lower = [zeros, np.full(n, lo), -inf, np.zeros(n), -authority]
            upper = [zeros.copy(), inf, np.full(n, hi), inf, authority]
        else:
            lower = [zeros, np.full(n, lo), -authority]
            upper = [zeros.copy(), np.full(n, hi), authority]
        return np.concatenate(lower), np.concatenate(upper)

    def solve(self, x0: np.ndarray, q_ref_deg_s: np.ndarray) -> tuple[np.ndarray, object]:
        """Inputs ``(n,)`` from ``x0`` tracking ``q_ref`` (at the states ``x_1 .. x_n``)."""
        first = self._A_s @ (_STATE_SCALE * x0)
        self._l[:5] = first
        self._u[:5] = first
        self._c[StateIndex.Q:self.n_x:5] = -q_ref_deg_s
        self.solver.update(q=self._c, l=self._l, u=self._u)
        result = self.solver.solve(raise_error=False)
        return result.x[self.n_x:6 * self.n].copy(), result

    def shift_warm_start(self, result: object) -> None:
        """Warm-start the next step with the previous solution moved one step on."""
        n, n_x = self.n, self.n_x
        x, y = np.array(result.x), np.array(result.y)  # type: ignore[attr-defined]
        x[:n_x - 5] = x[5:n_x]
        for start in range(n_x, x.size, n):  # the inputs, then the slacks if any
            x[start:start + n - 1] = x[start + 1:start + n]
        y[:n_x - 5] = y[5:n_x]
        y[n_x - 5:n_x] = 0.0
        for start in range(n_x, y.size, n):  # every later block has one row per step
            y[start:start + n - 1] = y[start + 1:start + n]
        self.solver.warm_start(x=x, y=y)


def _status(result: object) -> int:
    return int(result.info.status_val)  # type: ignore[attr-defined]


def _describe(result: object) -> str:
    info = result.info  # type: ignore[attr-defined]
    return (f"OSQP status {info.status!r} after {info.iter} iterations (primal residual "
            f"{info.prim_res:.3g}, dual residual {info.dual_res:.3g})")


_INFEASIBLE = (osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE,
               osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE_INACCURATE)
#: Statuses whose iterate the soft fallback may apply: it is always feasible, and near the
#: band edge ADMM may stop on its iteration cap with a plan that is still a sound input.
_USABLE = (osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE,
           osqp.SolverStatus.OSQP_MAX_ITER_REACHED)


def _checked_trajectory(model: DiscreteModel, x0: np.ndarray, elevator_deg: np.ndarray,
                        q_ref_deg_s: np.ndarray, envelope: Envelope, what: str) -> Trajectory:
    """Re-simulate the inputs exactly and check them against the envelope."""
    excess_u = float(np.abs(elevator_deg).max() - envelope.u_max_deg)
    if excess_u > CHECK_TOLERANCE_DEG:
        raise SolverError(f"{what}: input exceeds the authority by {excess_u:.3g} deg")
    u = np.clip(elevator_deg, -envelope.u_max_deg, envelope.u_max_deg)
    trajectory = Trajectory(model.simulate(x0, u), u, q_ref_deg_s, envelope)
    if envelope.band_ft is not None:
        excess_h = trajectory.max_abs_h_err_ft - envelope.band_ft
        if excess_h > CHECK_TOLERANCE_FT:
            raise SolverError(f"{what}: the re-simulated altitude leaves the band by "
                              f"{excess_h:.3g} ft")
    return trajectory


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
        self._qp = _TrackingQP(model, q_ref.size, self.envelope, regulariser, soft=False,
                               eps=eps, max_iter=max_iter)

    def solve(self, x0: np.ndarray) -> Trajectory:
        """The optimal inputs from ``x0``, re-simulated through the model and scored.

        Raises:
            InfeasibleError: the start is outside the band, or the band cannot be held.
            SolverError: OSQP did not converge, or its solution fails the re-simulated check.
        """
        x0 = _check_state(x0)
        _check_start_in_band(self.envelope, x0)
        what = f"oracle on {self.model.name!r} from {x0.tolist()}"
        u, result = self._qp.solve(x0, self.q_ref_deg_s)
        status = _status(result)
        if status in _INFEASIBLE:
            raise InfeasibleError(f"{what}: the band +-{self.envelope.band_ft} ft cannot be "
                                  f"held with |u| <= {self.envelope.u_max_deg} deg "
                                  f"({_describe(result)})")
        if status != osqp.SolverStatus.OSQP_SOLVED:
            raise SolverError(f"{what}: {_describe(result)}")
        return _checked_trajectory(self.model, x0, u, self.q_ref_deg_s, self.envelope, what)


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
    x = _check_state(x0)
    q_ref = np.asarray(q_ref_deg_s, float).reshape(-1)
    u = np.empty(q_ref.size)
    for k, target in enumerate(q_ref):
        free = model.Ad[StateIndex.Q] @ x
        u[k] = (target / _DEG - free) / model.Bd[StateIndex.Q]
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

    Attributes:
        soft_steps: steps since :meth:`reset` that used the soft-band fallback.
        solve_times_s: wall time of each step's QP solve(s) since :meth:`reset`.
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
    ) -> None:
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
        self._settings = {"regulariser": regulariser, "eps": eps, "max_iter": max_iter}
        self._hard = _TrackingQP(model, horizon, self.envelope, soft=False, **self._settings)
        self._soft: _TrackingQP | None = None
        self.soft_steps = 0
        self.solve_times_s: list[float] = []

    def reset(self) -> None:
        """Forget the statistics of the last episode (the warm start is kept: it is a guess)."""
        self.soft_steps = 0
        self.solve_times_s = []

    def plan(self, deviation: np.ndarray, t_s: float) -> np.ndarray:
        """The planned inputs ``(horizon,)`` from the state at time ``t_s`` (continuous)."""
        x = _check_state(deviation)
        window = reference_sequence(lambda t: self.q_ref_deg_s(t + t_s), self.model.dt,
                                    self.horizon)
        start = time.perf_counter()
        qp = self._hard
        u, result = qp.solve(x, window)
        if not self._holds_band(x, u, result):
            qp = self._soft_problem()
            u, result = qp.solve(x, window)
            self.soft_steps += 1
        self.solve_times_s.append(time.perf_counter() - start)
        if _status(result) not in _USABLE or not np.all(np.isfinite(u)):
            raise SolverError(f"MPC on {self.model.name!r} at t={t_s:g} s: {_describe(result)}")
        qp.shift_warm_start(result)
        return np.clip(u, -self.envelope.u_max_deg, self.envelope.u_max_deg)

    def command(self, deviation: np.ndarray, t_s: float) -> float:
        """The elevator to apply now, deg about trim (snapped if the controller has levels)."""
        u = float(self.plan(deviation, t_s)[0])
        if self.levels_deg is None:
            return u
        return float(self.levels_deg[np.abs(self.levels_deg - u).argmin()])

    def _holds_band(self, x: np.ndarray, u: np.ndarray, result: object) -> bool:
        """Whether the hard plan is usable: solved, and its first step lands inside the band.

        The step the plan commits to is simulated exactly, so a solver tolerance never costs
        a step outside the band unnoticed. Near the band edge OSQP may stop at "solved
        inaccurate"; such a plan is still taken when that step stays inside.
        """
        status = _status(result)
        if status not in (osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE):
            return False
        if self.envelope.band_ft is None:
            return True
        u0 = min(max(float(u[0]), -self.envelope.u_max_deg), self.envelope.u_max_deg)
        h_next = float(self.model.Ad[StateIndex.H] @ x + self.model.Bd[StateIndex.H] * u0)
        return not bool(self.envelope.out_of_band(h_next))

    def _soft_problem(self) -> _TrackingQP:
        """The soft-band QP, built on first need (most episodes never need it)."""
        if self._soft is None:
            self._soft = _TrackingQP(self.model, self.horizon, self.envelope, soft=True,
                                     **self._settings)
        return self._soft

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
    states[0] = _check_state(x0)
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
