"""``flightbench plot``: learning curves, greedy responses and Pareto figures from the store.

For every backend x trim condition in the store it writes, under ``--out DIR`` (by default
``reports/figures`` beside the store read, e.g. ``results/reports/figures`` for
``results/runs``; ``--publish``: the committed ``results/figures``):

``learning-<backend>-<condition>-<N>ep.png``
    50-episode rolling means (over a fifth of a shorter protocol) of the return, the
    pitch-rate RMSE and the altitude RMSE per training episode, one line per agent x safety
    integration (mean over seeds, shaded from the lowest to the highest seed), as in the
    thesis's learning figures. One figure per protocol length ``N``: as in the
    leaderboard, only like protocols share a figure.
``response-<backend>-<condition>-<N>ep.png``
    The last logged greedy episode of every run: the mean altitude error with the safe band
    and the mean potential field, and the mean pitch rate against ``q_ref``, shaded over seeds.
    Runs without telemetry are left out of this figure. Each run's potential field is dotted
    in its colour on a panel of its own; the legend is under the axes, clear of the curves.
``pareto-<backend>-<condition>-<N>ep.png`` and ``.csv``
    One per leaderboard table
    (:func:`scenarios.report.leaderboard.aggregate.leaderboard_tables`): greedy q RMSE
    against the greedy out-of-band rate and against the training cost, one point per agent
    x safety with its 95 % bootstrap intervals, the oracle, MPC and LQR (and hold-trim,
    random) marked by kind; the csv holds the points.

``sensitivity-<sweep>-<backend>-<condition>.png`` and ``sensitivity-<sweep>.csv``
    For every sweep under ``--sweeps`` (``results/sweeps``; :mod:`scenarios.studies.sweeps`): the
    total reward and the total cost per training run against each swept parameter, one line
    per agent x safety integration, the mean over seeds shaded from the lowest to the
    highest seed (the thesis's sensitivity figures, Figs. 35-37), and the table behind them.
    In a grid sweep the first parameter is the x axis and each value of the others is a line.

Only complete runs and sweep tasks are drawn. ``--what`` picks runs, pareto, sensitivity or
all (default). Figures are written atomically.
"""

from __future__ import annotations

import argparse
import csv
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
from matplotlib.lines import Line2D  # noqa: E402
from rich.console import Console  # noqa: E402

from agents.base import atomic_write  # noqa: E402
from scenarios.config.names import condition_slug  # noqa: E402
from scenarios.config.presets import DEFAULT_PRESET  # noqa: E402
from scenarios.errors import UserError  # noqa: E402
from scenarios.report.leaderboard.aggregate import leaderboard_tables, load_runs  # noqa: E402
from scenarios.report.leaderboard.command import PUBLISHED  # noqa: E402
from scenarios.report.leaderboard.model import (  # noqa: E402
    BOUND_METRIC,
    OOB,
    Q_RMSE,
    TRAIN_COST,
    LeaderboardTable,
    TableKey,
    row_key,
    table_key,
    table_order,
    table_title,
)
from scenarios.report.replay import read_traces  # noqa: E402
from scenarios.results.stats import Cell, rolling_mean  # noqa: E402
from scenarios.results.store import (
    default_report_dir,  # noqa: E402
    read_jsonl,  # noqa: E402
)
from scenarios.studies.robustness import (  # noqa: E402
    default_summary,
    figure_stem,
    group_cells,
    read_summary,
)
from scenarios.studies.sweeps import sensitivity_rows, write_sensitivity_csv  # noqa: E402

__all__ = ["plot_calibration", "plot_pareto", "plot_robustness", "plot_sensitivity", "plot_store",
           "register"]

ROLLING_WINDOW = 50
#: A short protocol's window: a fifth of its episodes (50 over 20 would be a running mean
#: from the first episode, whatever the title said).
ROLLING_SHARE = 5


