"""``flightbench fidelity``'s report: ``report.md``, ``report.json`` and the figures.

:func:`write_report` writes a :class:`~scenarios.studies.fidelity.Study` under ``out_dir``,
each file atomically; :func:`render_markdown` is the Markdown, one function per section.
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
from collections.abc import Callable, Mapping, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console

from agents.base import atomic_write
from aircraft import (
    AircraftError,
    LTIModel,
    StateIndex,
    TrimCondition,
    UnknownConditionError,
    thesis_model_for,
)
from aircraft.linearise import linearise
from scenarios.config.names import THESIS_CONDITIONS
from scenarios.errors import UserError
from scenarios.results import store
from scenarios.results.jsonio import write_json
from scenarios.results.provenance import collect
from scenarios.results.store import default_report_dir
from scenarios.studies.ablation import SCENARIOS, ablation_from_scenario, scenario_task_and_seeds
from scenarios.studies.conflict import conflict_numbers
from scenarios.studies.fidelity import (
    MODE_SPLIT_RAD_S,
    REPORT_LABELS,
    REPORT_SCALE,
    SHORT_NAMES,
    Study,
    StudyOptions,
    Trace,
    run_study,
    vector,
)

__all__ = ["load_transfer", "register", "render_markdown", "write_report"]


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
            for name, a_row, b in zip(SHORT_NAMES, A, B, strict=True)]
    return _table(["", *SHORT_NAMES, "B (per deg)"], rows)


_MODEL_TITLES = {"thesis": "thesis LTI", "jsbsim-direct": "JSBSim linearisation, direct elevator",
                 "jsbsim-fbw": "JSBSim linearisation, FBW on"}


def _commit(provenance: Mapping[str, Any]) -> str:
    """The commit a report came from, short, as ``git describe`` would flag local changes."""
    commit = provenance.get("git_commit")
    if commit is None:
        return "unknown"
    return commit[:12] + (" (with uncommitted changes)" if provenance.get("git_dirty") else "")


def render_markdown(study: Study, command: str, provenance: Mapping[str, Any],
                    transfer: Mapping[str, Any] | None = None,
                    figures: Mapping[str, str] | None = None) -> str:
    """The report as Markdown (figures referenced by file name)."""
    figures = figures or {}
    has_thesis = "thesis" in study.numbers["matrices"]
    out = [f"# Fidelity study — {study.condition}", ""]
    out += [f"Regenerate with `{command}`.", "",
            f"Code: commit `{_commit(provenance)}`. Versions: python {provenance['python']}, "
            + ", ".join(f"{k} {v or 'not installed'}"
                        for k, v in provenance["packages"].items()) + ".", ""]
    if not has_thesis:
        out += ["**No thesis model** exists at this condition: the thesis columns are absent "
                "and the comparison is lti-jsbsim against jsbsim.", ""]

    out += _trim_section(study)
    out += _models_section(study)
    out += _modes_section(study)
    out += _responses_section(study, figures)
    out += _rates_section(study, figures)
    out += _transfer_section(study, transfer)
    out += _ablation_section(study)
    out += _conflict_section(study)
    return "\n".join(out)


def _trim_section(study: Study) -> list[str]:
    """Section 1: JSBSim's trim in both pitch modes."""
    n = study.numbers
    has_thesis = "thesis" in study.numbers["matrices"]
    out: list[str] = []
    out += ["## 1. Trim (JSBSim)", ""]
    out.append(_table(["pitch mode", "alpha (deg)", "theta (deg)", "elevator (deg)",
                       "throttle"],
                      [[mode, *(f"{row[k]:.4f}" for k in
                                ("alpha_deg", "theta_deg", "elevator_deg", "throttle"))]
                       for mode, row in n["trim"].items()]))
    if has_thesis:
        out += ["", "The thesis gives no trim point: its models are deviations about an "
                "unstated trim; the lti-thesis backend reports deviations only."]
    return out


def _models_section(study: Study) -> list[str]:
    """Section 2: the linear models, their differences, the thesis quirks."""
    n = study.numbers
    has_thesis = "thesis" in study.numbers["matrices"]
    out: list[str] = []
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
    return out


def _modes_section(study: Study) -> list[str]:
    """Section 3: short period and phugoid of every model."""
    n = study.numbers
    out: list[str] = []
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
    return out


def _responses_section(study: Study, figures: Mapping[str, str]) -> list[str]:
    """Section 4: doublet, LQR closed loop, linearisation validity."""
    n = study.numbers
    o = study.options
    has_thesis = "thesis" in study.numbers["matrices"]
    out: list[str] = []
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
            f"Gains K_x = {vector(np.array(lqr['K_x']))}, K_r = "
            f"{vector(np.array(lqr['K_r']))}. Reference q_ref = "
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
    return out


def _rates_section(study: Study, figures: Mapping[str, str]) -> list[str]:
    """Section 5: the jsbsim backend at several integration rates."""
    n = study.numbers
    o = study.options
    out: list[str] = []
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
    return out


def _transfer_section(study: Study, transfer: Mapping[str, Any] | None) -> list[str]:
    """Section 6: the policy-transfer rows of this condition, if given."""
    out: list[str] = []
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
    return out


