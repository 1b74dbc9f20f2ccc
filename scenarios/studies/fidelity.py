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

:func:`run_study` returns a :class:`Study` (numbers and traces); :func:`write_report` writes
``report.md``, ``report.json`` and PNG figures under ``<out>/<condition slug>/``, each file
atomically.
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import statistics
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console

from agents.base import atomic_write
from aircraft import (
    AircraftError,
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
from aircraft.linearise import linearise
from scenarios.config.names import THESIS_CONDITIONS
from scenarios.errors import UserError
from scenarios.results.jsonio import write_json
from scenarios.results.provenance import collect

__all__ = [
    "THESIS_CONDITIONS",
    "StudyOptions",
    "Study",
    "Trace",
    "classify_modes",
    "register",
    "relative_difference",
    "run_study",
    "thesis_quirks",
    "write_report",
]


#: State labels in report units (angles in degrees), and the factors from state units.
REPORT_LABELS = ("Vt (ft/s)", "alpha (deg)", "theta (deg)", "q (deg/s)", "h (ft)")
REPORT_SCALE = np.array([1.0, 180.0 / math.pi, 180.0 / math.pi, 180.0 / math.pi, 1.0])
_SHORT_NAMES = ("Vt", "alpha", "theta", "q", "h")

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
    pitch_mode: str = "direct"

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
            f"altitude row is {_vector(h_row)}, but h_dot = Vt (theta - alpha) at the trim "
            f"airspeed of {vt:g} ft/s gives {_vector(expected)}: altitude rates are "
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


def _vector(values: np.ndarray) -> str:
    return "[" + ", ".join(f"{v:.4g}" for v in values) + "]"


def classify_modes(eigenvalues: np.ndarray) -> list[dict[str, Any]]:
    """Label each root (one entry per complex pair): short period, phugoid, real, integrator.

    A complex pair with natural frequency above :data:`MODE_SPLIT_RAD_S` is the short period
    (the fastest one if several), one below it the phugoid; real roots are reported as they
    are ("short period (real)" for fast ones, which is what a heavily damped law gives).
    For each: natural frequency ``|l|``, damping ``-Re l / |l|``, time constant ``1/|Re l|``,
    period ``2 pi / |Im l|``.
    """
    entries = []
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
                           for i, name in enumerate(_SHORT_NAMES)}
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

    # 4. time responses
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
    study = Study(condition, options, numbers)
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

    # 5. integration rate
    numbers["rates"] = _rate_study(condition, options, controller, study)
    numbers["headline"] = _headline(numbers)
    return study


def _nan_to_none(array: np.ndarray) -> list:
    return np.where(np.isnan(array), None, array).tolist()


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
            row[_SHORT_NAMES[i]] = err / scale if scale > 0 else None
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
    return {name: float(diff[:, i].max()) for i, name in enumerate(_SHORT_NAMES)}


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
                k: row[k] for k in (*_SHORT_NAMES, "elevator")}
    if len(numbers["rates"]) > 1:
        second = numbers["rates"][1]
        head["rate"] = {"rate_hz": second["rate_hz"], "speed_up": second["speed_up"],
                        "replay_rmse_full": {k: second["replay_rmse"]["full"][k]
                                             for k in _SHORT_NAMES},
                        "replay_max_abs": second["replay_max_abs"]}
    return head


# ----------------------------------------------------------------------------- rendering
def _fmt(value: Any, digits: int = 4) -> str:
    if value is None:
        return "—"
    if isinstance(value, float) and not math.isfinite(value):
        return "—"
    if isinstance(value, float) and abs(value) < 1e-12:
        return "0"  # round-off of the elevator's stick round trip, not a difference
    return f"{value:.{digits}g}"


def _pct(value: float | None) -> str:
    return "thesis 0" if value is None else f"{100 * value:+.1f} %"


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def _eig(pair: Sequence[float]) -> str:
    re, im = pair
    return f"{re:.4g}" if im == 0 else f"{re:.4g} ± {abs(im):.4g}j"