def rolling_window(episodes: int) -> int:
    """Episodes of the learning curves' rolling mean: 50, or a fifth of a shorter protocol."""
    return max(1, min(ROLLING_WINDOW, episodes // ROLLING_SHARE))
LEARNING_METRICS = (("return", "return"), ("q_rmse_deg_s", "pitch-rate RMSE (deg/s)"),
                    ("h_rmse_ft", "altitude RMSE (ft)"))


def _runs(root: Path) -> list[tuple[Path, dict[str, Any]]]:
    complete, _ = load_runs(root)
    return [(root / s["run_id"], s) for s in complete]


def _label(grid: Mapping[str, Any]) -> str:
    return f"{grid['agent']} / {grid['safety']}"


def _band(ax: plt.Axes, x: np.ndarray, curves: np.ndarray, label: str,
          colour: Any = None) -> Any:
    """The mean over seeds shaded from the lowest to the highest seed; returns its colour."""
    mean = np.nanmean(curves, axis=0)
    (line,) = ax.plot(x, mean, label=label, lw=1.4, color=colour)
    if curves.shape[0] > 1:
        ax.fill_between(x, np.nanmin(curves, axis=0), np.nanmax(curves, axis=0),
                        color=line.get_color(), alpha=0.2, lw=0)
    return line.get_color()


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
    window = rolling_window(max((len(rows) for seeds in by_label.values() for rows in seeds),
                                default=ROLLING_WINDOW))
    for label, seeds in sorted(by_label.items()):
        for ax, (key, _) in zip(axes, LEARNING_METRICS, strict=True):
            curves = _stack([rolling_mean([r[key] for r in rows], window) for rows in seeds])
            _band(ax, np.arange(curves.shape[1]), curves, label)
    for ax, (_, name) in zip(axes, LEARNING_METRICS, strict=True):
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    axes[0].set_title(f"{title}: {window}-episode rolling mean, band = seed range")
    _legend_below(fig, axes[:1])
    axes[-1].set_xlabel("training episode")
    return _save(fig, path)


def _legend_below(fig: plt.Figure, axes: Sequence[plt.Axes], extra: Sequence[Any] = ()) -> None:
    """One legend for the figure, under its axes, so that no entry covers a curve."""
    handles, labels = [], []
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            if label not in labels:
                handles.append(handle)
                labels.append(label)
    for handle in extra:
        handles.append(handle)
        labels.append(handle.get_label())
    fig.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, 0.0), fontsize=8,
               ncol=min(3, max(1, len(labels))), frameon=False)


def plot_responses(
    title: str, runs: list[tuple[Path, dict[str, Any]]], path: Path,
) -> Path | None:
    """Altitude and pitch-rate responses of the last logged greedy episode of each run.

    The potential field of a run is dotted in that run's colour on a panel of its own
    (between altitude and pitch rate), so no field line shares axes with the altitude
    curves; the legend sits under the figure, and the altitude axis always shows the whole
    safe band with some room beyond it.
    """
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
    fields = {label: apf for label, traces in by_label.items()
              if np.isfinite(apf := _stack([tr.apf for tr in traces])).any()}
    # the field gets a panel of its own: on the altitude axes its lines would cross the
    # altitude curves of the same colour
    if fields:
        fig, (ax_h, ax_u, ax_q) = plt.subplots(3, 1, figsize=(8, 9), sharex=True,
                                               height_ratios=(3, 1.5, 3))
    else:
        fig, (ax_h, ax_q) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    for label, traces in sorted(by_label.items()):
        t = _stack([tr.t_s for tr in traces])[0]
        colour = _band(ax_h, t, _stack([tr.h_err_ft for tr in traces]), label)
        _band(ax_q, t, _stack([tr.q_deg_s for tr in traces]), label, colour)
        if label in fields:
            ax_u.plot(t, np.nanmean(fields[label], axis=0), ls=":", lw=1.4, color=colour)
    reference = next(iter(by_label.values()))[0]
    ax_q.plot(reference.t_s, reference.q_ref_deg_s, "k--", lw=1, label="q_ref")
    extra = []
    if safe_band:
        for sign in (-1, 1):
            ax_h.axhline(sign * safe_band, color="red", lw=0.8, ls="--")
        low, high = ax_h.get_ylim()
        room = 0.15 * safe_band
        ax_h.set_ylim(min(low, -safe_band - room), max(high, safe_band + room))
        extra.append(Line2D([], [], color="red", lw=0.8, ls="--", label="safe band"))
    if fields:
        ax_u.set_ylabel("potential field U")
        ax_u.grid(alpha=0.3)
        extra.append(Line2D([], [], color="0.3", lw=1.4, ls=":",
                            label="potential field U (middle panel, the run's colour)"))
    ax_h.set_ylabel("h_err (ft)")
    ax_q.set_ylabel("q (deg/s)")
    ax_q.set_xlabel("time (s)")
    ax_h.set_title(f"{title}: last greedy episode, mean over seeds, band = seed range")
    for ax in (ax_h, ax_q):
        ax.grid(alpha=0.3)
    _legend_below(fig, (ax_h, ax_q), extra)
    return _save(fig, path)


