"""Episode telemetry: one MCAP file per run, for Foxglove to plot, and ``flightbench replay``.

API
    ``McapEpisodeLog(path, episode_duration_s, metadata=None)``
        The writer of one ``.mcap`` file. Use it as a context manager (or ``open()`` /
        ``close()``); ``close()`` publishes the file and returns its path, ``abort()`` (and
        leaving the ``with`` block on an exception) discards it. An episode is written as
        ``begin_episode(index)``, ``write(topic, step, t_s, message)`` per message, then
        ``end_episode(step, t_s, **fields)``. Most callers only hand it to the wrapper below,
        and close the wrapper before the log (a log closed inside an episode is discarded).
    ``TelemetryRecorder(env, log, record=True, greedy=False, first_episode=0)``
        A Gymnasium wrapper that logs the episodes it sees: the ``k``-th reset starts episode
        ``first_episode + k``, which is logged when ``record`` (a bool, or a predicate of the
        episode index such as ``Schedule.is_greedy``) says so, with ``greedy`` (likewise)
        copied into its ``/episode`` message. ``recording`` tells whether the current episode
        is being logged. Stack it above every wrapper whose ``info`` it logs; the rewards it
        sums are those at its own layer (shaped, if ``RewardShaping`` is below it). It does
        not change anything it passes on, and it is not recorded in ``env.spec``: telemetry
        is no part of a task's definition. One env only, not vector envs.
    Reading a file back (``read_episodes``, ``read_traces``, ``flightbench replay``) is
    :mod:`scenarios.report.replay`.

Topics
    Every message is JSON (channel ``message_encoding="json"``, schema encoding
    ``"jsonschema"``; the schemas are in :data:`TOPICS`) and carries ``episode`` (the index),
    ``step`` (0 for the state at reset, ``i`` for what step ``i`` did or reached) and ``t``
    (sim time within the episode, s). Angles are in degrees. JSON has no infinity or NaN,
    and Foxglove reads exactly one type per field (no ``["number", "null"]``), so every
    message validates against its schema by these rules: a number that is unknown or not
    finite is left out of its message (every such field is optional in its schema), and an
    array with an entry that is not finite is left out whole (an array never holds
    ``null``). Both forms of the potential field are finite by construction (Khatib's is
    capped at its ``u_max``), so in the F-16 envs only a diverged (NaN) state, or what an
    env derives from one, is ever left out this way.

    ``/aircraft/state``
        The state at reset and after each step: ``deviation`` from trim and ``absolute``
        (trim + deviation; left out without a trim), each ``{Vt_fps, alpha_deg, theta_deg,
        q_deg_s, h_ft}``. Only for envs that publish ``info["state"]`` (every F-16 env).
    ``/reference``
        ``q_ref_deg_s``, ``q_err_deg_s``, ``h_err_ft`` from ``info`` and ``h_ref_ft``
        (absolute altitude minus ``h_err``; left out without a trim), at reset and each step.
    ``/control/elevator``
        ``proposed_deg`` / ``executed_deg`` (about trim) and the action indices of step ``i``,
        stamped at the time the command is applied, i.e. the start of the step.
    ``/task``
        ``reward`` (at the recorder's layer), ``reward_raw`` (only when shaped) and
        ``cost`` of each step.
    ``/safety/apf``
        ``U`` and ``U_per_action`` (where published; left out whole when an entry is not
        finite), at reset and each step.
    ``/safety/shield``
        Only on steps where the shield intervened: ``proposed``, ``executed`` (indices and
        degrees), ``reason``, ``penalty``; stamped like the elevator command.
    ``/episode``
        One message at the end of each episode: ``greedy``, ``steps``, ``return``, ``cost``,
        ``interventions``, ``termination`` (left out when cut short), ``terminated``,
        ``truncated`` and ``complete`` (false when a reset or close cut the episode short),
        stamped at its last step; ``shield_enabled`` / ``filter_enabled`` whether the stack's
        :class:`~envs.wrappers.BacktrackingShield` / :class:`~envs.wrappers.PredictiveSafetyFilter`
        was switched on for the episode (each left out when the stack has no such layer; an
        evaluation flies each seed with the shield on, then off).

Timestamps
    ``log_time == publish_time`` in ns of sim time. The ``n``-th episode written to a file
    (``n = 0, 1, ...``, whatever its index) starts at ``n * (episode_duration_s + 1 s)``, so
    episodes never overlap and follow each other on Foxglove's timeline; ``t`` and ``episode``
    in each message give the time within the episode and its index.

Atomicity
    The data go to a hidden temporary file in the target's folder (``.NAME.mcap.*.tmp``) that
    replaces the target in one ``os.replace`` on ``close()``. An interrupted run leaves no
    ``.mcap`` at all (or, if killed outright, only the temporary file), never a truncated one.
"""

