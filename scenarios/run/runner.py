"""``flightbench run``: expand scenarios into runs, execute them, store them.

Runs execute on an executor (:mod:`scenarios.run.executors`): the local process pool by default,
or Ray (``--executor ray``, ``--address`` for an existing cluster). Each run is one job that
writes its own directory of the store, so a grid interrupted on one executor resumes on the
other.

Each grid point (:class:`~scenarios.config.schema.RunSpec`) is first *resolved* into a plain
JSON-able config (:func:`resolve`): the task, the env stack of its safety integration, the
agent config after the integration, the schedule and the evaluation seeds. That config is
all a worker needs, it is saved as ``config.json``, and a run can be rebuilt from it alone.

Safety integrations -> env stack (bottom to top) and agent settings:

========================  ==========================================================  =====
tabular ``pure``          (none)
tabular ``rpf``           PotentialFieldWrapper, RewardShaping(rpf, k=safety.rpf_k)
tabular ``qpf``           PotentialFieldWrapper; agent ``qpf`` = current (unless set)
tabular ``qpf-backtracking``  PotentialFieldWrapper, BacktrackingShield; agent policy
                          ``backtracking`` and QPF
tabular ``qpf-softmax``   PotentialFieldWrapper; agent policy ``softmax2`` and QPF
dqn ``none``              (none); DQNConfig.integration = none
dqn ``shaping``           PotentialFieldWrapper, RewardShaping(safety.dqn_shaping);
                          integration = rpf | potential
dqn ``q-modifier``        PotentialFieldWrapper; integration = q-modifier
dqn ``shield``            PotentialFieldWrapper, BacktrackingShield; integration = shield
dqn ``backtracking``      as ``shield``, and ``field_epsilon_factor`` = 0.5 (unless set):
                          the tabular backtracking policy's halved ε in the field
========================  ==========================================================  =====

Tabular stacks end in ``TableDiscretisation`` (the agent's ``bins``, thesis Table 1 by
default). The runner adds
:class:`EpisodeStats` on top (and ``scenarios.report.telemetry.TelemetryRecorder`` when telemetry
is logged); neither changes what passes through.

A run trains on its seed, checkpointing every ``protocol.checkpoint_every`` episodes where
the agent supports it (``train(checkpoint_path=, checkpoint_every=)``: the tabular and DQN
agents on the Gymnasium path; a lock-step batch is not checkpointed), then
plays greedy evaluation episodes on the fixed ``protocol.eval_seeds``, with the shield on and
off when the stack has one, and writes the files described in :mod:`scenarios.results.store`. A run
whose ``summary.json`` is complete (and matches its files) is skipped; an unfinished one
resumes from its checkpoint (a lock-step run, about a second, is repeated), or starts again
when its checkpoint cannot be resumed exactly; a corrupt one starts again. Interrupting
loses only the runs in progress. Each run is written under its lock: a second command on
the same store skips the runs the first holds (``skipped: ... held by another process``)
and never redoes one the first completed.

Telemetry seam: when ``log.telemetry`` is ``eval`` or ``all`` and :mod:`scenarios.report.telemetry`
is importable, the evaluation env (and with ``all`` the training env) is wrapped in its
``TelemetryRecorder`` writing ``telemetry.mcap`` (``telemetry-train.mcap``) through
``McapEpisodeLog``. The eval rows' ``episode`` index is the telemetry episode index.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import inspect
import os
import signal
import time
import traceback
import zipfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from rich.console import Console
from rich.progress import (
    BarColumn,
    Progress,
    ProgressColumn,
    Task,
    TextColumn,
    TimeRemainingColumn,
)
from rich.table import Table
from rich.text import Text

from scenarios.config.names import LOCKSTEP_BACKENDS
from scenarios.config.schema import RunSpec, Scenario, ScenarioError, expand, load_scenario
from scenarios.errors import UserError
from scenarios.results import store
from scenarios.run.executors import EXECUTORS, Executor, Job, LocalExecutor, make_executor

__all__ = [
    "EpisodeStats",
    "build_agent",
    "build_env",
    "execute_run",
    "add_executor_arguments",
    "executor_from_args",
    "plan_runs",
    "register",
    "resolve",
    "run_jobs",
    "run_scenarios",
]

CONFIG_FORMAT = store.CONFIG_FORMAT

# --------------------------------------------------------------------------- resolution


def _wrapper(name: str, **kwargs: Any) -> dict[str, Any]:
    return {"wrapper": name, "kwargs": kwargs}


def _tabular_settings(
    safety: str, params: dict[str, Any], scenario: Scenario, agent: Any
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    s = scenario.safety
    field = _wrapper("PotentialFieldWrapper", field=s.field.model_dump(), lookahead_s=s.lookahead_s)
    shield = _wrapper("BacktrackingShield", **s.shield.model_dump())
    params = dict(params)
    qpf = params["qpf"] if params["qpf"] != "off" else "current"
    stacks = {
        "pure": [],
        "rpf": [field, _wrapper("RewardShaping", mode="rpf", k=s.rpf_k, gamma=params["gamma"])],
        "qpf": [field],
        "qpf-backtracking": [field, shield],
        "qpf-softmax": [field],
    }
    # The integration decides where the field enters: only the QPF variants touch the table,
    # and only backtracking and softmax change the policy.
    params["qpf"] = qpf if safety.startswith("qpf") else "off"
    params["policy"] = {"qpf-backtracking": "backtracking", "qpf-softmax": "softmax2"}.get(
        safety, "epsilon-greedy")
    table = _wrapper("TableDiscretisation", bins=asdict(agent.bins.spec()))
    return params, [*stacks[safety], table]


def _dqn_settings(
    safety: str, params: dict[str, Any], scenario: Scenario, agent: Any
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    from agents.dqn import DQNConfig  # no torch import

    s = scenario.safety
    field = _wrapper("PotentialFieldWrapper", field=s.field.model_dump(), lookahead_s=s.lookahead_s)
    integration = {"none": "none", "shaping": s.dqn_shaping, "q-modifier": "q-modifier",
                   "shield": "shield", "backtracking": "shield"}[safety]
    if safety == "backtracking":  # the tabular policy's halved ε in the field, unless set
        params = {"field_epsilon_factor": 0.5, **params}
    config = DQNConfig.from_dict({**params, "integration": integration})
    stacks = {
        "none": [],
        "shaping": [field, _wrapper(
            "RewardShaping", mode=s.dqn_shaping,
            k=s.rpf_k if s.dqn_shaping == "rpf" else s.potential_k, gamma=config.gamma)],
        "q-modifier": [field],
        "shield": [field, _wrapper("BacktrackingShield", **s.shield.model_dump())],
    }
    stacks["backtracking"] = stacks["shield"]
    return config.to_dict(), stacks[safety]


def resolve(scenario: Scenario, spec: RunSpec) -> dict[str, Any]:
    """The plain config of one run (``config.json``; see :mod:`scenarios.results.store`)."""
    agent = next(a for a in scenario.agents if a.name == spec.agent)
    params = agent.params.model_dump() if agent.kind == "tabular" else dict(agent.params)
    settings = _tabular_settings if agent.kind == "tabular" else _dqn_settings
    params, wrappers = settings(spec.safety, params, scenario, agent)
    schedule = scenario.schedule_kwargs()
    schedule["decay_at"] = list(schedule["decay_at"])
    return {
        "format": CONFIG_FORMAT,
        "run_id": spec.run_id,
        "scenario": scenario.name,
        "grid": asdict(spec),
        "task": asdict(scenario.task_config()),
        "env": scenario.env.model_dump(),
        "safety": scenario.safety.model_dump(),
        "agent": {"name": agent.name, "kind": agent.kind, "params": params},
        "wrappers": wrappers,
        "schedule": schedule,
        "eval_seeds": list(scenario.protocol.eval_seeds),
        "checkpoint_every": scenario.protocol.checkpoint_every,
        "trainer": scenario.protocol.trainer,
        "log": scenario.log.model_dump(),
    }


# --------------------------------------------------------------------------- building


class EpisodeStats(gym.Wrapper):
    """Tallies the task metrics of each episode from ``info``; changes nothing it passes on.

    ``last`` holds the metrics of the most recently finished episode (keys as the episode
    rows of :mod:`scenarios.results.store`, less ``phase``/``episode``/``seed``/``shield``/
    ``greedy``/``epsilon``/``wall_s``). It survives the next reset, so a vector env that resets on
    ``done`` before the agent's callback runs still leaves it readable.
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.last: dict[str, Any] | None = None
        self._clear()

    def _clear(self) -> None:
        self._n = 0
        self._ret = self._raw = self._cost = self._q2 = self._h2 = self._hmax = 0.0
        self._interventions = 0

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        """Reset and start a new tally."""
        self._clear()
        return self.env.reset(**kwargs)

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        """Step and add the step to the tally."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._n += 1
        self._ret += float(reward)
        self._raw += float(info.get("reward_raw", reward))
        self._cost += float(info.get("cost", 0.0))
        q, h = float(info["q_err_deg_s"]), float(info["h_err_ft"])
        self._q2 += q * q
        self._h2 += h * h
        self._hmax = max(self._hmax, abs(h))
        shield = info.get("shield")
        self._interventions += bool(shield is not None and shield.get("intervened", False))
        if terminated or truncated:
            self.last = {
                "return": self._ret,
                "return_raw": self._raw,
                "length": self._n,
                "q_rmse_deg_s": float(np.sqrt(self._q2 / self._n)),
                "h_rmse_ft": float(np.sqrt(self._h2 / self._n)),
                "max_abs_h_err_ft": self._hmax,
                "cost": self._cost,
                "interventions": self._interventions,
                "terminated": bool(terminated),
                "truncated": bool(truncated),
                "termination": info.get("termination"),
            }
        return obs, reward, terminated, truncated, info


def _wrapper_classes() -> dict[str, type]:
    from envs import wrappers

    return {name: getattr(wrappers, name) for name in (
        "PotentialFieldWrapper", "RewardShaping", "BacktrackingShield", "TableDiscretisation")}


def build_env(
    config: Mapping[str, Any], telemetry: Callable[[gym.Env], gym.Env] | None = None
) -> EpisodeStats:
    """The env stack of a resolved config, topped by :class:`EpisodeStats`."""
    from envs.f16 import F16PitchTrackEnv

    grid, env_cfg = config["grid"], config["env"]
    env: gym.Env = F16PitchTrackEnv(
        backend=grid["backend"], vt_fps=grid["vt_fps"], h_ft=grid["h_ft"],
        task=dict(config["task"]), pitch_mode=env_cfg["pitch_mode"],
        rate_hz=env_cfg["rate_hz"], thesis_corrected=env_cfg["thesis_corrected"],
    )
    classes = _wrapper_classes()
    for layer in config["wrappers"]:
        env = classes[layer["wrapper"]](env, **layer["kwargs"])
    if telemetry is not None:
        env = telemetry(env)
    return EpisodeStats(env)


def build_agent(config: Mapping[str, Any]) -> Any:
    """A fresh agent for a resolved config (DQN imported only when needed)."""
    agent = config["agent"]
    if agent["kind"] == "tabular":
        from agents.tabular import TabularAgent, TabularConfig

        return TabularAgent(TabularConfig.from_dict(agent["params"]))
    from agents.dqn import DQNAgent, DQNConfig

    return DQNAgent(DQNConfig.from_dict(agent["params"]))


def _shield_layer(env: gym.Env) -> Any:
    layer: Any = env
    while isinstance(layer, gym.Wrapper):
        if hasattr(layer, "set_enabled"):
            return layer
        layer = layer.env
    return None


def _telemetry_module() -> Any:
    if importlib.util.find_spec("scenarios.report.telemetry") is None:
        return None
    return importlib.import_module("scenarios.report.telemetry")


# --------------------------------------------------------------------------- one run


def _eval_rows(
    agent: Any, env: EpisodeStats, seeds: Sequence[int], report: Callable[[int], None]
) -> list[dict[str, Any]]:
    shield = _shield_layer(env)
    modes = ("on", "off") if shield is not None else ("none",)
    rows = []
    for mode in modes:
        if shield is not None:
            shield.set_enabled(mode == "on")
        for seed in seeds:
            start = time.perf_counter()
            obs, info = env.reset(seed=int(seed))
            done = False
            while not done:
                obs, _, terminated, truncated, info = env.step(agent.act(obs, True, info))
                done = terminated or truncated
            assert env.last is not None
            rows.append({"phase": "eval", "episode": len(rows), "seed": int(seed),
                         "shield": mode, "greedy": True, "epsilon": 0.0, **env.last,
                         "wall_s": time.perf_counter() - start})
            report(1)
    if shield is not None:
        shield.set_enabled(True)
    return rows


class _StaleCheckpoint(Exception):
    """A checkpoint that cannot be resumed exactly: its rows are lost or it is unreadable."""


#: What restoring a damaged checkpoint raises (truncated archive, bad JSON, missing keys).
_RESTORE_ERRORS = (OSError, EOFError, ValueError, KeyError, zipfile.BadZipFile)
#: Row field -> the agent's own record of it (:class:`~agents.base.EpisodeMetrics`).
_RECORDED = {"episode": "episode", "greedy": "greedy", "epsilon": "epsilon",
             "return": "episode_return", "length": "length", "cost": "cost",
             "interventions": "interventions", "terminated": "terminated",
             "truncated": "truncated", "termination": "termination"}


def _row_matches(row: Mapping[str, Any], m: Any) -> bool:
    """Whether a stored training row is the one the agent recorded for that episode."""
    return {k: row.get(k) for k in _RECORDED} == store.normalise(
        {k: getattr(m, field) for k, field in _RECORDED.items()})


def _stored_rows(out: Path) -> dict[int, dict[str, Any]]:
    """The stored training rows by episode; an unreadable file is a stale checkpoint."""
    try:
        return {int(r["episode"]): r for r in store.read_jsonl(out / store.EPISODES)}
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise _StaleCheckpoint(f"{store.EPISODES} is unreadable "
                               f"({store.describe_damage(exc)})") from exc


def _train_through_gymnasium(
    config: Mapping[str, Any], schedule: Any, out: Path, train_log: Any,
    telemetry: Callable[[gym.Env], gym.Env] | None, report: Callable[[int], None],
    on_episode: Callable[[dict[str, Any]], None] | None,
) -> tuple[list[dict[str, Any]], Any, list[Any], list[int]]:
    """Train one agent episode by episode through its Gymnasium stack, with checkpoints.

    A resumed run must get back the rows of every episode its checkpoint covers, exactly:
    if ``episodes.jsonl`` lacks one of them, holds another, or the checkpoint cannot be
    restored, this raises :class:`_StaleCheckpoint` (at the first resumed episode at the
    latest) and the caller trains again from episode 0.
    """
    from agents.base import checkpoint_due

    checkpoint = out / store.CHECKPOINT
    env = build_env(config, telemetry)
    agent = build_agent(config)
    resumable = "checkpoint_path" in inspect.signature(agent.train).parameters
    resuming = resumable and checkpoint.exists()
    rows = _stored_rows(out) if resuming else {}
    every = int(config["checkpoint_every"])
    last_time = [time.perf_counter()]
    fresh = [0]
    restored = [False]  # the agent is past restoring its checkpoint

    def callback(m: Any) -> None:
        if resuming and not restored[0]:  # the first episode after the checkpoint's last
            restored[0] = True
            lost = [k for k in range(m.episode) if k not in rows]
            if lost:
                raise _StaleCheckpoint(
                    f"{store.EPISODES} lacks {len(lost)} of the {m.episode} rows its "
                    f"checkpoint covers (first lost: episode {lost[0]})")
            for k in [k for k in rows if k >= m.episode]:  # an attempt past the checkpoint
                del rows[k]
        now = time.perf_counter()
        stats = env.last or {}
        row = {"phase": "train", "episode": m.episode, "seed": None,
               "shield": "on" if _shield_layer(env) is not None else "none",
               "greedy": m.greedy, "epsilon": m.epsilon, **stats,
               "return": m.episode_return, "length": m.length, "cost": m.cost,
               "interventions": m.interventions, "terminated": m.terminated,
               "truncated": m.truncated, "termination": m.termination,
               "wall_s": now - last_time[0]}
        last_time[0] = now
        fresh[0] += 1
        if on_episode is not None:
            on_episode(row)
        rows[m.episode] = row
        report(1)
        # Rows reach the disk before each checkpoint of the agent (the final one included),
        # so a checkpoint never runs ahead of the rows.
        if checkpoint_due(m.episode + 1, every, schedule.n_episodes):
            store.write_jsonl(out / store.EPISODES,
                              [rows[k] for k in sorted(rows) if k <= m.episode])

    kwargs: dict[str, Any] = {}
    if resumable:
        kwargs = {"checkpoint_path": checkpoint, "checkpoint_every": every}
    try:
        history = agent.train(env, schedule, int(config["grid"]["seed"]), callback, **kwargs)
    except _RESTORE_ERRORS as exc:
        if train_log is not None and train_log.is_open:
            train_log.abort()
        if resuming and not restored[0]:
            raise _StaleCheckpoint(f"{store.CHECKPOINT} cannot be restored "
                                   f"({store.describe_damage(exc)})") from exc
        raise
    except BaseException:
        if train_log is not None and train_log.is_open:
            train_log.abort()
        raise
    if train_log is not None and train_log.is_open:
        train_log.close()
    for m in history[:len(history) - fresh[0]]:  # the episodes the checkpoint brought back
        if m.episode not in rows or not _row_matches(rows[m.episode], m):
            raise _StaleCheckpoint(f"{store.EPISODES} does not hold the checkpoint's row of "
                                   f"episode {m.episode}")
    train_rows = [rows[m.episode] for m in history]
    return train_rows, agent, history, fresh




def uses_lockstep(config: Mapping[str, Any]) -> bool:
    """Whether a run trains on :class:`~agents.tabular.lockstep.LockstepTabular`.

    Tabular learners on the LTI backends do: the kernel reproduces the Gymnasium stack bit
    for bit (tested in ``tests/agents/test_batched.py``) at a few hundred times its speed, so
    a full 3000-episode thesis run takes about a second. Such a run is not checkpointed; an
    interruption repeats it.
    """
    return (config.get("trainer", "auto") == "auto" and config["agent"]["kind"] == "tabular"
            and config["grid"]["backend"] in LOCKSTEP_BACKENDS)


def lockstep_env(
    backend: str, vt_fps: float, h_ft: float, task: Mapping[str, Any], env_cfg: Mapping[str, Any],
) -> Any:
    """The batched LTI env whose model and task the lock-step learners fly."""
    from envs import BatchedLTIVectorEnv

    return BatchedLTIVectorEnv(
        1, backend=backend, vt_fps=vt_fps, h_ft=h_ft, task=dict(task),
        pitch_mode=env_cfg["pitch_mode"], rate_hz=env_cfg["rate_hz"],
        thesis_corrected=env_cfg["thesis_corrected"],
    )


def lockstep_stack(wrappers: Sequence[Mapping[str, Any]]) -> tuple[Any, Any]:
    """A resolved wrapper stack as the lock-step kernel's ``(EnvStack, BinSpec)``."""
    from agents.tabular.lockstep import EnvStack
    from envs.wrappers import THESIS_TABLE1, BinSpec, PotentialField

    stack: dict[str, Any] = {}
    bins = THESIS_TABLE1
    for layer in wrappers:
        kw = layer["kwargs"]
        if layer["wrapper"] == "PotentialFieldWrapper":
            stack.update(field=PotentialField.coerce(kw["field"]), lookahead_s=kw["lookahead_s"])
        elif layer["wrapper"] == "RewardShaping":
            stack.update(shaping=kw["mode"], k_shaping=kw["k"], shaping_gamma=kw["gamma"])
        elif layer["wrapper"] == "BacktrackingShield":
            stack.update(shield=True, u_high=kw["u_high"], penalty=kw["penalty"],
                         override=kw["override"])
        elif layer["wrapper"] == "TableDiscretisation":
            bins = BinSpec.coerce(kw["bins"])
    return EnvStack(**stack), bins


