"""``flightbench plot``: learning curves and greedy responses from the results store.

For every backend x trim condition in the store it writes, under ``--out`` (``results/figures``
by default):

``learning-<backend>-<condition>-<N>ep.png``
    50-episode rolling means of the return, the pitch-rate RMSE and the altitude RMSE per
    training episode, one line per agent x safety integration (mean over seeds, shaded from
    the lowest to the highest seed), as in the thesis's learning figures. One figure per
    protocol length ``N``: as in the leaderboard, only like protocols share a figure.
``response-<backend>-<condition>-<N>ep.png``
    The last logged greedy episode of every run: the mean altitude error with the safe band
    and the mean potential field, and the mean pitch rate against ``q_ref``, shaded over seeds.
    Runs without telemetry are left out of this figure.

``sensitivity-<sweep>-<backend>-<condition>.png`` and ``sensitivity-<sweep>.csv``
    For every sweep under ``--sweeps`` (``results/sweeps``; :mod:`scenarios.studies.sweeps`): the
    total reward and the total cost per training run against each swept parameter, one line
    per agent x safety integration, the mean over seeds shaded from the lowest to the
    highest seed (the thesis's sensitivity figures, Figs. 35-37), and the table behind them.
    In a grid sweep the first parameter is the x axis and each value of the others is a line.

Only complete runs and sweep tasks are drawn. ``--what`` picks runs, sensitivity or all
(default). Figures are written atomically.
"""

from __future__ import annotations

import argparse
import io
import json
from collections import defaultdict
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from rich.console import Console  # noqa: E402

from agents.base import atomic_write  # noqa: E402
from scenarios.errors import UserError  # noqa: E402
from scenarios.report.leaderboard import load_runs, training_episodes  # noqa: E402
from scenarios.report.replay import read_traces  # noqa: E402
from scenarios.results.stats import rolling_mean  # noqa: E402
from scenarios.results.store import read_jsonl  # noqa: E402
from scenarios.studies.sweeps import sensitivity_rows, write_sensitivity_csv  # noqa: E402

__all__ = ["plot_calibration", "plot_sensitivity", "plot_store", "register"]

DEFAULT_OUT = Path("results/figures")
ROLLING_WINDOW = 50
LEARNING_METRICS = (("return", "return"), ("q_rmse_deg_s", "pitch-rate RMSE (deg/s)"),
                    ("h_rmse_ft", "altitude RMSE (ft)"))


def _runs(root: Path) -> list[tuple[Path, dict[str, Any]]]:
    complete, _ = load_runs(root)
    return [(root / s["run_id"], s) for s in complete]


def _label(grid: Mapping[str, Any]) -> str:
    return f"{grid['agent']} / {grid['safety']}"


def _band(ax: plt.Axes, x: np.ndarray, curves: np.ndarray, label: str) -> None:
    mean = np.nanmean(curves, axis=0)
    (line,) = ax.plot(x, mean, label=label, lw=1.4)
    if curves.shape[0] > 1:
        ax.fill_between(x, np.nanmin(curves, axis=0), np.nanmax(curves, axis=0),
                        color=line.get_color(), alpha=0.2, lw=0)


def _save(fig: plt.Figure, path: Path) -> Path:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write(path, lambda fh: fh.write(buffer.getvalue()))


def _stack(series: list[np.ndarray]) -> np.ndarray:
    """Equal-length rows (the shortest wins), so seeds can be averaged step by step."""
    length = min(len(s) for s in series)
    return np.array([s[:length] for s in series])


def plot_learning(title: str, runs: list[tuple[Path, dict[str, Any]]], path: Path) -> Path:
    """The rolling-mean learning curves of one backend x condition."""
    by_label: dict[str, list[list[dict[str, Any]]]] = defaultdict(list)
    for run_dir, summary in runs:
        rows = [r for r in read_jsonl(run_dir / "episodes.jsonl") if r.get("phase") == "train"]
        if rows:
            by_label[_label(summary["grid"])].append(rows)
    fig, axes = plt.subplots(len(LEARNING_METRICS), 1, figsize=(8, 8), sharex=True)
    for label, seeds in sorted(by_label.items()):
        for ax, (key, _) in zip(axes, LEARNING_METRICS, strict=True):
            curves = _stack([rolling_mean([r[key] for r in rows], ROLLING_WINDOW)
                             for rows in seeds])
            _band(ax, np.arange(curves.shape[1]), curves, label)
    for ax, (_, name) in zip(axes, LEARNING_METRICS, strict=True):
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    axes[0].set_title(f"{title}: {ROLLING_WINDOW}-episode rolling mean, band = seed range")
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("training episode")
    return _save(fig, path)


