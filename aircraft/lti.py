"""Linear time-invariant longitudinal F-16 models and their batched simulator.

The thesis published two models (``aircraft/data/thesis_lti.toml``), stored exactly as
printed. They carry quirks that this module reports rather than hides:

* **validation (500 ft/s, 10 000 ft)**: the altitude row still reads ``-900/+900`` where the
  airspeed is 500 ft/s (``h_dot = Vt (theta - alpha)``), so altitude errors grow 1.8x too fast.
  The variant ``validation-corrected`` uses ``-500/+500``.
* **validation**: its B column is the nominal model's, copied unchanged; it is kept as
  published in both variants.
* **both**: column 1 of rows 2-5 is zero, so airspeed drives nothing else. Started at the
  thesis's absolute state ``[900, 0, 0, 0, 20000]`` a linear model would feel a spurious
  ``-10.8 ft/s^2``; this package therefore simulates **deviations from trim** only.

Continuous models are discretised exactly with a zero-order hold (matrix exponential of the
augmented system), never with Euler steps.

Disturbances (off by default): :class:`LTIAircraft` flies the Dryden vertical gust and the
1-cos gust of :mod:`aircraft.disturbances` as an angle-of-attack input
``alpha_g = w_g / V`` on the column :func:`~aircraft.disturbances.gust_alpha_column`, held
over each :data:`~aircraft.disturbances.SUBSTEP_RATE_HZ` sub-step and integrated exactly
(:func:`disturbance_response`); the alpha it reports is the air-relative ``alpha + alpha_g``.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from functools import cache
from importlib import resources

import numba
import numpy as np
import scipy.linalg

from aircraft.base import StepResult
from aircraft.disturbances import (
    SUBSTEP_RATE_HZ,
    Disturbances,
    DrydenFilter,
    gust_alpha_column,
    turbulence_scales,
)
from aircraft.errors import UnknownConditionError
from aircraft.state import N_STATES, TrimCondition, TrimPoint

__all__ = [
    "LTIAircraft",
    "LTIModel",
    "THESIS_VARIANTS",
    "discretise_zoh",
    "disturbance_response",
    "lti_step",
    "thesis_model",
    "thesis_model_for",
]

#: Thesis model variants by name, as stored in ``data/thesis_lti.toml``.
THESIS_VARIANTS = ("nominal", "validation", "validation-corrected")


@dataclass(frozen=True)
class LTIModel:
    """A continuous longitudinal model ``x_dot = A x + B delta_e`` about a trim point.

    Args:
        name: short identifier (``thesis/nominal``, ``jsbsim/vt900-h20000/direct`` ...).
        A: 5x5 state matrix in the units of :mod:`aircraft.state`.
        B: length-5 input column, per degree of elevator.
        trim: the operating point the model describes.
        source: where the numbers come from.
        quirks: known defects of the published numbers, for reports.
    """

    name: str
    A: np.ndarray
    B: np.ndarray
    trim: TrimPoint
    source: str = ""
    quirks: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        A = np.asarray(self.A, dtype=float)
        B = np.asarray(self.B, dtype=float).reshape(-1)
        if A.shape != (5, 5) or B.shape != (5,):
            raise ValueError(f"LTI model {self.name!r}: A must be 5x5 and B length 5, got "
                             f"{A.shape} and {B.shape}")
        A.setflags(write=False)
        B.setflags(write=False)
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "B", B)

    @property
    def eigenvalues(self) -> np.ndarray:
        """Eigenvalues of A, sorted by real part then imaginary part."""
        ev = np.linalg.eigvals(self.A)
        return ev[np.lexsort((ev.imag, ev.real))]

    def with_matrices(self, A: np.ndarray, B: np.ndarray, name: str | None = None) -> LTIModel:
        """A copy with other matrices (used to perturb a model in tests and studies)."""
        return LTIModel(name or self.name, A, B, self.trim, self.source, self.quirks)


def discretise_zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation: ``x[k+1] = Ad x[k] + Bd u[k]``.

    Uses ``expm([[A, B], [0, 0]] dt)``, whose top blocks are ``Ad = e^{A dt}`` and
    ``Bd = int_0^dt e^{A s} ds B``.
    """
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"time step dt={dt!r}: expected a finite value > 0 seconds")
    n = A.shape[0]
    augmented = np.zeros((n + 1, n + 1))
    augmented[:n, :n] = A
    augmented[:n, n] = B
    phi = scipy.linalg.expm(augmented * dt)
    return phi[:n, :n].copy(), phi[:n, n].copy()


def disturbance_response(a: np.ndarray, b_d: np.ndarray, dt: float, n_sub: int) -> np.ndarray:
    """``G`` (5, n_sub): the state change over ``dt`` per unit of an input held on each sub-step.

    With the input ``d[k]`` held over sub-step ``k`` of ``h = dt / n_sub``, the exact
    response is ``x(dt) = Ad x(0) + Bd u + G d``, ``G[:, k] = Ad_h^(n_sub - 1 - k) Bd_h``.
    """
    ad_h, bd_h = discretise_zoh(a, b_d, dt / n_sub)
    g = np.empty((a.shape[0], n_sub))
    column = bd_h
    for k in range(n_sub - 1, -1, -1):
        g[:, k] = column
        column = ad_h @ column
    return g