def train_lockstep(
    config: Mapping[str, Any], schedule: Any, report: Callable[[int], None],
) -> tuple[list[dict[str, Any]], Any]:
    """Train one tabular run on the lock-step kernel; returns its rows and the agent."""
    from agents.tabular import TabularConfig
    from agents.tabular.lockstep import LockstepTabular

    grid = config["grid"]
    env = lockstep_env(grid["backend"], grid["vt_fps"], grid["h_ft"], config["task"],
                       config["env"])
    stack, bins = lockstep_stack(config["wrappers"])
    agent_config = TabularConfig.from_dict(config["agent"]["params"])
    has_field = any(w["wrapper"] == "PotentialFieldWrapper" for w in config["wrappers"])
    if not has_field and (agent_config.qpf != "off" or agent_config.policy in (
            "backtracking", "softmax1", "softmax2")):
        # The kernel always knows the field; the Gymnasium agent would find no info["apf"].
        raise ValueError(f"qpf={agent_config.qpf!r}, policy={agent_config.policy!r} need the "
                         "potential field, but the run's stack has no PotentialFieldWrapper")
    learners = LockstepTabular(
        env, agent_config, seeds=[int(grid["seed"])],
        stack=stack, bins=bins,
    )
    began = time.perf_counter()
    history = learners.train(schedule)
    n = history.greedy.shape[0]
    report(n)
    wall = (time.perf_counter() - began) / n  # the kernel times the run, not each episode
    shielded = "on" if stack.shield else "none"
    rows = [{
        "phase": "train", "episode": e, "seed": None, "shield": shielded,
        "greedy": bool(history.greedy[e]), "epsilon": float(history.epsilon[0, e]),
        "return": float(history.episode_return[0, e]),
        "return_raw": float(history.return_raw[0, e]), "length": int(history.length[0, e]),
        "q_rmse_deg_s": float(history.q_rmse[0, e]), "h_rmse_ft": float(history.h_rmse[0, e]),
        "max_abs_h_err_ft": float(history.max_abs_h_err[0, e]),
        "cost": float(history.cost[0, e]), "interventions": int(history.interventions[0, e]),
        "terminated": bool(history.terminated[0, e]),
        "truncated": not bool(history.terminated[0, e]),
        "termination": "envelope" if history.terminated[0, e] else "time", "wall_s": wall,
    } for e in range(n)]
    return rows, learners.agent(0)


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