def _matrix_md(A: Sequence[Sequence[float]], B: Sequence[float],
               cell: Callable[[Any], str] = _fmt) -> str:
    rows = [[f"**{name}**", *(cell(v) for v in a_row), cell(b)]
            for name, a_row, b in zip(_SHORT_NAMES, A, B, strict=True)]
    return _table(["", *_SHORT_NAMES, "B (per deg)"], rows)


_MODEL_TITLES = {"thesis": "thesis LTI", "jsbsim-direct": "JSBSim linearisation, direct elevator",
                 "jsbsim-fbw": "JSBSim linearisation, FBW on"}


def _commit(provenance: Mapping[str, Any]) -> str:
    """The commit a report came from, short, as ``git describe`` would flag local changes."""
    commit = provenance.get("git_commit")
    if commit is None:
        return "unknown"
    return commit[:12] + (" (with uncommitted changes)" if provenance.get("git_dirty") else "")


def render_markdown(study: Study, command: str, provenance: dict[str, Any],
                    transfer: dict[str, Any] | None = None,
                    figures: dict[str, str] | None = None) -> str:
    """The report as Markdown (figures referenced by file name)."""
    n, o = study.numbers, study.options
    figures = figures or {}
    has_thesis = "thesis" in n["matrices"]
    out = [f"# Fidelity study — {study.condition}", ""]
    out += [f"Regenerate with `{command}`.", "",
            f"Code: commit `{_commit(provenance)}`. Versions: python {provenance['python']}, "
            + ", ".join(f"{k} {v or 'not installed'}"
                        for k, v in provenance["packages"].items()) + ".", ""]
    if not has_thesis:
        out += ["**No thesis model** exists at this condition: the thesis columns are absent "
                "and the comparison is lti-jsbsim against jsbsim.", ""]

    out += ["## 1. Trim (JSBSim)", ""]
    out.append(_table(["pitch mode", "alpha (deg)", "theta (deg)", "elevator (deg)",
                       "throttle"],
                      [[mode, *(f"{row[k]:.4f}" for k in
                                ("alpha_deg", "theta_deg", "elevator_deg", "throttle"))]
                       for mode, row in n["trim"].items()]))
    if has_thesis:
        out += ["", "The thesis gives no trim point: its models are deviations about an "
                "unstated trim; the lti-thesis backend reports deviations only."]

    out += ["", "## 2. Linear models", "",
            "States `[Vt ft/s, alpha rad, theta rad, q rad/s, h ft]`, input elevator in deg. "
            "JSBSim's linearisation keeps the 12 airframe states only, so with FBW on the "
            "control law's own states (integrator, actuator) are folded away.", ""]
    for name, m in n["matrices"].items():
        out += [f"### {_MODEL_TITLES.get(name, name)} — {m['source']}", "",
                _matrix_md(m["A"], m["B"]), ""]
    if has_thesis:
        for name, rel in n["relative_difference"].items():
            out += [f"### Relative difference: ({_MODEL_TITLES[name]} − thesis) / |thesis|", "",
                    _matrix_md(rel["A"], rel["B"], _pct), ""]
        out += ["### Thesis model quirks (detected from the numbers)", ""]
        out += [f"- **{q['id']}**: {q['text']}" for q in n["quirks"]] or ["- none detected"]
        if n["documented_quirks"]:
            out += ["", "Published with the model: "
                    + "; ".join(n["documented_quirks"]) + "."]
        out.append("")

    out += ["## 3. Modes", "",
            f"Complex pairs above {MODE_SPLIT_RAD_S} rad/s are the short period, below it the "
            "phugoid; real roots are listed as they are. ωn = |λ|, ζ = −Re λ/|λ|, "
            "τ = 1/|Re λ|, period = 2π/|Im λ|.", ""]
    rows = []
    for name, entries in n["modes"].items():
        for e in entries:
            rows.append([_MODEL_TITLES.get(name, name), e["kind"], _eig(e["eigenvalue"]),
                         _fmt(e["wn_rad_s"]), _fmt(e["zeta"]), _fmt(e["time_constant_s"]),
                         _fmt(e["period_s"]), _stability(e["stable"])])
    out.append(_table(["model", "mode", "λ (1/s)", "ωn (rad/s)", "ζ", "τ (s)", "period (s)",
                       "stable"], rows))
    for name, entries in n["modes"].items():
        if not any(e["kind"] == "phugoid" for e in entries):
            out += ["", f"{_MODEL_TITLES.get(name, name)}: **no phugoid pair** — its slow roots "
                    "are real: " + ", ".join(_eig(e["eigenvalue"]) for e in entries
                                             if not e["kind"].startswith("short")) + "."]
    out.append("")

    lqr = n["lqr"]
    out += ["## 4. Time responses", "",
            f"Models: {', '.join(study.traces['lqr'])}; JSBSim in the `{o.pitch_mode}` pitch "
            f"mode at {o.rates_hz[0]:g} Hz; agent step {o.dt:g} s.", "",
            f"### 4a. Elevator doublet (+{o.doublet_deg:g} deg for {o.doublet_half_s:g} s from "
            f"t = {o.doublet_start_s:g} s, then −{o.doublet_deg:g} deg), open loop", ""]
    if "doublet" in figures:
        out += [f"![doublet]({figures['doublet']})", ""]
    out += [_rmse_table(n["rmse"]["doublet"]), ""]
    out += _divergence_lines(n["divergence"]["doublet"])

    out += [f"### 4b. Closed loop under the LQR ({o.duration_s:g} s)", "",
            f"Designed on `{lqr['design_model']}` "
            f"({'the thesis LTI' if has_thesis else 'no thesis model here'}) "
            f"by `aircraft.control.design_lqr`: weights {lqr['weights']}, command saturated at "
            f"±{lqr['limit_deg']:g} deg (the thesis agent's authority). "
            f"Gains K_x = {_vector(np.array(lqr['K_x']))}, K_r = "
            f"{_vector(np.array(lqr['K_r']))}. Reference q_ref = "
            f"{lqr['reference']['amplitude_deg_s']:.4g} "
            f"sin({lqr['reference']['omega_rad_s']:.4g} t) "
            f"deg/s, h_ref = trim + {lqr['reference']['h_ref_ft']:g} ft. Start: "
            + ("trim." if o.init_seed is None else
               f"thesis initial noise, seed {o.init_seed}."), ""]
    if "lqr" in figures:
        out += [f"![lqr]({figures['lqr']})", ""]
    out.append(_table(
        ["model", "q RMSE vs q_ref (deg/s)", "max abs h_err (ft)", "steps outside ±500 ft",
         "saturated share", "flown (s)"],
        [[label, _fmt(p["q_rmse_deg_s"]), _fmt(p["max_abs_h_err_ft"]),
          str(p["steps_outside_safe_band"]), _fmt(p["saturated_fraction"], 3),
          _fmt(p["flown_s"])] for label, p in lqr["performance"].items()]))
    out += ["", "RMSE between models:", "", _rmse_table(n["rmse"]["lqr"]), ""]
    out += _divergence_lines(n["divergence"]["lqr"])

    out += ["### 4c. Linearisation validity", "",
            f"Doublets of growing size on lti-jsbsim and jsbsim over {o.short_s:g} s: "
            "rmse(linear − jsbsim) / rms(jsbsim) per state.", ""]
    out.append(_table(["doublet (deg)", "alpha", "theta", "q", "h", "jsbsim diverged"],
                      [[_fmt(r["amplitude_deg"]), *(_pct_abs(r[k]) for k in
                                                     ("alpha", "theta", "q", "h")),
                        r["divergence"] or "no"] for r in n["validity"]]))
    out.append("")

    out += ["## 5. Integration rate", "",
            f"The jsbsim backend at {', '.join(f'{r:g}' for r in o.rates_hz)} Hz. *Replay*: the "
            f"elevator sequence of the {o.rates_hz[0]:g} Hz closed-loop LQR run, fed open loop "
            f"at every rate (pure integration error). *Closed loop*: the LQR flying at each "
            f"rate. Wall time: median of {o.rate_repeats} runs of {o.duration_s:g} s "
            "(step loop only, this machine).", ""]
    if "rates" in figures:
        out += [f"![rates]({figures['rates']})", ""]
    rows = []
    for r in n["rates"]:
        full, short = r["replay_rmse"]["full"], r["replay_rmse"]["short"]
        rows.append([f"{r['rate_hz']:g}", str(r["substeps"]), f"{r['wall_s_per_run']:.3f}",
                     f"{r['speed_up']:.2f}", _fmt(short["q"]), _fmt(short["h"]),
                     _fmt(full["q"]), _fmt(full["theta"]), _fmt(full["h"]),
                     _fmt(r["replay_max_abs"]["h"]), _fmt(r["closed_loop_rmse"]["h"]),
                     _fmt(r["closed_loop_q_rmse_deg_s"])])
    out.append(_table(["rate (Hz)", "substeps", "wall (s/run)", "speed-up",
                       f"replay q RMSE {o.short_s:g} s (deg/s)",
                       f"replay h RMSE {o.short_s:g} s (ft)", f"replay q RMSE {o.duration_s:g} s",
                       f"replay theta RMSE {o.duration_s:g} s (deg)",
                       f"replay h RMSE {o.duration_s:g} s", "replay max abs h (ft)",
                       "closed-loop h RMSE (ft)", "closed-loop q RMSE vs q_ref"], rows))
    out.append("")

    out += ["## 6. Policy transfer", ""]
    if transfer is None:
        out += ["Not produced by this command. A later command scores trained policies on "
                "lti-thesis, lti-jsbsim and jsbsim; pass its results file with "
                "`flightbench fidelity --transfer-results FILE` to include it here.", ""]
    else:
        here = study.condition
        rows = [r for r in transfer["rows"]
                if (r.get("vt_fps"), r.get("h_ft")) in ((None, None), (here.vt_fps, here.h_ft))]
        out += [f"From `{transfer['path']}` (this condition's rows).", "",
                _transfer_table(rows) if rows else "No transfer rows at this condition.", ""]
    return "\n".join(out)


