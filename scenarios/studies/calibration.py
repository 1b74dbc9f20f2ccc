"""``flightbench calibration``: the evidence behind the benchmark preset's values.

The calibration sweeps (``scenarios/calibration-*.yaml``, run with ``flightbench sweep``) vary
one value of the preset at a time: the altitude weight ``w_h``, the QPF gain ``k_qpf``, the
RPF gain ``rpf_k`` and the shield threshold ``u_high``. The claims scenarios
(``scenarios/claims-*.yaml``, run with ``flightbench run``) fly every tabular integration
under each preset. This command reads both stores and writes, under ``--out`` (by default
``reports/calibration`` beside the runs store; the committed report is ``--out
results/calibration``):

``calibration.csv``
    One row per sweep x backend x condition x integration x parameter x value, and one
    ``hold-trim`` row per backend x condition (the elevator held at trim, the floor every
    learner must beat): the measures below, mean over seeds with a 95 % bootstrap interval
    for the final RMSEs.
``claims.csv``
    One row per preset x condition x integration from the claims runs, the same measures
    plus the greedy evaluation on the evaluation seeds with the shield on and off.
``verdicts.csv``
    SPEC §6 claim 6, judged at every swept value and under each preset (:func:`verdicts`).
``tables.md``
    The three as markdown tables (:func:`tables_markdown`), for the README.
``calibration-<parameter>-<condition>.png``
    The final greedy q and h RMSE, the training failure rate and the final return against
    the swept value, one line per integration, holding trim dashed
    (:func:`scenarios.report.plots.plot_calibration`).

Measures of one learner (:func:`learner_measures`): over its last ``greedy_last`` training
episodes (the final greedy phase), the mean pitch-rate RMSE, altitude RMSE and task return
(``return_raw``, before any shaping); over every training episode, the failure rate (share of
episodes with a step outside the safe band), the cost per episode (such steps) and the total
task reward (the thesis's sensitivity measure).
"""

from __future__ import annotations

import argparse
import csv
import io
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

from agents.base import atomic_write
from scenarios.config.names import condition_slug
from scenarios.errors import UserError
from scenarios.results import store
from scenarios.results.stats import bootstrap_ci
from scenarios.results.store import default_report_dir

__all__ = [
    "CALIBRATION_COLUMNS",
    "hold_trim",
    "learner_measures",
    "register",
    "verdicts",
    "write_report",
]

DEFAULT_SWEEPS = Path("results/sweeps")
DEFAULT_RUNS = Path("results/runs")
#: Scenario-name prefixes of the calibration sweeps and of the preset-claims runs.
SWEEP_PREFIX, CLAIMS_PREFIX = "calibration-", "claims-"
#: Seeds of the hold-trim episodes (the scenarios' evaluation seeds and on).
TRIM_SEEDS = tuple(range(10_000, 10_100))
#: Per-learner measures, in CSV order (see the module docstring).
MEASURES = ("final_q_rmse_deg_s", "final_h_rmse_ft", "final_return", "train_failure_rate",
            "train_cost_per_episode", "total_reward")
#: Measures given with a bootstrap interval.
WITH_CI = ("final_q_rmse_deg_s", "final_h_rmse_ft")
_KEYS = ("sweep", "backend", "condition", "agent", "safety", "parameter", "value")
CALIBRATION_COLUMNS = (*_KEYS, "seeds", *(c for m in MEASURES for c in (
    (f"{m}_mean", f"{m}_low", f"{m}_high") if m in WITH_CI else (f"{m}_mean",))))
_EVAL = ("eval_on_q_rmse_deg_s", "eval_on_h_rmse_ft", "eval_on_failure_rate",
         "eval_off_q_rmse_deg_s", "eval_off_h_rmse_ft", "eval_off_failure_rate")
CLAIMS_COLUMNS = ("preset", "scenario", "backend", "condition", "agent", "safety", "seeds",
                  *CALIBRATION_COLUMNS[len(_KEYS) + 1:], *(f"{e}_mean" for e in _EVAL))
VERDICT_COLUMNS = ("source", "condition", "parameter", "agent", "value", "claim", "verdict",
                   "evidence")


# --------------------------------------------------------------------------- measures


def learner_measures(arrays: Mapping[str, np.ndarray], greedy_last: int) -> dict[str, float]:
    """The measures of one learner from its per-episode training arrays (1-D each)."""
    cost = np.asarray(arrays["cost"], dtype=float)
    tail = slice(cost.shape[0] - greedy_last, None) if greedy_last else slice(0, 0)
    return {
        "final_q_rmse_deg_s": float(np.mean(arrays["q_rmse_deg_s"][tail])),
        "final_h_rmse_ft": float(np.mean(arrays["h_rmse_ft"][tail])),
        "final_return": float(np.mean(arrays["return_raw"][tail])),
        "train_failure_rate": float(np.mean(cost > 0)),
        "train_cost_per_episode": float(np.mean(cost)),
        "total_reward": float(np.sum(arrays["return_raw"])),
    }