def _execute_locked(
    config: dict[str, Any], out: Path, provenance: Mapping[str, Any],
    report: Callable[[int], None], on_episode: Callable[[dict[str, Any]], None] | None,
) -> dict[str, Any]:
    """The body of :func:`execute_run`, holding the run's lock, its config stored."""
    began = time.perf_counter()
    kind, schedule_cfg = config["agent"]["kind"], config["schedule"]
    from agents.schedule import Schedule

    schedule = Schedule(**{**schedule_cfg, "decay_at": tuple(schedule_cfg["decay_at"])})
    checkpoint = out / store.CHECKPOINT
    mode = config["log"]["telemetry"]
    tele = _telemetry_module() if mode != "none" else None
    meta = {"run_id": config["run_id"], "scenario": config["scenario"],
            "seed": str(config["grid"]["seed"])}
    duration = float(config["task"]["duration_s"])
    train_log = None
    if tele is not None and mode == "all":
        train_log = tele.McapEpisodeLog(out / store.TELEMETRY_TRAIN, duration, meta)

    def train_telemetry(env: gym.Env) -> gym.Env:
        # A resumed run gets the same layer, recording nothing, so the checkpointed
        # generators line up with the stack; its training telemetry is not written.
        record = not checkpoint.exists()
        if record:
            train_log.open()
        return tele.TelemetryRecorder(env, train_log, record=record, greedy=schedule.is_greedy)

    if train_log is None and uses_lockstep(config):
        train_rows, agent = train_lockstep(config, schedule, report)
        history, fresh = train_rows, [len(train_rows)]
    else:
        def train() -> tuple[list[dict[str, Any]], Any, list[Any], list[int]]:
            return _train_through_gymnasium(
                config, schedule, out, train_log, train_telemetry if train_log else None,
                report, on_episode)

        try:
            train_rows, agent, history, fresh = train()
        except _StaleCheckpoint as stale:
            store.warn(f"{out}: {stale}: training it again from episode 0")
            checkpoint.unlink(missing_ok=True)
            (out / store.EPISODES).unlink(missing_ok=True)
            train_rows, agent, history, fresh = train()
    store.write_jsonl(out / store.EPISODES, train_rows)
    agent_file = store.AGENT_FILES[kind]
    agent.save(out / agent_file)

    eval_log = None
    if tele is not None:
        eval_log = tele.McapEpisodeLog(out / store.TELEMETRY, duration, meta).open()

    def eval_telemetry(e: gym.Env) -> gym.Env:
        return tele.TelemetryRecorder(e, eval_log, record=True, greedy=True)

    try:
        eval_env = build_env(config, eval_telemetry if eval_log is not None else None)
        eval_rows = _eval_rows(agent, eval_env, config["eval_seeds"], report)
        eval_env.close()
    except BaseException:
        if eval_log is not None:
            eval_log.abort()
        raise
    if eval_log is not None:
        eval_log.close()
    store.write_jsonl(out / store.EVAL, eval_rows)

    band = float(config["task"]["safe_band_ft"])
    by_mode: dict[str, list[dict[str, Any]]] = {}
    for r in eval_rows:
        by_mode.setdefault(r["shield"], []).append(r)
    train_summary = store.aggregate(train_rows, band)
    train_summary["final_greedy"] = store.aggregate(
        train_rows[len(train_rows) - schedule.greedy_last:] if schedule.greedy_last else [], band
    )
    files = {"config": store.CONFIG, "episodes": store.EPISODES, "eval": store.EVAL,
             "agent": agent_file,
             "telemetry": store.TELEMETRY if (out / store.TELEMETRY).exists() else None,
             "telemetry_train": store.TELEMETRY_TRAIN
             if (out / store.TELEMETRY_TRAIN).exists() else None}
    summary = {
        "format": store.SUMMARY_FORMAT,
        "status": "complete",
        "run_id": config["run_id"],
        "scenario": config["scenario"],
        "grid": config["grid"],
        "seeds": {"train": config["grid"]["seed"], "eval": config["eval_seeds"]},
        "config": config,
        "train": train_summary,
        "eval": {mode: store.aggregate(rs, band) for mode, rs in by_mode.items()},
        "resumed_from_episode": len(history) - fresh[0],
        "wall_time_s": time.perf_counter() - began,
        "train_wall_time_s": float(sum(r["wall_s"] or 0.0 for r in train_rows)),
        "files": files,
        "sha256": store.checksums(out, files.values()),
        "telemetry": files["telemetry"],
        "provenance": {**provenance},
    }
    store.write_json(out / store.SUMMARY, summary)
    checkpoint.unlink(missing_ok=True)
    return summary