def _stability(stable: bool | str) -> str:
    if isinstance(stable, str):
        return stable
    return "yes" if stable else "**no**"


def _pct_abs(value: float | None) -> str:
    return "—" if value is None else f"{100 * value:.1f} %"


def _rmse_table(rows: Sequence[dict[str, Any]]) -> str:
    body = [[f"{r['a']} vs {r['b']}", f"{r['window_s']:g}" + ("" if r["complete"] else " (cut)"),
             *(_fmt(r[k]) for k in (*_SHORT_NAMES, "elevator"))] for r in rows]
    return _table(["models", "window (s)", *REPORT_LABELS, "elevator (deg)"], body)


def _divergence_lines(divergence: dict[str, str]) -> list[str]:
    return [f"- {label} stopped early: {why}" for label, why in divergence.items()] + (
        [""] if divergence else [])


def _transfer_table(rows: Sequence[dict[str, Any]]) -> str:
    keys = list(dict.fromkeys(k for row in rows for k in row))
    return _table(keys, [[_fmt(row.get(k)) if isinstance(row.get(k), float)
                          else str(row.get(k, "—")) for k in keys] for row in rows])


def load_transfer(path: str | None) -> dict[str, Any] | None:
    """Read a policy-transfer results file: JSON ``{"rows": [{column: value}, ...]}``."""
    if path is None:
        return None
    try:
        payload = json.loads(Path(path).read_text())
        rows = payload["rows"]
        if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
            raise TypeError("rows is not a list of objects")
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise UserError(f"transfer results {path!r}: expected a JSON file with "
                        f"{{\"rows\": [{{...}}, ...]}} ({exc})") from exc
    return {"path": str(path), "rows": rows}


