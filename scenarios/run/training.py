"""Training one run: through its Gymnasium stack with checkpoints, or on the lock-step kernel.

A run trains on its seed, checkpointing every ``protocol.checkpoint_every`` episodes (the
tabular and DQN agents on the Gymnasium path; a lock-step batch is not checkpointed). A
resumed run must get back the rows of every episode its checkpoint covers, exactly: where it
cannot, :class:`StaleCheckpoint` says why and the runner trains again from episode 0.
"""

from __future__ import annotations

import time
import zipfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym

from envs.wrappers import WrapperStack
from scenarios.config.names import LOCKSTEP_BACKENDS
from scenarios.results import store
from scenarios.run.configs import build_agent, build_env, disturbance_kwargs
from scenarios.run.episodes import EpisodeRow, EpisodeStats, episode_row, shield_layer

__all__ = [
    "StaleCheckpoint",
    "Trained",
    "lockstep_env",
    "train_lockstep",
    "train_through_gymnasium",
    "uses_lockstep",
]


class StaleCheckpoint(Exception):
    """A checkpoint that cannot be resumed exactly: its rows are lost or it is unreadable."""


@dataclass
class Trained:
    """What training left: the rows in episode order, the agent, and how many were resumed."""

    rows: list[EpisodeRow]
    agent: Any
    resumed: int = 0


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
        {k: getattr(m, name) for k, name in _RECORDED.items()})


def _stored_rows(out: Path) -> dict[int, Any]:
    """The stored training rows by episode; an unreadable file is a stale checkpoint."""
    try:
        return {int(r["episode"]): r for r in store.read_jsonl(out / store.EPISODES)}
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise StaleCheckpoint(f"{store.EPISODES} is unreadable "
                              f"({store.describe_damage(exc)})") from exc


@dataclass
class _RowKeeper:
    """The agent's episode callback: one row per episode, on disk before each checkpoint."""

    env: EpisodeStats
    out: Path
    every: int
    n_episodes: int
    rows: dict[int, Any]
    resuming: bool
    report: Callable[[int], None]
    on_episode: Callable[[dict[str, Any]], None] | None
    fresh: int = 0
    restored: bool = False  # the agent is past restoring its checkpoint
    last_time: float = field(default_factory=time.perf_counter)

    def _check_resumed(self, episode: int) -> None:
        """At the first episode after the checkpoint's last: its rows must all be there."""
        self.restored = True
        lost = [k for k in range(episode) if k not in self.rows]
        if lost:
            raise StaleCheckpoint(
                f"{store.EPISODES} lacks {len(lost)} of the {episode} rows its "
                f"checkpoint covers (first lost: episode {lost[0]})")
        for k in [k for k in self.rows if k >= episode]:  # an attempt past the checkpoint
            del self.rows[k]

    def __call__(self, m: Any) -> None:
        from agents.base import checkpoint_due

        if self.resuming and not self.restored:
            self._check_resumed(m.episode)
        now = time.perf_counter()
        recorded = {key: getattr(m, name) for key, name in _RECORDED.items()
                    if key not in ("episode", "greedy", "epsilon")}
        row = episode_row("train", m.episode, None,
                          "on" if shield_layer(self.env) is not None else "none",
                          m.greedy, m.epsilon, {**(self.env.last or {}), **recorded},
                          now - self.last_time)
        self.last_time = now
        self.fresh += 1
        if self.on_episode is not None:
            self.on_episode(row)  # type: ignore[arg-type]
        self.rows[m.episode] = row
        self.report(1)
        # Rows reach the disk before each checkpoint of the agent (the final one included),
        # so a checkpoint never runs ahead of the rows.
        if checkpoint_due(m.episode + 1, self.every, self.n_episodes):
            store.write_jsonl(self.out / store.EPISODES,
                              [self.rows[k] for k in sorted(self.rows) if k <= m.episode])


