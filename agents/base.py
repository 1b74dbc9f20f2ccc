"""The small surface every agent offers the runner, and the per-episode record it reports.

Tabular and DQN agents differ inside, but the runner only needs to train one on an env under a
:class:`~agents.schedule.Schedule`, ask it for actions, and store and restore it. The metrics of
each episode are read from the env's ``info`` dicts (keys ``cost``, ``shield``,
``termination``), never from env internals.
"""

from __future__ import annotations

import dataclasses
import json
import numbers
import os
import tempfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np

from agents.schedule import Schedule

__all__ = [
    "Agent", "Callback", "EpisodeMetrics", "EpisodeTracker", "atomic_write", "checkpoint_due",
    "checkpoint_meta", "check_checkpoint_every", "generator_states", "restore_generators",
    "resume_point",
]


@dataclass(frozen=True)
class EpisodeMetrics:
    """What one training episode produced.

    Attributes:
        episode: 0-based index in the schedule.
        greedy: whether the episode ran without exploration.
        epsilon: the exploration rate used (0 in greedy episodes).
        episode_return: undiscounted sum of rewards.
        length: number of steps.
        cost: sum of ``info["cost"]`` over the steps (0 where the env publishes none).
        interventions: steps on which ``info["shield"]["intervened"]`` was true.
        terminated: the episode ended in a terminal state.
        truncated: the episode was cut off (time limit).
        termination: ``info["termination"]`` of the last step, if the env publishes it.
    """

    episode: int
    greedy: bool
    epsilon: float
    episode_return: float
    length: int
    cost: float
    interventions: int
    terminated: bool
    truncated: bool
    termination: str | None


Callback = Callable[[EpisodeMetrics], None]


class EpisodeTracker:
    """Accumulates the metrics of one episode from the step results, so agents share one tally."""

    def __init__(self, episode: int, greedy: bool, epsilon: float) -> None:
        self._episode, self._greedy, self._epsilon = episode, greedy, epsilon
        self._return = 0.0
        self._length = 0
        self._cost = 0.0
        self._interventions = 0

    def record(self, reward: float, info: Mapping[str, Any]) -> None:
        """Add one step."""
        self._return += float(reward)
        self._length += 1
        self._cost += float(info.get("cost", 0.0))
        shield = info.get("shield")
        if shield is not None and bool(shield.get("intervened", False)):
            self._interventions += 1

    def finish(self, terminated: bool, truncated: bool, info: Mapping[str, Any]) -> EpisodeMetrics:
        """Close the episode; ``info`` is that of the last step."""
        reason = info.get("termination")
        return EpisodeMetrics(
            episode=self._episode,
            greedy=self._greedy,
            epsilon=self._epsilon,
            episode_return=self._return,
            length=self._length,
            cost=self._cost,
            interventions=self._interventions,
            terminated=bool(terminated),
            truncated=bool(truncated),
            termination=None if reason is None else str(reason),
        )


@runtime_checkable
class Agent(Protocol):
    """What the runner needs from any learner."""

    def train(
        self,
        env: gym.Env,
        schedule: Schedule,
        seed: int,
        callback: Callback | None = None,
    ) -> list[EpisodeMetrics]:
        """Run the whole protocol of ``schedule`` on ``env``; deterministic given ``seed``."""
        ...

    def act(self, obs: Any, greedy: bool = True) -> Any:
        """The action for ``obs``; ``greedy=False`` samples the behaviour policy."""
        ...

    def save(self, path: str | os.PathLike[str]) -> None:
        """Store everything needed to act again (atomically: no half-written files)."""
        ...

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Agent:
        """Rebuild an agent stored by :meth:`save`."""
        ...


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _current_umask()


def atomic_write(path: str | os.PathLike[str], write: Callable[[IO[bytes]], None]) -> Path:
    """Write a file through ``write(fileobj)`` so readers see the old file or the new, never half.

    The data go to a temporary file in the target folder, which then replaces the target in one
    ``os.replace`` (atomic on POSIX and Windows within one file system).
    """
    target = Path(path)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp's 0600 would be surprising on a results file
        os.replace(tmp, target)
    except BaseException:
        # Clean up the temporary file, then let the original error through unchanged.
        Path(tmp).unlink(missing_ok=True)
        raise
    return target


