"""Checks of a scenario that need more than its schema, made before anything is written.

The schema (:mod:`scenarios.config.schema`) checks every value on its own. What it cannot see is
checked here, by ``flightbench run`` and ``flightbench sweep`` after the files validate and
before the first directory of the store is made:

* **trim**: every condition a JSBSim backend (``jsbsim``, ``lti-jsbsim``) flies is trimmed
  once, through the cached linearisation (:func:`aircraft.linearise.linearise`, which the
  runs reuse), so that an untrimmable condition is refused instead of failing every run;
* **memory**: the Q-tables (states x levels x 8 bytes x learners of a lock-step batch), the
  DQN replay buffer and network, and the per-episode records of each run, times the runs
  that execute at once, against the machine's physical memory;
* **names**: the longest run (or sweep task) id must fit a directory name of the results
  file system (``NAME_MAX``), and the longest file path its ``PATH_MAX``;
* **results**: ``--results`` must be a directory or a path that does not exist yet;
* **external agents**: each ``kind: external`` agent's entry point must name a callable
  factory of an importable module, and the agent it returns (for the first training seed)
  must have the :class:`agents.base.Agent` methods (:func:`check_external_agents`).

Every problem is a :class:`~scenarios.config.schema.ScenarioError`: one line naming the file, the
key, the value and what was expected (exit status 2).
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from scenarios.config.limits import MAX_BATCH
from scenarios.config.names import JSBSIM_BACKENDS, LOCKSTEP_BACKENDS
from scenarios.config.schema import RunSpec, Scenario, ScenarioError, expand, sweep_conditions

if TYPE_CHECKING:
    from scenarios.studies.sweeps import SweepTask

__all__ = [
    "JSBSIM_BACKENDS",
    "check_external_agents",
    "check_names",
    "check_results_root",
    "check_runs",
    "check_sweeps",
    "check_trims",
    "format_bytes",
    "job_memory",
    "machine_memory_bytes",
]

#: Backends that trim JSBSim at each condition.
#: The observation the DQN network reads (envs.task.OBS_NAMES).
_OBS_SIZE = 6
#: One episode's record in memory: a dict of about 20 values on the Gymnasium path, one
#: row of the per-episode arrays on the lock-step kernel.
_ROW_BYTES_GYMNASIUM = 1_000
_ROW_BYTES_LOCKSTEP = 12 * 8
#: Copies of the Q-network's parameters in training: online and target networks, the
#: gradients and Adam's two moments.
_NETWORK_COPIES = 5
#: One replay-buffer transition per stored column: obs and next obs (float32), the action
#: (int64), reward, done and timeout (float32).
_TRANSITION_BYTES = 2 * _OBS_SIZE * 4 + 8 + 3 * 4
#: A Q-table is built once per learner and stacked into the batch: two copies at the peak.
_TABLE_COPIES = 2
#: The longest file name a run directory holds (an atomic write's temporary included).
_LONGEST_FILE = "telemetry-train.mcap.tmp-0123456789"


def machine_memory_bytes() -> int:
    """Physical memory of this machine (``SC_PHYS_PAGES x SC_PAGE_SIZE``)."""
    return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")


def format_bytes(n: float) -> str:
    """``8e11`` -> ``'800 GB'`` (decimal units, three significant digits)."""
    for unit in ("B", "kB", "MB", "GB", "TB", "PB", "EB"):
        if n < 1000 or unit == "EB":
            return f"{n:.3g} {unit}"
        n /= 1000
    raise AssertionError("unreachable")


# --------------------------------------------------------------------------- results root


def check_results_root(root: Path, option: str = "--results") -> None:
    """``root`` must be a writable directory, or a path whose first existing parent is one."""
    for path in (root, *root.absolute().parents):
        if not path.exists():
            continue
        if not path.is_dir():
            raise ScenarioError(f"{option} {root}: {path} is a file, not a directory; expected "
                                "a directory (or a path that does not exist yet)")
        if not os.access(path, os.W_OK | os.X_OK):
            raise ScenarioError(f"{option} {root}: {path} is not writable; expected a "
                                "directory this user can write to")
        return


def _check_dirs_free(root: Path, names: Iterable[str]) -> None:
    """No directory a command will make under ``root`` may already be a file."""
    if not root.is_dir():
        return
    for name in names:
        path = root / name
        if path.exists() and not path.is_dir():
            raise ScenarioError(f"--results {root}: {path} is a file, not a directory; "
                                "expected it to be a run directory or absent (move it away)")


def _name_limits(root: Path) -> tuple[int, int]:
    """``NAME_MAX`` and ``PATH_MAX`` of the file system ``root`` is (or will be) on."""
    existing = next((p for p in (root, *root.absolute().parents) if p.is_dir()), Path("/"))
    try:
        return os.pathconf(existing, "PC_NAME_MAX"), os.pathconf(existing, "PC_PATH_MAX")
    except (OSError, ValueError):
        return 255, 4096


def check_names(source: str, names: Iterable[str], root: Path, what: str = "run id") -> None:
    """The longest directory name must fit the file system, and so must its longest path."""
    longest = max(names, key=len, default="")
    name_max, path_max = _name_limits(root)
    if len(longest) > name_max:
        raise ScenarioError(
            f"{source}: name: the longest {what} {longest[:60]!r}... is {len(longest)} "
            f"characters; expected at most {name_max}, the longest directory name of "
            f"{root} (shorten the scenario's name or its agents' names)")
    path = root.absolute() / longest / _LONGEST_FILE
    if len(str(path)) >= path_max:
        raise ScenarioError(
            f"--results {root}: the run files' paths reach {len(str(path))} characters; "
            f"expected fewer than {path_max} (PATH_MAX): use a shorter --results path")


# --------------------------------------------------------------------------- trim


def check_trims(source: str, scenario: Scenario) -> None:
    """Trim every condition a JSBSim backend flies; an untrimmable one is a ScenarioError.

    The trims go through :func:`aircraft.linearise.linearise`'s cache, so the runs (and the
    worker processes forked after this) reuse them.
    """
    backends = [b for b in scenario.backends if b in JSBSIM_BACKENDS]
    if not backends:
        return
    from aircraft import AircraftError, TrimCondition
    from aircraft.linearise import linearise

    listed = {(c.vt_fps, c.h_ft): i for i, c in enumerate(scenario.conditions)}
    flown = (sweep_conditions(scenario.conditions, scenario.sweep)
             if scenario.sweep is not None else list(listed))
    mode, rate = scenario.env.pitch_mode, scenario.env.rate_hz
    for vt, h in flown:
        try:
            linearise(TrimCondition(vt, h), mode, rate)
        except AircraftError as exc:
            if (vt, h) in listed:
                key = f"conditions[{listed[(vt, h)]}]"
            else:
                assert scenario.sweep is not None
                j = next(j for j, p in enumerate(scenario.sweep.parameters) if p.is_condition)
                key = f"sweep.parameters[{j}]"
            raise ScenarioError(
                f"{source}: {key}: got vt_fps={vt:g}, h_ft={h:g} with backend "
                f"{backends[0]}: {exc}") from None


# --------------------------------------------------------------------------- memory


@dataclass(frozen=True)
class MemoryNeed:
    """One part of a job's memory: the scenario key that sizes it, what it is, its bytes."""

    key: str
    what: str
    bytes: int


