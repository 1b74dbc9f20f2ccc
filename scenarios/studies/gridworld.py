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

Study file keys
    ``name``, ``kind`` (``comparison`` | ``sensitivity``), ``description``, ``map`` (a file
    under ``envs/maps/`` or a path relative to the study file), ``max_steps``,
    ``schedule`` (:class:`~agents.schedule.Schedule` fields), ``seeds`` (a count ``n`` for
    seeds ``0..n-1``, or a list), ``hyper`` (``alpha``, ``gamma``, ``epsilon``),
    ``algorithms`` (a list of preset names from :data:`PRESETS`, or mappings with
    ``label``, ``preset``, ``config`` (:class:`~agents.tabular.TabularConfig` overrides) and
    ``stack`` (:class:`~agents.tabular.mdp_lockstep.MDPStack` overrides)),
    ``collisions_after`` (the episode after which collisions are counted, thesis: 75), and
    for sensitivity ``sweep`` (``parameters``, ``step``). Unknown keys are errors.
"""

from __future__ import annotations

import argparse
import dataclasses
import io
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from agents.base import atomic_write
from agents.schedule import Schedule
from agents.tabular import TabularConfig
from agents.tabular.mdp_lockstep import BatchHistory, LockstepMDP, MDPStack
from envs.gridworld import MAPS, TERMINATIONS, GridMap, GridworldEnv, MapError, load_map
from scenarios.config.schema import (
    MAX_EPISODE_STEPS,
    MAX_EPISODES,
    MAX_FILE_BYTES,
    MAX_SEEDS,
    MAX_SWEEP_VALUES,
)
from scenarios.errors import UserError
from scenarios.results.jsonio import write_json
from scenarios.results.provenance import collect as provenance
from scenarios.results.stats import bootstrap_ci, rolling_mean

__all__ = [
    "PRESETS",
    "Algorithm",
    "StudyConfig",
    "load_study",
    "register",
    "run_comparison",
    "run_sensitivity",
    "run_study",
]

#: The shipped study files, package data of ``scenarios``.
STUDIES = Path(str(resources.files("scenarios") / "gridworld"))
DEFAULT_OUT = Path("results/gridworld")
ROLLING = 10
KINDS = ("comparison", "sensitivity")
HYPER = ("alpha", "gamma", "epsilon")

#: The thesis's algorithms as (TabularConfig, MDPStack) overrides. Gains the thesis does not
#: give are choices: k_qpf = 1 and RPF k = 1 (so RPF's ring steps cost -2 / -3 as in the
#: thesis); softmax τ = 0.1, k = 10 (Table 4-2); shield threshold U >= 2 (the inner ring),
#: penalty 10 on the previous pair (Algorithm 2).
PRESETS: dict[str, tuple[dict[str, Any], dict[str, Any]]] = {
    "pure": ({}, {}),
    "rpf": ({}, {"shaping": "rpf", "k_shaping": 1.0}),
    "qpf": ({"qpf": "current", "k_qpf": 1.0}, {}),
    "backtracking": (
        {"qpf": "current", "k_qpf": 1.0, "policy": "backtracking", "penalty_target": "previous"},
        {"shield": True, "u_high": 2.0, "penalty": 10.0},
    ),
    "softmax1": ({"qpf": "current", "k_qpf": 1.0, "policy": "softmax1", "tau": 0.1,
                  "k_softmax": 10.0}, {}),
    "softmax2": ({"qpf": "current", "k_qpf": 1.0, "policy": "softmax2", "tau": 0.1,
                  "k_softmax": 10.0}, {}),
}

_TOP_KEYS = {"name", "kind", "description", "map", "max_steps", "schedule", "seeds", "hyper",
             "algorithms", "collisions_after", "sweep"}


@dataclass(frozen=True)
class Algorithm:
    """One compared learner: a label, its agent config (without α, γ, ε) and its env stack."""

    label: str
    config: dict[str, Any]
    stack: MDPStack

    def tabular(self, alpha: float, gamma: float, epsilon: float) -> TabularConfig:
        """The agent config at one hyperparameter point."""
        return TabularConfig(**{**self.config, "alpha": alpha, "gamma": gamma,
                                "epsilon": epsilon})


@dataclass(frozen=True)
class StudyConfig:
    """A validated study file (keys in the module docstring)."""

    name: str
    kind: str
    description: str
    map_path: Path
    max_steps: int
    schedule: Schedule
    seeds: tuple[int, ...]
    hyper: dict[str, float]
    algorithms: tuple[Algorithm, ...]
    collisions_after: int
    sweep_parameters: tuple[str, ...]
    sweep_step: float
    source: str

    def to_dict(self) -> dict[str, Any]:
        """Plain values, saved next to the results."""
        return {
            "name": self.name, "kind": self.kind, "description": self.description,
            "source": self.source, "map": str(self.map_path), "max_steps": self.max_steps,
            "schedule": dataclasses.asdict(self.schedule), "seeds": list(self.seeds),
            "hyper": self.hyper, "collisions_after": self.collisions_after,
            "algorithms": [{"label": a.label,
                            "config": a.tabular(**self.hyper).to_dict(),
                            "stack": dataclasses.asdict(a.stack)} for a in self.algorithms],
            **({"sweep": {"parameters": list(self.sweep_parameters), "step": self.sweep_step}}
               if self.kind == "sensitivity" else {}),
        }


def _fail(source: str, message: str) -> UserError:
    return UserError(f"{source}: {message}")


def _mapping(value: Any, where: str, source: str) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise _fail(source, f"{where} must be a mapping, got {value!r}")
    return dict(value)


def _algorithm(entry: Any, source: str) -> Algorithm:
    if isinstance(entry, str):
        entry = {"preset": entry}
    if not isinstance(entry, Mapping):
        raise _fail(source, f"an algorithm must be a preset name or a mapping, got {entry!r}")
    unknown = sorted(set(entry) - {"label", "preset", "config", "stack"})
    if unknown:
        raise _fail(source, f"unknown algorithm keys {unknown}; expected label, preset, config, "
                            "stack")
    preset = entry.get("preset", "pure")
    if preset not in PRESETS:
        raise _fail(source, f"unknown algorithm preset {preset!r}; expected one of "
                            f"{sorted(PRESETS)}")
    base_cfg, base_stack = PRESETS[preset]
    config = {**base_cfg, **_mapping(entry.get("config"), "algorithm config", source)}
    bad = sorted(set(config) & set(HYPER))
    if bad:
        raise _fail(source, f"algorithm config sets {bad}: put alpha, gamma, epsilon in hyper")
    try:
        stack = MDPStack(**{**base_stack, **_mapping(entry.get("stack"), "stack", source)})
        TabularConfig.from_dict(config)
    except (TypeError, ValueError) as exc:
        raise _fail(source, f"algorithm {entry.get('label', preset)!r}: {exc}") from None
    return Algorithm(str(entry.get("label", preset)), config, stack)


def _int(value: Any, name: str, source: str, low: int, high: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise _fail(source, f"{name} must be an integer >= {low}, got {value!r}")
    if high is not None and value > high:
        raise _fail(source, f"{name} must be an integer <= {high}, got {value!r}")
    return value


#: Per learner and episode, the batch history's arrays (return, raw return, length,
#: termination, greedy, epsilon); per learner and cell, two float64 tables of four actions
#: (Q and its field copy) and the visit counts.
_EPISODE_BYTES = 6 * 8
_CELL_BYTES = 2 * 4 * 8 + 8


def _check_memory(study: StudyConfig, n_cells: int) -> None:
    """Refuse a study whose one lock-step batch would not fit in the machine's memory."""
    from scenarios.config.preflight import format_bytes, machine_memory_bytes

    points = len(study.algorithms)
    if study.kind == "sensitivity":
        points *= len(study.sweep_parameters) * (round(1.0 / study.sweep_step) - 1)
    learners = points * len(study.seeds)
    need = learners * (study.schedule.n_episodes * _EPISODE_BYTES + n_cells * _CELL_BYTES)
    have = machine_memory_bytes()
    if need > have:
        raise _fail(study.source, f"seeds x schedule.n_episodes: {learners} learners of "
                    f"{study.schedule.n_episodes} episodes need about {format_bytes(need)} of "
                    f"memory, the machine has {format_bytes(have)}; expected fewer seeds, "
                    "episodes or sweep points")


