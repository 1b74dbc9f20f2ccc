"""``flightbench sweep``: parameter sweeps and the sensitivity analysis (thesis Figs. 35-37).

A scenario with a ``sweep`` block (:class:`~scenarios.config.schema.SweepSection`) names parameters
(tabular hyperparameters such as ``alpha``, ``gamma``, ``epsilon``; the trim condition's
``vt_fps``/``h_ft``; the task's reward terms such as ``w_h``; the safety stack's ``rpf_k``,
``potential_k``, shield ``u_high`` and ``penalty``), their ``values`` or ``range``, the safety
``integrations`` and the ``seeds``. Its points (:func:`~scenarios.config.schema.sweep_points`)
are, in ``one-at-a-time`` mode, each parameter varied alone with everything else at the
scenario's values, and in ``grid`` mode every combination. Every point is flown by every
backend x condition x agent x integration x seed; each (point, seed) is one training run of
the scenario's protocol with that value put in (the learner uses exactly the seed a plain
``flightbench run`` would).

Tasks
    The sweep expands (:func:`plan_sweep`) into tasks, one executor job each
    (:mod:`scenarios.run.executors`):

    ``lockstep``  tabular agents on the LTI backends (``protocol.trainer: auto``): one task
                  per backend x flown condition x agent x integration x swept parameter
                  (``grid`` mode: the whole grid) holds every value x seed as the ``B``
                  learners of :class:`~agents.tabular.lockstep.LockstepTabular` (per-learner
                  :class:`~agents.tabular.TabularConfig`), run in sub-batches of at most
                  :data:`~scenarios.config.limits.MAX_BATCH` learners that share an env
                  stack and a task (so each value of a swept reward term, RPF gain or
                  shield threshold is its own sub-batch). Each learner is independent of
                  the others, of ``B`` and of the sub-batching.
    ``run``       everything else (JSBSim, DQN): each point x seed is an ordinary run,
                  :func:`scenarios.run.runner.execute_run`, with its config, evaluation and
                  checkpoints.

Layout (``ROOT`` is ``results/sweeps`` unless ``--results``)::

    ROOT/<scenario name>/
        sweep.json              the plan: format flightbench.sweep/1, scenario name, the
                                sweep block, the points, and every task's id, kind and dir
        sensitivity.csv         :func:`sensitivity_rows` of the complete tasks, rewritten
                                after each ``flightbench sweep``
        tasks/<task_id>/        one lock-step task; ``task_id`` is
                                ``<backend>__vt<V>-h<H>__<agent>__<integration>__<parameter>``
                                (``grid`` in place of the parameter in grid mode)
            .lock               the task's lock (:func:`scenarios.results.store.run_lock`), held
                                while a process trains it
            config.json         flightbench.sweep-task/1: ``task_id``, ``preset``, ``backend``,
                                ``vt_fps``, ``h_ft``, ``agent``, ``safety``, ``parameter``,
                                ``task``, ``env``, ``schedule``, and ``learners``: per
                                learner its ``point``, ``seed``, agent ``params`` (after the
                                integration) and ``wrappers``, and its own ``task`` where the
                                sweep varies a reward term (written first)
            episodes.npz        per-learner per-episode arrays ``(B, n_episodes)``:
                                ``return``, ``return_raw``, ``length``, ``cost``,
                                ``interventions``, ``terminated``, ``epsilon``,
                                ``q_rmse_deg_s``, ``h_rmse_ft``, ``max_abs_h_err_ft``; and
                                ``greedy`` ``(n_episodes,)``, ``seed`` ``(B,)``, ``value``
                                ``(B, P)`` (the point's values in ``parameters`` order)
            summary.json        flightbench.sweep-task-summary/1, written last: ``status``
                                ``"complete"`` marks the task done; ``learners``: one
                                :func:`learner_totals` record per learner; ``wall_time_s``;
                                ``provenance``
        runs/<run_id>/          one ``run`` task: the run layout of :mod:`scenarios.results.store`;
                                ``run_id`` is the store's id with ``__<point>`` before
                                ``__seed<N>`` when the point sets hyperparameters
                                (``alpha0.35``); its config carries ``sweep_point``

Every file is written atomically (:func:`agents.base.atomic_write`). A task whose summary is
complete is skipped, so an interrupted sweep resumes task by task on either executor; a task
directory holding another config is an error (changed sweep or ``--set``).

Sensitivity measure (as the thesis): per learner, the total reward of the run (the task's
reward ``return_raw`` summed over every training episode, greedy ones included), its steps
and its cost (steps outside the safe band); per point, the mean, standard deviation, minimum
and maximum over seeds (:func:`sensitivity_rows`). No greedy evaluation on the evaluation
seeds is run for lock-step tasks; the final greedy training episodes are in the totals
(``final_q_rmse_deg_s``, ``final_h_rmse_ft``).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import time
from collections import defaultdict
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ValidationError
from rich.console import Console
from rich.table import Table

from agents.base import atomic_write
from envs.wrappers import WrapperStack
from scenarios.config.agent_specs import TabularAgentSpec
from scenarios.config.limits import MAX_BATCH
from scenarios.config.names import LOCKSTEP_BACKENDS, condition_slug
from scenarios.config.preflight import check_results_root, check_sweeps
from scenarios.config.schema import (
    RunSpec,
    Scenario,
    ScenarioError,
    load_scenario,
    sweep_points,
)
from scenarios.config.sections import SafetySection
from scenarios.config.sweep_sections import SweepSection, safety_update, sweep_section
from scenarios.errors import UserError
from scenarios.results import store
from scenarios.results.provenance import collect
from scenarios.run.configs import holds_config, resolve
from scenarios.run.executors import (
    Executor,
    Job,
    executor_from_args,
    executor_workers,
)
from scenarios.run.progress import run_jobs
from scenarios.run.runner import add_scenario_arguments, execute_run
from scenarios.run.training import lockstep_env

__all__ = [
    "DEFAULT_ROOT",
    "SweepTask",
    "learner_totals",
    "plan_sweep",
    "register",
    "run_lockstep_task",
    "run_sweep",
    "sensitivity_rows",
]

DEFAULT_ROOT = Path("results/sweeps")
SWEEP_FORMAT = "flightbench.sweep/1"
TASK_FORMAT = "flightbench.sweep-task/1"
TASK_SUMMARY_FORMAT = "flightbench.sweep-task-summary/1"
PLAN, SENSITIVITY, EPISODES_NPZ = "sweep.json", "sensitivity.csv", "episodes.npz"
#: The per-episode arrays of ``episodes.npz`` (besides ``greedy``, ``seed``, ``value``).
EPISODE_ARRAYS = ("return", "return_raw", "length", "cost", "interventions", "terminated",
                  "epsilon", "q_rmse_deg_s", "h_rmse_ft", "max_abs_h_err_ft")


@dataclass(frozen=True)
class SweepTask:
    """One job of a sweep: a lock-step batch of learners or one ordinary run."""

    task_id: str
    kind: str  # "lockstep" | "run"
    config: dict[str, Any]
    path: Path
    complete: bool

    @property
    def weight(self) -> int:
        """Training episodes of the task (for the progress bar)."""
        episodes = int(self.config["schedule"]["n_episodes"])
        return episodes * (len(self.config["learners"]) if self.kind == "lockstep" else 1)


# --------------------------------------------------------------------------- expansion


def _point_label(point: Mapping[str, float]) -> str:
    return "-".join(f"{k}{v:g}" for k, v in point.items() if k not in ("vt_fps", "h_ft"))


def _block(sweep: SweepSection, point: Mapping[str, float]) -> str:
    return "grid" if sweep.mode == "grid" else next(iter(point))


def _merged(base: Mapping[str, Any], update: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with ``update`` written over it, nested mappings merged key by key."""
    out = dict(base)
    for key, value in update.items():
        out[key] = (_merged(out[key], value) if isinstance(value, Mapping)
                    and isinstance(out.get(key), Mapping) else value)
    return out


