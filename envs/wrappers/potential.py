"""The artificial potential field on the altitude error, and the wrapper that publishes it.

The field measures danger: ``U >= 0`` and a larger ``U`` is worse (SPEC §5). Two forms:

``thesis``
    The thesis's flight-case field, read with a cut-off so that flying on the reference is
    free: ``U = 0`` for ``rho <= rho0`` and ``U = k (1/rho0 - 1/rho)^2`` beyond, with
    ``rho = |h_err|``. It rises with ``rho`` and saturates at ``k / rho0^2`` (about 40.8 for
    the thesis gains ``k = 0.5e5``, ``rho0 = 35 ft``; ``U(70 ft) = 10.2``,
    ``U(500 ft) = 35.3``).
``khatib``
    Khatib's repulsive form with the obstacle at the edge of the safe band ``h_safe``, held
    under a ceiling ``u_max``: with ``d = h_safe - rho``, ``U = 0`` for ``d > d0`` and
    ``U = min(k (1/d - 1/d0)^2, u_max)`` for ``0 < d <= d0``; on and beyond the edge
    (``d <= 0``) ``U = u_max``. It is the textbook form wherever that is below the ceiling,
    which it reaches at ``d_cap = 1 / (1/d0 + sqrt(u_max / k))`` inside the edge.

    The textbook form is infinite on the edge, and every consumer of ``U`` breaks there: QPF
    (``Q <- Q - k_qpf U``) writes ``-inf`` into the table and then NaN, RPF and
    potential-based rewards become infinite or NaN, telemetry cannot write it. The ceiling
    keeps ``U`` finite everywhere while keeping it non-decreasing in ``|h_err|``, so it
    still ranks states and actions by closeness to the edge.

    Default ceiling (:data:`KHATIB_U_MAX`): ``40.8``, the thesis form's own ceiling
    ``k_U / rho0^2`` at the thesis gains. The gains that read ``U`` (``rpf_k``, ``k_qpf``,
    the shield's ``u_high``) are set per scenario preset (``scenarios/config/presets.py``)
    and calibrated on the thesis form (``results/calibration``), hence against that ceiling:
    a gain ``k`` moves a reward or a Q-value by at most ``k * 40.8`` per step or update. With
    this default the two forms put the same bound on what the field can do, and the same
    gains mean the same thing for either. At the thesis gain ``k = 0.5e5`` and
    ``d0 = 50 ft``, ``d_cap = 20.6 ft`` (where ``1/d - 1/d0 = 1/rho0``); a smaller ``k``
    moves ``d_cap`` toward the edge.

>>> import numpy as np
>>> np.round(thesis_field(np.array([0.0, 35.0, 70.0, -70.0, 500.0])), 1).tolist()
[0.0, 0.0, 10.2, 10.2, 35.3]
>>> np.round(khatib_field(np.array([0.0, 60.0, 75.0, 79.0, 90.0, 100.0, 500.0]),
...                       h_safe=100.0, d0=50.0, k=0.5e5), 1).tolist()
[0.0, 1.3, 20.0, 38.1, 40.8, 40.8, 40.8]
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from functools import cached_property
from typing import Any, Literal

import gymnasium as gym
import numpy as np
from gymnasium.core import ActType, ObsType

from envs import fused

__all__ = [
    "DEFAULT_LOOKAHEAD_S",
    "KHATIB_U_MAX",
    "FieldForm",
    "PotentialField",
    "PotentialFieldWrapper",
    "khatib_field",
    "thesis_field",
]

FieldForm = Literal["thesis", "khatib"]

#: Horizon of ``info["apf_per_action"]``, s. Holding the extreme levels (+-0.75 deg) for one
#: agent step (0.2 s) separates the predicted altitudes by only 0.003 ft (lti-thesis) to
#: 0.07 ft (jsbsim), so per-action fields would be indistinguishable. After 1.5 s they spread
#: by about 40 ft, the scale of the thesis field's free radius (35 ft), so the field ranks the
#: levels near the band edge; on JSBSim the linear prediction is then still good to about
#: 1 ft on average (3 ft at worst, 1.6 s, 18 probes). At 3 s the JSBSim error reaches 28 ft.
#: Measured at 900 ft/s, 20 000 ft from random flight states.
DEFAULT_LOOKAHEAD_S = 1.5

#: Default ceiling of the Khatib form: the thesis form's ``k_U / rho0^2`` at the thesis gains
#: (``0.5e5 / 35^2``, about 40.8), so both forms are bounded alike (module docstring).
KHATIB_U_MAX = 0.5e5 / 35.0**2


def _field_of(rho: np.ndarray | float, params: fused.FieldParams) -> Any:
    # fused.field over an array of any shape; a scalar gives a NumPy scalar
    if isinstance(rho, float):  # the wrappers' per-step case, without array overhead
        return np.float64(fused.field_at(rho, *params))
    values = np.asarray(rho, dtype=float)
    out = np.empty(values.shape)
    fused.field_values(values.reshape(-1), out.reshape(-1), *params)
    return out if out.ndim else out[()]


def thesis_field(rho: np.ndarray | float, k_u: float = 0.5e5, rho0: float = 35.0) -> np.ndarray:
    """Thesis field with a cut-off: free inside ``|rho| <= rho0``, saturating outside.

    Args:
        rho: altitude error(s) in ft; only the magnitude matters.
        k_u: gain ``k_U``.
        rho0: radius of the free band in ft.

    Returns:
        ``U`` with the shape of ``rho``.

    >>> round(float(thesis_field(1e9)), 2)  # saturates at k_u / rho0**2
    40.82
    """
    return _field_of(rho, fused.FieldParams(fused.FIELD_THESIS, float(k_u), float(rho0),
                                            math.inf, math.inf, math.inf))


def khatib_field(rho: np.ndarray | float, h_safe: float, d0: float, k: float,
                 u_max: float = KHATIB_U_MAX) -> np.ndarray:
    """Khatib's repulsive field with the obstacle at the safe-band edge ``|rho| = h_safe``.

    Args:
        rho: altitude error(s) in ft; only the magnitude matters.
        h_safe: half-width of the safe band in ft (where the textbook form is infinite).
        d0: influence distance in ft, measured inward from the edge.
        k: gain.
        u_max: ceiling of ``U`` (see the module docstring for the default).

    Returns:
        ``U`` with the shape of ``rho``: 0 farther than ``d0`` from the edge, the textbook
        form up to ``u_max``, and ``u_max`` on and beyond the edge.

    >>> khatib_field([0.0, 90.0, 100.0, 150.0], h_safe=100.0, d0=20.0, k=1.0,
    ...              u_max=10.0).round(4).tolist()
    [0.0, 0.0025, 10.0, 10.0]
    """
    return _field_of(rho, fused.FieldParams(fused.FIELD_KHATIB, float(k), math.nan,
                                            float(h_safe), float(d0), float(u_max)))


def _positive(name: str, value: float) -> float:
    value = float(value)
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name}={value!r}: expected a finite value > 0")
    return value


@dataclass(frozen=True)
class PotentialField:
    """A field over altitude error, callable on arrays.

    Attributes:
        form: ``"thesis"`` or ``"khatib"`` (see the module docstring).
        k: gain (``k_U`` of the thesis form, ``k`` of Khatib's).
        rho0: thesis form: radius of the free band in ft.
        h_safe: khatib form: half-width of the safe band in ft.
        d0: khatib form: influence distance in ft inward from the edge (``<= h_safe``).
        u_max: khatib form: ceiling of ``U``, held on and beyond the edge (default 40.8,
            the thesis form's ceiling at the thesis gains).

    >>> PotentialField()(70.0).round(1).item()
    10.2
    >>> PotentialField("khatib", k=1e4, h_safe=100.0, d0=50.0)([0.0, 75.0]).round(2).tolist()
    [0.0, 4.0]
    >>> PotentialField("khatib", k=1e4, h_safe=100.0, d0=50.0)(150.0).round(1).item()
    40.8
    """

    form: FieldForm = "thesis"
    k: float = 0.5e5
    rho0: float = 35.0
    h_safe: float = 100.0
    d0: float = 50.0
    u_max: float = KHATIB_U_MAX

    def __post_init__(self) -> None:
        if self.form not in ("thesis", "khatib"):
            raise ValueError(f"form={self.form!r}: expected 'thesis' or 'khatib'")
        for name in ("k", "rho0", "h_safe", "d0", "u_max"):
            object.__setattr__(self, name, _positive(name, getattr(self, name)))
        if self.d0 > self.h_safe:
            raise ValueError(f"d0={self.d0!r}: expected at most h_safe={self.h_safe!r}")

    @classmethod
    def coerce(cls, field: PotentialField | Mapping[str, Any]) -> PotentialField:
        """Accept a field or its dict (as recorded in ``env.spec``)."""
        if isinstance(field, cls):
            return field
        if isinstance(field, Mapping):
            return cls(**field)
        raise ValueError(f"field={field!r}: expected a PotentialField or a mapping of its fields")

    @cached_property
    def params(self) -> fused.FieldParams:
        """The field as :func:`envs.fused.field` reads it."""
        form = fused.FIELD_THESIS if self.form == "thesis" else fused.FIELD_KHATIB
        u_max = math.inf if self.form == "thesis" else self.u_max
        return fused.FieldParams(form, self.k, self.rho0, self.h_safe, self.d0, u_max)

    def __call__(self, h_err_ft: np.ndarray | float) -> np.ndarray:
        """``U`` at the given altitude error(s) in ft."""
        return _field_of(h_err_ft, self.params)

    @property
    def maximum(self) -> float:
        """The supremum of ``U`` (``k / rho0^2`` for the thesis form, ``u_max`` for Khatib's)."""
        return self.k / self.rho0**2 if self.form == "thesis" else self.u_max


class PotentialFieldWrapper(
    gym.Wrapper[ObsType, ActType, ObsType, ActType], gym.utils.RecordConstructorArgs
):
    """Publish the field at the current altitude error, and per action where predictable.

    Adds to ``info`` at reset and at every step:

    - ``"apf"``: ``U(info["h_err_ft"])``, a float;
    - ``"apf_per_action"``: only where ``env.unwrapped`` offers ``predict_h_err``: ``U`` of
      the altitude error the backend's linear model predicts after holding each action for
      ``lookahead_s`` seconds, shape ``(n_actions,)``. It is a model prediction, not a
      simulation, so on the JSBSim backend it carries the linearisation's error.

    Rewards, observations and actions pass through unchanged.

    Example:
        >>> import gymnasium as gym
        >>> import envs  # registers flightbench/*
        >>> env = PotentialFieldWrapper(gym.make("flightbench/F16PitchTrack-v0"))
        >>> _, info = env.reset(seed=0)
        >>> info["apf"] >= 0.0, info["apf_per_action"].shape == (env.action_space.n,)
        (True, True)
    """

    def __init__(
        self,
        env: gym.Env[ObsType, ActType],
        field: PotentialField | Mapping[str, Any] = PotentialField(),
        lookahead_s: float = DEFAULT_LOOKAHEAD_S,
    ):
        """Wrap ``env``.

        Args:
            env: an env whose ``info`` carries ``"h_err_ft"``.
            field: the field, or its dict.
            lookahead_s: horizon in seconds of ``info["apf_per_action"]``, > 0.
        """
        field = PotentialField.coerce(field)
        lookahead_s = _positive("lookahead_s", lookahead_s)
        gym.utils.RecordConstructorArgs.__init__(self, field=asdict(field), lookahead_s=lookahead_s)
        gym.Wrapper.__init__(self, env)
        self.field = field
        self.lookahead_s = lookahead_s
        self._predict = getattr(env.unwrapped, "predict_h_err", None)

    def _publish(self, info: dict[str, Any]) -> dict[str, Any]:
        if "h_err_ft" not in info:
            raise KeyError(
                "PotentialFieldWrapper needs info['h_err_ft'] from the wrapped env; got keys "
                f"{sorted(info)}"
            )
        info["apf"] = float(self.field(info["h_err_ft"]))
        if self._predict is not None:
            info["apf_per_action"] = self.field(np.asarray(self._predict(self.lookahead_s)))
        return info

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[ObsType, dict[str, Any]]:
        """Reset and publish the field of the initial state."""
        obs, info = self.env.reset(seed=seed, options=options)
        return obs, self._publish(info)

    def step(self, action: ActType) -> tuple[ObsType, Any, bool, bool, dict[str, Any]]:
        """Step and publish the field of the new state."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, self._publish(info)