def plot_responses(
    title: str, runs: list[tuple[Path, dict[str, Any]]], path: Path,
) -> Path | None:
    """Altitude and pitch-rate responses of the last logged greedy episode of each run."""
    by_label: dict[str, list[Any]] = defaultdict(list)
    safe_band = None
    for run_dir, summary in runs:
        telemetry = run_dir / "telemetry.mcap"
        if not telemetry.exists():
            continue
        greedy = [t for t in read_traces(telemetry) if t.greedy]
        if greedy:
            by_label[_label(summary["grid"])].append(greedy[-1])
            safe_band = (summary.get("config") or {}).get("task", {}).get("safe_band_ft")
    if not by_label:
        return None
    fig, (ax_h, ax_q) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    ax_u = ax_h.twinx()
    for label, traces in sorted(by_label.items()):
        t = _stack([tr.t_s for tr in traces])[0]
        _band(ax_h, t, _stack([tr.h_err_ft for tr in traces]), label)
        _band(ax_q, t, _stack([tr.q_deg_s for tr in traces]), label)
        apf = _stack([tr.apf for tr in traces])
        if np.isfinite(apf).any():
            ax_u.plot(t, np.nanmean(apf, axis=0), ls=":", lw=1, alpha=0.7)
    reference = next(iter(by_label.values()))[0]
    ax_q.plot(reference.t_s, reference.q_ref_deg_s, "k--", lw=1, label="q_ref")
    if safe_band:
        for sign in (-1, 1):
            ax_h.axhline(sign * safe_band, color="red", lw=0.8, ls="--")
    ax_h.set_ylabel("h_err (ft); red: safe band")
    ax_u.set_ylabel("potential field U (dotted)")
    ax_q.set_ylabel("q (deg/s)")
    ax_q.set_xlabel("time (s)")
    ax_h.set_title(f"{title}: last greedy episode, mean over seeds, band = seed range")
    ax_h.legend(fontsize=8)
    ax_q.legend(fontsize=8)
    for ax in (ax_h, ax_q):
        ax.grid(alpha=0.3)
    return _save(fig, path)


def figure_groups(
    runs: Sequence[tuple[Path, dict[str, Any]]],
) -> dict[tuple[str, float, float, int], list[tuple[Path, dict[str, Any]]]]:
    """The trained runs by backend x condition x protocol length (one figure each).

    Curves of different lengths cannot be averaged episode by episode, and a short protocol
    would cut a long one down to its length; runs that train nothing (the LQR rows) have
    no curve and are left out.
    """
    groups: dict[tuple[str, float, float, int], list[tuple[Path, dict[str, Any]]]] = (
        defaultdict(list))
    for run_dir, summary in runs:
        grid, episodes = summary["grid"], training_episodes(summary)
        if episodes:
            groups[(grid["backend"], float(grid["vt_fps"]), float(grid["h_ft"]), episodes)].append(
                (run_dir, summary))
    return dict(groups)


def plot_store(root: str | Path, out_dir: str | Path = DEFAULT_OUT) -> list[Path]:
    """Every figure for every backend x condition x protocol; returns the files written."""
    runs = _runs(Path(root))
    if not runs:
        raise UserError(f"results store {str(root)!r} holds no complete runs to plot")
    written = []
    for (backend, vt, h, episodes), members in sorted(figure_groups(runs).items()):
        slug = f"{backend}-vt{vt:g}-h{h:g}-{episodes}ep"
        title = f"{backend}, {vt:g} ft/s @ {h:g} ft, {episodes} episodes"
        out = Path(out_dir)
        written.append(plot_learning(title, members, out / f"learning-{slug}.png"))
        response = plot_responses(title, members, out / f"response-{slug}.png")
        if response is not None:
            written.append(response)
    return written


SENSITIVITY_METRICS = (("total_reward", "total reward per run"),
                       ("total_cost", "total cost per run (steps outside the band)"))