def _with_point(scenario: Scenario, agent_name: str, point: Mapping[str, float]) -> Scenario:
    """The scenario with the point's values put where they belong.

    That is the agent's params, the task or the safety section (the condition is the run
    spec's). Each changed section is validated again, so a value the rest of the section
    rules out is refused here.
    """
    by_section: dict[str, dict[str, float]] = defaultdict(dict)
    for name, value in point.items():
        by_section[sweep_section(name)][name] = value
    update: dict[str, Any] = {}
    if by_section["agent"]:
        agents = []
        for agent in scenario.agents:
            # The schema allows hyperparameter sweeps of tabular agents only.
            if agent.name == agent_name and isinstance(agent, TabularAgentSpec):
                params: BaseModel = agent.params  # built at import time from TabularConfig
                agent = agent.model_copy(update={"params": params.model_copy(
                    update=by_section["agent"])})
            agents.append(agent)
        update["agents"] = agents
    try:
        if by_section["task"]:
            task: BaseModel = scenario.task  # built at import time from TaskConfig
            update["task"] = type(task).model_validate({**task.model_dump(),
                                                        **by_section["task"]})
        if by_section["safety"]:
            changes: dict[str, Any] = {}
            for name, value in by_section["safety"].items():
                changes = _merged(changes, safety_update(name, value))
            update["safety"] = SafetySection.model_validate(
                _merged(scenario.safety.model_dump(), changes))
    except ValidationError as exc:
        raise ScenarioError(f"scenario {scenario.name!r}: sweep point {dict(point)!r}: "
                            f"{exc.errors()[0]['msg']}") from None
    return scenario.model_copy(update=update) if update else scenario