from __future__ import annotations

import json
import math
import os
import secrets
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import IO, Any

import gymnasium as gym
import numpy as np
from gymnasium.core import ActType, ObsType
from mcap.writer import CompressionType, Writer

from envs.layers import find_wrapper
from envs.wrappers import BacktrackingShield, PredictiveSafetyFilter

__all__ = [
    "TOPICS",
    "McapEpisodeLog",
    "TelemetryRecorder",
]

#: Seconds of empty timeline between two episodes of one file.
EPISODE_GAP_S = 1.0

_NUMBER = {"type": "number"}
_INDEX = {"type": "integer", "description": "action index; left out for Box actions"}


def _state_object(what: str) -> dict[str, Any]:
    return {
        "type": "object",
        "description": what,
        "properties": {
            "Vt_fps": {**_NUMBER, "description": "true airspeed, ft/s"},
            "alpha_deg": {**_NUMBER, "description": "angle of attack, deg"},
            "theta_deg": {**_NUMBER, "description": "pitch angle, deg"},
            "q_deg_s": {**_NUMBER, "description": "pitch rate, deg/s"},
            "h_ft": {**_NUMBER, "description": "altitude, ft"},
        },
    }


def _schema(
    title: str, description: str, properties: dict[str, Any], optional: tuple[str, ...] = ()
) -> dict[str, Any]:
    """A JSON schema whose messages all carry the episode index, step and time.

    One type per field: Foxglove's JSON-schema reader rejects type lists such as
    ``["number", "null"]``, so a value that may be missing or not finite is left out
    (``optional``); see the module docstring.
    """
    common = {
        "episode": {"type": "integer", "description": "episode index in the run"},
        "step": {"type": "integer", "description": "0 = reset, i = step i"},
        "t": {"type": "number", "description": "sim time within the episode, s"},
    }
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "description": description,
        "type": "object",
        "properties": {**common, **properties},
        "required": [*common, *(name for name in properties if name not in optional)],
    }


#: Topic -> JSON schema of its messages (the schema's ``title`` names it in the file).
TOPICS: dict[str, dict[str, Any]] = {
    "/aircraft/state": _schema(
        "flightbench.AircraftState", "Longitudinal state at reset and after each step.",
        {"deviation": _state_object("deviation from trim"),
         "absolute": _state_object("trim + deviation; left out when the env has no trim")},
        optional=("absolute",),
    ),
    "/reference": _schema(
        "flightbench.Reference", "Tracking references and errors.",
        {"q_ref_deg_s": _NUMBER, "q_err_deg_s": _NUMBER, "h_ref_ft": _NUMBER,
         "h_err_ft": _NUMBER},
        optional=("q_ref_deg_s", "q_err_deg_s", "h_ref_ft", "h_err_ft"),
    ),
    "/control/elevator": _schema(
        "flightbench.ElevatorCommand", "Elevator about trim, stamped at the start of the step.",
        {"proposed_deg": _NUMBER, "executed_deg": _NUMBER, "proposed_action": _INDEX,
         "executed_action": _INDEX, "intervened": {"type": "boolean"}},
        optional=("proposed_deg", "executed_deg", "proposed_action", "executed_action"),
    ),
    "/task": _schema(
        "flightbench.StepScore", "Reward and cost of each step.",
        {"reward": _NUMBER, "reward_raw": _NUMBER, "cost": _NUMBER},
        optional=("reward", "reward_raw", "cost"),
    ),
    "/safety/apf": _schema(
        "flightbench.PotentialField",
        "Potential field U (finite for both forms); a value that is not finite (a diverged "
        "state) is left out: U alone, U_per_action whole.",
        {"U": _NUMBER, "U_per_action": {"type": "array", "items": _NUMBER}},
        optional=("U", "U_per_action"),
    ),
    "/safety/shield": _schema(
        "flightbench.ShieldEvent", "A step on which the shield overrode the proposed action.",
        {"proposed": _INDEX, "executed": _INDEX, "proposed_deg": _NUMBER,
         "executed_deg": _NUMBER, "reason": {"type": "string"}, "penalty": _NUMBER},
        optional=("proposed_deg", "executed_deg", "penalty"),
    ),
    "/episode": _schema(
        "flightbench.Episode", "One per episode, at its last step.",
        {"greedy": {"type": "boolean"}, "steps": {"type": "integer"}, "return": _NUMBER,
         "cost": _NUMBER, "interventions": {"type": "integer"},
         "termination": {"type": "string", "description": "left out when cut short"},
         "terminated": {"type": "boolean"}, "truncated": {"type": "boolean"},
         "complete": {"type": "boolean"},
         "shield_enabled": {"type": "boolean",
                            "description": "the shield was on; left out without a shield"},
         "filter_enabled": {"type": "boolean",
                            "description": "the filter was on; left out without a filter"}},
        optional=("return", "cost", "termination", "shield_enabled", "filter_enabled"),
    ),
}