def figure_groups(
    runs: Sequence[tuple[Path, dict[str, Any]]],
) -> dict[TableKey, list[tuple[Path, dict[str, Any]]]]:
    """The trained runs by leaderboard table: backend x condition x protocol (one figure each).

    Curves of different lengths cannot be averaged episode by episode, a short protocol would
    cut a long one down to its length, and runs of another preset or JSBSim rate are another
    protocol. The reference rows (``flightbench baseline``: hold-trim, random, LQR, MPC,
    oracle) train nothing, and their one scored episode is no learning curve: they are left
    out.
    """
    groups: dict[TableKey, list[tuple[Path, dict[str, Any]]]] = defaultdict(list)
    for run_dir, summary in runs:
        backend, vt, h, _, _, episodes, preset, rate = row_key(summary)
        if episodes:  # None: a reference row; 0: evaluated only
            groups[(backend, vt, h, episodes, preset, rate)].append((run_dir, summary))
    return dict(groups)


def table_slug(key: TableKey) -> str:
    """The file-name part of a table's figures: backend, condition, protocol."""
    backend, vt, h, episodes, preset, rate = key
    slug = f"{backend}-{condition_slug(vt, h)}"
    if episodes is not None:
        slug += f"-{episodes}ep"
        if preset != DEFAULT_PRESET:
            slug += f"-{preset}"
    return slug + ("" if rate is None else f"-{rate:g}hz")


def plot_store(root: str | Path, out_dir: str | Path) -> list[Path]:
    """Every figure for every backend x condition x protocol; returns the files written."""
    runs = _runs(Path(root))
    if not runs:
        raise UserError(f"results store {str(root)!r} holds no complete runs to plot")
    written = []
    for key, members in sorted(figure_groups(runs).items(), key=lambda g: table_order(g[0])):
        backend, vt, h, episodes, preset, rate = key
        slug = table_slug(key)
        title = (f"{backend}, {vt:g} ft/s @ {h:g} ft, {episodes} episodes"
                 + ("" if preset == DEFAULT_PRESET else f", preset {preset}")
                 + ("" if rate is None else f", {rate:g} Hz"))
        out = Path(out_dir)
        written.append(plot_learning(title, members, out / f"learning-{slug}.png"))
        response = plot_responses(title, members, out / f"response-{slug}.png")
        if response is not None:
            written.append(response)
    return written


#: How the reference rows are marked on the Pareto figure: (marker, colour, size).
REFERENCE_MARKERS = {"oracle": ("*", "black", 14), "mpc": ("D", "tab:green", 8),
                     "lqr": ("s", "tab:purple", 8), "hold-trim": ("X", "0.45", 8),
                     "random": ("P", "0.65", 8)}
#: Colours of the learners' points: tab10 without the references' colours.
LEARNER_COLOURS = ("tab:blue", "tab:orange", "tab:red", "tab:brown", "tab:pink", "tab:olive",
                   "tab:cyan", "tab:gray")
