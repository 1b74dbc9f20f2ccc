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
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, SupportsFloat, TypeVar, runtime_checkable

import gymnasium as gym
import numpy as np

from agents.schedule import Schedule

# The stored-file helpers live in agents.storage; they are importable from here as before.
from agents.storage import (
    StoredFileError,
    atomic_write,
    json_member,
    read_npz,
    require_format,
    require_members,
    stored_fields,
)
from envs import configs
from envs.layers import set_stack_rng_states, stack_rng_states
from envs.wrappers.mechanism import action_record

__all__ = [
    "AGENT_METHODS", "Agent", "AgentBase", "Callback", "Checkpoints", "EpisodeMetrics",
    "EpisodeTracker",
    "StoredFileError", "atomic_write", "checkpoint_due", "checkpoint_meta",
    "check_checkpoint_every", "config_from_dict", "generator_states", "json_member",
    "read_meta_npz", "read_npz", "require_format", "require_members", "restore_env_generators",
    "missing_methods", "restore_generators", "resume_point", "stored_fields",
    "write_meta_npz",
]


#: A dataclass type read by :func:`config_from_dict`.
T = TypeVar("T")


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
        interventions: steps on which the shield or the filter replaced the action
            (``info["shield"]`` / ``info["filter"]``, ``intervened``).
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

    def record(self, reward: SupportsFloat, info: Mapping[str, Any]) -> None:
        """Add one step."""
        self._return += float(reward)
        self._length += 1
        self._cost += float(info.get("cost", 0.0))
        record = action_record(info)
        if record is not None and bool(record.get("intervened", False)):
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


@dataclass(frozen=True)
class Checkpoints:
    """Where and how often a training run checkpoints (``train``'s two checkpoint arguments).

    Attributes:
        path: the checkpoint file; ``None``: no checkpoints.
        every: write one every ``every`` episodes, an integer >= 0 (0: only at the end).
    """

    path: str | os.PathLike[str] | None = None
    every: int = 0

    def __post_init__(self) -> None:
        check_checkpoint_every(self.every)

    def resume_from(self) -> str | os.PathLike[str] | None:
        """The checkpoint to resume from: :attr:`path` if that file exists, else ``None``."""
        return self.path if self.path is not None and Path(self.path).exists() else None

    def due(self, episodes_done: int, n_episodes: int) -> bool:
        """Whether one is written after the episode that brought the count to ``episodes_done``."""
        return self.path is not None and checkpoint_due(episodes_done, self.every, n_episodes)

    def write(self, meta: Mapping[str, Any], **arrays: Any) -> None:
        """Write ``meta`` (JSON) and ``arrays`` at :attr:`path` (:func:`write_meta_npz`)."""
        assert self.path is not None
        write_meta_npz(self.path, meta, **arrays)


@runtime_checkable
class Agent(Protocol):
    """What the runner needs from any learner.

    Every agent's ``train`` and ``act`` take exactly these parameters (checked by
    ``tests/agents/test_protocol.py``), so the runner passes checkpoints and ``info`` to any
    of them without asking for its signature. The agents here subclass :class:`AgentBase`,
    so this declaration of ``train`` is also their one definition of it.
    """

    def train(
        self,
        env: gym.Env,
        schedule: Schedule,
        seed: int,
        callback: Callback | None = None,
        *,
        checkpoint_path: str | os.PathLike[str] | None = None,
        checkpoint_every: int = 0,
    ) -> list[EpisodeMetrics]:
        """Run the whole protocol of ``schedule`` on ``env``; deterministic given ``seed``.

        With ``checkpoint_path``, the training state is written there atomically every
        ``checkpoint_every`` episodes (0: only at the end), and an existing file there is
        resumed from. An agent with nothing to resume still accepts both. ``callback`` sees
        each episode run in this call.

        An :class:`AgentBase` inherits this definition: it checks the checkpoint arguments
        and runs the agent's ``_train`` with them as one :class:`Checkpoints`. Any other
        agent defines ``train`` itself.
        """
        if not isinstance(self, AgentBase):
            raise NotImplementedError(f"{type(self).__name__} defines no train()")
        return self._train(env, schedule, seed, callback,
                           Checkpoints(checkpoint_path, checkpoint_every))

    def act(self, obs: Any, greedy: bool = True, info: Mapping[str, Any] | None = None) -> Any:
        """The action for ``obs``; ``greedy=False`` samples the behaviour policy.

        ``info`` is the env's latest ``info`` (the reset's or the last step's), for agents
        that read published signals (the field, the shield, the deviation state).
        """
        ...

    def save(self, path: str | os.PathLike[str]) -> None:
        """Store everything needed to act again (atomically: no half-written files)."""
        ...

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Agent:
        """Rebuild an agent stored by :meth:`save`, unpickling nothing.

        A file that is not such an agent raises :class:`StoredFileError` naming it.
        """
        ...