def _curve_label(row: Mapping[str, Any], x_name: str) -> str:
    others = ", ".join(f"{k}={v:g}" for k, v in row["point"].items() if k != x_name)
    return f"{row['agent']} / {row['safety']}" + (f" ({others})" if others else "")


def plot_sensitivity_figure(
    title: str, rows: Sequence[Mapping[str, Any]], path: Path, order: Sequence[str] = (),
) -> Path:
    """One sweep x backend x condition: a column per swept parameter, a row per metric."""
    parameters = list(dict.fromkeys(r["parameter"] for r in rows))
    parameters.sort(key=lambda p: order.index(p) if p in order else len(order))
    fig, axes = plt.subplots(len(SENSITIVITY_METRICS), len(parameters),
                             figsize=(4.6 * len(parameters), 6.5), squeeze=False)
    for col, parameter in enumerate(parameters):
        members = [r for r in rows if r["parameter"] == parameter]
        x_name = next(iter(members[0]["point"]))
        curves: dict[str, list[Mapping[str, Any]]] = defaultdict(list)
        for r in members:
            curves[_curve_label(r, x_name)].append(r)
        for label, points in sorted(curves.items()):
            points = sorted(points, key=lambda r: r["point"][x_name])
            x = np.array([r["point"][x_name] for r in points])
            for row, (key, _) in enumerate(SENSITIVITY_METRICS):
                ax = axes[row, col]
                mean = np.array([r[f"{key}_mean"] for r in points], dtype=float)
                (line,) = ax.plot(x, mean, marker=".", lw=1.3, label=label)
                if key == "total_reward":
                    low = [r["total_reward_min"] for r in points]
                    high = [r["total_reward_max"] for r in points]
                else:
                    std = np.array([r[f"{key}_std"] for r in points], dtype=float)
                    low, high = mean - std, mean + std
                ax.fill_between(x, low, high, color=line.get_color(), alpha=0.18, lw=0)
        for row, (_, name) in enumerate(SENSITIVITY_METRICS):
            axes[row, col].grid(alpha=0.3)
            axes[row, 0].set_ylabel(name)
        axes[-1, col].set_xlabel(x_name)
        axes[0, col].set_title(parameter if parameter == x_name else f"{parameter}: {x_name}")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"{title}: mean over seeds; band: reward seed range, cost ±1 std")
    return _save(fig, path)


def plot_sensitivity(sweeps_root: str | Path, out_dir: str | Path = DEFAULT_OUT,
                     names: Sequence[str] = ()) -> list[Path]:
    """The sensitivity figures and tables of every sweep under ``sweeps_root``.

    ``names`` keeps only the sweeps of those scenario names (all of them when empty), so that
    the calibration sweeps, reported by ``flightbench calibration``, stay out of a
    sensitivity folder.
    """
    root, out, written = Path(sweeps_root), Path(out_dir), []
    for sweep_dir in sorted(p for p in root.iterdir() if p.is_dir()) if root.is_dir() else ():
        if names and sweep_dir.name not in names:
            continue
        rows = sensitivity_rows(sweep_dir)
        if not rows:
            continue
        plan = sweep_dir / "sweep.json"
        order = [p["name"] for p in json.loads(plan.read_text())["sweep"]["parameters"]] \
            if plan.exists() else []
        groups: dict[tuple[str, str], list[Mapping[str, Any]]] = defaultdict(list)
        for r in rows:
            groups[(r["backend"], r["condition"])].append(r)
        for (backend, condition), members in sorted(groups.items()):
            slug = f"{sweep_dir.name}-{backend}-{condition}"
            written.append(plot_sensitivity_figure(
                f"{sweep_dir.name}, {backend}, {condition}", members,
                out / f"sensitivity-{slug}.png", order))
        out.mkdir(parents=True, exist_ok=True)
        written.append(write_sensitivity_csv(rows, out / f"sensitivity-{sweep_dir.name}.csv"))
    return written