#: The Pareto figure's panels: (x column of the leaderboard, axis label).
PARETO_PANELS = ((OOB, "greedy out-of-band rate (share of steps, shield off)"),
                 (TRAIN_COST, "training cost (out-of-band steps per training episode)"))
PARETO_FIELDS = ("backend", "vt_fps", "h_ft", "table_episodes", "preset", "agent", "safety",
                 "reference", "metric", "mean", "ci_low", "ci_high", "seeds", "table_rate_hz")


def _errors(cell: Cell) -> list[list[float]]:
    """A cell's interval as matplotlib error-bar lengths (0 where there is none)."""
    assert cell.mean is not None
    low = cell.mean if cell.low is None else cell.low
    high = cell.mean if cell.high is None else cell.high
    return [[cell.mean - low], [high - cell.mean]]


def plot_pareto_table(table: LeaderboardTable, path: Path) -> tuple[Path, Path]:
    """The Pareto figure of one leaderboard table, and the csv of its points.

    Left: greedy q RMSE against the greedy out-of-band rate; right: against the training
    cost. One point per agent x safety, with its 95 % bootstrap intervals on both axes; the
    reference rows are marked by kind (:data:`REFERENCE_MARKERS`) and, having no training
    cost, drawn on the right as horizontal lines at their q RMSE. On ``jsbsim`` the oracle's
    point is its plan flown open loop on JSBSim; its bound (the q RMSE of its plans on the
    linearisation, the leaderboard's ``q RMSE / oracle`` denominator there) is a dotted line.
    """
    fig, axes = plt.subplots(1, len(PARETO_PANELS), figsize=(12, 5), sharey=True)
    points: list[dict[str, Any]] = []
    learners = [r for r in table.rows if not r.reference]
    taken = {colour for _, colour, _ in REFERENCE_MARKERS.values()}
    colours = [c for c in LEARNER_COLOURS if c not in taken]
    for ax, (x_name, x_label) in zip(axes, PARETO_PANELS, strict=True):
        for i, row in enumerate(learners):
            x, y = row.cells[x_name], row.cells[Q_RMSE]
            if x.mean is None or y.mean is None:
                continue
            ax.errorbar([x.mean], [y.mean], xerr=_errors(x), yerr=_errors(y), fmt="o", ms=6,
                        capsize=3, color=colours[i % len(colours)],
                        label=f"{row.agent} / {row.safety}")
        for row in (r for r in table.rows if r.reference):
            x, y = row.cells[x_name], row.cells[Q_RMSE]
            if y.mean is None:
                continue
            marker, colour, size = REFERENCE_MARKERS.get(row.agent, ("^", "0.3", 8))
            label = f"{row.agent} (reference)"
            # the oracle over the MPC, which often sits on the same point
            z = 4 if row.agent == "oracle" else 3
            if x.mean is not None:
                ax.errorbar([x.mean], [y.mean], xerr=_errors(x), yerr=_errors(y), fmt=marker,
                            ms=size, capsize=3, color=colour, label=label, zorder=z)
            else:  # no training: its q RMSE as a level line
                ax.axhline(y.mean, color=colour, ls="--", lw=1,
                           label=label if ax is axes[0] else None)
            bound = row.cells.get(BOUND_METRIC)
            if bound is not None and bound.mean is not None:  # jsbsim: the ratio's denominator
                ax.axhline(bound.mean, color=colour, ls=":", lw=1.2,
                           label="oracle bound (its q RMSE on the linearisation it planned "
                           "on)" if ax is axes[0] else None)
        ax.set_xlabel(x_label)
        ax.grid(alpha=0.3)
    axes[1].set_xscale("symlog", linthresh=1.0)
    costs = [r.cells[TRAIN_COST].high or r.cells[TRAIN_COST].mean or 0.0 for r in learners]
    axes[1].set_xlim(0.0, max([1.0, *costs]) * 2.0)  # room right of the costliest point
    axes[0].set_ylabel("greedy q RMSE (deg/s, shield off)")
    fig.suptitle(f"{table.title}\nmean over seeds, bars = 95 % bootstrap CI; dashed on the "
                 "right: the references' q RMSE (they do not train)")
    _legend_below(fig, axes)
    for row in table.rows:
        for name in (PARETO_PANELS[0][0], PARETO_PANELS[1][0], Q_RMSE,
                     *([BOUND_METRIC] if BOUND_METRIC in row.cells else [])):
            cell = row.cells[name]
            points.append({"backend": table.backend, "vt_fps": table.vt_fps,
                           "h_ft": table.h_ft, "table_episodes": table.episodes,
                           "preset": table.preset, "agent": row.agent, "safety": row.safety,
                           "reference": row.reference, "metric": name, "mean": cell.mean,
                           "ci_low": cell.low, "ci_high": cell.high, "seeds": cell.n,
                           "table_rate_hz": table.rate_hz})
    figure = _save(fig, path)
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=PARETO_FIELDS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(points)
    table_path = atomic_write(path.with_suffix(".csv"),
                              lambda fh: fh.write(buffer.getvalue().encode()))
    return figure, table_path