#: The methods of :class:`Agent`, which the runner calls on every agent it is given.
AGENT_METHODS = ("train", "act", "save", "load")


def missing_methods(agent: object) -> list[str]:
    """The :data:`AGENT_METHODS` that ``agent`` lacks or holds as something not callable.

    ``isinstance(agent, Agent)`` answers only yes or no; an agent from a user's package is
    told which methods to add.
    """
    return [name for name in AGENT_METHODS if not callable(getattr(agent, name, None))]


class AgentBase(Agent, ABC):
    """The base of the flightbench agents: :meth:`Agent.train` with their own ``_train``.

    Subclassing the protocol gives the agents its ``train`` as it is, so its signature is
    written once and each agent takes exactly the protocol's parameters.
    """

    @abstractmethod
    def _train(self, env: gym.Env, schedule: Schedule, seed: int, callback: Callback | None,
               checkpoints: Checkpoints) -> list[EpisodeMetrics]:
        """What :meth:`Agent.train` does, with its checkpoint arguments checked."""


def config_from_dict(cls: type[T], values: Mapping[str, Any], what: str) -> T:
    """The dataclass ``cls`` built from a scenario section; an unknown key is an error.

    Every agent config reads its section this way, so a misspelt key is never ignored.
    """
    return configs.config_from_dict(cls, values, what)


def write_meta_npz(path: str | os.PathLike[str], meta: Mapping[str, Any], **arrays: Any) -> None:
    """Write an ``.npz`` of ``arrays`` and the JSON object ``meta`` (member ``meta``), atomically.

    The one layout of the agents' files and checkpoints; :func:`read_meta_npz` reads it.
    """
    text = np.array(json.dumps(meta))
    atomic_write(path, lambda fh: np.savez(fh, meta=text, **arrays))


def read_meta_npz(path: str | os.PathLike[str], what: str, members: Sequence[str] = ()
                  ) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The JSON ``meta`` and every array of a :func:`write_meta_npz` file, without pickle.

    ``members`` must be there besides ``meta``; ``what`` names the kind of file in errors.
    """
    arrays = read_npz(path, what, ("meta", *members))
    return json_member(arrays, "meta", path, what), arrays


def generator_states(env: gym.Env) -> dict[str, Any]:
    """The state of every generator in the env's stack, for a checkpoint.

    The env draws initial states from its ``np_random``; wrappers may own generators of their
    own (the shield's random override), which they declare through
    :class:`envs.layers.RandomStateful`. Keys are ``"depth:Class.label"``.
    """
    return stack_rng_states(env)


def restore_generators(env: gym.Env, states: object, path: Any) -> None:
    """Put back the generators :func:`generator_states` recorded (``path`` names the source).

    Layers are matched by position and class name, and each gets its generators back through
    its own ``set_rng_state`` (the base env: its ``np_random``); only NumPy's bit generators
    are accepted, since the states come from a stored file. Checkpoints written before the
    layers declared their generators name them by attribute (``_np_random``, ``_rng``) and
    are read the same way.
    """
    if not isinstance(states, Mapping):
        raise StoredFileError(f"checkpoint {path} holds env generators of type "
                              f"{type(states).__name__}, expected a mapping")
    try:
        set_stack_rng_states(env, states)
    except (TypeError, ValueError, KeyError) as exc:
        raise StoredFileError(f"checkpoint {path} holds env generators this env stack cannot "
                              f"take: {' '.join(str(exc).split())}") from exc


def restore_env_generators(env: gym.Env, meta: Mapping[str, Any], path: Any, what: str) -> None:
    """Put back the env generators a checkpoint's ``meta`` holds under ``env_rngs``."""
    with stored_fields(path, what):
        states = meta["env_rngs"]
    restore_generators(env, states, path)


_ABSENT = object()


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

    Raises :class:`StoredFileError` if the checkpoint has another format or malformed fields,
    and ``ValueError`` if it was written by a run with another config, schedule or seed:
    resuming it would silently mix two experiments.
    """
    require_format(meta, fmt, path)
    expected = {"config": dict(config),
                "schedule": json.loads(json.dumps(dataclasses.asdict(schedule))),
                "seed": int(seed)}
    for key, value in expected.items():
        if meta.get(key, _ABSENT) != value:
            written = meta.get(key, "<missing>")
            raise ValueError(f"checkpoint {path} was written with {key}={written!r}, "
                             f"but this run has {key}={value!r}")
    with stored_fields(path, "checkpoint"):
        history = [EpisodeMetrics(**m) for m in meta["history"]]
        next_episode = meta["next_episode"]
    if [m.episode for m in history] != list(range(len(history))) or next_episode != len(
            history) or isinstance(next_episode, bool):
        raise StoredFileError(f"checkpoint {path} is inconsistent: history does not match "
                              "the next episode's index")
    return len(history), history