def parse_study(data: Any, source: str, base_dir: Path = STUDIES) -> StudyConfig:
    """Validate a study mapping (as read from YAML); errors are :class:`UserError`."""
    data = _mapping(data, "the study file", source)
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise _fail(source, f"unknown keys {unknown}; expected some of {sorted(_TOP_KEYS)}")
    kind = data.get("kind", "comparison")
    if kind not in KINDS:
        raise _fail(source, f"kind must be one of {KINDS}, got {kind!r}")
    name = data.get("name")
    if not isinstance(name, str) or not name or "/" in name or name in (".", ".."):
        raise _fail(source, f"name must be a non-empty string without '/' (a directory "
                            f"name), got {name!r}")
    map_name = data.get("map", "thesis14.txt")
    candidates = [Path(map_name)] if Path(map_name).is_absolute() else [
        base_dir / map_name, MAPS / map_name]
    map_path = next((p for p in candidates if p.exists()), candidates[0])
    if map_path.exists() and not map_path.is_file():
        raise _fail(source, f"map: {map_path} is not a regular file; expected a map text file")
    if map_path.is_file() and map_path.stat().st_size > MAX_FILE_BYTES:
        raise _fail(source, f"map: {map_path} is larger than {MAX_FILE_BYTES} bytes; expected "
                            "a map text file")
    try:
        grid = load_map(map_path)
    except MapError as exc:
        raise _fail(source, f"map: {exc}") from None
    sched = {"n_episodes": 350, "greedy_every": 0, "greedy_last": 50, "decay_at": ()}
    sched.update(_mapping(data.get("schedule"), "schedule", source))
    _int(sched.get("n_episodes"), "schedule.n_episodes", source, 1, MAX_EPISODES)
    try:
        schedule = Schedule(**sched)
    except (TypeError, ValueError) as exc:
        raise _fail(source, f"schedule: {exc}") from None
    seeds_value = data.get("seeds", 20)
    if isinstance(seeds_value, list):
        if not 1 <= len(seeds_value) <= MAX_SEEDS:
            raise _fail(source, f"seeds must list 1 to {MAX_SEEDS} seeds, got "
                                f"{len(seeds_value)}")
        seeds = tuple(_int(s, "each seed", source, 0) for s in seeds_value)
    else:
        seeds = tuple(range(_int(seeds_value, "seeds", source, 1, MAX_SEEDS)))
    hyper_in = _mapping(data.get("hyper"), "hyper", source)
    unknown = sorted(set(hyper_in) - set(HYPER))
    if unknown:
        raise _fail(source, f"unknown hyper keys {unknown}; expected {list(HYPER)}")
    hyper = {"alpha": 0.9, "gamma": 0.9, "epsilon": 0.1, **hyper_in}
    try:
        TabularConfig(**hyper)
    except (TypeError, ValueError) as exc:
        raise _fail(source, f"hyper: {exc}") from None
    entries = data.get("algorithms", ["pure", "rpf", "qpf"])
    if not isinstance(entries, list) or not entries:
        raise _fail(source, f"algorithms must be a non-empty list, got {entries!r}")
    algorithms = tuple(_algorithm(e, source) for e in entries)
    labels = [a.label for a in algorithms]
    if len(set(labels)) != len(labels):
        raise _fail(source, f"algorithm labels must be unique, got {labels}")
    sweep = _mapping(data.get("sweep"), "sweep", source)
    if kind == "comparison" and sweep:
        raise _fail(source, "sweep is only for kind: sensitivity")
    unknown = sorted(set(sweep) - {"parameters", "step"})
    if unknown:
        raise _fail(source, f"unknown sweep keys {unknown}; expected parameters, step")
    params = tuple(sweep.get("parameters", HYPER))
    if not params or any(p not in HYPER for p in params):
        raise _fail(source, f"sweep.parameters must be some of {list(HYPER)}, got {list(params)}")
    step = sweep.get("step", 0.01)
    smallest = 1.0 / MAX_SWEEP_VALUES
    if isinstance(step, bool) or not isinstance(step, (int, float)) or not smallest <= step < 1:
        raise _fail(source, f"sweep.step must be a number in [{smallest:g}, 1) (at most "
                            f"{MAX_SWEEP_VALUES} values), got {step!r}")
    study = StudyConfig(
        name=name, kind=kind, description=str(data.get("description", "")),
        map_path=map_path,
        max_steps=_int(data.get("max_steps", 300), "max_steps", source, 1, MAX_EPISODE_STEPS),
        schedule=schedule, seeds=seeds, hyper={k: float(v) for k, v in hyper.items()},
        algorithms=algorithms,
        collisions_after=_int(data.get("collisions_after", 75), "collisions_after", source, 0),
        sweep_parameters=params, sweep_step=float(step), source=source,
    )
    _check_memory(study, grid.n_cells)
    return study


def load_study(path: str | Path) -> StudyConfig:
    """Read and validate a study file."""
    from scenarios.config.schema import read_yaml_file

    p = Path(path)
    data = read_yaml_file(p, "study file")  # UTF-8, size-capped, no duplicate keys
    if data is None or data == {}:
        raise _fail(str(p), "the study file holds no keys (empty or only comments); expected "
                            "a mapping with at least name")
    return parse_study(data, str(p), p.resolve().parent)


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
    configs, stacks, seeds, first = [], [], [], []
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
    from scenarios.config.preflight import check_names, check_results_root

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
    p.add_argument("--out", default=str(DEFAULT_OUT), help="output folder")
    p.add_argument("--sensitivity", action="store_true",
                   help="also run sensitivity studies (3 x 99 points x algorithms x seeds)")
    p.set_defaults(handler=cmd_gridworld)
