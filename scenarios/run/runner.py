"""``flightbench run``: expand scenarios into runs, execute them, store them.

Runs execute on an executor (:mod:`scenarios.run.executors`): the local process pool by
default, or Ray (``--executor ray``, ``--address`` for an existing cluster). Each run is one
job that writes its own directory of the store, so a grid interrupted on one executor
resumes on the other.

A run is its resolved config (:mod:`scenarios.run.configs`, the stack from
:mod:`scenarios.config.integrations`): it trains (:mod:`scenarios.run.training`), then
plays greedy evaluation episodes on the fixed ``protocol.eval_seeds``, with the shield on and
off when the stack has one (:func:`scenarios.run.episodes.evaluate`), and writes the files
described in :mod:`scenarios.results.store`. A run whose ``summary.json`` is complete (and
matches its files) is skipped; an unfinished one resumes from its checkpoint (a lock-step
run, about a second, is repeated), or starts again when its checkpoint cannot be resumed
exactly; a corrupt one starts again. Interrupting loses only the runs in progress. Each run
is written under its lock: a second command on the same store skips the runs the first
holds (``skipped: ... held by another process``) and never redoes one the first completed.

Telemetry: when ``log.telemetry`` is ``eval`` or ``all``, the evaluation env (and with
``all`` the training env) is wrapped in :class:`scenarios.report.telemetry.TelemetryRecorder`
writing ``telemetry.mcap`` (``telemetry-train.mcap``) through ``McapEpisodeLog``. The eval
rows' ``episode`` index is the telemetry episode index.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
from rich.console import Console

from scenarios.config.preflight import check_runs
from scenarios.config.schema import (
    DEFAULT_SCENARIO,
    Scenario,
    ScenarioError,
    expand,
    load_scenario,
)
from scenarios.errors import UserError
from scenarios.report.leaderboard.aggregate import leaderboard_tables
from scenarios.report.leaderboard.render import print_tables
from scenarios.results import store
from scenarios.results.provenance import collect
from scenarios.run.configs import build_env, episodes_of, holds_config, resolve
from scenarios.run.episodes import EpisodeRow, evaluate
from scenarios.run.executors import (
    Executor,
    Job,
    LocalExecutor,
    add_executor_arguments,
    executor_from_args,
    executor_workers,
)
from scenarios.run.progress import run_jobs
from scenarios.run.training import (
    StaleCheckpoint,
    Trained,
    train_lockstep,
    train_through_gymnasium,
    uses_lockstep,
)

__all__ = ["add_scenario_arguments", "evaluate_run", "execute_run", "plan_runs", "register",
           "run_scenarios"]


# --------------------------------------------------------------------------- one run


def execute_run(
    config: Mapping[str, Any],
    run_dir: str | os.PathLike[str],
    provenance: Mapping[str, Any],
    report: Callable[[int], None] | None = None,
    on_episode: Callable[[dict[str, Any]], None] | None = None,
    wait: bool = True,
) -> dict[str, Any]:
    """Train, evaluate and store one run; resume it if it was interrupted.

    The whole run happens under the run's lock (:func:`scenarios.results.store.run_lock`), and
    whether it is complete is decided under it: a run another process finished meanwhile is
    returned as stored, not redone. A corrupt run (:func:`scenarios.results.store.inspect_run`) is
    cleared and run again from the start; an interrupted one loses the temporaries its
    writers left and resumes from its checkpoint, or from episode 0 if the checkpoint
    cannot be resumed exactly (each reported as one warning line).

    Args:
        config: a config from :func:`resolve`.
        run_dir: the run's directory (created if missing).
        provenance: :func:`scenarios.results.provenance.collect` of the calling process.
        report: called with a count of episodes as they finish (progress display).
        on_episode: called with each training row before it is stored (a test seam: raise
            from it to simulate an interruption).
        wait: wait for another process's lock on the run; ``False``: raise
            :class:`scenarios.results.store.RunHeld` at once.

    Returns:
        The summary written to ``summary.json`` (or already there).
    """
    out = Path(run_dir)
    out.mkdir(parents=True, exist_ok=True)
    with store.run_lock(out, wait=wait):
        state = store.inspect_run(out)
        if state.config is not None and not holds_config(out, config):
            raise UserError(f"{out} holds a run with another config; move it or use --results")
        if state.complete:
            assert state.summary is not None
            return state.summary
        _prepare_run(out, state, config)
        return _execute_locked(dict(config), out, provenance, report or (lambda n: None),
                               on_episode)


def _prepare_run(out: Path, state: store.RunState, config: Mapping[str, Any]) -> None:
    """Make a run directory ready to (re)start under its lock: no stale or corrupt files."""
    stale = store.remove_temporaries(out)
    if stale:
        store.warn(f"{out}: removed {len(stale)} temporary file(s) an interrupted writer left "
                   f"({', '.join(p.name for p in stale)})")
    if state.status == store.CORRUPT:
        store.warn(f"{out}: {state.reason}: running it again from the start")
        store.clear_run(out, keep=[store.CONFIG] if state.config is not None else [])
    if not (out / store.CONFIG).exists():
        store.write_json(out / store.CONFIG, config)


def _telemetry(config: Mapping[str, Any]) -> Any:
    """:mod:`scenarios.report.telemetry` when the run logs telemetry, else ``None``.

    Imported only then: the MCAP writer is not needed by a run that logs nothing.
    """
    if config["log"]["telemetry"] == "none":
        return None
    from scenarios.report import telemetry

    return telemetry


def _train(config: Mapping[str, Any], schedule: Any, out: Path, tele: Any, meta: dict[str, str],
           report: Callable[[int], None],
           on_episode: Callable[[dict[str, Any]], None] | None) -> Trained:
    """Train the run (again from episode 0 if its checkpoint cannot be resumed exactly)."""
    checkpoint = out / store.CHECKPOINT
    duration = float(config["task"]["duration_s"])
    train_log = None
    if tele is not None and config["log"]["telemetry"] == "all":
        train_log = tele.McapEpisodeLog(out / store.TELEMETRY_TRAIN, duration, meta)
    elif uses_lockstep(config):
        return train_lockstep(config, schedule, report)

    def train_telemetry(env: gym.Env) -> gym.Env:
        # A resumed run gets the same layer, recording nothing, so the checkpointed
        # generators line up with the stack; its training telemetry is not written.
        record = not checkpoint.exists()
        assert train_log is not None, "the training layer is only added where it is logged"
        if record:
            train_log.open()
        return tele.TelemetryRecorder(env, train_log, record=record, greedy=schedule.is_greedy)

    def train() -> Trained:
        return train_through_gymnasium(config, schedule, out, train_log,
                                       train_telemetry if train_log else None, report,
                                       on_episode)

    try:
        return train()
    except StaleCheckpoint as stale:
        store.warn(f"{out}: {stale}: training it again from episode 0")
        checkpoint.unlink(missing_ok=True)
        (out / store.EPISODES).unlink(missing_ok=True)
        return train()


def _evaluate(config: Mapping[str, Any], agent: Any, out: Path, tele: Any,
              meta: dict[str, str], report: Callable[[int], None]) -> list[EpisodeRow]:
    """The run's evaluation rows, its telemetry written when it logs any."""
    eval_log = None
    if tele is not None:
        duration = float(config["task"]["duration_s"])
        eval_log = tele.McapEpisodeLog(out / store.TELEMETRY, duration, meta).open()

    def eval_telemetry(e: gym.Env) -> gym.Env:
        return tele.TelemetryRecorder(e, eval_log, record=True, greedy=True)

    try:
        env = build_env(config, eval_telemetry if eval_log is not None else None)
        rows = evaluate(env, lambda obs, info: agent.act(obs, True, info),
                        config["eval_seeds"], report=report)
        env.close()
    except BaseException:
        if eval_log is not None:
            eval_log.abort()
        raise
    if eval_log is not None:
        eval_log.close()
    return rows


