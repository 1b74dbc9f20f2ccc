"""``flightbench fidelity``: how far the thesis LTI, JSBSim's linearisation and JSBSim differ.

For one trim condition the study measures, from the models themselves (no number here is
typed in):

1. JSBSim's trim in both pitch modes;
2. the thesis A and B beside JSBSim's longitudinal linearisation (direct elevator and FBW
   on), their element-wise relative differences, and the thesis models' quirks, detected
   from the numbers;
3. the short-period and phugoid modes of every model;
4. time responses on ``lti-thesis``, ``lti-jsbsim`` and ``jsbsim``: an elevator doublet and a
   closed-loop run under one fixed LQR (:mod:`aircraft.control`, designed on the thesis LTI),
   with the RMSE of each state between models, and the linearisation's validity against the
   doublet's size;
5. the jsbsim backend at several integration rates on the same inputs: deviation from the
   fastest rate against wall time.

Section 6, policy transfer, is produced by a later command; this one only renders its
results file when given one (``--transfer-results``).

:func:`run_study` returns a :class:`Study` (numbers and traces);
:func:`scenarios.studies.fidelity_report.write_report` writes
``report.md``, ``report.json`` and PNG figures under ``<out>/<condition slug>/``, each file
atomically.
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from aircraft import (
    JSBSimF16,
    LTIAircraft,
    LTIModel,
    StateIndex,
    TrimCondition,
    UnknownConditionError,
    thesis_model,
    thesis_model_for,
)
from aircraft.control import LQRController, PitchReference, design_lqr
from aircraft.jsbsim_model import PitchMode
from aircraft.linearise import linearise
from scenarios.errors import UserError

__all__ = [
    "StudyOptions",
    "Study",
    "Trace",
    "classify_modes",
    "relative_difference",
    "run_study",
    "thesis_quirks",
]


#: State labels in report units (angles in degrees), and the factors from state units.
REPORT_LABELS = ("Vt (ft/s)", "alpha (deg)", "theta (deg)", "q (deg/s)", "h (ft)")
REPORT_SCALE = np.array([1.0, 180.0 / math.pi, 180.0 / math.pi, 180.0 / math.pi, 1.0])
SHORT_NAMES = ("Vt", "alpha", "theta", "q", "h")

#: Natural frequency (rad/s) separating short-period-like roots from phugoid-like ones. The
#: F-16 short period sits near 1-3 rad/s and its phugoid near 0.03-0.1 rad/s at both thesis
#: conditions, so any value in between classifies them the same.
MODE_SPLIT_RAD_S = 0.3
#: Eigenvalues smaller than this in magnitude are reported as pure integrators.
_ZERO_ROOT = 1e-6
#: Relative tolerance of the altitude-row check (``h_dot = Vt (theta - alpha)``).
_H_ROW_TOLERANCE = 0.01

#: The models of the time responses, in plotting order (the corrected thesis variant is
#: added between them when the thesis altitude row is flagged).
THESIS, THESIS_CORRECTED, LTI_JSBSIM, JSBSIM = (
    "lti-thesis", "lti-thesis (h-row corrected)", "lti-jsbsim", "jsbsim")


@dataclass(frozen=True)
class StudyOptions:
    """What the study flies; the defaults are the report's.

    Args:
        dt: agent (and LQR) step, s.
        duration_s: length of the doublet and closed-loop runs, s.
        short_s: the short RMSE window, s.
        doublet_deg: doublet amplitude, deg of elevator about trim (nose down first).
        doublet_start_s: when the doublet starts, s.
        doublet_half_s: length of each half of the doublet, s.
        validity_amplitudes_deg: doublet amplitudes of the linearisation-validity sweep.
        rates_hz: JSBSim integration rates compared; the first is the reference.
        rate_repeats: timed repeats per rate (the median is reported).
        lqr_limit_deg: LQR command saturation, deg about trim.
        init_seed: draw the closed-loop runs' initial deviation from the thesis task's initial
            noise with this seed; ``None`` starts them at trim.
        pitch_mode: JSBSim pitch channel of the time responses.
    """

    dt: float = 0.2
    duration_s: float = 100.0
    short_s: float = 10.0
    doublet_deg: float = 1.0
    doublet_start_s: float = 1.0
    doublet_half_s: float = 1.0
    validity_amplitudes_deg: tuple[float, ...] = (0.1, 0.25, 0.5, 1.0, 2.0)
    rates_hz: tuple[float, ...] = (120.0, 60.0, 30.0)
    rate_repeats: int = 5
    lqr_limit_deg: float = 0.75
    init_seed: int | None = None
    pitch_mode: PitchMode = "direct"

    def __post_init__(self) -> None:
        for name in ("dt", "duration_s", "short_s", "doublet_half_s", "lqr_limit_deg"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"fidelity option {name}={value!r}: expected a number > 0")
        if not (math.isfinite(self.doublet_deg) and math.isfinite(self.doublet_start_s)
                and self.doublet_start_s >= 0):
            raise ValueError(f"doublet amplitude {self.doublet_deg!r} / start "
                             f"{self.doublet_start_s!r}: expected finite numbers, start >= 0")
        if self.short_s > self.duration_s:
            raise ValueError(f"short window short_s={self.short_s!r}: expected <= duration_s="
                             f"{self.duration_s!r}")
        if not self.rates_hz or any(not (math.isfinite(r) and r > 0) for r in self.rates_hz):
            raise ValueError(f"rates_hz={self.rates_hz!r}: expected one or more rates > 0 Hz")
        if self.rate_repeats < 1:
            raise ValueError(f"rate_repeats={self.rate_repeats!r}: expected an integer >= 1")
        if self.pitch_mode not in ("direct", "fbw"):
            raise ValueError(f"pitch_mode={self.pitch_mode!r}: expected 'direct' or 'fbw'")

    @property
    def steps(self) -> int:
        """Agent steps of a full run."""
        return round(self.duration_s / self.dt)

    def doublet(self, amplitude_deg: float) -> Callable[[np.ndarray, float], float]:
        """An open-loop elevator doublet ``+a`` then ``-a`` as a policy ``(state, t) -> deg``."""
        t0, half = self.doublet_start_s, self.doublet_half_s
        # Half a step of margin so that floating-point sample times fall on the right side.
        eps = 0.5 * self.dt

        def policy(_x: np.ndarray, t: float) -> float:
            if t0 - eps < t < t0 + half - eps:
                return amplitude_deg
            if t0 + half - eps < t < t0 + 2 * half - eps:
                return -amplitude_deg
            return 0.0

        return policy


@dataclass
class Trace:
    """One simulated run: states after each step and the elevator actually commanded.

    Attributes:
        t: sample times, ``(n + 1,)`` s (0 is the initial state).
        x: deviation states, ``(n + 1, 5)`` in state units.
        u: elevator about trim held over each step, ``(n,)`` deg.
        wall_s: wall time of the step loop, s.
        divergence: why the run stopped early, or ``None``.
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    wall_s: float
    divergence: str | None = None