def train_through_gymnasium(
    config: Mapping[str, Any], schedule: Any, out: Path, train_log: Any,
    telemetry: Callable[[gym.Env], gym.Env] | None, report: Callable[[int], None],
    on_episode: Callable[[dict[str, Any]], None] | None,
) -> Trained:
    """Train one agent episode by episode through its Gymnasium stack, with checkpoints.

    If ``episodes.jsonl`` lacks a row the checkpoint covers, holds another, or the
    checkpoint cannot be restored, this raises :class:`StaleCheckpoint` (at the first
    resumed episode at the latest).
    """
    checkpoint = out / store.CHECKPOINT
    env = build_env(config, telemetry)
    agent = build_agent(config)
    resuming = checkpoint.exists()
    keeper = _RowKeeper(env, out, int(config["checkpoint_every"]), schedule.n_episodes,
                        _stored_rows(out) if resuming else {}, resuming, report, on_episode)
    try:
        history = agent.train(env, schedule, int(config["grid"]["seed"]), keeper,
                              checkpoint_path=checkpoint, checkpoint_every=keeper.every)
    except BaseException as exc:
        if train_log is not None and train_log.is_open:
            train_log.abort()
        if isinstance(exc, _RESTORE_ERRORS) and resuming and not keeper.restored:
            raise StaleCheckpoint(f"{store.CHECKPOINT} cannot be restored "
                                  f"({store.describe_damage(exc)})") from exc
        raise
    if train_log is not None and train_log.is_open:
        train_log.close()
    resumed = len(history) - keeper.fresh
    for m in history[:resumed]:  # the episodes the checkpoint brought back
        if m.episode not in keeper.rows or not _row_matches(keeper.rows[m.episode], m):
            raise StaleCheckpoint(f"{store.EPISODES} does not hold the checkpoint's row of "
                                  f"episode {m.episode}")
    return Trained([keeper.rows[m.episode] for m in history], agent, resumed)


def uses_lockstep(config: Mapping[str, Any]) -> bool:
    """Whether a run trains on :class:`~agents.tabular.lockstep.LockstepTabular`.

    Tabular learners on the LTI backends do: the kernel reproduces the Gymnasium stack bit
    for bit (tested in ``tests/agents/test_batched.py``) at a few hundred times its speed, so
    a full 3000-episode thesis run takes about a second. Such a run is not checkpointed; an
    interruption repeats it.

    A run in disturbed air or with sensor noise does not either: the kernels fly still air
    and exact observations.

    A stack with the predictive safety filter does not: the kernels compile the field,
    shaping and shield but not the filter (its admissible set and per-step interval), so
    the run takes the Gymnasium chain, where the filter is a wrapper like the others,
    rather than train an unprotected learner under the filter's name.
    """
    return (config.get("trainer", "auto") == "auto" and config["agent"]["kind"] == "tabular"
            and config["grid"]["backend"] in LOCKSTEP_BACKENDS
            and not WrapperStack.from_layers(config["wrappers"]).filter
            and not disturbance_kwargs(config["env"]))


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


def _lockstep_rows(history: Any, shield: str, wall: float) -> list[EpisodeRow]:
    """The training rows of learner 0 of a lock-step history."""
    rows = []
    for e in range(history.greedy.shape[0]):
        terminated = bool(history.terminated[0, e])
        totals = {
            "return": float(history.episode_return[0, e]),
            "return_raw": float(history.return_raw[0, e]), "length": int(history.length[0, e]),
            "q_rmse_deg_s": float(history.q_rmse[0, e]), "h_rmse_ft": float(history.h_rmse[0, e]),
            "max_abs_h_err_ft": float(history.max_abs_h_err[0, e]),
            "cost": float(history.cost[0, e]), "interventions": int(history.interventions[0, e]),
            "terminated": terminated, "truncated": not terminated,
            "termination": "envelope" if terminated else "time",
        }
        rows.append(episode_row("train", e, None, shield, bool(history.greedy[e]),
                                float(history.epsilon[0, e]), totals, wall))
    return rows


def train_lockstep(
    config: Mapping[str, Any], schedule: Any, report: Callable[[int], None],
) -> Trained:
    """Train one tabular run on the lock-step kernel."""
    from agents.tabular import TabularConfig
    from agents.tabular.lockstep import LockstepTabular

    grid = config["grid"]
    env = lockstep_env(grid["backend"], grid["vt_fps"], grid["h_ft"], config["task"],
                       config["env"])
    stack = WrapperStack.from_layers(config["wrappers"])
    agent_config = TabularConfig.from_dict(config["agent"]["params"])
    learners = LockstepTabular(env, agent_config, seeds=[int(grid["seed"])], stack=stack)
    began = time.perf_counter()
    history = learners.train(schedule)
    n = history.greedy.shape[0]
    report(n)
    wall = (time.perf_counter() - began) / n  # the kernel times the run, not each episode
    rows = _lockstep_rows(history, "on" if stack.shield else "none", wall)
    return Trained(rows, learners.agent(0))