def _summary(config: Mapping[str, Any], out: Path, schedule: Any, trained: Trained,
             eval_rows: Sequence[EpisodeRow], agent_file: str | None,
             provenance: Mapping[str, Any], began: float) -> dict[str, Any]:
    """The run's ``summary.json``: aggregates, files and their checksums, provenance.

    ``agent_file`` ``None``: the run stores no agent (an evaluated-only run, which has no
    training episodes either).
    """
    band = float(config["task"]["safe_band_ft"])
    train_rows = trained.rows
    # A resumed run's earlier attempts trained the episodes before the resume point.
    earlier = float(sum(r["wall_s"] or 0.0 for r in train_rows[:trained.resumed]))
    by_mode: dict[str, list[EpisodeRow]] = {}
    for r in eval_rows:
        by_mode.setdefault(r["shield"], []).append(r)
    train_summary = store.aggregate(train_rows, band)
    train_summary["final_greedy"] = store.aggregate(
        train_rows[len(train_rows) - schedule.greedy_last:] if schedule.greedy_last else [], band
    )
    files = {"config": store.CONFIG,
             "episodes": store.EPISODES if (out / store.EPISODES).exists() else None,
             "eval": store.EVAL,
             "agent": agent_file,
             "telemetry": store.TELEMETRY if (out / store.TELEMETRY).exists() else None,
             "telemetry_train": store.TELEMETRY_TRAIN
             if (out / store.TELEMETRY_TRAIN).exists() else None}
    return {
        "format": store.SUMMARY_FORMAT,
        "status": "complete",
        "run_id": config["run_id"],
        "scenario": config["scenario"],
        "grid": config["grid"],
        "seeds": {"train": config["grid"]["seed"], "eval": config["eval_seeds"]},
        "config": config,
        "train": train_summary,
        "eval": {mode: store.aggregate(rs, band) for mode, rs in by_mode.items()},
        "resumed_from_episode": trained.resumed,
        "wall_time_s": time.perf_counter() - began + earlier,
        "resumed_wall_time_s": earlier,
        "train_wall_time_s": float(sum(r["wall_s"] or 0.0 for r in train_rows)),
        "files": files,
        "sha256": store.checksums(out, files.values()),
        "telemetry": files["telemetry"],
        "provenance": {**provenance},
    }


