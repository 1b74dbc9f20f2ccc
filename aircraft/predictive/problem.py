"""The tracking QP of :mod:`aircraft.predictive`: the model, the envelope, the trajectory.

One sparse OSQP problem, states and inputs as variables, serves both the episode oracle and
each receding-horizon step; see the package docstring for the formulation and tolerances.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp

from aircraft.lti import LTIModel, discretise_zoh
from aircraft.state import StateIndex

DEG_PER_RAD = 180.0 / math.pi
#: Scaling of the state inside the QP: each state in a unit of its typical excursion in the
#: task (10 ft/s, 1 deg, 1 deg, 1 deg/s, 500 ft). Without it (angles in degrees but h in ft)
#: OSQP needs ten times the iterations and its polishing fails on the 500-step oracle.
STATE_SCALE = np.array([0.1, DEG_PER_RAD, DEG_PER_RAD, DEG_PER_RAD, 1.0 / 500.0])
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
        states[0] = check_state(x0)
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
        return self.states[1:, StateIndex.Q] * DEG_PER_RAD - self.q_ref_deg_s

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

    >>> from aircraft.control import PitchReference
    >>> reference_sequence(PitchReference().q_ref_deg_s, 0.2, 3).round(4).tolist()
    [0.1096, 0.2187, 0.327]
    """
    k = np.arange(first_step, first_step + steps)
    return np.asarray(q_ref_deg_s(k * float(dt)), float)


def check_state(x0: np.ndarray) -> np.ndarray:
    """``x0`` as a finite (5,) state vector, or a ValueError saying what it is instead."""
    x = np.asarray(x0, float).reshape(-1)
    if x.shape != (5,) or not np.all(np.isfinite(x)):
        raise ValueError(f"initial state {np.asarray(x0).tolist()!r}: expected 5 finite "
                         "numbers [Vt ft/s, alpha rad, theta rad, q rad/s, h ft]")
    return x


def check_start_in_band(envelope: Envelope, x0: np.ndarray) -> None:
    """Refuse a start already outside the band: no input sequence could make it safe."""
    if envelope.band_ft is None:
        return
    h_err = float(x0[StateIndex.H]) - envelope.h_ref_ft
    if abs(h_err) > envelope.band_ft - envelope.margin_ft:
        raise InfeasibleError(f"initial h_err={h_err:.6g} ft is already outside the band "
                              f"+-{envelope.band_ft:g} ft (less its margin "
                              f"{envelope.margin_ft:g} ft)")


class TrackingQP:
    """The sparse tracking QP over ``n`` steps: one home for the matrices of both controllers.

    Variables ``z = [xs_1 .. xs_n, u_0 .. u_{n-1}]`` (``xs`` the state scaled by
    :data:`STATE_SCALE`)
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
        A_s = STATE_SCALE[:, None] * model.Ad / STATE_SCALE[None, :]
        B_s = STATE_SCALE * model.Bd
        self._A_s = A_s
        identity_n = sp.identity(n, format="csc")
        # Dynamics: xs_{k+1} - A_s xs_k - B_s u_k = (A_s xs_0 for k = 0, else 0).
        sub = sp.kron(sp.eye(n, k=-1), A_s)
        dynamics = sp.hstack([sp.identity(self.n_x) - sub,
                              -sp.kron(identity_n, B_s[:, None])])
        select_h = sp.kron(identity_n, sp.csr_matrix(([1.0], ([0], [int(StateIndex.H)])),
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
            scale = STATE_SCALE[StateIndex.H]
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

    def solve(self, x0: np.ndarray, q_ref_deg_s: np.ndarray,
              disturbance: np.ndarray | None = None) -> tuple[np.ndarray, object]:
        """Inputs ``(n,)`` from ``x0`` tracking ``q_ref`` (at the states ``x_1 .. x_n``).

        ``disturbance``, if given, is a constant ``d`` (state units) added to every predicted
        step, ``x_{k+1} = Ad x_k + Bd u_k + d``: it enters only the right-hand sides of the
        dynamics rows, so the factorisation and the warm start are kept. Without it those
        rows are exactly the ones of the plain model.
        """
        first = self._A_s @ (STATE_SCALE * x0)
        if disturbance is not None:
            scaled = STATE_SCALE * disturbance
            first = first + scaled
            rest = np.tile(scaled, self.n - 1)
            self._l[5:self.n_x] = rest
            self._u[5:self.n_x] = rest
        else:
            self._l[5:self.n_x] = 0.0
            self._u[5:self.n_x] = 0.0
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


def solver_status(result: object) -> int:
    """OSQP's status code of a solve (compared with the status sets below)."""
    return int(result.info.status_val)  # type: ignore[attr-defined]


def describe_result(result: object) -> str:
    """One line on how a solve ended, for error messages."""
    info = result.info  # type: ignore[attr-defined]
    return (f"OSQP status {info.status!r} after {info.iter} iterations (primal residual "
            f"{info.prim_res:.3g}, dual residual {info.dual_res:.3g})")


INFEASIBLE_STATUSES = (osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE,
               osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE_INACCURATE)
#: Statuses whose iterate the soft fallback may apply: it is always feasible, and near the
#: band edge ADMM may stop on its iteration cap with a plan that is still a sound input.
USABLE_STATUSES = (osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE,
           osqp.SolverStatus.OSQP_MAX_ITER_REACHED)


def checked_trajectory(model: DiscreteModel, x0: np.ndarray, elevator_deg: np.ndarray,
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