@numba.njit(cache=True, inline="always")
def lti_step(x: np.ndarray, ad: np.ndarray, bd: np.ndarray, u: float, out: np.ndarray) -> None:
    """One discrete step of one aircraft: ``out = Ad x + Bd u``.

    Each entry is summed in a fixed order (``x[0]`` term first, the input last) and compiled
    without fastmath, so an aircraft gives the same bits alone, in any batch, and inside the
    lock-step learners' kernels, which inline this function. ``out`` must not be ``x``.
    """
    for i in range(N_STATES):
        acc = x[0] * ad[i, 0]
        for j in range(1, N_STATES):
            acc += x[j] * ad[i, j]
        acc += u * bd[i]
        out[i] = acc


@numba.njit(cache=True)
def _lti_step_rows(x: np.ndarray, ad: np.ndarray, bd: np.ndarray, u: np.ndarray,
                   out: np.ndarray) -> None:
    # rows go through small buffers: a view per row costs more than the row's arithmetic
    row = np.empty(N_STATES)
    nxt = np.empty(N_STATES)
    for b in range(x.shape[0]):
        for j in range(N_STATES):
            row[j] = x[b, j]
        lti_step(row, ad, bd, u[b], nxt)
        for j in range(N_STATES):
            out[b, j] = nxt[j]


@cache
def _thesis_table() -> dict[str, dict]:
    text = resources.files("aircraft").joinpath("data/thesis_lti.toml").read_text()
    return tomllib.loads(text)


def thesis_model(variant: str = "nominal") -> LTIModel:
    """One of the published thesis models by variant name (see :data:`THESIS_VARIANTS`).

    >>> thesis_model("nominal").A[4].tolist()
    [0.0, -900.0, 900.0, 0.0, 0.0]
    """
    table = _thesis_table()
    if variant not in table:
        raise UnknownConditionError(
            f"thesis LTI variant {variant!r}: expected one of {', '.join(THESIS_VARIANTS)}"
        )
    entry = table[variant]
    condition = TrimCondition(entry["vt_fps"], entry["h_ft"])
    # The thesis linearised about level flight at zero alpha/theta; it gives no trim surface.
    trim = TrimPoint(condition, 0.0, 0.0, 0.0, math.nan)
    return LTIModel(
        name=f"thesis/{variant}",
        A=np.array(entry["A"], dtype=float),
        B=np.array(entry["B"], dtype=float),
        trim=trim,
        source=entry["source"],
        quirks=tuple(entry["quirks"]),
    )


def thesis_model_for(condition: TrimCondition, corrected: bool = False) -> LTIModel:
    """The thesis model published for ``condition``.

    Args:
        condition: must be one of the two thesis conditions (900/20 000 or 500/10 000).
        corrected: at 500 ft/s, use the variant whose altitude row is corrected to +-500.
    """
    for variant in ("nominal", "validation"):
        model = thesis_model(variant)
        if model.trim.condition == condition:
            if corrected and variant == "validation":
                return thesis_model("validation-corrected")
            return model
    known = " and ".join(str(thesis_model(v).trim.condition) for v in ("nominal", "validation"))
    raise UnknownConditionError(
        f"backend 'lti-thesis' has no model for {condition}: the thesis published {known}; "
        "use backend 'lti-jsbsim' for a linear model at any condition"
    )