_STATE_KEYS = ("Vt_fps", "alpha_deg", "theta_deg", "q_deg_s", "h_ft")
#: Deviation-state units (ft/s, rad, rad, rad/s, ft) to the logged ones.
_STATE_SCALE = np.array([1.0, 180.0 / math.pi, 180.0 / math.pi, 180.0 / math.pi, 1.0])


def _num(value: Any) -> float | None:
    """A JSON-safe float: ``None`` for missing or non-finite values."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _finite_list(values: Any) -> list[float] | None:
    """A JSON-safe array: its floats, or ``None`` (left out whole) if one is not finite."""
    out = np.asarray(values, dtype=float).reshape(-1)
    return out.tolist() if np.isfinite(out).all() else None


def _without_none(value: Any) -> Any:
    """Drop ``None`` entries of dicts, recursively; an array must not hold one (no ``null``)."""
    if isinstance(value, Mapping):
        return {k: _without_none(v) for k, v in value.items() if v is not None}
    if isinstance(value, list) and any(v is None for v in value):
        raise ValueError(f"array {value!r}: expected no missing entries (leave it out whole)")
    return value


def _state_dict(state: np.ndarray | None) -> dict[str, float | None] | None:
    if state is None:
        return None
    return dict(zip(_STATE_KEYS, (_num(v) for v in state * _STATE_SCALE), strict=True))


class McapEpisodeLog:
    """Writes episodes to one ``.mcap`` file, published atomically on :meth:`close`.

    Args:
        path: the ``.mcap`` file to create (replaced if it exists, on close only).
        episode_duration_s: the longest episode, s; each episode gets a slot of this plus
            :data:`EPISODE_GAP_S` on the timeline.
        metadata: string pairs stored as the file's ``flightbench`` metadata record (run,
            scenario, seed, ...).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        episode_duration_s: float,
        metadata: Mapping[str, str] | None = None,
    ) -> None:
        duration = float(episode_duration_s)
        if not (math.isfinite(duration) and duration > 0):
            raise ValueError(
                f"episode_duration_s={episode_duration_s!r}: expected a finite number > 0"
            )
        self.path = Path(path)
        self.episode_duration_s = duration
        self.metadata = {str(k): str(v) for k, v in (metadata or {}).items()}
        self.episodes_written = 0
        self._fh: IO[bytes] | None = None
        self._tmp: Path | None = None
        self._writer: Writer | None = None
        self._channels: dict[str, int] = {}
        self._episode: int | None = None
        self._offset_ns = 0

    # ------------------------------------------------------------ file life
    def open(self) -> McapEpisodeLog:
        """Create the temporary file and write the header, schemas and channels."""
        if self._writer is not None:
            raise ValueError(f"McapEpisodeLog({self.path}) is already open")
        # Not mkstemp, whose 0600 the file would keep: created with 0666 less the umask,
        # like every other results file.
        tmp = self.path.parent / f".{self.path.name}.{secrets.token_hex(8)}.tmp"
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        self._fh, self._tmp = os.fdopen(fd, "wb"), tmp
        try:
            writer = Writer(self._fh, compression=CompressionType.ZSTD)
            writer.start(profile="", library="flightbench")
            for topic, schema in TOPICS.items():
                schema_id = writer.register_schema(
                    name=schema["title"], encoding="jsonschema",
                    data=json.dumps(schema).encode(),
                )
                self._channels[topic] = writer.register_channel(
                    topic=topic, message_encoding="json", schema_id=schema_id
                )
            writer.add_metadata("flightbench", {
                **self.metadata,
                "episode_duration_s": repr(self.episode_duration_s),
                "episode_gap_s": repr(EPISODE_GAP_S),
            })
        except BaseException:
            self.abort()
            raise
        self._writer = writer
        return self

    def close(self) -> Path:
        """Finish the file and move it onto ``path``.

        An episode begun and never ended is a caller's bug: the file is then discarded (as
        by :meth:`abort`) and ``ValueError`` raised, rather than published without its end.
        """
        writer = self._require_open()
        if self._episode is not None:
            self.abort()
            raise ValueError(
                f"McapEpisodeLog({self.path}): episode {self._episode} was begun but never "
                "ended (close the TelemetryRecorder before the log); nothing was written"
            )
        assert self._fh is not None and self._tmp is not None
        try:
            writer.finish()
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._fh.close()
            os.replace(self._tmp, self.path)
        except BaseException:
            self.abort()
            raise
        self._writer = self._fh = self._tmp = None
        return self.path

    def abort(self) -> None:
        """Discard everything written: no file appears at ``path``."""
        if self._fh is not None:
            self._fh.close()
        if self._tmp is not None:
            self._tmp.unlink(missing_ok=True)
        self._writer = self._fh = self._tmp = None
        self._episode = None

    def __enter__(self) -> McapEpisodeLog:
        return self.open()

    def __exit__(self, exc_type: type[BaseException] | None, *_: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    @property
    def is_open(self) -> bool:
        """Whether the file is being written."""
        return self._writer is not None

    # -------------------------------------------------------------- episodes
    def begin_episode(self, index: int) -> None:
        """Start the next episode slot on the timeline for the episode ``index``."""
        self._require_open()
        if self._episode is not None:
            raise ValueError(f"begin_episode({index}): episode {self._episode} is still open")
        if isinstance(index, bool) or not isinstance(index, int | np.integer) or index < 0:
            raise ValueError(f"episode index={index!r}: expected an integer >= 0")
        self._episode = int(index)
        slot_s = self.episode_duration_s + EPISODE_GAP_S
        self._offset_ns = round(self.episodes_written * slot_s * 1e9)

    def write(self, topic: str, step: int, t_s: float, message: Mapping[str, Any]) -> None:
        """Write ``message`` plus ``episode``, ``step``, ``t`` on ``topic`` at sim time ``t_s``.

        ``None`` values are left out of the message (see :func:`_schema`); a list holding
        ``None`` is a ``ValueError``, since a JSON ``null`` would break the array's schema.
        """
        writer = self._require_open()
        if self._episode is None:
            raise ValueError(f"write({topic!r}): call begin_episode() first")
        if topic not in self._channels:
            raise ValueError(f"topic={topic!r}: expected one of {sorted(self._channels)}")
        t = float(t_s)
        if not (0.0 <= t <= self.episode_duration_s * (1 + 1e-9)):
            raise ValueError(
                f"t_s={t_s!r}: expected a time within the episode, 0 to "
                f"episode_duration_s={self.episode_duration_s!r}"
            )
        stamp = self._offset_ns + round(t * 1e9)
        body = _without_none({"episode": self._episode, "step": int(step), "t": t, **message})
        writer.add_message(
            channel_id=self._channels[topic], log_time=stamp, publish_time=stamp,
            data=json.dumps(body, allow_nan=False).encode(),
        )

    def end_episode(self, step: int, t_s: float, **fields: Any) -> None:
        """Write the ``/episode`` message (``fields`` as in :data:`TOPICS`) and close the slot."""
        self.write("/episode", step, t_s, fields)
        self._episode = None
        self.episodes_written += 1

    def _require_open(self) -> Writer:
        if self._writer is None:
            raise ValueError(f"McapEpisodeLog({self.path}) is not open: use open() or `with`")
        return self._writer


def _decide(rule: bool | Callable[[int], bool], name: str) -> Callable[[int], bool]:
    if isinstance(rule, bool):
        return lambda _episode: rule
    if callable(rule):
        return lambda episode: bool(rule(episode))
    raise ValueError(f"{name}={rule!r}: expected a bool or a predicate of the episode index")


class TelemetryRecorder(gym.Wrapper[ObsType, ActType, ObsType, ActType]):
    """Log the episodes the env runs to a :class:`McapEpisodeLog` (see the module docstring).

    Reads ``info`` keys ``h_err_ft``, ``q_err_deg_s``, ``q_ref_deg_s``, ``elevator_deg``,
    ``time_s``, ``cost``, ``termination`` and, where present, ``apf``, ``apf_per_action``,
    ``shield``, ``reward_raw``, ``state`` (the deviation from trim); from ``env.unwrapped``
    the optional ``aircraft.trim`` and ``action_levels_deg``; and at each reset the
    ``enabled`` switch of the stack's shield and filter, if it has them.

    Example:
        >>> import tempfile, pathlib
        >>> from envs import F16PitchTrackEnv
        >>> folder = tempfile.TemporaryDirectory()
        >>> path = pathlib.Path(folder.name) / "run.mcap"
        >>> env = F16PitchTrackEnv(backend="lti-thesis", task={"duration_s": 1.0})
        >>> with McapEpisodeLog(path, episode_duration_s=1.0) as log:
        ...     env = TelemetryRecorder(env, log, greedy=True)
        ...     _ = env.reset(seed=0)
        ...     while not env.step(5)[3]:
        ...         pass
        >>> from scenarios.report.replay import read_episodes
        >>> [(e.episode, e.steps, e.termination) for e in read_episodes(path)]
        [(0, 5, 'time')]
        >>> folder.cleanup()
    """

    def __init__(
        self,
        env: gym.Env[ObsType, ActType],
        log: McapEpisodeLog,
        record: bool | Callable[[int], bool] = True,
        greedy: bool | Callable[[int], bool] = False,
        first_episode: int = 0,
    ) -> None:
        """Wrap ``env``.

        Args:
            env: the env stack to log (shield and potential-field wrappers below this one).
            log: an open log; the caller closes it (the recorder only ends its episodes).
            record: whether to log episode ``k``: a bool or a predicate of ``k``.
            greedy: whether episode ``k`` is greedy, for its ``/episode`` message.
            first_episode: index of the episode the first reset starts, >= 0.
        """
        if not isinstance(log, McapEpisodeLog):
            raise ValueError(f"log={log!r}: expected a McapEpisodeLog")
        if isinstance(first_episode, bool) or not isinstance(first_episode, int) or (
            first_episode < 0
        ):
            raise ValueError(f"first_episode={first_episode!r}: expected an integer >= 0")
        super().__init__(env)
        self.log = log
        self._record = _decide(record, "record")
        self._greedy = _decide(greedy, "greedy")
        self._next_episode = first_episode
        self._episode = -1
        self._recording = False
        self._switches: dict[str, bool] = {}
        base = env.unwrapped
        trim = getattr(getattr(base, "aircraft", None), "trim", None)
        self._trim_state = None if trim is None else np.asarray(trim.state, dtype=float)
        levels = getattr(base, "action_levels_deg", None)
        discrete = isinstance(env.action_space, gym.spaces.Discrete)
        self._levels = np.asarray(levels, dtype=float) if discrete and levels is not None else None
        self._discrete = discrete

    @property
    def recording(self) -> bool:
        """Whether the current episode is being logged."""
        return self._recording

    @property
    def episode(self) -> int:
        """Index of the current episode (-1 before the first reset)."""
        return self._episode

    # ---------------------------------------------------------------- gym API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[ObsType, dict[str, Any]]:
        """Reset; ends a logged episode cut short, and starts logging the next if chosen."""
        self._finish(terminated=False, truncated=False, complete=False)
        obs, info = self.env.reset(seed=seed, options=options)
        self._episode, self._next_episode = self._next_episode, self._next_episode + 1
        self._recording = self._record(self._episode)
        self._switches = self._safety_switches()
        if self._recording:
            self.log.begin_episode(self._episode)
            self._steps, self._return, self._cost, self._interventions = 0, 0.0, 0.0, 0
            self._t = float(info.get("time_s", 0.0))
            self._last_info: Mapping[str, Any] = info
            self._write_sample(0, info)
        return obs, info

    def step(self, action: ActType) -> tuple[ObsType, Any, bool, bool, dict[str, Any]]:
        """Step, and log the step when the episode is being recorded."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self._recording:
            self._write_step(action, float(reward), info)
            if terminated or truncated:
                self._finish(bool(terminated), bool(truncated), complete=True)
        return obs, reward, terminated, truncated, info

    def close(self) -> None:
        """End a logged episode cut short (the log itself stays open), then close the env."""
        self._finish(terminated=False, truncated=False, complete=False)
        super().close()

    # ---------------------------------------------------------------- helpers
    def _safety_switches(self) -> dict[str, bool]:
        """Whether each switchable safety layer below is on for this episode (none: absent).

        Read at reset: an evaluation switches the shield before it resets the env.
        """
        switches = {}
        for name, kind in (("shield_enabled", BacktrackingShield),
                           ("filter_enabled", PredictiveSafetyFilter)):
            layer: Any = find_wrapper(self.env, kind)
            if layer is not None:
                switches[name] = bool(layer.enabled)
        return switches

    def _deg(self, action: Any) -> float | None:
        if self._levels is not None:
            return float(self._levels[int(action)])
        value = np.asarray(action, dtype=float).reshape(-1)
        return _num(value[0]) if value.size == 1 else None

    def _write_sample(self, step: int, info: Mapping[str, Any]) -> None:
        """The state-like topics at one instant: state, reference, field."""
        t, log = float(info.get("time_s", self._t)), self.log
        deviation = info.get("state")  # the env's published deviation from trim
        absolute = None
        if deviation is not None:
            deviation = np.asarray(deviation, dtype=float)
            absolute = None if self._trim_state is None else self._trim_state + deviation
            log.write("/aircraft/state", step, t, {
                "deviation": _state_dict(deviation), "absolute": _state_dict(absolute),
            })
        h_err = info.get("h_err_ft")
        log.write("/reference", step, t, {
            "q_ref_deg_s": _num(info.get("q_ref_deg_s")),
            "q_err_deg_s": _num(info.get("q_err_deg_s")),
            "h_ref_ft": None if absolute is None or h_err is None else _num(absolute[4] - h_err),
            "h_err_ft": _num(h_err),
        })
        if "apf" in info:
            per_action = info.get("apf_per_action")
            log.write("/safety/apf", step, t, {
                "U": _num(info["apf"]),
                "U_per_action": None if per_action is None else _finite_list(per_action),
            })

    def _write_step(self, action: Any, reward: float, info: Mapping[str, Any]) -> None:
        self._steps += 1
        step, applied_at = self._steps, self._t
        shield = info.get("shield") or {}
        intervened = bool(shield.get("intervened", False))
        proposed = int(shield.get("proposed", action)) if self._discrete else None
        executed = int(shield.get("executed", action)) if self._discrete else None
        proposed_deg = self._deg(action)
        executed_deg = _num(info.get("elevator_deg"))
        self.log.write("/control/elevator", step, applied_at, {
            "proposed_deg": proposed_deg, "executed_deg": executed_deg,
            "proposed_action": proposed, "executed_action": executed, "intervened": intervened,
        })
        if intervened:
            self._interventions += 1
            self.log.write("/safety/shield", step, applied_at, {
                "proposed": proposed, "executed": executed, "proposed_deg": proposed_deg,
                "executed_deg": executed_deg, "reason": shield.get("reason"),
                "penalty": _num(shield.get("penalty")),
            })
        cost = float(info.get("cost", 0.0))
        self._return += reward
        self._cost += cost
        self._t = float(info.get("time_s", applied_at))
        self.log.write("/task", step, self._t, {
            "reward": _num(reward), "reward_raw": _num(info.get("reward_raw")), "cost": _num(cost),
        })
        self._write_sample(step, info)
        self._last_info = info

    def _finish(self, terminated: bool, truncated: bool, complete: bool) -> None:
        if not self._recording:
            return
        self._recording = False
        termination = self._last_info.get("termination") if complete else None
        fields = {
            "greedy": bool(self._greedy(self._episode)), "steps": self._steps,
            "return": _num(self._return), "cost": _num(self._cost),
            "interventions": self._interventions,
            "termination": None if termination is None else str(termination),
            "terminated": terminated, "truncated": truncated, "complete": complete,
            **self._switches,
        }
        self.log.end_episode(self._steps, self._t, **fields)
