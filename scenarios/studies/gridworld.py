"""The gridworld study of the thesis (SPEC §6, chapter 4): comparisons and sensitivity sweep.

A study file (``scenarios/gridworld/*.yaml``) names a map, a hyperparameter point, seeds and
the algorithms to compare. Every learner of a study runs in one
:class:`~agents.tabular.mdp_lockstep.LockstepMDP` batch over the env's tables (bit-equal to
:class:`~agents.tabular.TabularAgent` on the Gymnasium env), so a 20-seed comparison takes
well under a second and the sensitivity sweep (3 parameters x 99 values x 6 algorithms x
5 seeds) is one process.

``kind: comparison`` writes, under ``OUT/<name>/``: ``results.json`` (per-algorithm numbers,
mean over seeds with 95 % bootstrap CIs), ``config.json`` (the resolved study), and the
figures ``terminations.png`` (goal / collision / exhaustion share per episode),
``rewards.png`` and ``steps.png`` (10-episode rolling means) and ``heatmaps.png`` (state
visits over the map). ``kind: sensitivity`` writes ``sensitivity.json``,
``sensitivity_reward.png`` and ``sensitivity_steps.png`` (reward and steps per run against
α, γ and ε), with its wall time. Every call also draws the map with its field,
``OUT/map_<map name>.png``.

Rewards in the outputs are the env's own (``-1`` a step, ``+100`` goal, ``-100``
collision), also for RPF, whose learner sees the shaped reward: that keeps the algorithms
on one scale.

Study files are described and validated in :mod:`scenarios.config.gridworld`.
"""

from __future__ import annotations

import argparse
import io
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agents.base import atomic_write
from agents.tabular import TabularConfig
from agents.tabular.mdp_lockstep import BatchHistory, LockstepMDP
from envs.gridworld import TERMINATIONS, GridMap, GridworldEnv, load_map
from envs.wrappers.stack import WrapperStack
from scenarios.config.gridworld import STUDIES, Algorithm, StudyConfig, load_study
from scenarios.config.preflight import check_names, check_results_root
from scenarios.results import store
from scenarios.results.jsonio import write_json
from scenarios.results.provenance import collect as provenance
from scenarios.results.stats import bootstrap_ci, rolling_mean
from scenarios.results.store import default_report_dir

__all__ = [
    "register",
    "run_comparison",
    "run_sensitivity",
    "run_study",
]

#: Beside the default store's other reports (not committed); the committed study is
#: ``--out results/gridworld``.
DEFAULT_OUT = default_report_dir(store.DEFAULT_ROOT) / "gridworld"
ROLLING = 10

# ----------------------------------------------------------------------------- running


def _env(study: StudyConfig) -> GridworldEnv:
    return GridworldEnv(study.map_path, max_steps=study.max_steps)


def train_batch(
    study: StudyConfig, points: Sequence[tuple[Algorithm, Mapping[str, float]]]
) -> tuple[BatchHistory, list[int]]:
    """One lock-step batch: every (algorithm, hyper point) x every seed.

    Returns the history and, per point, the learner index of its first seed (the point's
    other seeds follow it).
    """
    env = _env(study)
    configs: list[TabularConfig] = []
    stacks: list[WrapperStack] = []
    seeds: list[int] = []
    first: list[int] = []
    for algorithm, hyper in points:
        first.append(len(seeds))
        cfg = algorithm.tabular(**hyper)
        for seed in study.seeds:
            configs.append(cfg)
            stacks.append(algorithm.stack)
            seeds.append(seed)
    learners = LockstepMDP(env.mdp, configs, seeds, stacks)
    return learners.train(study.schedule), first


def _cell(values: Sequence[float]) -> dict[str, Any]:
    c = bootstrap_ci(list(map(float, values)))
    return {"mean": c.mean, "ci95": [c.low, c.high], "n": c.n}


def _first_streak(goal: np.ndarray, length: int) -> int | None:
    """First episode of the first run of ``length`` consecutive goals (``None``: never)."""
    run = 0
    for e, hit in enumerate(goal):
        run = run + 1 if hit else 0
        if run == length:
            return e - length + 1
    return None