def job_memory(
    scenario: Scenario, agent_name: str, learners: int = 1, lockstep: bool = False,
    recorded: int | None = None,
) -> list[MemoryNeed]:
    """Estimated peak memory of one job: ``learners`` learners of agent ``agent_name`` at once.

    Tabular: the Q-tables of the learners held at once, and the per-episode records of the
    ``recorded`` learners (default: ``learners``) the job keeps. DQN: the replay buffer, the
    network with its optimiser state, and the records.
    """
    i, agent = next((i, a) for i, a in enumerate(scenario.agents) if a.name == agent_name)
    task = scenario.task_config()
    levels = task.n_levels
    episodes = scenario.schedule_kwargs()["n_episodes"]
    row = _ROW_BYTES_LOCKSTEP if lockstep else _ROW_BYTES_GYMNASIUM
    needs = [MemoryNeed("protocol.episodes", "episode records",
                        episodes * (recorded or learners) * row)]
    if agent.kind == "tabular":
        states = math.prod(agent.bins.counts)
        # Name the factor that grew most from the thesis table (20 000 states x 11 levels).
        key = (f"agents[{i}].bins.counts" if states / 20_000 >= levels / 11
               else "task.n_levels")
        needs.append(MemoryNeed(key, f"Q-tables ({states:.3g} states x {levels} levels)",
                                states * levels * 8 * learners * _TABLE_COPIES))
        return needs
    if agent.kind in ("lqr", "reference", "external"):  # only the records are known
        return needs
    if agent.kind == "sb3":
        from agents.sb3_algorithms import algorithm_class, argument_default

        cls = algorithm_class(agent.algo)
        buffer_size = agent.params.get("buffer_size", argument_default(cls, "buffer_size", 0))
        needs.append(MemoryNeed(f"agents[{i}].params.buffer_size", "replay buffer",
                                int(buffer_size) * _TRANSITION_BYTES * learners))
        return needs
    from agents.dqn import DQNConfig  # no torch import
    from agents.sac import SACConfig

    defaults = SACConfig() if agent.kind == "sac" else DQNConfig()
    # SAC holds an actor and two critics (each with its copies) where DQN holds one Q-network.
    networks = 3 if agent.kind == "sac" else 1
    buffer_size = int(agent.params.get("buffer_size", defaults.buffer_size))
    net_arch = [int(w) for w in agent.params.get("net_arch", defaults.net_arch)]
    widths = [_OBS_SIZE, *net_arch, levels]
    parameters = sum(a * b + b for a, b in zip(widths, widths[1:], strict=False))
    key = f"agents[{i}].params.net_arch" if max(net_arch, default=0) >= levels else "task.n_levels"
    needs.append(MemoryNeed(f"agents[{i}].params.buffer_size", "replay buffer",
                            buffer_size * _TRANSITION_BYTES * learners))
    needs.append(MemoryNeed(key, f"Q-network ({parameters:.3g} parameters)",
                            parameters * 4 * _NETWORK_COPIES * networks * learners))
    return needs