def _point_config(
    scenario: Scenario, spec: RunSpec, point: Mapping[str, float], block: str
) -> dict[str, Any]:
    """The resolved run config of one point and seed (the values put into the scenario)."""
    config = resolve(_with_point(scenario, spec.agent, point), spec)
    label = _point_label(point)
    if label:
        config["run_id"] = spec.run_id.replace(f"__seed{spec.seed}",
                                               f"__{label}__seed{spec.seed}")
    config["sweep_point"] = {"parameter": block, "point": dict(point)}
    return config


def _lockstep(scenario: Scenario, backend: str, kind: str) -> bool:

    return (kind == "tabular" and backend in LOCKSTEP_BACKENDS
            and scenario.protocol.trainer == "auto" and scenario.log.telemetry != "all")


def plan_sweep(scenario: Scenario, root: str | Path = DEFAULT_ROOT) -> list[SweepTask]:
    """Every task of the scenario's sweep, checked against what ``root`` already holds."""
    sweep = scenario.sweep
    if sweep is None:
        raise ScenarioError(f"scenario {scenario.name!r} has no sweep block: expected one "
                            "(or run it with flightbench run)")
    base = Path(root) / scenario.name
    seeds = sweep.seeds or scenario.protocol.train_seeds
    points = sweep_points(sweep)
    tasks: dict[str, SweepTask] = {}
    for backend in scenario.backends:
        for c in scenario.conditions:
            for agent in scenario.agents:
                for safety in sweep.integrations or agent.safety:
                    groups: dict[tuple[str, float, float], list[dict[str, Any]]] = {}
                    for point in points:
                        vt, h = point.get("vt_fps", c.vt_fps), point.get("h_ft", c.h_ft)
                        block = _block(sweep, point)
                        for seed in seeds:
                            spec = RunSpec(scenario.name, backend, vt, h, agent.name,
                                           agent.kind, safety, seed)
                            config = _point_config(scenario, spec, point, block)
                            if _lockstep(scenario, backend, agent.kind):
                                groups.setdefault((block, vt, h), []).append(config)
                            else:
                                tasks[config["run_id"]] = _run_task(config, base)
                    for (block, _, _), configs in groups.items():
                        task = _lockstep_task(configs, block, base)
                        tasks[task.task_id] = task
    return list(tasks.values())


def _run_task(config: dict[str, Any], base: Path) -> SweepTask:
    path = base / "runs" / config["run_id"]
    if (path / store.CONFIG).exists() and not holds_config(path, config):
        raise ScenarioError(f"{path} holds a run of another config (changed sweep or --set?):"
                            " move it away or pass --results DIR")
    return SweepTask(config["run_id"], "run", config, path, store.inspect_run(path).complete)