def _execute_locked(
    config: dict[str, Any], out: Path, provenance: Mapping[str, Any],
    report: Callable[[int], None], on_episode: Callable[[dict[str, Any]], None] | None,
) -> dict[str, Any]:
    """The body of :func:`execute_run`, holding the run's lock, its config stored."""
    from agents.schedule import Schedule

    began = time.perf_counter()
    schedule_cfg = config["schedule"]
    schedule = Schedule(**{**schedule_cfg, "decay_at": tuple(schedule_cfg["decay_at"])})
    tele = _telemetry(config)
    meta = {"run_id": config["run_id"], "scenario": config["scenario"],
            "seed": str(config["grid"]["seed"])}
    trained = _train(config, schedule, out, tele, meta, report, on_episode)
    store.write_jsonl(out / store.EPISODES, trained.rows)
    agent_file = store.AGENT_FILES[config["agent"]["kind"]]
    trained.agent.save(out / agent_file)
    eval_rows = _evaluate(config, trained.agent, out, tele, meta, report)
    store.write_jsonl(out / store.EVAL, eval_rows)
    summary = _summary(config, out, schedule, trained, eval_rows, agent_file, provenance, began)
    notes = getattr(trained.agent, "evaluation_notes", None)
    if callable(notes) and (agent_notes := notes()) is not None:
        summary["agent_notes"] = agent_notes  # e.g. the oracle's bound on its model
    store.write_json(out / store.SUMMARY, summary)
    (out / store.CHECKPOINT).unlink(missing_ok=True)
    return summary