def summarise(study: StudyConfig, history: BatchHistory, rows: slice) -> dict[str, Any]:
    """The numbers of one algorithm (its seeds are ``rows`` of ``history``)."""
    term = history.termination[rows]
    raw = history.raw_return[rows]
    length = history.length[rows]
    greedy = history.greedy
    train = ~greedy
    after = np.arange(term.shape[1]) >= study.collisions_after
    collisions = term == 2
    last_collision = [int(np.flatnonzero(c)[-1]) if c.any() else None for c in collisions]
    goal_greedy = (term == 1) & greedy[None, :]
    greedy_lengths = [float(length[i, goal_greedy[i]].mean()) if goal_greedy[i].any() else None
                      for i in range(term.shape[0])]
    streaks = [_first_streak(t == 1, 10) for t in term]
    counts = {name: _cell((term[:, train] == code).sum(axis=1))
              for code, name in enumerate(TERMINATIONS, start=1)}
    return {
        "terminations_training": counts,
        "collisions_total": _cell(collisions.sum(axis=1)),
        f"collisions_after_episode_{study.collisions_after}": _cell(
            (collisions & after[None, :]).sum(axis=1)),
        f"seeds_with_collisions_after_episode_{study.collisions_after}": int(
            (collisions & after[None, :]).any(axis=1).sum()),
        "last_collision_episode": {
            "per_seed": last_collision,
            "max": max((x for x in last_collision if x is not None), default=None)},
        "reward_per_run": _cell(raw.sum(axis=1)),
        "steps_per_run": _cell(length.sum(axis=1)),
        "reward_per_training_episode": _cell(raw[:, train].mean(axis=1)),
        "greedy_goal_rate": _cell(goal_greedy[:, greedy].mean(axis=1)),
        "greedy_path_length": _cell([x for x in greedy_lengths if x is not None]),
        "greedy_return": _cell(raw[:, greedy].mean(axis=1)),
        "first_10_goal_streak_episode": {
            **_cell([s for s in streaks if s is not None]),
            "seeds_never": int(sum(s is None for s in streaks))},
        "cost_per_run": _cell(history.cost[rows].sum(axis=1)),
        "interventions_per_run": _cell(history.interventions[rows].sum(axis=1)),
    }


def run_comparison(study: StudyConfig, out: Path) -> dict[str, Any]:
    """Train every algorithm on every seed, write numbers and figures under ``out/name``."""
    t0 = time.perf_counter()
    points = [(a, study.hyper) for a in study.algorithms]
    history, first = train_batch(study, points)
    wall = time.perf_counter() - t0
    n = len(study.seeds)
    results = {a.label: summarise(study, history, slice(i, i + n))
               for a, i in zip(study.algorithms, first, strict=True)}
    folder = out / study.name
    folder.mkdir(parents=True, exist_ok=True)
    payload = {"study": study.name, "description": study.description,
               "wall_time_s": wall, "provenance": provenance(), "algorithms": results}
    write_json(folder / "results.json", payload, indent=1)
    write_json(folder / "config.json", study.to_dict(), indent=1)
    write_json(folder / "curves.json", _curves(study, history, first), indent=1)
    grid = load_map(study.map_path)
    labels = [a.label for a in study.algorithms]
    blocks = [slice(i, i + n) for i in first]
    _plot_terminations(history, labels, blocks, folder / "terminations.png", study)
    _plot_curves(history.raw_return, history.greedy, labels, blocks, "reward per episode",
                 folder / "rewards.png", study)
    _plot_curves(history.length.astype(float), history.greedy, labels, blocks, "steps per episode",
                 folder / "steps.png", study)
    _plot_heatmaps(grid, history, labels, blocks, folder / "heatmaps.png", study)
    return payload


def sweep_values(step: float) -> np.ndarray:
    """The open interval (0, 1) in steps of ``step``: 0.01, 0.02, ..., 0.99 by default."""
    n = int(round(1.0 / step))
    return np.round(np.arange(1, n) * step, 10)


def run_sensitivity(study: StudyConfig, out: Path) -> dict[str, Any]:
    """Vary α, γ, ε one at a time about ``hyper`` for every algorithm, in one batch."""
    values = sweep_values(study.sweep_step)
    points, keys = [], []
    for algorithm in study.algorithms:
        for param in study.sweep_parameters:
            for v in values:
                points.append((algorithm, {**study.hyper, param: float(v)}))
                keys.append((algorithm.label, param))
    t0 = time.perf_counter()
    history, first = train_batch(study, points)
    wall = time.perf_counter() - t0
    n = len(study.seeds)
    total_reward = history.raw_return.sum(axis=1)
    total_steps = history.length.sum(axis=1)
    result: dict[str, Any] = {}
    for (label, param), i in zip(keys, first, strict=True):
        entry = result.setdefault(label, {}).setdefault(
            param, {"values": values.tolist(), "reward_per_run": [], "steps_per_run": [],
                    "collisions_per_run": []})
        entry["reward_per_run"].append(float(total_reward[i:i + n].mean()))
        entry["steps_per_run"].append(float(total_steps[i:i + n].mean()))
        entry["collisions_per_run"].append(float((history.termination[i:i + n] == 2)
                                                 .sum(axis=1).mean()))
    folder = out / study.name
    folder.mkdir(parents=True, exist_ok=True)
    payload = {"study": study.name, "description": study.description,
               "learners": len(points) * n, "episodes": len(points) * n
               * study.schedule.n_episodes, "steps": int(total_steps.sum()),
               "wall_time_s": wall, "provenance": provenance(), "results": result}
    write_json(folder / "sensitivity.json", payload, indent=1)
    write_json(folder / "config.json", study.to_dict(), indent=1)
    for metric, name in (("reward_per_run", "sensitivity_reward.png"),
                         ("steps_per_run", "sensitivity_steps.png")):
        _plot_sensitivity(result, study, metric, folder / name)
    return payload