def _lockstep_task(configs: list[dict[str, Any]], block: str, base: Path) -> SweepTask:
    first = configs[0]
    grid = first["grid"]
    task_id = "__".join((grid["backend"], condition_slug(grid["vt_fps"], grid["h_ft"]),
                         grid["agent"], grid["safety"], block))
    config = {
        "format": TASK_FORMAT, "task_id": task_id, "scenario": first["scenario"],
        "preset": first["preset"],
        "backend": grid["backend"], "vt_fps": grid["vt_fps"], "h_ft": grid["h_ft"],
        "agent": grid["agent"], "safety": grid["safety"], "parameter": block,
        "parameters": list(first["sweep_point"]["point"]),
        "task": first["task"], "env": first["env"], "schedule": first["schedule"],
        "learners": [{"point": c["sweep_point"]["point"], "seed": c["grid"]["seed"],
                      "params": c["agent"]["params"], "wrappers": c["wrappers"]}
                     for c in configs],
    }
    if any(sweep_section(name) == "task" for name in first["sweep_point"]["point"]):
        # The task varies from learner to learner: each carries its own.
        for learner, c in zip(config["learners"], configs, strict=True):
            learner["task"] = c["task"]
    path = base / "tasks" / task_id
    if (path / store.CONFIG).exists() and (
            store.read_json(path / store.CONFIG) != store.normalise(config)):
        raise ScenarioError(f"{path} holds a sweep task of another config (changed sweep or "
                            "--set?): move it away or pass --results DIR")
    return SweepTask(task_id, "lockstep", config, path, store.is_complete(path))


# --------------------------------------------------------------------------- one task


def learner_totals(arrays: Mapping[str, np.ndarray], b: int, greedy_last: int) -> dict[str, Any]:
    """The sensitivity measures of learner ``b``: totals over its training run."""
    cost = arrays["cost"][b]
    last = slice(cost.shape[0] - greedy_last, None) if greedy_last else slice(0, 0)
    tail_q, tail_h = arrays["q_rmse_deg_s"][b][last], arrays["h_rmse_ft"][b][last]
    return {
        "total_reward": float(np.sum(arrays["return_raw"][b])),
        "total_return": float(np.sum(arrays["return"][b])),
        "total_steps": int(np.sum(arrays["length"][b])),
        "total_cost": float(np.sum(cost)),
        "failure_rate": float(np.mean(cost > 0)),
        "terminated_episodes": int(np.sum(arrays["terminated"][b])),
        "final_q_rmse_deg_s": float(np.mean(tail_q)) if tail_q.size else None,
        "final_h_rmse_ft": float(np.mean(tail_h)) if tail_h.size else None,
    }


def _history_arrays(history: Any) -> dict[str, np.ndarray]:
    return {"return": history.episode_return, "return_raw": history.return_raw,
            "length": history.length, "cost": history.cost,
            "interventions": history.interventions, "terminated": history.terminated,
            "epsilon": history.epsilon, "q_rmse_deg_s": history.q_rmse,
            "h_rmse_ft": history.h_rmse, "max_abs_h_err_ft": history.max_abs_h_err}


def run_lockstep_task(
    config: Mapping[str, Any], task_dir: str, provenance: Mapping[str, Any],
    report: Callable[[int], None],
) -> dict[str, Any]:
    """Train every learner of a lock-step task and store it (layout in the module docstring).

    The task holds its directory's lock throughout, as a run does: a second sweep on the
    same store waits for it and then finds it complete instead of training it again.
    """
    out = Path(task_dir)
    out.mkdir(parents=True, exist_ok=True)
    with store.run_lock(out):
        if store.is_complete(out):
            return {"task_id": config["task_id"], "learners": len(config["learners"])}
        store.remove_temporaries(out)
        return _train_lockstep_task(config, out, provenance, report)