def evaluate_run(config: Mapping[str, Any], agent: Any, out: Path,
                 provenance: Mapping[str, Any], agent_source: str) -> dict[str, Any]:
    """Score a trained ``agent`` as the runner scores its runs, stored as evaluated-only.

    The same evaluation as after training (:func:`_evaluate`: the config's eval seeds, the
    mechanism on and off, telemetry as the config logs it) into a run directory of its own:
    ``config.json`` (``config`` with ``evaluated_only: true``), ``eval.jsonl`` and a summary
    whose training aggregates are over no episodes, so the leaderboard's cost columns are
    empty rather than zero. ``agent_source`` (the file the agent was loaded from) is recorded.
    A directory evaluated before is evaluated again.
    """
    from agents.schedule import Schedule

    began = time.perf_counter()
    config = {**config, "evaluated_only": True, "agent_source": agent_source}
    out.mkdir(parents=True, exist_ok=True)
    with store.run_lock(out):
        store.remove_temporaries(out)
        store.clear_run(out)
        store.write_json(out / store.CONFIG, config)
        meta = {"run_id": config["run_id"], "scenario": config["scenario"],
                "seed": str(config["grid"]["seed"])}
        eval_rows = _evaluate(config, agent, out, _telemetry(config), meta, lambda n: None)
        store.write_jsonl(out / store.EVAL, eval_rows)
        schedule_cfg = config["schedule"]
        schedule = Schedule(**{**schedule_cfg, "decay_at": tuple(schedule_cfg["decay_at"])})
        summary = _summary(config, out, schedule, Trained([], agent), eval_rows, None,
                           provenance, began)
        summary.update({"evaluated_only": True, "agent_source": agent_source,
                        "train_wall_time_s": None})
        store.write_json(out / store.SUMMARY, summary)
    return summary


# --------------------------------------------------------------------------- many runs


def plan_runs(
    scenarios: Sequence[Scenario], root: Path
) -> list[tuple[dict[str, Any], Path, bool]]:
    """Every run of the scenarios as ``(config, run_dir, complete)``; checks before writing.

    A run directory that holds another config is an error: its results would be mixed. A
    corrupt one (:func:`scenarios.results.store.inspect_run`) is planned as incomplete: it runs
    again (and :func:`execute_run` reports why). ``complete`` is a first look, taken
    without the lock; :func:`execute_run` decides again under it.
    """
    planned, seen = [], set()
    for scenario in scenarios:
        for spec in expand(scenario):
            if spec.run_id in seen:
                raise ScenarioError(f"run {spec.run_id} appears twice: give the scenarios "
                                    "distinct names")
            seen.add(spec.run_id)
            config = resolve(scenario, spec)
            run_dir = root / spec.run_id
            state = store.inspect_run(run_dir)
            if state.config is not None and not holds_config(run_dir, config):
                raise ScenarioError(
                    f"{run_dir} holds a run of another config (changed scenario or --set?):"
                    " move it away or pass --results DIR"
                )
            planned.append((config, run_dir, state.complete))
    return planned


def _run_job(config: dict[str, Any], run_dir: str, provenance: dict[str, Any],
             report: Callable[[int], None]) -> dict[str, Any] | None:
    """One run as an executor job (:mod:`scenarios.run.executors`).

    Returns ``None`` when another process holds the run: this command leaves it to that one.
    """
    try:
        return execute_run(config, run_dir, provenance, report=report, wait=False)
    except store.RunHeld:
        return None