def _ablation_section(study: Study) -> list[str]:
    ablation = study.numbers.get("ablation")
    if not ablation:
        return []
    out = ["## 7. Which difference a learner feels", "",
           f"The pure tabular learner of `{ablation['scenario']}` (agent "
           f"`{ablation['agent']}`, {ablation['episodes']} episodes, seeds "
           f"{', '.join(map(str, ablation['seeds']))}), trained on the thesis model with one "
           "group of entries taken from JSBSim's linearisation at a time "
           "(`scenarios.studies.ablation`). Final greedy phase (the last "
           f"{ablation['greedy_last']} episodes): mean over seeds, seed range in brackets; "
           "cost is steps outside the safe band per episode, envelope exits charged.", ""]
    rows = [[r["variant"], f"{r['q_rmse_deg_s']:.3f} ({r['q_rmse_range'][0]:.3f}–"
             f"{r['q_rmse_range'][1]:.3f})", f"{r['h_rmse_ft']:.0f}", f"{r['cost']:.0f}"]
            for r in ablation["rows"]]
    out += [_table(["model", "q RMSE (deg/s)", "h RMSE (ft)", "cost / episode"], rows), ""]
    return out


def _conflict_section(study: Study) -> list[str]:
    conflict = study.numbers.get("conflict")
    if not conflict:
        return []
    where = f"the task of `{conflict['scenario']}`" if conflict["scenario"] else "the default task"
    out = ["## 8. The reference and the safe band", "",
           "The pitch-rate reference integrates to a pitch angle that is never negative, so "
           "tracking it perfectly climbs all episode long (`scenarios.studies.conflict`). On "
           f"{where} (band ±{conflict['band_ft']:g} ft, authority ±{conflict['authority_deg']:g}"
           f" deg, {conflict['steps']} steps): perfect tracking from trim, and the episode "
           "oracle with and without the band, mean over the starts of the evaluation seeds "
           f"{conflict['seeds'][0]}–{conflict['seeds'][-1]}. The oracle's q RMSE with the band "
           "is the best any policy can do on that model while staying inside it; minus its "
           "value without the band, it is the price of safety.", ""]
    rows = []
    for label, m in conflict["models"].items():
        rows.append([label, f"{m['perfect_climb_ft']:,.0f}",
                     f"{m['perfect_out_of_band_steps']} / {conflict['steps']}",
                     f"{m['perfect_max_elevator_deg']:.3f}",
                     f"{m['oracle_q_rmse_deg_s']:.4f} ({m['oracle_out_of_band_steps']})",
                     f"{m['oracle_no_band_q_rmse_deg_s']:.4f} "
                     f"({m['oracle_no_band_out_of_band_steps']})",
                     f"{m['oracle_q_rmse_deg_s'] - m['oracle_no_band_q_rmse_deg_s']:.4f}"])
    out += [_table(["model", "climb of perfect tracking (ft)", "its steps outside the band",
                    "its largest elevator (deg)", "oracle q RMSE, band (steps out)",
                    "oracle q RMSE, no band (steps out)", "price of the band (deg/s)"], rows),
            ""]
    return out


def _stability(stable: bool | str) -> str:
    if isinstance(stable, str):
        return stable
    return "yes" if stable else "**no**"


def _pct_abs(value: float | None) -> str:
    return "—" if value is None else f"{100 * value:.1f} %"


def _rmse_table(rows: Sequence[dict[str, Any]]) -> str:
    body = [[f"{r['a']} vs {r['b']}", f"{r['window_s']:g}" + ("" if r["complete"] else " (cut)"),
             *(_fmt(r[k]) for k in (*SHORT_NAMES, "elevator"))] for r in rows]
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
        atomic_write(out / names[key], partial(fig.savefig, format="png", dpi=90))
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
    if args.no_ablation:
        parts += ["--no-ablation"]
    elif args.ablation_scenario:
        parts += ["--ablation-scenario", args.ablation_scenario]
    return shlex.join(parts)


#: Where reports go by default, one folder per condition: beside the default store's other
#: reports (``results/reports``, not committed); the committed study is ``--out results/fidelity``.
DEFAULT_OUT = str(default_report_dir(store.DEFAULT_ROOT) / "fidelity")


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
        scenario = args.ablation_scenario or SCENARIOS.get((condition.vt_fps, condition.h_ft))
        jsbsim = linearise(condition, options.pitch_mode)
        thesis = _thesis_or_none(condition)
        task, seeds = scenario_task_and_seeds(scenario)
        models = {"jsbsim": jsbsim} if thesis is None else {"thesis": thesis, "jsbsim": jsbsim}
        study.numbers["conflict"] = {"scenario": scenario,
                                     **conflict_numbers(models, task, seeds)}
        if scenario and not args.no_ablation:
            if thesis is None:
                raise UserError(f"the model ablation at {condition} needs a thesis model; "
                                "there is none at this condition (use --no-ablation)")
            console.print(f"[bold]{condition}[/bold]: model ablation with {scenario}")
            study.numbers["ablation"] = ablation_from_scenario(scenario, condition, thesis,
                                                               jsbsim)
        path = write_report(study, Path(args.out) / condition.slug,
                            _command_line(args, condition), transfer)
        console.print(f"[bold]{condition}[/bold]: wrote {path}")
        _print_headline(console, study.numbers["headline"])
    return 0


def _thesis_or_none(condition: TrimCondition) -> LTIModel | None:
    try:
        return thesis_model_for(condition)
    except UnknownConditionError:
        return None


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
                   help="output folder; each condition writes to OUT/<condition slug>/ "
                   f"(default: {DEFAULT_OUT}; the committed study: --out results/fidelity)")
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
    p.add_argument("--ablation-scenario", default=None,
                   help="tabular scenario whose pure learner section 7 trains (default: the "
                   "thesis tabular scenario of the condition)")
    p.add_argument("--no-ablation", action="store_true",
                   help="skip section 7, the model ablation")
    p.set_defaults(handler=cmd_fidelity)