def _train_lockstep_task(
    config: Mapping[str, Any], out: Path, provenance: Mapping[str, Any],
    report: Callable[[int], None],
) -> dict[str, Any]:
    from agents.schedule import Schedule
    from agents.tabular import TabularConfig
    from agents.tabular.lockstep import LockstepTabular
    began = time.perf_counter()
    if (out / store.CONFIG).exists():
        if store.read_json(out / store.CONFIG) != store.normalise(config):
            raise UserError(f"{out} holds a sweep task with another config; move it away")
    else:
        store.write_json(out / store.CONFIG, config)
    sched = config["schedule"]
    schedule = Schedule(**{**sched, "decay_at": tuple(sched["decay_at"])})
    learners = config["learners"]
    n, n_ep = len(learners), schedule.n_episodes
    arrays: dict[str, np.ndarray] = {}
    greedy: np.ndarray | None = None
    # Learners that share a task and an env stack train together, at most MAX_BATCH at a
    # time: a swept reward weight, RPF gain or shield threshold gives each value its own.
    by_stack: dict[str, list[int]] = defaultdict(list)
    for i, learner in enumerate(learners):
        shared = {"task": learner.get("task", config["task"]), "wrappers": learner["wrappers"]}
        by_stack[json.dumps(shared, sort_keys=True)].append(i)
    for members in by_stack.values():
        first = learners[members[0]]
        env = lockstep_env(config["backend"], config["vt_fps"], config["h_ft"],
                           first.get("task", config["task"]), config["env"])
        stack = WrapperStack.from_layers(first["wrappers"])
        for start in range(0, len(members), MAX_BATCH):
            batch = members[start:start + MAX_BATCH]
            lock = LockstepTabular(
                env, [TabularConfig.from_dict(learners[i]["params"]) for i in batch],
                seeds=[int(learners[i]["seed"]) for i in batch], stack=stack)
            history = lock.train(schedule)
            greedy = history.greedy
            for key, values in _history_arrays(history).items():
                if key not in arrays:
                    arrays[key] = np.zeros((n, n_ep), dtype=values.dtype)
                arrays[key][batch] = values
            report(len(batch) * n_ep)
    names = config["parameters"]
    assert greedy is not None, "a lock-step task holds at least one learner"
    npz = {**arrays, "greedy": greedy,
           "seed": np.array([int(lr["seed"]) for lr in learners], dtype=np.int64),
           "value": np.array([[lr["point"][k] for k in names] for lr in learners], dtype=float)}
    buffer = io.BytesIO()
    # numpy's stub also maps ``**npz`` onto the keyword ``allow_pickle: bool``
    np.savez_compressed(buffer, **npz)  # type: ignore[arg-type]
    atomic_write(out / EPISODES_NPZ, lambda fh: fh.write(buffer.getvalue()))
    records = [{"point": lr["point"], "seed": lr["seed"],
                **learner_totals(arrays, i, schedule.greedy_last)}
               for i, lr in enumerate(learners)]
    summary = {
        "format": TASK_SUMMARY_FORMAT, "status": "complete", "task_id": config["task_id"],
        "scenario": config["scenario"], "backend": config["backend"],
        "vt_fps": config["vt_fps"], "h_ft": config["h_ft"], "agent": config["agent"],
        "safety": config["safety"], "parameter": config["parameter"],
        "parameters": names, "learners": records, "files": {"episodes": EPISODES_NPZ},
        "wall_time_s": time.perf_counter() - began, "provenance": dict(provenance),
    }
    store.write_json(out / store.SUMMARY, summary)
    return {"task_id": config["task_id"], "learners": n}


def _run_point(config: dict[str, Any], run_dir: str, provenance: dict[str, Any],
               report: Callable[[int], None]) -> dict[str, Any]:
    summary = execute_run(config, run_dir, provenance, report=report)
    return {"task_id": config["run_id"], "status": summary["status"]}


def _job(task: SweepTask, provenance: dict[str, Any]) -> Job:
    fn = run_lockstep_task if task.kind == "lockstep" else _run_point
    return Job(task.task_id, fn, (task.config, str(task.path), provenance), task.weight)


# --------------------------------------------------------------------------- sensitivity


def _records(sweep_dir: Path) -> list[dict[str, Any]]:
    """One record per complete learner: the group keys, the point, the seed, the totals."""
    out = []
    tasks = sweep_dir / "tasks"
    for task_dir in sorted(tasks.iterdir()) if tasks.is_dir() else ():
        if not store.is_complete(task_dir):
            continue
        s = store.read_json(task_dir / store.SUMMARY)
        for rec in s["learners"]:
            out.append({"backend": s["backend"], "vt_fps": s["vt_fps"], "h_ft": s["h_ft"],
                        "agent": s["agent"], "safety": s["safety"],
                        "parameter": s["parameter"], **rec})
    runs = sweep_dir / "runs"
    for run_dir in sorted(runs.iterdir()) if runs.is_dir() else ():
        if not store.inspect_run(run_dir).complete:
            continue
        config = store.read_json(run_dir / store.CONFIG)
        rows = [r for r in store.read_jsonl(run_dir / store.EPISODES) if r["phase"] == "train"]
        arrays = {k: np.array([[r[k] if r[k] is not None else np.nan for r in rows]])
                  for k in ("return", "return_raw", "length", "cost", "terminated",
                            "q_rmse_deg_s", "h_rmse_ft")}
        grid = config["grid"]
        out.append({"backend": grid["backend"], "vt_fps": grid["vt_fps"], "h_ft": grid["h_ft"],
                    "agent": grid["agent"], "safety": grid["safety"],
                    "parameter": config["sweep_point"]["parameter"],
                    "point": config["sweep_point"]["point"], "seed": grid["seed"],
                    **learner_totals(arrays, 0, int(config["schedule"]["greedy_last"]))})
    return out


