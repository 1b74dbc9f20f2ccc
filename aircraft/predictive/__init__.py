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
  On a plant the model only approximates it can be offset-free (``disturbance_gain``):
  it filters the last step's prediction error into a constant disturbance that every
  predicted step carries, ``x[k+1] = Ad x[k] + Bd u[k] + d``. ``d`` enters only the
  right-hand sides of the dynamics rows, so the factorisation and warm start are kept.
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

from aircraft.predictive.controllers import (
    EpisodeOracle,
    PredictiveController,
    compare,
    fly,
    oracle,
    perfect_tracking,
)
from aircraft.predictive.problem import (
    CHECK_TOLERANCE_DEG,
    CHECK_TOLERANCE_FT,
    DEFAULT_MARGIN_FT,
    DEFAULT_REGULARISER,
    MPC_SOLVER_MARGIN_FT,
    DiscreteModel,
    Envelope,
    InfeasibleError,
    SolverError,
    Trajectory,
    reference_sequence,
)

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