# --------------------------------------------------------------------------- many runs


def holds_config(run_dir: Path, config: Mapping[str, Any]) -> bool:
    """Whether ``run_dir``'s stored config is ``config``.

    Agent parameters added to the agent's config class after a run was written count at
    their defaults, which keep the behaviour the run had: upgrading flightbench does not
    orphan a results store. A ``config.json`` that cannot be read holds no other config
    (``True``): the run is corrupt, and :func:`execute_run` starts it again with ``config``.
    """
    try:
        stored = store.read_json(Path(run_dir) / store.CONFIG)
    except (OSError, ValueError):
        return True
    wanted = store.normalise(config)
    if stored == wanted:
        return True
    agent = stored.get("agent") if isinstance(stored, dict) else None
    if not isinstance(agent, dict) or not isinstance(agent.get("params"), dict):
        return False
    if agent.get("kind") == "dqn":
        from agents.dqn import DQNConfig  # no torch import

        config_class: Any = DQNConfig
    elif agent.get("kind") == "tabular":
        from agents.tabular import TabularConfig

        config_class = TabularConfig
    else:
        return False
    try:
        params = config_class.from_dict(agent["params"]).to_dict()
    except (TypeError, ValueError):
        return False
    return store.normalise({**stored, "agent": {**agent, "params": params}}) == wanted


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