def _check_memory(
    source: str, scenario: Scenario, jobs: Sequence[list[MemoryNeed]], concurrent: int,
) -> None:
    """Refuse when the largest jobs that run at once need more than the machine has."""
    if not jobs:
        return
    totals = sorted((sum(n.bytes for n in job), k) for k, job in enumerate(jobs))
    at_once = totals[-max(1, min(concurrent, len(totals))):]
    need = sum(t for t, _ in at_once)
    have = machine_memory_bytes()
    if need <= have:
        return
    biggest = jobs[totals[-1][1]]
    top = max(biggest, key=lambda n: n.bytes)
    parts = ", ".join(f"{n.what} {format_bytes(n.bytes)}" for n in biggest)
    several, fewer = "", ""
    if len(at_once) > 1:
        several = f"; {len(at_once)} jobs at once need {format_bytes(need)}"
        fewer = " (or fewer --workers)"
    got = _value_of(scenario, top.key)
    raise ScenarioError(
        f"{source}: {top.key}: got {got}; a job needs about {format_bytes(totals[-1][0])} of "
        f"memory ({parts}){several}, the machine has {format_bytes(have)}; expected a "
        f"smaller value{fewer}")


def _value_of(scenario: Scenario, key: str) -> str:
    """The value at a key path like ``agents[0].params.buffer_size``, for the message."""
    node: Any = scenario.model_dump()
    for part in key.replace("[", ".").replace("]", "").split("."):
        node = node[int(part)] if part.isdigit() else node[part]
    text = repr(node)
    return text if len(text) <= 60 else text[:57] + "..."


