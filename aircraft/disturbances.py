"""Atmospheric disturbances: turbulence levels, the Dryden vertical gust, the 1-cos gust.

Every formula of the benchmark's disturbances lives here, once. Both backends use them:
``jsbsim`` through JSBSim's own models (:class:`~aircraft.jsbsim_f16.JSBSimF16` sets their
properties from :data:`TURBULENCE_LEVELS` and :class:`Gust`), the linear backends through
:class:`DrydenFilter`, :meth:`Gust.up_fps` and :func:`gust_alpha_column`
(:class:`~aircraft.lti.LTIAircraft`). Everything is off by default.

Turbulence levels (MIL-F-8785C section 3.7 / MIL-HDBK-1797, Dryden form)
    A level is a probability of exceedance of the turbulence intensity. Above 2000 ft the
    standard gives sigma_w as a function of altitude for each probability (MIL-F-8785C
    figure 7, the table JSBSim carries, :data:`POE_SIGMA_FPS`), with the scale length
    ``L_w = 1750 ft``; below 1000 ft ``sigma_w = 0.1 W20`` and ``L_w = h`` from the wind at
    20 ft, and between the two both are interpolated linearly (JSBSim's FGWinds does the
    same). The levels and the numbers used:

    ==========  ============  ===============  ============  ==================  ==================
    level       exceedance    JSBSim severity  W20           sigma_w 10 000 ft   sigma_w 20 000 ft
    ==========  ============  ===============  ============  ==================  ==================
    light       1e-2          3                15 kt 25.3 ft/s  6.0 ft/s         3.65 ft/s
    moderate    1e-3          4                30 kt 50.6 ft/s  9.4 ft/s         7.3 ft/s
    severe      1e-5          6                45 kt 75.9 ft/s  23.1 ft/s        21.05 ft/s
    ==========  ============  ===============  ============  ==================  ==================

    The W20 values are MIL-F-8785C's light, moderate and severe winds at 20 ft; they only
    matter below 2000 ft.

Dryden vertical gust
    ``H_w(s) = sigma_w sqrt(tau) (1 + sqrt(3) tau s) / (1 + tau s)^2`` with ``tau = L_w / V``,
    driven by unit white noise: its variance is ``sigma_w^2`` and its one-sided power spectral
    density (per Hz) is :func:`dryden_w_psd`,
    ``2 sigma_w^2 tau (1 + 3 (tau w)^2) / (1 + (tau w)^2)^2`` at ``w = 2 pi f``.

    On ``jsbsim`` it is JSBSim's ``atmosphere/turb-type = 4`` (ttTustin): the same MIL-F-8785C
    model and properties as type 3 (ttMilspec), with the vertical component the second-order
    Dryden filter above (Yeager 1998, eq. 20, Tustin-discretised at the integration rate).
    Type 3 makes the vertical component a first-order Markov process with time constant
    ``L_w / (2 V)`` instead (Yeager's MIL-STD-1797A formulation, eq. 32). Measured at
    900 ft/s, 20 000 ft over 3 x 58 s, the spectrum at 0.2-1 Hz relative to the variance was
    0.342 /Hz with type 4 and 0.403 with type 3, against 0.334 for the Dryden form and 0.398
    for the first-order one: type 4 is the Dryden form. JSBSim also flies the horizontal and
    rotational components (u, v, p, q, r) of the same model.

    On the linear backends :class:`DrydenFilter` is that filter discretised exactly (the
    sampled process has the continuous process's covariance) at the sub-step of
    :data:`SUBSTEP_RATE_HZ`, with sigma_w and L_w at the trim altitude and tau at the trim
    airspeed. Only the vertical component is modelled there.

How a vertical gust enters a linear model
    An upward air velocity ``w_g`` (ft/s) tilts the relative wind by ``alpha_g = w_g / V``.
    The model's state stays the aircraft's motion over the ground (its alpha the angle
    between the body and the ground-relative path); the air-relative alpha is
    ``alpha + alpha_g``. Every row of the model sees the air-relative alpha except the
    altitude row, whose ``-V alpha`` is the kinematic ``h_dot = V (theta - alpha)`` of the
    ground-relative path: ``x_dot = A x + B delta_e + b_g alpha_g`` with ``b_g = A[:, alpha]``
    and ``b_g[h] = 0`` (:func:`gust_alpha_column`). Why: in an air mass rising at a constant
    ``w``, flying the still-air trim relative to the air (air-relative alpha at trim, ground
    path climbing at ``w / V``) must be a solution, and it is exactly one for this ``b_g``
    (the airspeed row's ``+g`` there is the lift, perpendicular to the relative wind, tilted
    forward by ``alpha_g``); the density change with the altitude climbed is the model's own
    h column. ``alpha_dot`` derivatives are not in these models, so a changing gust has no
    extra term. The reported alpha is the air-relative one, as JSBSim's ``aero/alpha-rad``
    and a vane read it.

Discrete gust
    :class:`Gust`: ``w_g(t) = A/2 (1 - cos(2 pi (t - t0) / T))`` for ``t0 <= t <= t0 + T``,
    positive up, over a duration ``T`` or a length ``T V`` (the aircraft flies through a
    gust ``length_ft`` long at the trim airspeed). On ``jsbsim`` it is JSBSim's own
    ``atmosphere/cosine-gust`` (startup = end = T/2, no steady part, in the local frame),
    which gives exactly this shape, except that JSBSim 1.3.3 ends it one frame early (its
    last sample, 0.3 % of the peak for a 0.5 s gust, reads 0).

Sampling
    Both backends sample a disturbance at the start of each integration step and hold it over
    the step (JSBSim evaluates its winds once per frame); :data:`SUBSTEP_RATE_HZ` is JSBSim's
    default rate, so the linear backends see the same sequence of gust values as JSBSim.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg

__all__ = [
    "KNOT_FPS",
    "POE_ALTITUDES_FT",
    "POE_SIGMA_FPS",
    "SUBSTEP_RATE_HZ",
    "TURBULENCE_LEVELS",
    "TURBULENCE_NAMES",
    "Disturbances",
    "DrydenFilter",
    "Gust",
    "TurbulenceLevel",
    "dryden_w_psd",
    "gust_alpha_column",
    "turbulence_scales",
]

#: ft/s per knot.
KNOT_FPS = 1852.0 / 0.3048 / 3600.0
#: Rate at which the linear backends sample a disturbance (JSBSim's default rate), Hz.
SUBSTEP_RATE_HZ = 120.0


@dataclass(frozen=True)
class TurbulenceLevel:
    """One named turbulence level of MIL-F-8785C.

    Args:
        name: ``light``, ``moderate`` or ``severe``.
        exceedance: probability that the turbulence intensity is exceeded.
        severity: JSBSim's ``atmosphere/turbulence/milspec/severity`` index of that
            probability (1: 2e-1, 2: 1e-1, 3: 1e-2, 4: 1e-3, 5: 1e-4, 6: 1e-5, 7: 1e-6).
        w20_fps: wind speed at 20 ft, ft/s (sets sigma_w below 2000 ft).
    """

    name: str
    exceedance: float
    severity: int
    w20_fps: float


#: The named levels (module docstring table).
TURBULENCE_LEVELS: dict[str, TurbulenceLevel] = {
    "light": TurbulenceLevel("light", 1e-2, 3, 15.0 * KNOT_FPS),
    "moderate": TurbulenceLevel("moderate", 1e-3, 4, 30.0 * KNOT_FPS),
    "severe": TurbulenceLevel("severe", 1e-5, 6, 45.0 * KNOT_FPS),
}
#: Every accepted turbulence value, ``none`` (still air) first.
TURBULENCE_NAMES = ("none", *TURBULENCE_LEVELS)

#: Altitudes (ft) of MIL-F-8785C figure 7 (as tabulated in JSBSim's FGWinds).
POE_ALTITUDES_FT = np.array([500.0, 1750.0, 3750.0, 7500.0, 15000.0, 25000.0, 35000.0,
                             45000.0, 55000.0, 65000.0, 75000.0, 80000.0])
#: sigma_w (ft/s) at those altitudes, by JSBSim severity index, for the levels used here.
POE_SIGMA_FPS = {
    3: np.array([6.6, 6.9, 7.4, 6.7, 4.6, 2.7, 0.4, 0.0, 0.0, 0.0, 0.0, 0.0]),
    4: np.array([8.6, 9.6, 10.6, 10.1, 8.0, 6.6, 5.0, 4.2, 2.7, 0.0, 0.0, 0.0]),
    6: np.array([15.6, 17.6, 23.0, 23.6, 22.1, 20.0, 16.0, 15.1, 12.1, 7.9, 6.2, 5.1]),
}
for _row in POE_SIGMA_FPS.values():
    _row.setflags(write=False)


def _level(name: str) -> TurbulenceLevel:
    if name not in TURBULENCE_LEVELS:
        raise ValueError(f"turbulence={name!r}: expected one of {', '.join(TURBULENCE_NAMES)}")
    return TURBULENCE_LEVELS[name]


def turbulence_scales(level: str, h_ft: float) -> tuple[float, float]:
    """``(sigma_w ft/s, L_w ft)`` of a named level at altitude ``h_ft``, as JSBSim sets them.

    >>> [round(v, 2) for v in turbulence_scales("moderate", 20000.0)]
    [7.3, 1750.0]
    """
    entry = _level(level)
    h = max(float(h_ft), 10.0)  # JSBSim clips the height functions at 10 ft
    high = float(np.interp(h, POE_ALTITUDES_FT, POE_SIGMA_FPS[entry.severity]))
    low = 0.1 * entry.w20_fps
    if h <= 1000.0:
        return low, h
    if h <= 2000.0:
        share = (h - 1000.0) / 1000.0
        return low + share * (high - low), 1000.0 + share * 750.0
    return high, 1750.0


def dryden_w_psd(f_hz: np.ndarray, sigma_fps: float, length_ft: float,
                 vt_fps: float) -> np.ndarray:
    """One-sided power spectral density (ft^2/s^2 per Hz) of the Dryden vertical gust.

    Integrates to ``sigma_fps^2`` over ``0 <= f < inf``.
    """
    tau = length_ft / vt_fps
    x2 = (tau * 2.0 * np.pi * np.asarray(f_hz, float)) ** 2
    return 2.0 * sigma_fps**2 * tau * (1.0 + 3.0 * x2) / (1.0 + x2) ** 2


class DrydenFilter:
    """The Dryden vertical gust (ft/s, positive up), sampled every ``h_s`` seconds.

    The filter ``H_w(s)`` (module docstring) in controllable form, discretised exactly for
    white-noise input (Van Loan's method): ``x[k+1] = Ad x[k] + n[k]``, ``n[k] ~ N(0, Q)``,
    ``w[k] = c . x[k]``. It starts from still air (``x = 0``), as JSBSim's does at reset, and
    becomes stationary within a few ``tau = L_w / V`` (2 s at 900 ft/s).

    Args:
        sigma_fps: sigma_w, ft/s.
        length_ft: scale length L_w, ft.
        vt_fps: airspeed, ft/s.
        h_s: sample interval, s.
        rng: the generator of the noise (the episode's own, never an agent's).
    """

    def __init__(self, sigma_fps: float, length_ft: float, vt_fps: float, h_s: float,
                 rng: np.random.Generator) -> None:
        tau = length_ft / vt_fps
        # H(s) = K (1 + sqrt3 tau s) / (tau s + 1)^2 = (b1 s + b0) / (s^2 + a1 s + a0)
        k = sigma_fps * math.sqrt(tau)
        a = np.array([[0.0, 1.0], [-1.0 / tau**2, -2.0 / tau]])
        b = np.array([0.0, 1.0])
        self.c = np.array([k / tau**2, k * math.sqrt(3.0) / tau])
        n = 2
        # Van Loan: expm([[-A, B B^T], [0, A^T]] h) = [[., Ad^-1 Q], [0, Ad^T]]
        van_loan = np.zeros((2 * n, 2 * n))
        van_loan[:n, :n] = -a
        van_loan[:n, n:] = np.outer(b, b)
        van_loan[n:, n:] = a.T
        phi = scipy.linalg.expm(van_loan * h_s)
        self.ad = phi[n:, n:].T.copy()
        q = self.ad @ phi[:n, n:]
        self.chol = np.linalg.cholesky(0.5 * (q + q.T))
        self.rng = rng
        self.x = np.zeros(n)

    def output(self) -> float:
        """The gust now, ft/s."""
        return float(self.c @ self.x)

    def advance(self, n: int) -> np.ndarray:
        """The next ``n`` samples (the first is the current output), ft/s; moves on ``n``."""
        noise = self.rng.standard_normal((n, 2)) @ self.chol.T
        out = np.empty(n)
        x = self.x
        for i in range(n):
            out[i] = self.c @ x
            x = self.ad @ x + noise[i]
        self.x = x
        return out


@dataclass(frozen=True)
class Gust:
    """A discrete 1-cos vertical gust (module docstring, Discrete gust).

    Args:
        amplitude_fps: peak vertical air velocity, ft/s, positive up (nose-up, alpha grows).
        onset_s: time after reset at which it starts, s; a whole number of agent steps.
        length_ft: its length along the path, ft (flown at the trim airspeed) ...
        duration_s: ... or its duration, s; exactly one of the two.

    >>> Gust(10.0, onset_s=1.0, length_ft=900.0).duration(900.0)
    1.0
    """

    amplitude_fps: float
    onset_s: float = 0.0
    length_ft: float | None = None
    duration_s: float | None = None

    def __post_init__(self) -> None:
        def number(name: str) -> float | None:
            value = getattr(self, name)
            if value is None:
                return None
            if isinstance(value, bool) or not isinstance(value, int | float) or not (
                math.isfinite(value)
            ):
                raise ValueError(f"gust {name}={value!r}: expected a finite number")
            return float(value)

        amplitude, onset = number("amplitude_fps"), number("onset_s")
        length, duration = number("length_ft"), number("duration_s")
        if amplitude is None or onset is None or onset < 0:
            raise ValueError(f"gust onset_s={self.onset_s!r}: expected a number >= 0")
        if (length is None) == (duration is None):
            raise ValueError(f"gust length_ft={self.length_ft!r}, duration_s={self.duration_s!r}:"
                             " expected exactly one of the two")
        extent = length if length is not None else duration
        if extent is None or extent <= 0:
            raise ValueError(f"gust length_ft={self.length_ft!r}, duration_s={self.duration_s!r}:"
                             " expected a value > 0")

    @classmethod
    def from_value(cls, value: Gust | dict[str, Any] | None) -> Gust | None:
        """A :class:`Gust`, a mapping of its fields, or ``None`` (no gust)."""
        if value is None or isinstance(value, Gust):
            return value
        if isinstance(value, dict):
            unknown = sorted(set(value) - {"amplitude_fps", "onset_s", "length_ft", "duration_s"})
            if unknown:
                raise ValueError(f"gust: unknown key(s) {unknown}: expected amplitude_fps, "
                                 "onset_s and length_ft or duration_s")
            if "amplitude_fps" not in value:
                raise ValueError(f"gust={value!r}: expected an amplitude_fps")
            return cls(**value)
        raise ValueError(f"gust={value!r}: expected a mapping of amplitude_fps, onset_s and "
                         "length_ft or duration_s, or None")

    def duration(self, vt_fps: float) -> float:
        """Its duration at airspeed ``vt_fps``, s."""
        if self.duration_s is not None:
            return float(self.duration_s)
        assert self.length_ft is not None
        return float(self.length_ft) / vt_fps

    def up_fps(self, t_s: np.ndarray | float, vt_fps: float) -> np.ndarray:
        """Vertical air velocity (ft/s, positive up) at the times ``t_s`` after reset."""
        period = self.duration(vt_fps)
        phase = (np.asarray(t_s, float) - self.onset_s) / period
        inside = (phase >= 0.0) & (phase <= 1.0)
        return np.where(inside, 0.5 * self.amplitude_fps * (1.0 - np.cos(2.0 * np.pi * phase)),
                        0.0)

    def check_onset(self, dt: float) -> None:
        """``ValueError`` unless the onset falls on an agent step (where JSBSim starts it)."""
        steps = self.onset_s / dt
        if abs(steps - round(steps)) > 1e-9 * max(1.0, steps):
            raise ValueError(f"gust onset_s={self.onset_s!r}: expected a whole number of "
                             f"dt={dt!r} s agent steps")


@dataclass(frozen=True)
class Disturbances:
    """The atmosphere an aircraft flies in: still air by default.

    Args:
        turbulence: one of :data:`TURBULENCE_NAMES`.
        gust: a discrete gust, or ``None``.
    """

    turbulence: str = "none"
    gust: Gust | None = None

    def __post_init__(self) -> None:
        if self.turbulence not in TURBULENCE_NAMES:
            raise ValueError(f"turbulence={self.turbulence!r}: expected one of "
                             f"{', '.join(TURBULENCE_NAMES)}")
        if self.gust is not None and not isinstance(self.gust, Gust):
            raise ValueError(f"gust={self.gust!r}: expected a Gust or None")

    @property
    def active(self) -> bool:
        """Whether anything disturbs the air."""
        return self.turbulence != "none" or self.gust is not None

    @property
    def level(self) -> TurbulenceLevel | None:
        """The turbulence level, ``None`` in still air."""
        return None if self.turbulence == "none" else TURBULENCE_LEVELS[self.turbulence]


def gust_alpha_column(a: np.ndarray) -> np.ndarray:
    """Input column of ``alpha_g`` (rad) in a longitudinal model: ``A[:, alpha]``, ``h`` entry 0.

    Module docstring, How a vertical gust enters a linear model.

    >>> from aircraft.lti import thesis_model
    >>> gust_alpha_column(thesis_model("nominal").A).round(4).tolist()
    [37.06, -0.9748, 0.0, -4.276, 0.0]
    """
    column = np.array(a, float)[:, 1]
    column[4] = 0.0  # h_dot = V (theta - alpha) is the ground path's: kinematic
    return column