@dataclass
class Study:
    """Everything one condition's report shows: JSON-ready numbers and the traces."""

    condition: TrimCondition
    options: StudyOptions
    numbers: dict[str, Any]
    traces: dict[str, dict[str, Trace]] = field(default_factory=dict)
    rate_traces: dict[float, Trace] = field(default_factory=dict)


# ---------------------------------------------------------------------------- the analysis
def relative_difference(reference: np.ndarray, other: np.ndarray) -> np.ndarray:
    """Element-wise ``(other - reference) / |reference|``; NaN where the reference is 0."""
    reference, other = np.asarray(reference, float), np.asarray(other, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(reference != 0, (other - reference) / np.abs(reference), np.nan)


def thesis_quirks(model: LTIModel, published: Sequence[LTIModel] = ()) -> list[dict[str, str]]:
    """Defects of a thesis model, detected from its numbers (not from its stored notes).

    Args:
        model: the thesis model at its condition.
        published: the thesis models published for *other* conditions, to detect a copied B.

    Returns:
        One ``{"id", "text"}`` entry per detected quirk.
    """
    found = []
    vt = model.trim.condition.vt_fps
    h_row = model.A[StateIndex.H]
    expected = np.zeros(5)
    expected[StateIndex.ALPHA], expected[StateIndex.THETA] = -vt, vt
    if np.max(np.abs(h_row - expected)) > _H_ROW_TOLERANCE * vt:
        found.append({"id": "h-row", "text": (
            f"altitude row is {vector(h_row)}, but h_dot = Vt (theta - alpha) at the trim "
            f"airspeed of {vt:g} ft/s gives {vector(expected)}: altitude rates are "
            f"{h_row[StateIndex.THETA] / vt:.3g}x the kinematic ones"
        )})
    for other in published:
        if np.array_equal(other.B, model.B):
            found.append({"id": "copied-B", "text": (
                f"B is identical to that of the thesis model for {other.trim.condition} "
                f"({other.source}), although the dynamic pressure differs"
            )})
    coupling = model.A[1:, StateIndex.VT]
    if np.all(coupling == 0):
        found.append({"id": "no-speed-coupling", "text": (
            "column Vt of rows alpha..h is zero: airspeed drives no other state, so the "
            "model has no phugoid (its slow roots are a pure speed mode and integrators)"
        )})
    return found


def vector(values: np.ndarray) -> str:
    """A vector in a report: ``[a, b, ...]`` at four significant digits."""
    return "[" + ", ".join(f"{v:.4g}" for v in values) + "]"


def classify_modes(eigenvalues: np.ndarray) -> list[dict[str, Any]]:
    """Label each root (one entry per complex pair): short period, phugoid, real, integrator.

    A complex pair with natural frequency above :data:`MODE_SPLIT_RAD_S` is the short period
    (the fastest one if several), one below it the phugoid; real roots are reported as they
    are ("short period (real)" for fast ones, which is what a heavily damped law gives).
    For each: natural frequency ``|l|``, damping ``-Re l / |l|``, time constant ``1/|Re l|``,
    period ``2 pi / |Im l|``.
    """
    entries: list[dict[str, Any]] = []
    for ev in eigenvalues:
        if ev.imag < 0:
            continue
        wn = abs(ev)
        if wn < _ZERO_ROOT:
            kind = "integrator"
        elif ev.imag > 0:
            kind = "short period" if wn >= MODE_SPLIT_RAD_S else "phugoid"
        else:
            kind = "short period (real)" if wn >= MODE_SPLIT_RAD_S else "slow real"
        entries.append({
            "kind": kind,
            "eigenvalue": [float(ev.real), float(ev.imag)],
            "wn_rad_s": float(wn),
            "zeta": float(-ev.real / wn) if wn >= _ZERO_ROOT else None,
            "time_constant_s": float(1.0 / abs(ev.real)) if abs(ev.real) > _ZERO_ROOT else None,
            "period_s": float(2 * math.pi / ev.imag) if ev.imag > 0 else None,
            "stable": "marginal" if wn < _ZERO_ROOT else bool(ev.real < 0),
        })
    entries.sort(key=lambda e: -e["wn_rad_s"])
    pairs = [e for e in entries if e["kind"] == "short period"]
    for extra in pairs[1:]:
        extra["kind"] = "oscillatory"
    return entries


def simulate(plane: Any, steps: int, policy: Callable[[np.ndarray, float], float],
             x0: np.ndarray | None = None) -> Trace:
    """Fly ``steps`` agent steps of ``policy(state (1, 5), t) -> elevator deg``."""
    x = plane.reset(x0)
    dt = plane.dt
    xs, us = [x[0].copy()], []
    divergence = None
    start = time.perf_counter()
    for k in range(steps):
        u = float(policy(x, k * dt))
        result = plane.step(u)
        us.append(float(getattr(plane, "elevator_cmd_deg", u)))
        if result.divergence is not None:
            divergence = str(result.divergence)
            us.pop()
            break
        x = result.state
        xs.append(x[0].copy())
    wall = time.perf_counter() - start
    return Trace(dt * np.arange(len(xs)), np.array(xs), np.array(us), wall, divergence)


def _rmse(a: Trace, b: Trace, window_s: float) -> dict[str, Any]:
    """RMSE of each state (report units) between two traces over ``[0, window_s]``."""
    n = min(len(a.t), len(b.t))
    keep = a.t[:n] <= window_s + 1e-9
    diff = (a.x[:n][keep] - b.x[:n][keep]) * REPORT_SCALE
    row: dict[str, Any] = {name: float(np.sqrt(np.mean(diff[:, i] ** 2)))
                           for i, name in enumerate(SHORT_NAMES)}
    m = min(len(a.u), len(b.u), int(keep.sum()) - 1)
    row["elevator"] = float(np.sqrt(np.mean((a.u[:m] - b.u[:m]) ** 2))) if m > 0 else None
    row["window_s"] = float(min(window_s, a.t[n - 1]))
    row["complete"] = bool(a.t[n - 1] >= window_s - 1e-9)
    return row


def _comparison_pairs(labels: Sequence[str]) -> list[tuple[str, str]]:
    pairs = [(label, JSBSIM) for label in labels if label != JSBSIM]
    if THESIS in labels and LTI_JSBSIM in labels:
        pairs.append((THESIS, LTI_JSBSIM))
    return pairs


def _lqr_performance(trace: Trace, reference: PitchReference, limit_deg: float,
                     safe_band_ft: float = 500.0) -> dict[str, Any]:
    t = trace.t[1:]
    q_err = trace.x[1:, StateIndex.Q] * REPORT_SCALE[StateIndex.Q] - reference.q_ref_deg_s(t)
    h_err = trace.x[1:, StateIndex.H] - reference.h_ref_ft
    return {
        "q_rmse_deg_s": float(np.sqrt(np.mean(q_err**2))) if len(t) else None,
        "max_abs_h_err_ft": float(np.max(np.abs(h_err))) if len(t) else None,
        "steps_outside_safe_band": int(np.sum(np.abs(h_err) > safe_band_ft)),
        "saturated_fraction": float(np.mean(np.abs(trace.u) >= limit_deg - 1e-9))
        if len(trace.u) else None,
        "flown_s": float(trace.t[-1]),
        "divergence": trace.divergence,
    }


def _initial_deviation(options: StudyOptions) -> np.ndarray | None:
    if options.init_seed is None:
        return None
    from envs.task import TaskConfig, sample_episode_start

    return sample_episode_start(TaskConfig(dt=options.dt),
                                np.random.default_rng(options.init_seed))[0]


def _corrected(thesis: LTIModel) -> LTIModel:
    """The thesis model with its altitude row set to the kinematic ``+-Vt``."""
    A = np.array(thesis.A)
    vt = thesis.trim.condition.vt_fps
    A[StateIndex.H] = 0.0
    A[StateIndex.H, StateIndex.ALPHA], A[StateIndex.H, StateIndex.THETA] = -vt, vt
    return thesis.with_matrices(A, thesis.B, name=thesis.name + " (h-row corrected)")


def run_study(
    condition: TrimCondition,
    options: StudyOptions | None = None,
    thesis: LTIModel | None | str = "auto",
) -> Study:
    """Measure everything the report shows at ``condition``.

    Args:
        condition: the trim condition.
        options: what to fly (defaults: :class:`StudyOptions`).
        thesis: the thesis model to compare; ``"auto"`` takes the published one where the
            thesis has one (else none), ``None`` compares JSBSim's models only, and an
            :class:`LTIModel` is used as given (a perturbed model, for instance).

    Raises:
        TrimFailureError: JSBSim cannot trim at ``condition``.
    """
    options = options or StudyOptions()
    if isinstance(thesis, str):
        if thesis != "auto":
            raise ValueError(f"thesis={thesis!r}: expected 'auto', None or an LTIModel")
        try:
            thesis = thesis_model_for(condition)
        except UnknownConditionError:
            thesis = None
    numbers: dict[str, Any] = {"condition": {"vt_fps": condition.vt_fps,
                                             "h_ft": condition.h_ft, "slug": condition.slug}}
    jsb = _linear_models(condition, thesis, numbers)
    study = Study(condition, options, numbers)
    controller = _time_responses(study, thesis, jsb)
    numbers["rates"] = _rate_study(condition, options, controller, study)
    numbers["headline"] = _headline(numbers)
    return study


def _linear_models(condition: TrimCondition, thesis: LTIModel | None,
                   numbers: dict[str, Any]) -> dict[str, LTIModel]:
    """Sections 1 to 3 into ``numbers``: trim, matrices, modes; returns JSBSim's models."""
    # 1. trim
    numbers["trim"] = {mode: JSBSimF16(condition, pitch_mode=mode).trim.as_row()
                       for mode in ("direct", "fbw")}

    # 2. matrices
    jsb = {mode: linearise(condition, mode) for mode in ("direct", "fbw")}
    models: dict[str, LTIModel] = {}
    if thesis is not None:
        models["thesis"] = thesis
    models.update({f"jsbsim-{mode}": model for mode, model in jsb.items()})
    numbers["matrices"] = {name: {"A": m.A.tolist(), "B": m.B.tolist(), "source": m.source}
                           for name, m in models.items()}
    if thesis is not None:
        numbers["relative_difference"] = {
            f"jsbsim-{mode}": {"A": _nan_to_none(relative_difference(thesis.A, m.A)),
                               "B": _nan_to_none(relative_difference(thesis.B, m.B))}
            for mode, m in jsb.items()
        }
        others = [thesis_model(v) for v in ("nominal", "validation")]
        others = [m for m in others if m.trim.condition != condition]
        numbers["quirks"] = thesis_quirks(thesis, others)
        numbers["documented_quirks"] = list(thesis.quirks)

    # 3. modes
    numbers["modes"] = {name: classify_modes(m.eigenvalues) for name, m in models.items()}
    numbers["eigenvalues"] = {name: [[float(e.real), float(e.imag)] for e in m.eigenvalues]
                              for name, m in models.items()}

    return jsb


def _time_responses(study: Study, thesis: LTIModel | None,
                    jsb: dict[str, LTIModel]) -> LQRController:
    """Section 4 into the study: doublet and LQR traces, RMSEs, validity; returns the LQR."""
    condition, options, numbers = study.condition, study.options, study.numbers
    mode = options.pitch_mode
    linear: dict[str, LTIModel] = {}
    if thesis is not None:
        linear[THESIS] = thesis
        if any(q["id"] == "h-row" for q in numbers["quirks"]):
            linear[THESIS_CORRECTED] = _corrected(thesis)
    linear[LTI_JSBSIM] = jsb[mode]

    def planes() -> dict[str, Any]:
        out: dict[str, Any] = {label: LTIAircraft(m, options.dt, 1, label)
                               for label, m in linear.items()}
        out[JSBSIM] = JSBSimF16(condition, options.dt, options.rates_hz[0], mode)
        return out

    design_model = thesis if thesis is not None else jsb[mode]
    controller = design_lqr(design_model, options.dt, limit_deg=options.lqr_limit_deg)
    numbers["lqr"] = _lqr_numbers(controller)
    x0 = _initial_deviation(options)
    experiments = {
        "doublet": (options.doublet(options.doublet_deg), None),
        "lqr": (lambda x, t: float(controller.command(x, t)[0]), x0),
    }
    numbers["rmse"] = {}
    for name, (policy, start) in experiments.items():
        traces = {label: simulate(plane, options.steps, policy, start)
                  for label, plane in planes().items()}
        study.traces[name] = traces
        numbers["rmse"][name] = [
            {"a": a, "b": b, **_rmse(traces[a], traces[b], window)}
            for a, b in _comparison_pairs(list(traces))
            for window in (options.short_s, options.duration_s)
        ]
        numbers.setdefault("divergence", {})[name] = {
            label: tr.divergence for label, tr in traces.items() if tr.divergence}
    numbers["lqr"]["performance"] = {
        label: _lqr_performance(tr, controller.reference, controller.limit_deg)
        for label, tr in study.traces["lqr"].items()}
    numbers["validity"] = _validity_sweep(condition, options, jsb[mode])

    return controller


def _nan_to_none(array: np.ndarray) -> list:
    return np.where(np.isnan(array), np.array(None, dtype=object), array).tolist()


def _lqr_numbers(controller: LQRController) -> dict[str, Any]:
    w, ref = controller.weights, controller.reference
    return {
        "design_model": controller.model.name,
        "dt": controller.dt,
        "weights": {"q_err_per_deg_s2": w.q_err, "h_err_per_ft2": w.h_err,
                    "theta_per_deg2": w.theta, "elevator_per_deg2": w.elevator},
        "reference": {"amplitude_deg_s": ref.amplitude_deg_s, "omega_rad_s": ref.omega_rad_s,
                      "h_ref_ft": ref.h_ref_ft},
        "K_x": controller.K_x.tolist(),
        "K_r": controller.K_r.tolist(),
        "limit_deg": controller.limit_deg,
        "closed_loop_poles": [[float(p.real), float(p.imag)] for p in
                              controller.closed_loop_poles],
    }


def _validity_sweep(condition: TrimCondition, options: StudyOptions,
                    model: LTIModel) -> list[dict[str, Any]]:
    """Doublets of growing size on lti-jsbsim and jsbsim: relative RMSE over the short window.

    The relative RMSE of a state is ``rmse(linear - jsbsim) / rms(jsbsim)``; a linear model
    that were exact would give 0 at every amplitude.
    """
    steps = round(options.short_s / options.dt)
    linear = LTIAircraft(model, options.dt, 1, LTI_JSBSIM)
    plane = JSBSimF16(condition, options.dt, options.rates_hz[0], options.pitch_mode)
    rows = []
    for amplitude in options.validity_amplitudes_deg:
        policy = options.doublet(amplitude)
        lin, nonlin = simulate(linear, steps, policy), simulate(plane, steps, policy)
        n = min(len(lin.t), len(nonlin.t))
        row: dict[str, Any] = {"amplitude_deg": float(amplitude), "divergence": nonlin.divergence}
        for i in (StateIndex.ALPHA, StateIndex.THETA, StateIndex.Q, StateIndex.H):
            scale = float(np.sqrt(np.mean(nonlin.x[:n, i] ** 2)))
            err = float(np.sqrt(np.mean((lin.x[:n, i] - nonlin.x[:n, i]) ** 2)))
            row[SHORT_NAMES[i]] = err / scale if scale > 0 else None
        rows.append(row)
    return rows


def _rate_study(condition: TrimCondition, options: StudyOptions, controller: LQRController,
                study: Study) -> list[dict[str, Any]]:
    """JSBSim at each rate: the reference rate's LQR elevator replayed, and the LQR itself."""
    mode = options.pitch_mode
    planes = {}
    for rate in options.rates_hz:
        try:
            planes[rate] = JSBSimF16(condition, options.dt, rate, mode)
        except ValueError as exc:
            raise UserError(str(exc)) from exc
    reference_rate = options.rates_hz[0]
    closed_ref = simulate(planes[reference_rate], options.steps,
                          lambda x, t: float(controller.command(x, t)[0]))
    inputs = closed_ref.u

    def replay(_x: np.ndarray, t: float) -> float:
        k = round(t / options.dt)
        return float(inputs[k]) if k < len(inputs) else 0.0

    # Repeats go round-robin over the rates, so that machine noise hits every rate alike.
    runs: dict[float, list[Trace]] = {rate: [] for rate in planes}
    for _ in range(options.rate_repeats):
        for rate, plane in planes.items():
            runs[rate].append(simulate(plane, len(inputs), replay))
    replays = {rate: traces[0] for rate, traces in runs.items()}
    walls = {rate: statistics.median(r.wall_s for r in traces) for rate, traces in runs.items()}
    study.rate_traces = replays
    rows = []
    for rate, plane in planes.items():
        closed = (closed_ref if rate == reference_rate else
                  simulate(plane, options.steps, lambda x, t: float(controller.command(x, t)[0])))
        rows.append({
            "rate_hz": rate,
            "substeps": plane.substeps,
            "wall_s_per_run": walls[rate],
            "speed_up": walls[reference_rate] / walls[rate],
            "replay_rmse": {w: _rmse(replays[rate], replays[reference_rate], s)
                            for w, s in (("short", options.short_s),
                                         ("full", options.duration_s))},
            "replay_max_abs": _max_abs(replays[rate], replays[reference_rate]),
            "closed_loop_rmse": _rmse(closed, closed_ref, options.duration_s),
            "closed_loop_q_rmse_deg_s": _lqr_performance(
                closed, controller.reference, controller.limit_deg)["q_rmse_deg_s"],
            "divergence": replays[rate].divergence or closed.divergence,
        })
    return rows


def _max_abs(a: Trace, b: Trace) -> dict[str, float]:
    n = min(len(a.t), len(b.t))
    diff = np.abs(a.x[:n] - b.x[:n]) * REPORT_SCALE
    return {name: float(diff[:, i].max()) for i, name in enumerate(SHORT_NAMES)}


def _headline(numbers: dict[str, Any]) -> dict[str, Any]:
    """The figures a reader wants first (also printed by the command)."""
    def short_period(name: str) -> list[float] | None:
        for entry in numbers["modes"].get(name, []):
            if entry["kind"].startswith("short period"):
                return entry["eigenvalue"]
        return None

    head: dict[str, Any] = {"short_period": {name: short_period(name)
                                             for name in numbers["modes"]}}
    reference = THESIS if "thesis" in numbers["matrices"] else LTI_JSBSIM
    for row in numbers["rmse"]["lqr"]:
        if row["a"] == reference and row["b"] == JSBSIM and row["window_s"] > 0:
            head[f"lqr_rmse_{reference}_vs_jsbsim_{row['window_s']:g}s"] = {
                k: row[k] for k in (*SHORT_NAMES, "elevator")}
    if len(numbers["rates"]) > 1:
        second = numbers["rates"][1]
        head["rate"] = {"rate_hz": second["rate_hz"], "speed_up": second["speed_up"],
                        "replay_rmse_full": {k: second["replay_rmse"]["full"][k]
                                             for k in SHORT_NAMES},
                        "replay_max_abs": second["replay_max_abs"]}
    return head