# --------------------------------------------------------------------------- entry points


def _lockstep(scenario: Scenario, spec: RunSpec) -> bool:
    """Whether the run trains on the lock-step kernel (as ``uses_lockstep`` decides).

    Tabular runs on an LTI backend do, unless the stack has the filter, which the kernels
    lack (``scenarios.run.training.uses_lockstep``).
    """
    return (spec.kind == "tabular" and spec.backend in LOCKSTEP_BACKENDS
            and spec.safety != "filter"
            and scenario.protocol.trainer == "auto" and scenario.log.telemetry != "all")


def check_external_agents(source: str, scenario: Scenario) -> None:
    """Every external agent's factory resolves and returns an agent with the protocol's methods.

    The factory is called once, with the agent's params and the first training seed, as the
    runner will call it; what it raises is reported as the agent's problem.
    """
    from agents.external import EntryPointError, make_external

    seed = scenario.protocol.train_seeds[0]
    for i, agent in enumerate(scenario.agents):
        if agent.kind != "external":
            continue
        try:
            make_external(agent.entry_point, agent.params, seed, agent.name)
        except EntryPointError as exc:
            raise ScenarioError(f"{source}: agents[{i}].entry_point: {exc}") from None
        except Exception as exc:  # the user's factory failed: say so, without its traceback
            raise ScenarioError(
                f"{source}: agents[{i}].entry_point: agent {agent.name!r}: the factory "
                f"{agent.entry_point!r} raised {type(exc).__name__}: {exc}") from None


def check_runs(
    scenarios: Sequence[tuple[str, Scenario]], root: Path, concurrent: int,
) -> None:
    """What ``flightbench run`` checks before it writes: results, agents, names, memory, trim."""
    check_results_root(root)
    for source, scenario in scenarios:
        check_external_agents(source, scenario)
    for source, scenario in scenarios:
        jobs: list[list[MemoryNeed]] = []
        specs = expand(scenario)
        check_names(source, (s.run_id for s in specs), root)
        _check_dirs_free(root, (s.run_id for s in specs))
        needs = {}
        for spec in specs:
            key = (spec.agent, _lockstep(scenario, spec))
            if key not in needs:
                needs[key] = job_memory(scenario, spec.agent, 1, key[1])
            jobs.append(needs[key])
        _check_memory(source, scenario, jobs, concurrent)
    for source, scenario in scenarios:
        check_trims(source, scenario)


def check_sweeps(
    planned: Sequence[tuple[str, Scenario, Sequence[SweepTask]]], root: Path, concurrent: int,
) -> None:
    """Everything ``flightbench sweep`` checks before it writes: the same, per sweep task."""
    check_results_root(root)
    for source, scenario, _ in planned:
        check_external_agents(source, scenario)
    for source, scenario, tasks in planned:
        check_names(source, [scenario.name, *(t.path.name for t in tasks)], root,
                    "sweep task id")
        _check_dirs_free(root, [scenario.name])
        for sub in ("tasks", "runs"):
            _check_dirs_free(root / scenario.name / sub,
                             [t.path.name for t in tasks if t.path.parent.name == sub])
        _check_dirs_free(root / scenario.name, ["tasks", "runs"])
        jobs = []
        for t in tasks:
            if t.kind == "lockstep":
                n = len(t.config["learners"])
                jobs.append(job_memory(scenario, t.config["agent"], min(MAX_BATCH, n), True, n))
            else:
                jobs.append(job_memory(scenario, t.config["agent"]["name"]))
        _check_memory(source, scenario, jobs, concurrent)
    for source, scenario, _ in planned:
        check_trims(source, scenario)