def _episodes_of(config: Mapping[str, Any]) -> int:
    seeds = len(config["eval_seeds"])
    shielded = any(w["wrapper"] == "BacktrackingShield" for w in config["wrappers"])
    return int(config["schedule"]["n_episodes"]) + seeds * (2 if shielded else 1)


def _run_job(config: dict[str, Any], run_dir: str, provenance: dict[str, Any],
             report: Callable[[int], None]) -> dict[str, Any] | None:
    """One run as an executor job (:mod:`scenarios.run.executors`).

    Returns ``None`` when another process holds the run: this command leaves it to that one.
    """
    try:
        return execute_run(config, run_dir, provenance, report=report, wait=False)
    except store.RunHeld:
        return None


class _RateColumn(ProgressColumn):
    def render(self, task: Task) -> Text:
        speed = task.finished_speed or task.speed
        return Text("-- ep/s" if speed is None else f"{speed:.1f} ep/s")


class _Interrupted(KeyboardInterrupt):
    """SIGTERM, raised in the main thread the way Ctrl-C raises ``KeyboardInterrupt``.

    A subclass of it, so that everything that treats Ctrl-C as a stop treats SIGTERM alike:
    a job's error handling (``except Exception``) does not take it for that job's failure,
    and Ray's blocking calls, which turn only a ``KeyboardInterrupt`` from a signal handler
    into a clean return, raise it instead of a ``SystemError``.
    """


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise _Interrupted(signal.Signals(signum).name)