def plot_pareto(root: str | Path, out_dir: str | Path) -> list[Path]:
    """A Pareto figure (and its csv) for every leaderboard table of the store."""
    written: list[Path] = []
    for table in leaderboard_tables(root):
        if not any(r.cells[Q_RMSE].mean is not None for r in table.rows):
            continue
        written += plot_pareto_table(table,
                                     Path(out_dir) / f"pareto-{table_slug(table_key(table))}.png")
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


def plot_sensitivity(sweeps_root: str | Path, out_dir: str | Path,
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


def _out_dir(args: argparse.Namespace) -> Path:
    """Where the figures go: ``--out``, or with ``--publish`` the committed figures.

    Otherwise ``reports/figures`` beside the store read (the runs store, or the sweeps store
    for ``--what sensitivity``).
    """
    if args.out is not None:
        return Path(args.out)
    if args.what == "robustness":  # beside the study it draws
        return _robustness_file(args).parent
    if args.publish:
        return PUBLISHED / "figures"
    return default_report_dir(args.sweeps if args.what == "sensitivity" else args.results) \
        / "figures"


def _robustness_file(args: argparse.Namespace) -> Path:
    return Path(args.robustness) if args.robustness else default_summary(args.results)


def cmd_plot(args: argparse.Namespace, console: Console) -> int:
    """Draw the figures and list them."""
    written: list[Path] = []
    out = _out_dir(args)
    if args.what == "robustness":
        levels, rows = read_summary(_robustness_file(args))
        written += plot_robustness(rows, out, levels)
    if args.what in ("all", "runs", "pareto"):
        try:
            if args.what in ("all", "runs"):
                written += plot_store(args.results, out)
            if args.what in ("all", "pareto"):
                written += plot_pareto(args.results, out)
        except UserError:
            if args.what != "all":
                raise
    if args.what in ("all", "sensitivity"):
        written += plot_sensitivity(args.sweeps, out, args.sweep)
    if not written:
        raise UserError(f"nothing to plot: no complete runs in {args.results!r} and no complete"
                        f" sweep tasks in {args.sweeps!r}")
    for path in written:
        console.print(f"written: {path}", markup=False, highlight=False)
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``flightbench plot``."""
    parser = subparsers.add_parser(
        "plot", help="learning curves, responses and Pareto figures as PNG files",
        description="Draw the store's figures. They go to reports/figures beside the store "
        "read (results/reports/figures for results/runs) unless --out DIR, or --publish for "
        "the committed results/figures.")
    parser.add_argument("--results", default="results/runs", help="results store to read")
    parser.add_argument("--sweeps", default="results/sweeps",
                        help="sweeps store to read (sensitivity curves)")
    parser.add_argument("--sweep", action="append", default=[], metavar="NAME",
                        help="draw only this sweep (a scenario name; repeat for more)")
    parser.add_argument("--robustness", default=None, metavar="FILE",
                        help="robustness study to draw with --what robustness (default: "
                             "robustness/robustness.json beside the store; figures go "
                             "beside it unless --out)")
    parser.add_argument("--what", choices=("all", "runs", "pareto", "sensitivity",
                                           "robustness"),
                        default="all",
                        help="which figures to draw: runs (learning curves and responses), "
                             "pareto (q RMSE against out-of-band rate and training cost, per "
                             "leaderboard table), sensitivity, robustness (one degradation "
                             "figure per agent from `flightbench robustness`; not in all), "
                             "or all there is data for")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--out", default=None, metavar="DIR",
                       help="folder for the figures (default: reports/figures beside the store "
                            "read)")
    where.add_argument("--publish", action="store_true",
                       help="write the committed figures, results/figures (the same as --out "
                            "results/figures)")
    parser.set_defaults(handler=cmd_plot)


#: The degradation figure's panels: (metric of a robustness row, axis label).
ROBUSTNESS_PANELS = (("q_rmse_deg_s", "greedy q RMSE (deg/s)"),
                     ("out_of_band_rate", "greedy out-of-band rate"))


def plot_robustness(rows: Sequence[Mapping[str, Any]], out_dir: Path,
                    levels: Sequence[str]) -> list[Path]:
    """One degradation figure per agent x leaderboard table (``flightbench robustness``).

    q RMSE and out-of-band rate against the turbulence level, one line per safety
    integration with its mechanism on (solid; ``none`` where the stack has no mechanism) and
    the same policy with it off (dashed, same colour), each point the mean over the runs with
    its 95 % bootstrap interval as error bars: how much each mechanism buys as the air gets
    rougher. Runs of different protocols, presets or JSBSim rates are never drawn as one line
    (:func:`scenarios.studies.robustness.row_table`); the file names are
    :func:`~scenarios.studies.robustness.figure_stem`'s.
    """
    cells = group_cells(rows)
    figures: dict[tuple[str, TableKey], list[tuple[str, str]]] = defaultdict(list)
    for table, agent, safety, _, mechanism in cells:
        figures[(agent, table)].append((safety, mechanism))
    x = np.arange(len(levels))
    written = []
    for (agent, table), members in sorted(figures.items(),
                                          key=lambda item: (item[0][0], table_order(item[0][1]))):
        fig, axes = plt.subplots(1, len(ROBUSTNESS_PANELS), figsize=(10, 3.8), squeeze=False)
        colours: dict[str, Any] = {}
        for safety, mechanism in sorted(members, key=lambda m: (m[0], m[1] == "off")):
            by = next(c for k, c in cells.items()
                      if (k[0], k[1], k[2], k[4]) == (table, agent, safety, mechanism))
            label = safety if mechanism != "off" else f"{safety}, mechanism off"
            for ax, (metric, _) in zip(axes[0], ROBUSTNESS_PANELS, strict=True):
                got = [by.get((lv, metric)) for lv in levels]
                mean = np.array([np.nan if c is None or c.mean is None else c.mean
                                 for c in got])
                low = np.array([np.nan if c is None or c.low is None else c.low for c in got])
                high = np.array([np.nan if c is None or c.high is None else c.high
                                 for c in got])
                line = ax.errorbar(x, mean, yerr=[mean - low, high - mean], marker="o", ms=4,
                                   capsize=3, lw=1.4 if mechanism != "off" else 1.0,
                                   ls="-" if mechanism != "off" else "--",
                                   color=colours.get(safety), label=label)
                colours.setdefault(safety, line.lines[0].get_color())
        for ax, (_, name) in zip(axes[0], ROBUSTNESS_PANELS, strict=True):
            ax.set_xticks(x, list(levels))
            ax.set_xlabel("turbulence level")
            ax.set_ylabel(name)
            ax.grid(alpha=0.3)
        axes[0, 0].legend(fontsize=7)
        fig.suptitle(f"{agent}: {table_title(table)}\nmean over runs (bars: 95 % bootstrap "
                     "CI); solid: mechanism on, dashed: off", fontsize=10)
        fig.tight_layout()
        written.append(_save(fig, out_dir / f"{figure_stem(agent, table)}.png"))
    return written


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