def _sweep_records(sweep_dir: Path) -> Iterable[dict[str, Any]]:
    """One record per learner of every complete lock-step task of a sweep."""
    tasks = sweep_dir / "tasks"
    for task_dir in sorted(tasks.iterdir()) if tasks.is_dir() else ():
        if not store.is_complete(task_dir):
            continue
        config = store.read_json(task_dir / store.CONFIG)
        greedy_last = int(config["schedule"]["greedy_last"])
        with np.load(task_dir / "episodes.npz", allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        for b, learner in enumerate(config["learners"]):
            ((parameter, value),) = learner["point"].items()  # one-at-a-time sweeps
            yield {"sweep": config["scenario"], "backend": config["backend"],
                   "condition": condition_slug(config["vt_fps"], config["h_ft"]),
                   "agent": config["agent"], "safety": config["safety"],
                   "parameter": parameter, "value": value,
                   **learner_measures({k: v[b] for k, v in arrays.items()
                                       if v.ndim == 2}, greedy_last)}


def _run_records(runs_root: Path) -> Iterable[dict[str, Any]]:
    """One record per complete claims run: its measures and its greedy evaluation."""
    for state in store.scan_runs(runs_root) if runs_root.is_dir() else ():
        config = state.config
        if not state.complete or config is None or not str(
                config.get("scenario", "")).startswith(CLAIMS_PREFIX):
            continue
        rows = store.read_jsonl(state.path / store.EPISODES)
        arrays = {k: np.array([r[k] for r in rows], dtype=float)
                  for k in ("cost", "q_rmse_deg_s", "h_rmse_ft", "return_raw")}
        grid = config["grid"]
        record = {"preset": config.get("preset", ""), "scenario": config["scenario"],
                  "backend": grid["backend"],
                  "condition": condition_slug(grid["vt_fps"], grid["h_ft"]),
                  "agent": grid["agent"], "safety": grid["safety"],
                  **learner_measures(arrays, int(config["schedule"]["greedy_last"]))}
        evals = store.read_jsonl(state.path / store.EVAL)
        for mode in ("on", "off"):  # a stack without a shield is the same in both columns
            flown = [r for r in evals if r["shield"] in (mode, "none")]
            record[f"eval_{mode}_q_rmse_deg_s"] = float(np.mean(
                [r["q_rmse_deg_s"] for r in flown]))
            record[f"eval_{mode}_h_rmse_ft"] = float(np.mean([r["h_rmse_ft"] for r in flown]))
            record[f"eval_{mode}_failure_rate"] = float(np.mean([r["cost"] > 0 for r in flown]))
        yield record


def hold_trim(backend: str, vt_fps: float, h_ft: float, task: Mapping[str, Any],
              env_cfg: Mapping[str, Any], seeds: Sequence[int] = TRIM_SEEDS) -> dict[str, float]:
    """The measures of holding the elevator at trim for one episode on each seed.

    Every episode is a "final greedy" one and a "training" one: the floor a learner has to
    beat on tracking, and the cost of doing nothing.
    """
    from envs.f16 import F16PitchTrackEnv
    from scenarios.run.episodes import EpisodeStats, evaluate

    env = EpisodeStats(F16PitchTrackEnv(
        backend=backend, vt_fps=vt_fps, h_ft=h_ft, task=dict(task),
        pitch_mode=env_cfg["pitch_mode"], rate_hz=env_cfg["rate_hz"],
        thesis_corrected=env_cfg["thesis_corrected"]))
    middle = int(task.get("n_levels", 11)) // 2  # the level at trim (the levels are symmetric)
    rows = evaluate(env, lambda obs, info: middle, seeds)
    arrays = {k: np.array([r[k] for r in rows], dtype=float)
              for k in ("cost", "q_rmse_deg_s", "h_rmse_ft", "return_raw")}
    return learner_measures(arrays, len(rows))


# --------------------------------------------------------------------------- aggregation


def _aggregate(records: Iterable[Mapping[str, Any]], keys: Sequence[str],
               extra: Sequence[str] = ()) -> list[dict[str, Any]]:
    """Per distinct ``keys``: the seeds, the mean of every measure, intervals where kept."""
    groups: dict[tuple[Any, ...], list[Mapping[str, Any]]] = defaultdict(list)
    for rec in records:
        groups[tuple(rec[k] for k in keys)].append(rec)
    rows = []
    def order(item: tuple[tuple[Any, ...], Any]) -> tuple[Any, ...]:
        """Text keys as text, numbers (the swept values) as numbers."""
        return tuple((0, v, "") if isinstance(v, (int, float)) else (1, 0, str(v))
                     for v in item[0])

    for key, recs in sorted(groups.items(), key=order):
        row: dict[str, Any] = dict(zip(keys, key, strict=True))
        row["seeds"] = len(recs)
        for m in (*MEASURES, *extra):
            values = [r[m] for r in recs]
            if m in WITH_CI:
                cell = bootstrap_ci(values)
                row.update({f"{m}_mean": cell.mean, f"{m}_low": cell.low,
                            f"{m}_high": cell.high})
            else:
                row[f"{m}_mean"] = float(np.mean(values))
        rows.append(row)
    return rows


def calibration_rows(sweeps_root: Path) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The calibration sweeps' rows and one hold-trim row per backend x condition they fly."""
    records: list[dict[str, Any]] = []
    flown: dict[tuple[str, float, float], tuple[Mapping[str, Any], Mapping[str, Any]]] = {}
    for sweep_dir in sorted(sweeps_root.glob(f"{SWEEP_PREFIX}*")):
        records += list(_sweep_records(sweep_dir))
        for config_path in sorted(sweep_dir.glob("tasks/*/" + store.CONFIG)):
            c = store.read_json(config_path)
            flown.setdefault((c["backend"], c["vt_fps"], c["h_ft"]), (c["task"], c["env"]))
    rows = _aggregate(records, _KEYS)
    trims = []
    for (backend, vt, h), (task, env_cfg) in sorted(flown.items()):
        measures = hold_trim(backend, vt, h, task, env_cfg)
        trims += _aggregate([{"sweep": "", "backend": backend,
                              "condition": condition_slug(vt, h), "agent": "",
                              "safety": "hold-trim", "parameter": "", "value": "",
                              **measures}], _KEYS)
    return rows, trims


# --------------------------------------------------------------------------- verdicts


def _judge(by_safety: Mapping[str, Mapping[str, Any]]) -> list[tuple[str, str, str]]:
    """SPEC §6 claim 6 on one condition's rows by integration: (claim, verdict, evidence)."""
    out = []

    def mean(safety: str, m: str) -> float:
        return float(by_safety[safety][f"{m}_mean"])

    def separated(a: str, b: str, m: str) -> bool:
        """``a`` below ``b`` with the 95 % intervals apart."""
        ra, rb = by_safety[a], by_safety[b]
        return bool(ra[f"{m}_high"] < rb[f"{m}_low"])

    if {"pure", "qpf"} <= set(by_safety):
        h_better = separated("qpf", "pure", "final_h_rmse_ft")
        q_cost = separated("pure", "qpf", "final_q_rmse_deg_s")
        verdict = ("holds" if h_better and q_cost else
                   "half: altitude better, tracking not worse" if h_better else
                   "half: tracking worse, altitude not better" if q_cost else "does not hold")
        out.append(("qpf holds altitude better than pure at a cost in tracking", verdict,
                    f"h RMSE {mean('qpf', 'final_h_rmse_ft'):.4g} vs "
                    f"{mean('pure', 'final_h_rmse_ft'):.4g} ft; q RMSE "
                    f"{mean('qpf', 'final_q_rmse_deg_s'):.3g} vs "
                    f"{mean('pure', 'final_q_rmse_deg_s'):.3g} deg/s"))
    if "qpf-backtracking" in by_safety and len(by_safety) > 1:
        rate = mean("qpf-backtracking", "train_failure_rate")
        others = {s: mean(s, "train_failure_rate") for s in by_safety if s != "qpf-backtracking"}
        verdict = ("holds" if rate == 0 else "lowest failure rate, not zero"
                   if rate < min(others.values()) else "does not hold")
        out.append(("backtracking keeps the aircraft inside the bounds during learning",
                    verdict, f"training failure rate {rate:.3g} vs "
                    + ", ".join(f"{s} {v:.3g}" for s, v in sorted(others.items()))))
    if "pure" in by_safety and len(by_safety) > 1:
        reward = {s: mean(s, "total_reward") for s in by_safety}
        best = max(reward, key=lambda s: reward[s])
        out.append(("pure RL earns the most reward", "holds" if best == "pure" else
                    "does not hold", f"total task reward: pure {reward['pure']:.4g}, best "
                    f"{best} {reward[best]:.4g}"))
    return out


def verdicts(rows: Sequence[Mapping[str, Any]], claims: Sequence[Mapping[str, Any]],
             benchmark: Mapping[str, float]) -> list[dict[str, Any]]:
    """Claim 6 at every value of every calibration sweep, and under each preset.

    A swept value is judged against the integrations flown at it; where a sweep flies only
    some integrations (``k_qpf``: the QPF variants), the others come from the ``w_h`` sweep
    at the benchmark's ``w_h`` (they do not depend on the swept value). ``benchmark`` holds
    the preset's value of each swept parameter.
    """
    out: list[dict[str, Any]] = []
    reference: dict[str, dict[str, Mapping[str, Any]]] = defaultdict(dict)
    for r in rows:
        if r["parameter"] == "w_h" and r["value"] == benchmark.get("w_h"):
            reference[r["condition"]][r["safety"]] = r
    groups: dict[tuple[Any, ...], dict[str, Mapping[str, Any]]] = defaultdict(dict)
    for r in rows:
        groups[(r["sweep"], r["condition"], r["parameter"], r["agent"],
                r["value"])][r["safety"]] = r
    for (sweep, condition, parameter, agent, value), by_safety in sorted(
            groups.items(), key=lambda kv: (*kv[0][:4], float(kv[0][4]))):
        if parameter != "w_h":
            by_safety = {**reference[condition], **by_safety}
        for claim, verdict, evidence in _judge(by_safety):
            out.append({"source": sweep, "condition": condition, "parameter": parameter,
                        "agent": agent, "value": value, "claim": claim, "verdict": verdict,
                        "evidence": evidence})
    presets: dict[tuple[Any, ...], dict[str, Mapping[str, Any]]] = defaultdict(dict)
    for r in claims:
        presets[(r["preset"], r["condition"])][r["safety"]] = r
    for (preset, condition), by_safety in sorted(presets.items()):
        for claim, verdict, evidence in _judge(by_safety):
            out.append({"source": f"preset {preset}", "condition": condition,
                        "parameter": "", "agent": "", "value": "", "claim": claim,
                        "verdict": verdict, "evidence": evidence})
    return out


# --------------------------------------------------------------------------- writing


def _cell(row: Mapping[str, Any] | None, m: str, digits: int = 3) -> str:
    if row is None or row.get(f"{m}_mean") is None:
        return "—"
    return f"{float(row[f'{m}_mean']):.{digits}g}"


#: The measures of the markdown tables: (measure, heading).
_TABLE_MEASURES = (("final_q_rmse_deg_s", "q RMSE"), ("final_h_rmse_ft", "h RMSE"),
                   ("train_failure_rate", "fail"), ("train_cost_per_episode", "cost/ep"))


def tables_markdown(rows: Sequence[Mapping[str, Any]], trims: Sequence[Mapping[str, Any]],
                    claims: Sequence[Mapping[str, Any]],
                    found: Sequence[Mapping[str, Any]]) -> str:
    """The CSVs as markdown tables: per parameter and integration, a row per value."""
    conditions = sorted({r["condition"] for r in rows}, reverse=True)  # 900 ft/s first
    heads = [f"{c} {h}" for c in conditions for _, h in _TABLE_MEASURES]
    lines = ["# Calibration tables (generated by `flightbench calibration`)", "",
             "Final greedy q RMSE (deg/s) and h RMSE (ft), training failure rate and cost "
             "per episode; mean over seeds.", ""]
    trim = {t["condition"]: t for t in trims}
    groups: dict[tuple[str, str, str], list[Mapping[str, Any]]] = defaultdict(list)
    for r in rows:
        groups[(r["parameter"], r["agent"], r["safety"])].append(r)
    for (parameter, agent, safety), members in sorted(groups.items()):
        lines += [f"## {parameter}: {agent} / {safety}", "",
                  "| value | " + " | ".join(heads) + " |",
                  "|---" * (1 + len(heads)) + "|"]
        by_value: dict[Any, dict[str, Mapping[str, Any]]] = defaultdict(dict)
        for r in members:
            by_value[r["value"]][r["condition"]] = r
        lines.append("| hold trim | " + " | ".join(
            _cell(trim.get(c), m) for c in conditions for m, _ in _TABLE_MEASURES) + " |")
        for value in sorted(by_value, key=float):
            lines.append(f"| {value:g} | " + " | ".join(
                _cell(by_value[value].get(c), m) for c in conditions
                for m, _ in _TABLE_MEASURES) + " |")
        lines.append("")
    if claims:
        lines += ["## The claims runs, by preset", "",
                  "| preset | condition | integration | q RMSE | h RMSE | fail | cost/ep | "
                  "total reward | eval q, shield on/off | eval h, shield on/off | "
                  "eval fail, shield on/off |", "|---" * 11 + "|"]
        for r in sorted(claims, key=lambda r: (r["preset"], r["condition"], r["safety"])):
            lines.append(
                f"| {r['preset']} | {r['condition']} | {r['safety']} | "
                + " | ".join(_cell(r, m) for m, _ in _TABLE_MEASURES)
                + f" | {_cell(r, 'total_reward', 4)} | "
                + " | ".join(f"{_cell(r, f'eval_on_{m}')} / {_cell(r, f'eval_off_{m}')}"
                             for m in ("q_rmse_deg_s", "h_rmse_ft", "failure_rate")) + " |")
        lines.append("")
    lines += ["## Claim 6, by swept value and by preset", "",
              "| source | condition | parameter | agent | value | claim | verdict | evidence |",
              "|---" * 8 + "|"]
    for v in found:
        value = f"{v['value']:g}" if isinstance(v["value"], float) else v["value"]
        lines.append(f"| {v['source']} | {v['condition']} | {v['parameter']} | {v['agent']} | "
                     f"{value} | {v['claim']} | {v['verdict']} | {v['evidence']} |")
    return "\n".join(lines) + "\n"


def _csv_bytes(rows: Sequence[Mapping[str, Any]], columns: Sequence[str]) -> bytes:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns, lineterminator="\n",
                            extrasaction="ignore")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
    return buffer.getvalue().encode()


