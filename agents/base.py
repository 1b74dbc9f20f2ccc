"""The small surface every agent offers the runner, and the per-episode record it reports.

Tabular and DQN agents differ inside, but the runner only needs to train one on an env under a
:class:`~agents.schedule.Schedule`, ask it for actions, and store and restore it. The metrics of
each episode are read from the env's ``info`` dicts (keys ``cost``, ``shield``,
``termination``), never from env internals.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import numbers
import os
import tempfile
import zipfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np

from agents.schedule import Schedule

__all__ = [
    "Agent", "Callback", "EpisodeMetrics", "EpisodeTracker", "StoredFileError", "atomic_write",
    "checkpoint_due", "checkpoint_meta", "check_checkpoint_every", "generator_states",
    "json_member", "read_npz", "require_format", "require_members", "restore_generators",
    "resume_point", "stored_fields",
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
        """Rebuild an agent stored by :meth:`save`, unpickling nothing.

        A file that is not such an agent raises :class:`StoredFileError` naming it.
        """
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


# --------------------------------------------------------------------------- stored files
#
# Agents and checkpoints are plain data: arrays in an ``.npz`` (a zip of ``.npy`` members), one
# JSON text member, and torch state dicts as byte members read with ``weights_only=True``.
# Results folders are shared (a cluster file system, a copied store), so a stored file is
# untrusted input: nothing in it is ever unpickled, and a file that is not what it claims to
# be is refused with a :class:`StoredFileError` naming it.


class StoredFileError(ValueError):
    """A stored agent or checkpoint that is malformed or not of the expected kind.

    The message names the file and what is wrong with it, so a command can refuse the file in
    one line; the parsing library's own error is the ``__cause__``.
    """


def read_npz(path: str | os.PathLike[str], what: str,
             required: Sequence[str]) -> dict[str, np.ndarray]:
    """Every member of the ``.npz`` at ``path``, read without pickle; ``required`` must be there.

    ``np.load(..., allow_pickle=False)`` refuses object arrays, the one way an ``.npz`` member
    can carry code. Zip members that are not ``.npy`` files come back as raw bytes, never
    parsed. ``what`` names the expected kind of file in the error messages.
    """
    data = Path(path).read_bytes()
    if not zipfile.is_zipfile(io.BytesIO(data)):
        raise StoredFileError(f"{path} is not a {what}: not an .npz (zip) archive")
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            arrays = {name: np.array(npz[name]) for name in npz.files}
    except Exception as exc:  # any failure to parse these bytes (bad zip, header, pickle, ...)
        raise StoredFileError(f"{path} is not a {what}: {_one_line(exc)}") from exc
    require_members(arrays, required, path, what)
    return arrays


def require_members(arrays: Mapping[str, np.ndarray], required: Sequence[str], path: Any,
                    what: str) -> None:
    """Refuse :func:`read_npz`'s arrays if any of ``required`` is missing."""
    missing = [name for name in required if name not in arrays]
    if missing:
        raise StoredFileError(f"{path} is not a {what}: it lacks the members {missing} "
                              f"(it holds {sorted(arrays)})")


def json_member(arrays: Mapping[str, np.ndarray], name: str, path: Any,
                what: str) -> dict[str, Any]:
    """The JSON object stored as the text member ``name`` of :func:`read_npz`'s arrays."""
    value = arrays[name]
    if value.dtype.kind != "U" or value.ndim != 0:
        raise StoredFileError(f"{path} is not a {what}: member {name!r} must be JSON text, "
                              f"got an array of dtype {value.dtype} and shape {value.shape}")
    try:
        data = json.loads(str(value))
    except (ValueError, RecursionError) as exc:
        raise StoredFileError(f"{path} is not a {what}: member {name!r} is not JSON "
                              f"({_one_line(exc)})") from exc
    if not isinstance(data, dict):
        raise StoredFileError(f"{path} is not a {what}: member {name!r} must be a JSON "
                              f"object, got {type(data).__name__}")
    return data


def require_format(meta: Mapping[str, Any], fmt: str, path: Any) -> None:
    """Refuse a stored file whose ``format`` field is not ``fmt``."""
    if meta.get("format") != fmt:
        raise StoredFileError(f"{path} has format {meta.get('format')!r}, expected {fmt!r}")


@contextlib.contextmanager
def stored_fields(path: Any, what: str) -> Iterator[None]:
    """Report a missing or ill-typed field of the file at ``path`` as a :class:`StoredFileError`.

    The bare ``KeyError`` or ``TypeError`` would not name the file. Wrap only code that reads
    the file's fields: an env's own errors must not be blamed on it.
    """
    try:
        yield
    except StoredFileError:
        raise
    except (KeyError, TypeError, ValueError, IndexError, AttributeError, RuntimeError) as exc:
        raise StoredFileError(f"{path} is not a valid {what}: {type(exc).__name__}: "
                              f"{_one_line(exc)}") from exc


def _one_line(exc: BaseException) -> str:
    """An error's message on one line (torch's state-dict errors span several)."""
    return " ".join(str(exc).split())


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


def restore_generators(env: gym.Env, states: object, path: Any) -> None:
    """Put back the generators :func:`generator_states` recorded (``path`` names the source).

    A fresh env has no generator yet (``_np_random`` is None), so layers are matched by
    position and class name rather than by the generators they hold now. Only an attribute
    that holds a generator (or None) is replaced, and only by one of NumPy's bit generators:
    the names come from a stored file.
    """
    chain = _env_chain(env)
    if not isinstance(states, Mapping):
        raise StoredFileError(f"checkpoint {path} holds env generators of type "
                              f"{type(states).__name__}, expected a mapping")
    for key, state in states.items():
        position, _, name = str(key).partition(":")
        cls_name, _, attr = name.partition(".")
        depth = int(position) if position.isdigit() else len(chain)
        layer = chain[depth] if depth < len(chain) else None
        current = getattr(layer, attr, _ABSENT) if layer is not None else _ABSENT
        if type(layer).__name__ != cls_name or not (
            current is None or isinstance(current, np.random.Generator)
        ):
            raise StoredFileError(
                f"checkpoint {path} holds generator {key!r}, which this env stack lacks "
                f"(layers {[type(layer).__name__ for layer in chain]})"
            )
        with stored_fields(path, f"checkpoint (generator {key!r})"):
            setattr(layer, attr, _generator_from_state(state))


_ABSENT = object()


def _generator_from_state(state: Mapping[str, Any]) -> np.random.Generator:
    """A generator in the ``bit_generator.state`` a stored file recorded."""
    name = state["bit_generator"]
    kind = getattr(np.random, name, None) if isinstance(name, str) else None
    if not (isinstance(kind, type) and issubclass(kind, np.random.BitGenerator)):
        raise ValueError(f"{name!r} is not one of NumPy's bit generators")
    generator = np.random.Generator(kind())
    generator.bit_generator.state = state
    return generator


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