def run_scenarios(
    scenarios: Sequence[Scenario], root: Path, workers: int, console: Console,
    executor: Executor | None = None,
) -> tuple[int, list[dict[str, Any]]]:
    """Run every unfinished run; returns (exit status, summaries of all complete runs).

    ``executor`` defaults to the local process pool with ``workers`` processes.
    """
    planned = plan_runs(scenarios, root)
    todo = [(c, d) for c, d, complete in planned if not complete]
    skipped = len(planned) - len(todo)
    console.print(f"{len(planned)} runs: {skipped} already complete, {len(todo)} to run "
                  f"(results in {root})")
    provenance = collect()
    jobs = [Job(c["run_id"], _run_job, (c, str(d), provenance), episodes_of(c))
            for c, d in todo]
    own = executor is None
    executor = executor or LocalExecutor(max(1, workers))
    try:
        status, failures = run_jobs(jobs, executor, console, skipped)
    finally:
        if own:
            executor.close()
    states = {d: store.inspect_run(d) for _, d, _ in planned}
    if status != 130:
        # A job that neither failed nor completed its run found it held by another process.
        failed = {line.partition(": ")[0] for line in failures}
        for config, run_dir in todo:
            if not states[run_dir].complete and config["run_id"] not in failed:
                console.print(f"[yellow]skipped:[/yellow] {run_dir}: held by another "
                              "process; run the command again once it ends", markup=True)
    return status, [s.summary for s in states.values() if s.summary is not None]


def _print_leaderboard(root: Path, scenarios: Sequence[Scenario], console: Console) -> None:
    """The compact leaderboard of these scenarios' runs only, not of the whole store.

    Printed, never written: leaderboards are written by ``flightbench leaderboard``.
    """
    run_ids = {spec.run_id for scenario in scenarios for spec in expand(scenario)}
    runs = [r for r in store.scan_runs(root) if r.run_id in run_ids]
    print_tables(leaderboard_tables(root, runs=runs), console)


# --------------------------------------------------------------------------- CLI


def cmd_run(args: argparse.Namespace, console: Console) -> int:
    """Validate every named scenario (or the quick default), then run what is unfinished."""
    began = time.perf_counter()
    files = args.scenarios or [None]
    scenarios = [load_scenario(f, args.set or ()) for f in files]
    for f, scenario in zip(files, scenarios, strict=True):
        if scenario.sweep is not None:
            raise UserError(f"{f}: the scenario has a sweep block: expected flightbench sweep "
                            f"{f} (sweeps have a results layout of their own)")
    root = Path(args.results)
    sources = [str(f) if f is not None else str(DEFAULT_SCENARIO) for f in files]
    # Everything checkable is checked before the first directory is made (trim included).
    check_runs(list(zip(sources, scenarios, strict=True)), root,
               1 if args.address else executor_workers(args))
    with executor_from_args(args, scenarios) as executor:
        status, summaries = run_scenarios(scenarios, root, executor_workers(args), console,
                                          executor=executor)
    if summaries:
        _print_leaderboard(root, scenarios, console)
    console.print(f"wall time {time.perf_counter() - began:.1f} s")
    return status


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``flightbench run``."""
    p = subparsers.add_parser(
        "run", help="run scenario files (default: the quick default scenario)",
        description="Expand scenarios into runs (backend x condition x agent x safety x seed),"
        " run the unfinished ones on an executor (process pool or Ray) and store them under "
        "--results.",
    )
    p.add_argument("scenarios", nargs="*", metavar="FILE",
                   help="scenario YAML files (none: scenarios/default.yaml)")
    add_scenario_arguments(p, store.DEFAULT_ROOT, "results store root")
    p.set_defaults(handler=cmd_run)


def add_scenario_arguments(p: argparse.ArgumentParser, results: Path, what: str) -> None:
    """``--set``, ``--results`` and the executor's options (shared by run and sweep)."""
    p.add_argument("--set", action="append", metavar="KEY.PATH=VALUE",
                   help="override a scenario field, e.g. protocol.episodes=20 (repeatable)")
    p.add_argument("--results", default=str(results), help=f"{what} (default: {results})")
    add_executor_arguments(p)