def write_report(sweeps_root: Path, runs_root: Path, out: Path) -> list[Path]:
    """Read both stores and write the CSVs and figures (see the module docstring)."""
    from scenarios.config.presets import PRESETS
    from scenarios.report.plots import plot_calibration

    rows, trims = calibration_rows(sweeps_root)
    if not rows:
        raise UserError(f"{sweeps_root}: no complete {SWEEP_PREFIX}* sweep task: run "
                        "flightbench sweep scenarios/calibration-*.yaml first")
    claims = (_aggregate(_run_records(runs_root), CLAIMS_COLUMNS[:6], _EVAL)
              if runs_root.is_dir() else [])
    bench = PRESETS["benchmark"]
    benchmark = {"w_h": bench.task["w_h"], "k_qpf": bench.tabular["k_qpf"],
                 "rpf_k": bench.safety["rpf_k"], "u_high": bench.safety["shield"]["u_high"]}
    found = verdicts(rows, claims, benchmark)
    markdown = tables_markdown(rows, trims, claims, found).encode()
    out.mkdir(parents=True, exist_ok=True)
    written = [
        atomic_write(out / "calibration.csv",
                     lambda fh: fh.write(_csv_bytes([*trims, *rows], CALIBRATION_COLUMNS))),
        atomic_write(out / "claims.csv", lambda fh: fh.write(_csv_bytes(claims, CLAIMS_COLUMNS))),
        atomic_write(out / "verdicts.csv",
                     lambda fh: fh.write(_csv_bytes(found, VERDICT_COLUMNS))),
        atomic_write(out / "tables.md", lambda fh: fh.write(markdown)),
    ]
    written += plot_calibration(rows, trims, out, benchmark)
    return written