def _figure_condition(rec: Mapping[str, Any]) -> str:
    """The condition a curve belongs to; swept condition fields read ``x``."""
    vt = "x" if "vt_fps" in rec["point"] else f"{rec['vt_fps']:g}"
    h = "x" if "h_ft" in rec["point"] else f"{rec['h_ft']:g}"
    return f"vt{vt}-h{h}"


#: Columns of :func:`sensitivity_rows` (and ``sensitivity.csv``).
SENSITIVITY_COLUMNS = (
    "backend", "condition", "agent", "safety", "parameter", "point", "seeds",
    "total_reward_mean", "total_reward_std", "total_reward_min", "total_reward_max",
    "total_steps_mean", "total_cost_mean", "total_cost_std", "failure_rate_mean",
    "final_q_rmse_deg_s_mean", "final_h_rmse_ft_mean",
)


def sensitivity_rows(sweep_dir: str | Path) -> list[dict[str, Any]]:
    """Per backend x condition x agent x integration x parameter x point: stats over seeds."""
    groups: dict[tuple[Any, ...], list[dict[str, Any]]] = defaultdict(list)
    for rec in _records(Path(sweep_dir)):
        point = tuple(rec["point"].items())
        groups[(rec["backend"], _figure_condition(rec), rec["agent"], rec["safety"],
                rec["parameter"], point)].append(rec)
    rows = []
    for key, recs in sorted(groups.items()):
        reward = np.array([r["total_reward"] for r in recs])
        cost = np.array([r["total_cost"] for r in recs])

        def mean(name: str, recs: list[dict[str, Any]] = recs) -> float | None:
            vals = [r[name] for r in recs if r[name] is not None]
            return float(np.mean(vals)) if vals else None

        rows.append({
            "backend": key[0], "condition": key[1], "agent": key[2], "safety": key[3],
            "parameter": key[4], "point": dict(key[5]), "seeds": len(recs),
            "total_reward_mean": float(reward.mean()), "total_reward_std": float(reward.std()),
            "total_reward_min": float(reward.min()), "total_reward_max": float(reward.max()),
            "total_steps_mean": mean("total_steps"), "total_cost_mean": float(cost.mean()),
            "total_cost_std": float(cost.std()), "failure_rate_mean": mean("failure_rate"),
            "final_q_rmse_deg_s_mean": mean("final_q_rmse_deg_s"),
            "final_h_rmse_ft_mean": mean("final_h_rmse_ft"),
        })
    return rows