def progress_bar(console: Console) -> Progress:
    """The episode progress bar of ``flightbench run`` and ``flightbench sweep``."""
    return Progress(
        TextColumn("[bold]{task.description}"), BarColumn(),
        TextColumn("{task.fields[unit]} {task.fields[runs]}"), _RateColumn(),
        TimeRemainingColumn(), console=console,
    )


def run_jobs(
    jobs: Sequence[Job], executor: Executor, console: Console, skipped: int, unit: str = "runs",
) -> tuple[int, list[str]]:
    """Run jobs on ``executor`` under a progress bar; returns (exit status, failure lines).

    Ctrl-C or SIGTERM stops the executor (status 130): finished jobs are stored, the others
    resume when the same command runs again, on this executor or another.
    """
    failures: list[str] = []
    total = skipped + len(jobs)
    received: list[str] = []  # what stopped the command: Ray re-raises a plain Ctrl-C

    def on_sigterm(signum: int, frame: Any) -> None:
        received.append(signal.Signals(signum).name)
        _raise_interrupt(signum, frame)

    old_term = signal.signal(signal.SIGTERM, on_sigterm)
    status = 0
    try:
        with progress_bar(console) as progress:
            task = progress.add_task("episodes", total=max(sum(j.weight for j in jobs), 1),
                                     unit=unit, runs=f"{skipped}/{total}")
            done = [skipped]

            def finished(job: Job, value: Any, error: BaseException | None) -> None:
                done[0] += 1
                progress.update(task, runs=f"{done[0]}/{total}")
                if error is not None:
                    console.print("".join(traceback.format_exception(error)), markup=False)
                    failures.append(f"{job.key}: {type(error).__name__}: {error}")

            executor.run(jobs, finished, lambda n: progress.advance(task, n))
    except KeyboardInterrupt:  # Ctrl-C, or SIGTERM as _Interrupted
        name = received[0] if received else "SIGINT"
        console.print(f"[yellow]interrupted ({name}):[/yellow] finished {unit} are stored; run "
                      "the same command again (with any executor) to resume the others")
        status = 130
    finally:
        signal.signal(signal.SIGTERM, old_term)
    for line in failures:
        console.print(f"[red]failed:[/red] {line}", markup=True)
    if failures and status == 0:
        status = 1
    return status, failures