# ------------------------------------------------------------------------------- figures
def _response_figure(traces: dict[str, Trace], title: str, windows: Sequence[float]) -> Any:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6 * len(windows), 11), layout="constrained")
    axes = fig.subplots(5, len(windows), squeeze=False, sharex="col")
    panels = ((StateIndex.Q, "q (deg/s)"), (StateIndex.ALPHA, "alpha (deg)"),
              (StateIndex.THETA, "theta (deg)"), (StateIndex.H, "h (ft)"), (None, "elevator (deg)"))
    for col, window in enumerate(windows):
        for row, (index, label) in enumerate(panels):
            ax = axes[row, col]
            for name, tr in traces.items():
                keep = tr.t <= window + 1e-9
                if index is None:
                    m = max(int(keep.sum()) - 1, 0)
                    ax.step(tr.t[:m], tr.u[:m], where="post", label=name)
                else:
                    ax.plot(tr.t[keep], tr.x[keep, index] * REPORT_SCALE[index], label=name)
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
        axes[-1, col].set_xlabel(f"t (s), first {window:g} s")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(title)
    return fig


def _rate_figure(study: Study) -> Any:
    from matplotlib.figure import Figure

    rows = study.numbers["rates"]
    fig = Figure(figsize=(12, 4.5), layout="constrained")
    left, right = fig.subplots(1, 2)
    for r in rows:
        point = (r["wall_s_per_run"], r["replay_rmse"]["full"]["h"])
        left.scatter(*point)
        left.annotate(f"{r['rate_hz']:g} Hz", point)
    left.set_xlabel(f"wall time per {study.options.duration_s:g} s run (s)")
    left.set_ylabel(f"h RMSE vs {rows[0]['rate_hz']:g} Hz (ft)")
    left.grid(alpha=0.3)
    reference = study.rate_traces[rows[0]["rate_hz"]]
    for r in rows[1:]:
        tr = study.rate_traces[r["rate_hz"]]
        n = min(len(tr.t), len(reference.t))
        right.plot(tr.t[:n], tr.x[:n, StateIndex.H] - reference.x[:n, StateIndex.H],
                   label=f"{r['rate_hz']:g} Hz")
    right.set_xlabel("t (s)")
    right.set_ylabel(f"h − h({rows[0]['rate_hz']:g} Hz) (ft), replayed inputs")
    right.grid(alpha=0.3)
    if len(rows) > 1:
        right.legend()
    fig.suptitle(f"JSBSim integration rate — {study.condition}")
    return fig