def write_sensitivity_csv(rows: Sequence[Mapping[str, Any]], path: str | Path) -> Path:
    """The rows as CSV (the point as ``name=value;...``), written atomically."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=SENSITIVITY_COLUMNS, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        point = ";".join(f"{k}={v:g}" for k, v in row["point"].items())
        writer.writerow({**row, "point": point})
    return atomic_write(path, lambda fh: fh.write(buffer.getvalue().encode()))


# --------------------------------------------------------------------------- running


def run_sweep(
    scenario: Scenario, root: str | Path, executor: Executor, console: Console,
    tasks: Sequence[SweepTask] | None = None,
) -> tuple[int, list[SweepTask]]:
    """Run every unfinished task of the sweep on ``executor``; returns (status, the plan).

    ``tasks`` is the sweep's :func:`plan_sweep` when the caller has already made it.
    """
    tasks = list(tasks) if tasks is not None else plan_sweep(scenario, root)
    base = Path(root) / scenario.name
    base.mkdir(parents=True, exist_ok=True)
    assert scenario.sweep is not None
    store.write_json(base / PLAN, {
        "format": SWEEP_FORMAT, "scenario": scenario.name,
        "sweep": scenario.sweep.model_dump(), "points": sweep_points(scenario.sweep),
        "tasks": [{"id": t.task_id, "kind": t.kind, "dir": str(t.path.relative_to(base))}
                  for t in tasks],
    })
    todo = [t for t in tasks if not t.complete]
    learners = sum(len(t.config["learners"]) if t.kind == "lockstep" else 1 for t in tasks)
    console.print(f"sweep {scenario.name}: {len(tasks)} tasks ({learners} training runs), "
                  f"{len(tasks) - len(todo)} already complete, {len(todo)} to run on "
                  f"{executor.name} (results in {base})")
    provenance = collect()
    status, _ = run_jobs([_job(t, provenance) for t in todo], executor, console,
                         len(tasks) - len(todo), unit="tasks")
    write_sensitivity_csv(sensitivity_rows(base), base / SENSITIVITY)
    return status, tasks


def best_table(rows: Sequence[Mapping[str, Any]]) -> Table:
    """The best point by mean total reward of each curve."""
    table = Table(title="sensitivity: best value by mean total reward over seeds")
    for col in ("backend", "condition", "safety", "parameter", "best", "total reward",
                "worst", "total reward "):
        table.add_column(col, justify="right")
    curves: dict[tuple[Any, ...], list[Mapping[str, Any]]] = defaultdict(list)
    for r in rows:
        curves[(r["backend"], r["condition"], r["safety"], r["parameter"])].append(r)
    for key, members in sorted(curves.items()):
        best = max(members, key=lambda r: r["total_reward_mean"])
        worst = min(members, key=lambda r: r["total_reward_mean"])

        def label(r: Mapping[str, Any]) -> str:
            return ";".join(f"{k}={v:g}" for k, v in r["point"].items())

        table.add_row(*key, label(best), f"{best['total_reward_mean']:.4g}", label(worst),
                      f"{worst['total_reward_mean']:.4g}")
    return table


def cmd_sweep(args: argparse.Namespace, console: Console) -> int:
    """Validate the sweep files, then run (or with --dry-run list) their unfinished tasks."""
    began = time.perf_counter()
    scenarios = [load_scenario(f, args.set or ()) for f in args.scenarios]
    for f, s in zip(args.scenarios, scenarios, strict=True):
        if s.sweep is None:
            raise UserError(f"{f}: no sweep block: expected a sweep file (or flightbench run)")
    root = Path(args.results)
    check_results_root(root)
    # Every sweep is planned and checked (trim, memory, names) before anything is written.
    plans = [plan_sweep(s, root) for s in scenarios]
    check_sweeps(list(zip(args.scenarios, scenarios, plans, strict=True)), root,
                 1 if args.address else executor_workers(args))
    if args.dry_run:
        for s, tasks in zip(scenarios, plans, strict=True):
            kinds: defaultdict[str, int] = defaultdict(int)
            for t in tasks:
                kinds[t.kind] += 1
            runs = sum(len(t.config["learners"]) if t.kind == "lockstep" else 1 for t in tasks)
            assert s.sweep is not None, "plan_sweep refuses a scenario without a sweep block"
            console.print(f"{s.name}: {len(sweep_points(s.sweep))} points, {len(tasks)} tasks "
                          f"({dict(kinds)}), {runs} training runs, "
                          f"{sum(t.complete for t in tasks)} tasks complete")
        return 0
    status = 0
    with executor_from_args(args, scenarios) as executor:
        for s, tasks in zip(scenarios, plans, strict=True):
            code, _ = run_sweep(s, root, executor, console, tasks)
            status = status or code
            if code == 130:
                break
            rows = sensitivity_rows(root / s.name)
            if rows:
                console.print(best_table(rows))
    console.print(f"wall time {time.perf_counter() - began:.1f} s")
    return status


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``flightbench sweep``."""
    p = subparsers.add_parser(
        "sweep", help="run the sweep block of scenario files (sensitivity analyses, grids)",
        description="Expand each file's sweep block into tasks (lock-step batches of tabular "
        "learners on the LTI backends, single runs elsewhere), run the unfinished ones on an "
        "executor and write sensitivity.csv; flightbench plot draws the curves.",
    )
    p.add_argument("scenarios", nargs="+", metavar="FILE", help="scenario files with a sweep")
    add_scenario_arguments(p, DEFAULT_ROOT, "sweeps store root")
    p.add_argument("--dry-run", action="store_true",
                   help="validate and list the tasks without running them")
    p.set_defaults(handler=cmd_sweep)