def run_scenarios(
    scenarios: Sequence[Scenario], root: Path, workers: int, console: Console,
    executor: Executor | None = None,
) -> tuple[int, list[dict[str, Any]]]:
    """Run every unfinished run; returns (exit status, summaries of all complete runs).

    ``executor`` defaults to the local process pool with ``workers`` processes.
    """
    from scenarios.results.provenance import collect

    planned = plan_runs(scenarios, root)
    todo = [(c, d) for c, d, complete in planned if not complete]
    skipped = len(planned) - len(todo)
    console.print(f"{len(planned)} runs: {skipped} already complete, {len(todo)} to run "
                  f"(results in {root})")
    provenance = collect()
    jobs = [Job(c["run_id"], _run_job, (c, str(d), provenance), _episodes_of(c))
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


# --------------------------------------------------------------------------- summary table


def _fmt(value: Any, spec: str = ".2f") -> str:
    return "-" if value is None else format(value, spec)


def summary_table(summaries: Sequence[Mapping[str, Any]]) -> Table:
    """Mean over seeds of each grid point's evaluation (shield on where there is one)."""
    groups: dict[tuple[Any, ...], list[Mapping[str, Any]]] = {}
    for s in summaries:
        g = s["grid"]
        key = (s["scenario"], g["backend"], f"{g['vt_fps']:g}/{g['h_ft']:g}", g["agent"],
               g["safety"])
        groups.setdefault(key, []).append(s)
    table = Table(title="evaluation: greedy episodes on the fixed seeds, mean over training seeds")
    for col in ("scenario", "backend", "vt/h", "agent", "safety", "seeds", "return (raw)",
                "q RMSE deg/s", "h RMSE ft", "max |h| ft", "cost/ep", "fail rate",
                "interv/ep", "no-shield cost/ep"):
        table.add_column(col, justify="right")

    def mean(items: list[Any]) -> float | None:
        vals = [v for v in items if v is not None]
        return float(np.mean(vals)) if vals else None

    for key, runs in sorted(groups.items()):
        evals = [r["eval"].get("on") or r["eval"].get("none") for r in runs]
        off = [r["eval"].get("off") for r in runs if "off" in r["eval"]]
        table.add_row(
            *key, str(len(runs)),
            _fmt(mean([e["mean_return_raw"] for e in evals]), ".1f"),
            _fmt(mean([e["mean_q_rmse_deg_s"] for e in evals])),
            _fmt(mean([e["mean_h_rmse_ft"] for e in evals]), ".0f"),
            _fmt(mean([e["max_abs_h_err_ft"] for e in evals]), ".0f"),
            _fmt(mean([e["mean_cost"] for e in evals]), ".1f"),
            _fmt(mean([e["failure_rate"] for e in evals])),
            _fmt(mean([e["interventions_per_episode"] for e in evals]), ".1f"),
            _fmt(mean([e["mean_cost"] for e in off]), ".1f") if off else "-",
        )
    return table


def _print_leaderboard(
    summaries: Sequence[Mapping[str, Any]], root: Path, console: Console
) -> None:
    if importlib.util.find_spec("scenarios.report.leaderboard") is not None:
        leaderboard = importlib.import_module("scenarios.report.leaderboard")
        build = getattr(leaderboard, "build_leaderboard", None)
        if build is not None:
            # out_dir=None: print only; committed leaderboards are written by their own command.
            # Its Markdown tables are too wide for a terminal renderer: print them as text.
            console.print(build(root, out_dir=None), markup=False, highlight=False,
                          soft_wrap=True)
            return
    console.print(summary_table(summaries))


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
    from scenarios.config.preflight import check_runs
    from scenarios.config.schema import DEFAULT_SCENARIO

    sources = [str(f) if f is not None else str(DEFAULT_SCENARIO) for f in files]
    # Everything checkable is checked before the first directory is made (trim included).
    check_runs(list(zip(sources, scenarios, strict=True)), root,
               1 if args.address else executor_workers(args))
    with executor_from_args(args, scenarios) as executor:
        status, summaries = run_scenarios(scenarios, root, executor_workers(args), console,
                                          executor=executor)
    if summaries:
        _print_leaderboard(summaries, root, console)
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
    p.add_argument("--set", action="append", metavar="KEY.PATH=VALUE",
                   help="override a scenario field, e.g. protocol.episodes=20 (repeatable)")
    p.add_argument("--results", default=str(store.DEFAULT_ROOT),
                   help="results store root (default: results/runs)")
    add_executor_arguments(p)
    p.set_defaults(handler=cmd_run)


def add_executor_arguments(p: argparse.ArgumentParser) -> None:
    """``--workers``, ``--executor`` and ``--address`` (shared by run and sweep)."""
    p.add_argument("--workers", type=int, default=None,
                   help="parallel jobs: pool processes, or CPUs of a local Ray runtime "
                   "(default: the number of cores)")
    p.add_argument("--executor", choices=EXECUTORS, default=None,
                   help="local process pool or Ray (default: the scenario's executor field, "
                   "else local)")
    p.add_argument("--address", default=None,
                   help="Ray cluster to connect to (with --executor ray; default: start a "
                   "local Ray runtime)")


def executor_workers(args: argparse.Namespace) -> int:
    """``--workers`` checked, defaulting to the number of cores."""
    if args.workers is not None and args.workers < 1:
        raise UserError(f"--workers {args.workers}: expected an integer >= 1")
    return args.workers or os.cpu_count() or 1


def executor_from_args(args: argparse.Namespace, scenarios: Sequence[Scenario]) -> Executor:
    """The executor ``--executor`` names, else the one the scenario files agree on."""
    kind = args.executor
    if kind is None:
        kinds = sorted({s.executor for s in scenarios})
        if len(kinds) > 1:
            raise UserError(f"the scenario files ask for executors {kinds}: expected one; "
                            "choose with --executor")
        kind = kinds[0] if kinds else "local"
    if args.address is not None and kind != "ray":
        raise UserError(f"--address {args.address!r}: expected --executor ray with it")
    return make_executor(kind, executor_workers(args), args.address)