# -------------------------------------------------------------------------------- writing
def write_report(study: Study, out_dir: str | Path, command: str,
                 transfer: dict[str, Any] | None = None) -> Path:
    """Write ``report.md``, ``report.json`` and the figures into ``out_dir``; return the .md."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    o = study.options
    figures = {
        "doublet": _response_figure(study.traces["doublet"], f"Elevator doublet — "
                                    f"{study.condition}", (o.short_s, o.duration_s)),
        "lqr": _response_figure(study.traces["lqr"], f"LQR closed loop — {study.condition}",
                                (o.short_s, o.duration_s)),
        "rates": _rate_figure(study),
    }
    names = {}
    for key, fig in figures.items():
        names[key] = f"{key}.png"
        atomic_write(out / names[key], lambda fh, fig=fig: fig.savefig(fh, format="png", dpi=90))
    prov = collect()
    markdown = render_markdown(study, command, prov, transfer, names)
    payload = {"command": command, **prov, "options": _options_dict(o), **study.numbers,
               "transfer": transfer}
    write_json(out / "report.json", payload, indent=1)
    atomic_write(out / "report.md", lambda fh: fh.write(markdown.encode()))
    for name in (*names.values(), "report.json", "report.md"):
        (out / name).chmod(0o644)  # the temporary file's private mode is not meant for a report
    return out / "report.md"


def _options_dict(options: StudyOptions) -> dict[str, Any]:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in vars(options).items()}


# ------------------------------------------------------------------------------------ CLI
def _command_line(args: argparse.Namespace, condition: TrimCondition) -> str:
    parts = ["flightbench", "fidelity", "--vt", f"{condition.vt_fps:g}", "--h",
             f"{condition.h_ft:g}"]
    defaults = StudyOptions()
    for flag, value, default in (
        ("--duration", args.duration, defaults.duration_s),
        ("--doublet-deg", args.doublet_deg, defaults.doublet_deg),
        ("--lqr-limit", args.lqr_limit, defaults.lqr_limit_deg),
        ("--repeats", args.repeats, defaults.rate_repeats),
        ("--pitch-mode", args.pitch_mode, defaults.pitch_mode),
    ):
        if value != default:
            parts += [flag, f"{value:g}" if isinstance(value, float) else str(value)]
    if tuple(args.rates) != defaults.rates_hz:
        parts += ["--rates", *(f"{r:g}" for r in args.rates)]
    if args.init_seed is not None:
        parts += ["--init-seed", str(args.init_seed)]
    if args.out != DEFAULT_OUT:
        parts += ["--out", args.out]
    if args.transfer_results:
        parts += ["--transfer-results", args.transfer_results]
    return shlex.join(parts)


#: Where reports go by default, one folder per condition.
DEFAULT_OUT = "results/fidelity"


def cmd_fidelity(args: argparse.Namespace, console: Console) -> int:
    """Run the study for each requested condition and write its report."""
    if (args.vt is None) != (args.h is None):
        raise UserError("give both --vt and --h for one condition, or neither for the two "
                        "thesis conditions")
    try:
        conditions = (THESIS_CONDITIONS if args.vt is None
                      else (TrimCondition(args.vt, args.h),))
        options = StudyOptions(duration_s=args.duration, short_s=min(10.0, args.duration),
                               doublet_deg=args.doublet_deg, rates_hz=tuple(args.rates),
                               rate_repeats=args.repeats, lqr_limit_deg=args.lqr_limit,
                               init_seed=args.init_seed, pitch_mode=args.pitch_mode)
    except ValueError as exc:
        raise UserError(str(exc)) from exc
    transfer = load_transfer(args.transfer_results)
    for condition in conditions:
        try:
            study = run_study(condition, options)
        except AircraftError:
            raise
        except ValueError as exc:
            raise UserError(f"fidelity study at {condition}: {exc}") from exc
        path = write_report(study, Path(args.out) / condition.slug,
                            _command_line(args, condition), transfer)
        console.print(f"[bold]{condition}[/bold]: wrote {path}")
        _print_headline(console, study.numbers["headline"])
    return 0


def _print_headline(console: Console, head: dict[str, Any]) -> None:
    for name, ev in head["short_period"].items():
        console.print(f"  short period {name}: {_eig(ev) if ev else 'none'}")
    for key, value in head.items():
        if key.startswith("lqr_rmse"):
            console.print(f"  {key}: " + ", ".join(f"{k} {_fmt(v)}" for k, v in value.items()))
    if "rate" in head:
        rate = head["rate"]
        console.print(f"  {rate['rate_hz']:g} Hz: speed-up {rate['speed_up']:.2f}, replay RMSE "
                      + ", ".join(f"{k} {_fmt(v)}" for k, v in rate["replay_rmse_full"].items()))


def register(subparsers: Any) -> None:
    """Add ``flightbench fidelity`` to the CLI."""
    p = subparsers.add_parser(
        "fidelity", help="compare thesis LTI, JSBSim linearisation and JSBSim; write a report")
    p.add_argument("--vt", type=float, help="true airspeed, ft/s (default: both thesis "
                   "conditions)")
    p.add_argument("--h", type=float, help="altitude, ft (with --vt)")
    p.add_argument("--out", default=DEFAULT_OUT,
                   help="output folder; each condition writes to OUT/<condition slug>/")
    p.add_argument("--duration", type=float, default=StudyOptions.duration_s,
                   help="length of the doublet and LQR runs, s")
    p.add_argument("--doublet-deg", type=float, default=StudyOptions.doublet_deg,
                   help="doublet amplitude, deg of elevator about trim")
    p.add_argument("--rates", type=float, nargs="+", default=list(StudyOptions.rates_hz),
                   help="JSBSim integration rates, Hz; the first is the reference")
    p.add_argument("--repeats", type=int, default=StudyOptions.rate_repeats,
                   help="timed repeats per integration rate")
    p.add_argument("--lqr-limit", type=float, default=StudyOptions.lqr_limit_deg,
                   help="LQR elevator authority about trim, deg (thesis agent: 0.75)")
    p.add_argument("--init-seed", type=int, default=None,
                   help="start the LQR runs from the thesis initial noise with this seed "
                   "(default: from trim)")
    p.add_argument("--pitch-mode", choices=("direct", "fbw"), default="direct",
                   help="JSBSim pitch channel of the time responses")
    p.add_argument("--transfer-results", default=None,
                   help="JSON results of the policy-transfer command, rendered in section 6")
    p.set_defaults(handler=cmd_fidelity)