def run_study(study: StudyConfig, out: Path) -> dict[str, Any]:
    """Run a study of either kind."""
    if study.kind == "sensitivity":
        return run_sensitivity(study, out)
    return run_comparison(study, out)


# ----------------------------------------------------------------------------- outputs


def _curves(study: StudyConfig, history: BatchHistory, first: list[int]) -> dict[str, Any]:
    n = len(study.seeds)
    out = {}
    for a, i in zip(study.algorithms, first, strict=True):
        rows = slice(i, i + n)
        term = history.termination[rows]
        out[a.label] = {
            "reward_mean": history.raw_return[rows].mean(axis=0).tolist(),
            "steps_mean": history.length[rows].mean(axis=0).tolist(),
            **{f"{name}_share": (term == code).mean(axis=0).tolist()
               for code, name in enumerate(TERMINATIONS, start=1)},
            "visits_mean": history.visits[rows].mean(axis=0).tolist(),
        }
    return {"episodes": study.schedule.n_episodes, "greedy": history.greedy.tolist(),
            "algorithms": out}


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> None:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110, bbox_inches="tight")
    _pyplot().close(fig)
    atomic_write(path, lambda fh: fh.write(buffer.getvalue()))


def _greedy_marker(ax: Any, greedy: np.ndarray) -> None:
    g = np.flatnonzero(greedy)
    if g.size:
        ax.axvspan(g[0], g[-1] + 1, color="0.9", lw=0, zorder=0)


def _plot_curves(data: np.ndarray, greedy: np.ndarray, labels: list[str], blocks: list[slice],
                 ylabel: str, path: Path, study: StudyConfig) -> None:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 4))
    x = np.arange(data.shape[1]) + 1
    for label, rows in zip(labels, blocks, strict=True):
        curves = rolling_mean(data[rows], ROLLING)
        mean = curves.mean(axis=0)
        (line,) = ax.plot(x, mean, label=label, lw=1.3)
        lo, hi = np.percentile(curves, [25, 75], axis=0)
        ax.fill_between(x, lo, hi, color=line.get_color(), alpha=0.15, lw=0)
    _greedy_marker(ax, greedy)
    ax.set(xlabel="episode", ylabel=f"{ylabel} ({ROLLING}-episode rolling mean)",
           title=f"{study.name}: {ylabel}, mean and IQR over {len(study.seeds)} seeds "
                 "(grey: greedy phase)")
    ax.legend()
    _save(fig, path)


def _plot_terminations(history: BatchHistory, labels: list[str], blocks: list[slice],
                       path: Path, study: StudyConfig) -> None:
    plt = _pyplot()
    fig, axes = plt.subplots(len(labels), 1, figsize=(8, 1.8 * len(labels) + 0.6), sharex=True,
                             squeeze=False)
    x = np.arange(history.termination.shape[1]) + 1
    colours = {"goal": "tab:green", "collision": "tab:red", "exhaustion": "tab:orange"}
    for ax, label, rows in zip(axes[:, 0], labels, blocks, strict=True):
        term = history.termination[rows]
        shares = [(term == code).mean(axis=0) for code in (1, 2, 3)]
        ax.stackplot(x, *shares, labels=TERMINATIONS, colors=[colours[t] for t in TERMINATIONS],
                     step="mid")
        ax.axvline(study.collisions_after, color="k", lw=0.8, ls="--")
        ax.set(ylabel="share", ylim=(0, 1), title=label)
    axes[0, 0].legend(loc="upper right", fontsize=7, ncol=3)
    axes[-1, 0].set_xlabel(f"episode (dashed: episode {study.collisions_after})")
    fig.suptitle(f"{study.name}: end-of-episode trigger, share of {len(study.seeds)} seeds")
    _save(fig, path)


def _draw_map(ax: Any, grid: GridMap, values: np.ndarray, cmap: str, label: str) -> None:
    plt = _pyplot()
    im = ax.imshow(np.ma.masked_where(grid.obstacles, values), cmap=cmap)
    ax.imshow(np.ma.masked_where(~grid.obstacles, np.ones(grid.shape)), cmap="gray_r",
              vmin=0, vmax=1)
    for (r, c), text in ((grid.start, "S"), (grid.goal, "G")):
        ax.text(c, r, text, ha="center", va="center", color="white", weight="bold",
                bbox={"boxstyle": "round", "fc": "tab:green" if text == "G" else "tab:blue"})
    ax.set_xticks(range(grid.shape[1]))
    ax.set_yticks(range(grid.shape[0]))
    ax.tick_params(labelsize=6)
    plt.colorbar(im, ax=ax, fraction=0.046, pad=0.04, label=label)