class LTIAircraft:
    """A batch of ``B`` independent aircraft flown on one discretised LTI model.

    Every aircraft shares ``(Ad, Bd)``; a step is a handful of ``(B, 5)`` array operations,
    so large batches cost little more than one aircraft, and aircraft ``i`` of a batch is
    bit-identical to the same aircraft flown alone. The linear model has no surface limits: the
    elevator is not clipped.

    >>> from aircraft.lti import LTIAircraft, thesis_model
    >>> plane = LTIAircraft(thesis_model("nominal"), dt=0.2, batch_size=3)
    >>> plane.reset().shape
    (3, 5)
    >>> plane.step([0.5, 0.0, -0.5]).state.shape
    (3, 5)

    ``disturbances`` (one aircraft only) flies turbulence and a gust (module docstring); the
    turbulence is drawn from a generator of its own seeded by ``reset``'s seed (``None``:
    fresh entropy, not reproducible).
    """

    def __init__(
        self, model: LTIModel, dt: float = 0.2, batch_size: int = 1, backend: str = "lti",
        disturbances: Disturbances | None = None,
    ) -> None:
        if int(batch_size) != batch_size or batch_size < 1:
            raise ValueError(f"batch_size={batch_size!r}: expected an integer >= 1")
        self.model = model
        self.backend = backend
        self.dt = float(dt)
        self.batch_size = int(batch_size)
        self.trim = model.trim
        Ad, Bd = discretise_zoh(model.A, model.B, self.dt)
        self.Ad, self.Bd = Ad, Bd
        self._x = np.zeros((self.batch_size, 5))
        self.disturbances = disturbances or Disturbances()
        self._air: _LinearAir | None = None
        if self.disturbances.active:
            if self.batch_size != 1:
                raise ValueError(f"disturbances with batch_size={batch_size!r}: a linear "
                                 "aircraft flies disturbances one at a time (batch_size=1)")
            self._air = _LinearAir(self.disturbances, model, self.dt)

    @property
    def state(self) -> np.ndarray:
        """Current deviation states, shape ``(B, 5)`` (a copy; alpha air-relative in a gust)."""
        state = self._x.copy()
        if self._air is not None:
            state[0, 1] += self._air.alpha_now()
        return state

    def reset(
        self, deviation: np.ndarray | None = None, *, seed: int | None = None,
    ) -> np.ndarray:
        """Set every aircraft to ``trim + deviation``; a linear model has no memory to forget."""
        if deviation is None:
            self._x = np.zeros((self.batch_size, 5))
        else:
            self._x = self._as_batch(deviation, "deviation").copy()
        if self._air is not None:
            self._air.reset(seed)
        return self._x.copy()

    def reset_where(self, mask: np.ndarray, deviation: np.ndarray) -> None:
        """Reset only the aircraft selected by the boolean ``mask`` (vector-env autoreset)."""
        self._x[mask] = deviation

    def step(self, elevator_deg: np.ndarray | float) -> StepResult:
        """Advance all aircraft one ``dt``; a linear model never reports divergence."""
        u = np.broadcast_to(np.asarray(elevator_deg, dtype=float), (self.batch_size,))
        # lti_step rather than ``x @ Ad.T``: BLAS picks kernels by batch size, which would
        # make aircraft i of a batch differ in the last bit from the same aircraft alone.
        nxt = np.empty_like(self._x)
        _lti_step_rows(self._x, self.Ad, self.Bd, u, nxt)
        if self._air is None:
            self._x = nxt
            return StepResult(nxt, None)
        nxt[0] += self._air.step_response()
        self._x = nxt
        return StepResult(self.state, None)

    def _as_batch(self, array: np.ndarray, what: str) -> np.ndarray:
        array = np.asarray(array, dtype=float)
        if array.shape == (5,):
            array = np.broadcast_to(array, (self.batch_size, 5))
        if array.shape != (self.batch_size, 5):
            raise ValueError(
                f"{what} has shape {array.shape}: expected ({self.batch_size}, 5) or (5,)"
            )
        return array


#: Stream of the linear backends' turbulence in the SeedSequence of a reset's seed.
_TURBULENCE_STREAM = 1


class _LinearAir:
    """The disturbances one linear aircraft flies: the sub-step gust sequence and its effect.

    Args:
        air: the turbulence and gust.
        model: the linear model (its trim gives V, h and the gust column).
        dt: agent step, s.
    """

    def __init__(self, air: Disturbances, model: LTIModel, dt: float) -> None:
        self.air = air
        condition = model.trim.condition
        self.vt = float(condition.vt_fps)
        self.h = float(condition.h_ft)
        self.n_sub = max(1, round(dt * SUBSTEP_RATE_HZ))
        self.h_s = dt / self.n_sub
        if air.gust is not None:
            air.gust.check_onset(dt)
        self.g = disturbance_response(model.A, gust_alpha_column(model.A), dt, self.n_sub)
        self.filter: DrydenFilter | None = None
        self.k = 0  # sub-steps flown since reset

    def reset(self, seed: int | None) -> None:
        """Still air at t = 0; the turbulence drawn from the reset's seed."""
        self.k = 0
        if self.air.turbulence != "none":
            sigma, length = turbulence_scales(self.air.turbulence, self.h)
            stream = np.random.SeedSequence(seed, spawn_key=(_TURBULENCE_STREAM,))
            self.filter = DrydenFilter(sigma, length, self.vt, self.h_s,
                                       np.random.default_rng(stream))

    def _up_fps(self, n: int) -> np.ndarray:
        """The next ``n`` sub-steps' vertical air velocity (ft/s, up); moves on ``n``."""
        w = np.zeros(n)
        if self.filter is not None:
            w += self.filter.advance(n)
        if self.air.gust is not None:
            w += self.air.gust.up_fps((self.k + np.arange(n)) * self.h_s, self.vt)
        self.k += n
        return w

    def step_response(self) -> np.ndarray:
        """The state change the next agent step's air makes, ``(5,)``."""
        return self.g @ (self._up_fps(self.n_sub) / self.vt)

    def alpha_now(self) -> float:
        """``alpha_g`` (rad) at the current time: the next sub-step's value."""
        w = 0.0 if self.filter is None else self.filter.output()
        if self.air.gust is not None:
            w += float(self.air.gust.up_fps(self.k * self.h_s, self.vt))
        return w / self.vt