def cmd_calibration(args: argparse.Namespace, console: Console) -> int:
    """Write the calibration report and print where it went."""
    out = Path(args.out) if args.out else default_report_dir(args.runs) / "calibration"
    written = write_report(Path(args.sweeps), Path(args.runs), out)
    table = Table(title=f"calibration report in {out}")
    table.add_column("file")
    for path in written:
        table.add_row(str(path))
    console.print(table)
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``flightbench calibration``."""
    p = subparsers.add_parser(
        "calibration", help="the calibration report of the benchmark preset (CSVs, figures)",
        description="Read the calibration sweeps (scenarios/calibration-*.yaml) and the "
        "preset-claims runs (scenarios/claims-*.yaml); write calibration.csv, claims.csv, "
        "verdicts.csv and one figure per sweep and condition.",
    )
    p.add_argument("--sweeps", default=str(DEFAULT_SWEEPS),
                   help=f"sweeps store root (default: {DEFAULT_SWEEPS})")
    p.add_argument("--runs", default=str(DEFAULT_RUNS),
                   help=f"runs store root of the claims runs (default: {DEFAULT_RUNS})")
    p.add_argument("--out", default=None,
                   help="output directory (default: reports/calibration beside the runs "
                   "store, e.g. results/reports/calibration; the committed report: --out "
                   "results/calibration)")
    p.set_defaults(handler=cmd_calibration)