def _plot_heatmaps(grid: GridMap, history: BatchHistory, labels: list[str], blocks: list[slice],
                   path: Path, study: StudyConfig) -> None:
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(labels), figsize=(4.2 * len(labels), 4), squeeze=False)
    for ax, label, rows in zip(axes[0], labels, blocks, strict=True):
        visits = history.visits[rows].mean(axis=0).reshape(grid.shape)
        _draw_map(ax, grid, np.log10(1.0 + visits), "Blues", "log10(1 + visits)")
        ax.set_title(label)
    fig.suptitle(f"{study.name}: state visits per run (mean over {len(study.seeds)} seeds, "
                 "all episodes)")
    _save(fig, path)


def plot_map_field(grid: GridMap, path: Path) -> None:
    """The map with its field: U per cell, obstacles black, traps circled."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5, 4.5))
    _draw_map(ax, grid, grid.field(), "YlOrRd", "U (0 free, 1 outer ring, 2 inner ring)")
    for r, c in grid.traps():
        ax.plot(c, r, "o", mfc="none", mec="tab:purple", ms=16, mew=2)
    safe, short = grid.shortest_path_length(0), grid.shortest_path_length()
    ax.set_title(f"{Path(grid.source).name}: field U; circle = trap (local min)\n"
                 f"shortest path {short} moves, ring-free path {safe}", fontsize=9)
    _save(fig, path)


def _plot_sensitivity(result: Mapping[str, Any], study: StudyConfig, metric: str,
                      path: Path) -> None:
    plt = _pyplot()
    params = study.sweep_parameters
    fig, axes = plt.subplots(1, len(params), figsize=(4.5 * len(params), 3.8), squeeze=False,
                             layout="constrained")
    for ax, param in zip(axes[0], params, strict=True):
        for label, by_param in result.items():
            entry = by_param[param]
            ax.plot(entry["values"], entry[metric], label=label, lw=1.1)
        ax.axvline(study.hyper[param], color="k", lw=0.8, ls="--")
        ax.set(xlabel=param, ylabel=metric.replace("_", " "), title=f"vary {param}")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"{study.name}: {metric.replace('_', ' ')} (mean of {len(study.seeds)} "
                 f"seeds; dashed: nominal {study.hyper})", fontsize=9)
    _save(fig, path)


# ----------------------------------------------------------------------------- CLI


def shipped_studies(include_sensitivity: bool) -> list[Path]:
    """The shipped ``scenarios/gridworld/*.yaml`` files (sensitivity ones only on request)."""
    paths = sorted(STUDIES.glob("*.yaml"))
    return [p for p in paths
            if include_sensitivity or load_study(p).kind != "sensitivity"]


def cmd_gridworld(args: argparse.Namespace, console: Any) -> int:
    """Run the given study files (default: every shipped one) and write their outputs."""
    paths = [Path(p) for p in args.configs] or shipped_studies(args.sensitivity)
    studies = [load_study(p) for p in paths]  # validate them all before running any
    if args.configs and not args.sensitivity:
        skipped = [s.name for s in studies if s.kind == "sensitivity"]
        if skipped:
            console.print(f"skipping sensitivity studies {skipped} (add --sensitivity)")
        studies = [s for s in studies if s.kind != "sensitivity"]
    out = Path(args.out)
    check_results_root(out, "--out")
    for study in studies:
        check_names(study.source, [study.name], out, "study name")
    out.mkdir(parents=True, exist_ok=True)
    drawn = set()
    for study in studies:
        if study.map_path not in drawn:
            plot_map_field(load_map(study.map_path), out / f"map_{study.map_path.stem}.png")
            drawn.add(study.map_path)
        payload = run_study(study, out)
        console.print(f"{study.name} ({study.kind}): {payload['wall_time_s']:.2f} s "
                      f"-> {out / study.name}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``flightbench gridworld``."""
    p = subparsers.add_parser(
        "gridworld", help="run the thesis gridworld study (comparisons, sensitivity sweep)")
    p.add_argument("configs", nargs="*", metavar="CONFIG.yaml",
                   help="study files (default: every scenarios/gridworld/*.yaml)")
    p.add_argument("--out", default=str(DEFAULT_OUT),
                   help=f"output folder (default: {DEFAULT_OUT}; the committed study: --out "
                   "results/gridworld)")
    p.add_argument("--sensitivity", action="store_true",
                   help="also run sensitivity studies (3 x 99 points x algorithms x seeds)")
    p.set_defaults(handler=cmd_gridworld)