def cmd_plot(args: argparse.Namespace, console: Console) -> int:
    """Draw the figures and list them."""
    written: list[Path] = []
    if args.what in ("all", "runs"):
        try:
            written += plot_store(args.results, args.out)
        except UserError:
            if args.what == "runs":
                raise
    if args.what in ("all", "sensitivity"):
        written += plot_sensitivity(args.sweeps, args.out, args.sweep)
    if not written:
        raise UserError(f"nothing to plot: no complete runs in {args.results!r} and no complete"
                        f" sweep tasks in {args.sweeps!r}")
    for path in written:
        console.print(f"written: {path}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``flightbench plot``."""
    parser = subparsers.add_parser("plot", help="learning curves and responses as PNG files")
    parser.add_argument("--results", default="results/runs", help="results store to read")
    parser.add_argument("--sweeps", default="results/sweeps",
                        help="sweeps store to read (sensitivity curves)")
    parser.add_argument("--sweep", action="append", default=[], metavar="NAME",
                        help="draw only this sweep (a scenario name; repeat for more)")
    parser.add_argument("--what", choices=("all", "runs", "sensitivity"), default="all",
                        help="which figures to draw (default: all there is data for)")
    parser.add_argument("--out", default=str(DEFAULT_OUT), help="folder for the figures")
    parser.set_defaults(handler=cmd_plot)


#: The calibration figure's panels: (column of scenarios.studies.calibration, axis label).
CALIBRATION_PANELS = (("final_q_rmse_deg_s", "final greedy q RMSE (deg/s)"),
                      ("final_h_rmse_ft", "final greedy h RMSE (ft)"),
                      ("train_failure_rate", "training failure rate"),
                      ("final_return", "final greedy return (task)"))


def plot_calibration(
    rows: Sequence[Mapping[str, Any]], trims: Sequence[Mapping[str, Any]], out_dir: Path,
    benchmark: Mapping[str, float],
) -> list[Path]:
    """One figure per calibration sweep x parameter x condition (``flightbench calibration``).

    Each panel is a measure against the swept value on a log x axis (symmetric-log where
    the grid holds 0), the return on a symmetric-log y axis, one line per integration with
    its 95 % interval where the CSV has one, holding trim as a dashed line and the
    benchmark's value as a dotted one.
    """
    groups: dict[tuple[str, str, str], list[Mapping[str, Any]]] = defaultdict(list)
    for r in rows:
        groups[(r["sweep"], r["parameter"], r["condition"])].append(r)
    trim_by_condition = {t["condition"]: t for t in trims}
    written = []
    for (sweep, parameter, condition), members in sorted(groups.items()):
        fig, axes = plt.subplots(1, len(CALIBRATION_PANELS), figsize=(17, 3.8), squeeze=False)
        values = sorted({float(r["value"]) for r in members})
        positive = [v for v in values if v > 0]
        for safety in sorted({r["safety"] for r in members}):
            points = sorted((r for r in members if r["safety"] == safety),
                            key=lambda r: float(r["value"]))
            x = np.array([float(r["value"]) for r in points])
            for ax, (key, _) in zip(axes[0], CALIBRATION_PANELS, strict=True):
                mean = np.array([r[f"{key}_mean"] for r in points], dtype=float)
                (line,) = ax.plot(x, mean, marker=".", lw=1.3, label=safety)
                if f"{key}_low" in points[0]:
                    low = np.array([r[f"{key}_low"] for r in points], dtype=float)
                    high = np.array([r[f"{key}_high"] for r in points], dtype=float)
                    ax.fill_between(x, low, high, color=line.get_color(), alpha=0.15, lw=0)
        trim = trim_by_condition.get(condition)
        for ax, (key, name) in zip(axes[0], CALIBRATION_PANELS, strict=True):
            if trim is not None and key != "final_return":  # the return depends on the task
                ax.axhline(trim[f"{key}_mean"], color="k", ls="--", lw=1, label="hold trim")
            if parameter in benchmark:
                ax.axvline(benchmark[parameter], color="0.4", ls=":", lw=1)
            if len(positive) < len(values):  # a 0 among log-spaced values: linear below
                ax.set_xscale("symlog", linthresh=min(positive) if positive else 1.0)
                ax.set_xlim(left=0.0)
            else:
                ax.set_xscale("log")
            if key == "final_return":
                ax.set_yscale("symlog", linthresh=10.0)
            ax.set_xlabel(parameter)
            ax.set_ylabel(name)
            ax.grid(alpha=0.3)
        axes[0, 0].legend(fontsize=7)
        fig.suptitle(f"{sweep}, {condition}: mean over seeds (band: 95 % bootstrap CI); "
                     "dashed: holding trim; dotted: the benchmark preset")
        fig.tight_layout()
        written.append(_save(fig, out_dir / f"calibration-{parameter}-{condition}.png"))
    return written