def _env_chain(env: gym.Env) -> list[Any]:
    chain = [env]
    while isinstance(chain[-1], gym.Wrapper):
        chain.append(chain[-1].env)
    return chain


def generator_states(env: gym.Env) -> dict[str, Any]:
    """The state of every numpy generator held by the env and its wrappers, by position.

    The env draws initial states from its ``np_random``; wrappers may keep their own
    generators (the shield's random override), so all of them are part of a resumable state.
    """
    states = {}
    for depth, layer in enumerate(_env_chain(env)):
        for attr, value in sorted(vars(layer).items()):
            if isinstance(value, np.random.Generator):
                states[f"{depth}:{type(layer).__name__}.{attr}"] = value.bit_generator.state
    return states


def restore_generators(env: gym.Env, states: Mapping[str, Any], path: Any) -> None:
    """Put back the generators :func:`generator_states` recorded (``path`` names the source).

    A fresh env has no generator yet (``_np_random`` is None), so layers are matched by
    position and class name rather than by the generators they hold now.
    """
    chain = _env_chain(env)
    for key, state in states.items():
        position, _, name = key.partition(":")
        cls_name, _, attr = name.partition(".")
        depth = int(position)
        if depth >= len(chain) or type(chain[depth]).__name__ != cls_name or not hasattr(
            chain[depth], attr
        ):
            raise ValueError(
                f"checkpoint {path} holds generator {key!r}, which this env stack lacks "
                f"(layers {[type(layer).__name__ for layer in chain]})"
            )
        generator = np.random.Generator(getattr(np.random, state["bit_generator"])())
        generator.bit_generator.state = state
        setattr(chain[depth], attr, generator)


# --------------------------------------------------------------------------- checkpoints
#
# What every agent's checkpoint shares: when one is due, and the run identity and metrics
# history it carries, checked on resume so that two experiments are never mixed.


def check_checkpoint_every(value: object) -> None:
    """``checkpoint_every`` must be an integer >= 0 (0: only at the end)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 0:
        raise ValueError(f"checkpoint_every must be an integer >= 0 (0 = only at the end), "
                         f"got {value!r}")


def checkpoint_due(episodes_done: int, every: int, n_episodes: int) -> bool:
    """Whether a checkpoint follows the episode that brought the count to ``episodes_done``."""
    return (every > 0 and episodes_done % every == 0) or episodes_done == n_episodes


def checkpoint_meta(fmt: str, config: Mapping[str, Any], schedule: Schedule, seed: int,
                    history: list[EpisodeMetrics]) -> dict[str, Any]:
    """The fields every checkpoint holds: its format, the run's identity and the history."""
    return {"format": fmt, "config": dict(config), "schedule": dataclasses.asdict(schedule),
            "seed": int(seed), "next_episode": len(history),
            "history": [dataclasses.asdict(m) for m in history]}


def resume_point(meta: Mapping[str, Any], path: Any, fmt: str, config: Mapping[str, Any],
                 schedule: Schedule, seed: int) -> tuple[int, list[EpisodeMetrics]]:
    """The next episode and the history of a :func:`checkpoint_meta`, after checking it.

    Raises ``ValueError`` if the checkpoint has another format or was written by a run with
    another config, schedule or seed: resuming it would silently mix two experiments.
    """
    if meta.get("format") != fmt:
        raise ValueError(f"{path} has format {meta.get('format')!r}, expected {fmt!r}")
    expected = {"config": dict(config),
                "schedule": json.loads(json.dumps(dataclasses.asdict(schedule))),
                "seed": int(seed)}
    for key, value in expected.items():
        if meta[key] != value:
            raise ValueError(f"checkpoint {path} was written with {key}={meta[key]!r}, "
                             f"but this run has {key}={value!r}")
    history = [EpisodeMetrics(**m) for m in meta["history"]]
    if len(history) != meta["next_episode"]:
        raise ValueError(f"checkpoint {path} is inconsistent: history does not match index")
    return int(meta["next_episode"]), history
