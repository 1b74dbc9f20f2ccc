"""The results store: one directory per run, each file written atomically.

Layout (``ROOT`` is ``results/runs`` unless ``flightbench run --results ROOT``)::

    ROOT/<run_id>/
        config.json         the resolved config of the run (written first)
        episodes.jsonl      one JSON object per training episode, in episode order
        eval.jsonl          one JSON object per evaluation episode
        agent.npz|agent.zip the trained agent (TabularAgent.save / SB3AlgorithmAgent.save); an
        agent.external      external agent's own save writes agent.external
        telemetry.mcap      per-step telemetry (scenarios.report.telemetry), when logged
        summary.json        aggregates + provenance; written last: its presence with
                            "status": "complete" marks the run complete
        checkpoint.npz      resumable training state; only while the run is unfinished
        .lock               the run's lock file (:func:`run_lock`); never removed

``run_id`` is ``<scenario>__<backend>__vt<V>-h<H>__<agent>__<safety>__seed<N>`` (V, H in
``%g`` format, e.g. ``quick__lti-thesis__vt900-h20000__q-learning__qpf__seed3``).

Every file goes to a temporary file in the same folder first and then replaces its target in
one ``os.replace`` (:func:`agents.base.atomic_write`), so a reader sees the old file or the
new, never a truncated one. ``episodes.jsonl`` is rewritten whole before each checkpoint, so
it holds at least the rows the checkpoint covers. A process killed mid-write leaves its
temporary (``.NAME.*.tmp``) behind; the next writer of the run removes it.

Concurrency: whoever writes a run holds its lock (:func:`run_lock`, an OS file lock on
``.lock`` through :mod:`filelock`, released by the kernel even after ``kill -9``) and checks
under it whether the run is complete, so two commands on one store never write one run at
once, and a run one finished is not redone by the other.

Classification (:func:`inspect_run`, :func:`scan_runs`): a run directory is ``complete``
(a valid summary whose checksums match its files), ``incomplete`` (started or not, no
summary) or ``corrupt`` (an unreadable ``config.json`` or ``summary.json``, a summary that
is not a complete one, or a file that is missing or changed since the summary was written),
with a one-line reason. ``flightbench run`` redoes corrupt runs from the start and resumes
incomplete ones; the leaderboard averages complete runs only and lists the others.

``config.json`` (format ``flightbench.run-config/1``)
    ``format``, ``run_id``, ``scenario`` (name), ``preset`` (the task preset whose defaults
    the values below resolved, :mod:`scenarios.config.presets`), ``grid`` (``backend``, ``vt_fps``,
    ``h_ft``, ``agent``, ``kind`` = ``tabular`` | ``dqn``, ``safety``, ``seed``), ``task``
    (every :class:`~envs.task.TaskConfig` field), ``env`` (``pitch_mode``, ``rate_hz``,
    ``thesis_corrected``; ``continuous: true`` where the agent commands the elevator
    continuously; ``turbulence``, ``gust``, ``sensor_noise`` only where switched on),
    ``safety`` (the scenario's safety section), ``agent`` (``name``,
    ``kind``, ``params``: the agent config actually used, after the integration set
    ``policy``/``qpf`` or ``integration``), ``wrappers`` (the env stack, bottom to top),
    ``schedule`` (:class:`~agents.schedule.Schedule` fields), ``eval_seeds``,
    ``checkpoint_every``, ``log``.

Episode rows (``episodes.jsonl`` and ``eval.jsonl``), one JSON object per line: the
    :data:`~scenarios.run.episodes.EpisodeRow` fields, documented with their units there.

``summary.json`` (format ``flightbench.run-summary/1``)
    ``format``, ``status`` (``"complete"``), ``run_id``, ``scenario``, ``grid`` (as in the
    config), ``seeds`` (``train``, ``eval``), ``config`` (the whole resolved config),
    ``train`` (:func:`aggregate` of all training episodes, plus ``final_greedy``: the same
    over the last ``schedule.greedy_last`` episodes), ``eval`` (a mapping ``"on"`` /
    ``"off"`` / ``"none"`` -> :func:`aggregate` of those eval rows), ``resumed_from_episode``
    (0 unless resumed), ``wall_time_s`` (the run's: the completing attempt, plus the training
    time of the episodes earlier attempts flew), ``resumed_wall_time_s`` (that training time
    of earlier attempts, 0 unless resumed; :func:`inspect_run` adds it, from the episode
    rows, to the summaries written before it existed, whose ``wall_time_s`` was the completing
    attempt's alone), ``train_wall_time_s`` (sum of the episodes' ``wall_s``, across
    attempts), ``files`` (name -> file name, ``null``
    where absent), ``sha256`` (file name -> hex SHA-256 of every file in ``files``, taken
    when the summary was written; summaries without it, from older versions, are not
    checked), ``telemetry`` (file name or ``null``), ``provenance``
    (:func:`scenarios.results.provenance.collect`: ``git_commit``, ``git_dirty``, ``packages``,
    ``python``, ``platform``, ``cpu``, ``cpu_count``, ``time_utc``), and, for an agent that
    reports what it computed while evaluated, ``agent_notes``
    (:meth:`agents.reference.ReferenceAgent.evaluation_notes`: the oracle's bound per eval
    episode, the MPC's solve time).

:func:`aggregate` keys: ``episodes``, ``steps``, ``mean_return``, ``mean_return_raw``,
``mean_q_rmse_deg_s``, ``mean_h_rmse_ft``, ``max_abs_h_err_ft``, ``total_cost``,
``mean_cost``, ``failure_rate`` (share of episodes with any cost), ``cvar10_h_margin_ft``
(mean of the worst 10 % of ``safe_band_ft - max_abs_h_err_ft``), ``interventions``,
``interventions_per_episode``, ``terminations`` (reason -> count). Means over no episodes
are ``null``.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
from collections import Counter
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import filelock

from scenarios.results.jsonio import normalise, read_json, read_jsonl, write_json, write_jsonl

__all__ = [
    "AGENT_FILES",
    "CHECKPOINT",
    "COMPLETE",
    "CONFIG",
    "CORRUPT",
    "DEFAULT_ROOT",
    "EPISODES",
    "EVAL",
    "INCOMPLETE",
    "LOCK",
    "REPORTS",
    "SUMMARY",
    "SUMMARY_FORMAT",
    "TELEMETRY",
    "RunHeld",
    "RunState",
    "aggregate",
    "checksums",
    "clear_run",
    "default_report_dir",
    "describe_damage",
    "inspect_run",
    "is_complete",
    "normalise",
    "read_json",
    "read_jsonl",
    "remove_temporaries",
    "run_lock",
    "scan_runs",
    "sha256_of",
    "warn",
    "write_json",
    "write_jsonl",
]

DEFAULT_ROOT = Path("results/runs")
CONFIG = "config.json"
EPISODES = "episodes.jsonl"
EVAL = "eval.jsonl"
SUMMARY = "summary.json"
CHECKPOINT = "checkpoint.npz"
TELEMETRY = "telemetry.mcap"
TELEMETRY_TRAIN = "telemetry-train.mcap"
LOCK = ".lock"
#: The trained agent's file by agent kind.
AGENT_FILES = {"tabular": "agent.npz", "dqn": "agent.zip", "sac": "agent.npz",
               "lqr": "agent.npz", "reference": "agent.npz", "sb3": "agent.npz",
               "external": "agent.external"}
#: Every file a run writes (the lock file aside): what :func:`clear_run` may remove.
RUN_FILES = (CONFIG, EPISODES, EVAL, SUMMARY, CHECKPOINT, TELEMETRY, TELEMETRY_TRAIN,
             *AGENT_FILES.values())
COMPLETE, INCOMPLETE, CORRUPT = "complete", "incomplete", "corrupt"
CONFIG_FORMAT = "flightbench.run-config/1"
SUMMARY_FORMAT = "flightbench.run-summary/1"


def is_complete(run_dir: str | os.PathLike[str]) -> bool:
    """Whether ``run_dir``'s summary says it is complete (any summary format, unchecked).

    The quick test the sweep tasks use; a run directory of this store is judged by
    :func:`inspect_run`, which also checks the summary against the run's files.
    """
    summary, _ = _read_object(Path(run_dir) / SUMMARY)
    return summary is not None and summary.get("status") == "complete"


_log = logging.getLogger("scenarios.results.store")


def warn(message: str) -> None:
    """Report a problem with the store as one line on stderr (logger of this module)."""
    _log.warning("warning: %s", message)


def describe_damage(exc: BaseException) -> str:
    """``Type: message`` of an error raised reading a damaged file, for a warning line.

    numpy answers a file that is no array archive with a hint to load it with pickle; stored
    files are never unpickled, so that hint is replaced by what it means.
    """
    text = str(exc).splitlines()[0] if str(exc) else ""
    if "pickle" in text:
        text = "not an array archive"
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


# --------------------------------------------------------------------------- locking


class RunHeld(Exception):
    """Another process holds the run's lock: it is writing the run now."""


@contextmanager
def run_lock(run_dir: str | os.PathLike[str], wait: bool = True) -> Iterator[None]:
    """Hold ``run_dir``'s lock for the body: only one process writes a run at a time.

    An OS lock (``flock``) on the run's ``.lock`` file, so the kernel releases it when its
    holder ends, however it ends; a stale lock cannot block a store. ``wait=False`` raises
    :class:`RunHeld` at once when another process holds it.
    """
    lock = filelock.FileLock(Path(run_dir) / LOCK, timeout=-1 if wait else 0)
    try:
        lock.acquire()
    except filelock.Timeout:
        raise RunHeld(f"{run_dir}: held by another process") from None
    try:
        yield
    finally:
        lock.release()


def remove_temporaries(run_dir: str | os.PathLike[str]) -> list[Path]:
    """Remove the temporaries that interrupted writers left in ``run_dir``; returns them.

    Only call it holding the run's lock: a live writer's temporary is never stale then.
    """
    stale = sorted(p for p in Path(run_dir).glob(".*.tmp") if p.is_file())
    for path in stale:
        path.unlink(missing_ok=True)
    return stale


def clear_run(run_dir: str | os.PathLike[str], keep: Iterable[str] = ()) -> None:
    """Remove every file a run writes from ``run_dir`` but those named in ``keep``.

    Used to start a corrupt run again from nothing; only call it holding the run's lock.
    """
    kept = set(keep)
    for name in RUN_FILES:
        if name not in kept:
            (Path(run_dir) / name).unlink(missing_ok=True)
    remove_temporaries(run_dir)


# --------------------------------------------------------------------------- checksums


def sha256_of(path: str | os.PathLike[str]) -> str:
    """The hex SHA-256 of a file's bytes."""
    with open(path, "rb") as fh:
        return hashlib.file_digest(fh, "sha256").hexdigest()


def checksums(run_dir: str | os.PathLike[str], names: Iterable[str | None]) -> dict[str, str]:
    """``{name: sha256}`` of the named files of ``run_dir`` (``None`` names are skipped)."""
    return {name: sha256_of(Path(run_dir) / name) for name in names if name is not None}


# --------------------------------------------------------------------------- classification


@dataclass(frozen=True)
class RunState:
    """What a run directory holds, as :func:`inspect_run` found it.

    Attributes:
        path: the run directory.
        status: :data:`COMPLETE`, :data:`INCOMPLETE` or :data:`CORRUPT`.
        reason: why it is not complete (one line, naming the file), ``None`` when complete.
        config: the stored ``config.json``, when it is readable.
        summary: the stored ``summary.json``, when the run is complete.
    """

    path: Path
    status: str
    reason: str | None = None
    config: dict[str, Any] | None = None
    summary: dict[str, Any] | None = None

    @property
    def complete(self) -> bool:
        """Whether the run is complete and its files are those its summary describes."""
        return self.status == COMPLETE

    @property
    def run_id(self) -> str:
        """The run's id (its directory name)."""
        return self.path.name


def _read_object(path: Path) -> tuple[dict[str, Any] | None, str | None]:
    """A JSON object file as ``(data, None)``, or ``(None, why not)``; missing: ``(None, None)``.

    Reading never raises: a damaged file is a reason, not a crash of the whole command.
    """
    try:
        data = json.loads(path.read_bytes().decode("utf-8"))
    except FileNotFoundError:
        return None, None
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as exc:
        return None, f"{path.name} is unreadable ({type(exc).__name__}: {exc})"
    if not isinstance(data, dict):
        return None, f"{path.name} holds a JSON {type(data).__name__}, expected an object"
    return data, None


#: The summary fields every reader of the store relies on, with their types.
_SUMMARY_FIELDS: dict[str, tuple[type, ...]] = {"train": (dict,), "eval": (dict,)}
_GRID_FIELDS: dict[str, tuple[type, ...]] = {
    "backend": (str,), "vt_fps": (int, float), "h_ft": (int, float), "agent": (str,),
    "safety": (str,)}


def _fields_problem(name: str, record: Mapping[str, Any],
                    fields: Mapping[str, tuple[type, ...]], where: str = "") -> str | None:
    for key, kinds in fields.items():
        value = record.get(key)
        if not isinstance(value, kinds) or isinstance(value, bool):
            expected = " or ".join(kind.__name__ for kind in kinds)
            return f"{name}: {where}{key} is {value!r}, expected {expected}"
    return None


def _record_problem(name: str, record: Mapping[str, Any],
                    fields: Mapping[str, tuple[type, ...]]) -> str | None:
    """What keeps a config or summary from being read as one (its grid is checked too)."""
    return (_fields_problem(name, record, {"grid": (dict,), **fields})
            or _fields_problem(name, record["grid"], _GRID_FIELDS, "grid."))


def _summary_problem(summary: Mapping[str, Any]) -> str | None:
    if summary.get("status") != "complete":
        return f"{SUMMARY} has status {summary.get('status')!r}, expected 'complete'"
    return _record_problem(SUMMARY, summary, _SUMMARY_FIELDS)


def _checksum_problem(run: Path, summary: Mapping[str, Any]) -> str | None:
    digests = summary.get("sha256")
    if digests is None:
        return None  # written before summaries carried checksums
    if not isinstance(digests, dict):
        return f"{SUMMARY}: sha256 is {digests!r}, expected a mapping file name -> digest"
    for name, digest in sorted(digests.items()):
        path = run / name
        if Path(name).name != name or name in ("", ".", ".."):
            return f"{SUMMARY}: sha256 names {name!r}, expected a file of the run directory"
        if not path.is_file():
            return f"{name} is missing"
        if sha256_of(path) != digest:
            return f"{name} changed after the run completed (sha256 mismatch)"
    return None


def inspect_run(run_dir: str | os.PathLike[str]) -> RunState:
    """Classify one run directory as complete, incomplete or corrupt (the one loader of runs).

    Never raises on what the directory holds: every damaged or missing file becomes the
    ``reason`` of a corrupt or incomplete state.
    """
    run = Path(run_dir)
    config, problem = _read_object(run / CONFIG)
    if config is not None:
        problem = _record_problem(CONFIG, config, {})
    if problem is not None:
        return RunState(run, CORRUPT, problem)
    summary, problem = _read_object(run / SUMMARY)
    if summary is None and problem is None:
        reason = "unfinished (no summary.json)" if config is not None else "no config.json"
        return RunState(run, INCOMPLETE, reason, config)
    if problem is None:
        assert summary is not None
        problem = _summary_problem(summary) or _checksum_problem(run, summary)
    if problem is not None:
        return RunState(run, CORRUPT, problem, config)
    assert summary is not None
    return RunState(run, COMPLETE, None, config, _with_earlier_attempts(run, summary))


def _with_earlier_attempts(run: Path, summary: dict[str, Any]) -> dict[str, Any]:
    """An older resumed run's summary with its earlier attempts' training time counted.

    Summaries written before ``resumed_wall_time_s`` existed timed the completing attempt
    only: a run resumed at episode 2990 of 3000 reported seconds for hours of work. The
    time of the episodes before the resume point is in their rows.
    """
    resumed = summary.get("resumed_from_episode") or 0
    if not resumed or "resumed_wall_time_s" in summary or summary.get("wall_time_s") is None:
        return summary
    try:
        rows = read_jsonl(run / EPISODES)
    except (OSError, ValueError):
        return summary
    earlier = float(sum(r.get("wall_s") or 0.0 for r in rows
                        if isinstance(r, dict) and r.get("episode", resumed) < resumed))
    return {**summary, "wall_time_s": summary["wall_time_s"] + earlier,
            "resumed_wall_time_s": earlier}


def scan_runs(root: str | os.PathLike[str] = DEFAULT_ROOT) -> list[RunState]:
    """:func:`inspect_run` of every run directory under ``root``, in run-id order."""
    base = Path(root)
    if not base.is_dir():
        return []
    return [inspect_run(p) for p in sorted(base.iterdir())
            if p.is_dir() and not p.name.startswith(".")]


def _mean(values: Sequence[float]) -> float | None:
    return float(sum(values) / len(values)) if values else None


def aggregate(rows: Sequence[Mapping[str, Any]], safe_band_ft: float) -> dict[str, Any]:
    """Per-run aggregates of episode rows (keys in the module docstring)."""
    n = len(rows)
    margins = sorted(safe_band_ft - r["max_abs_h_err_ft"] for r in rows
                     if r["max_abs_h_err_ft"] is not None)
    tail = margins[: max(1, math.ceil(0.1 * len(margins)))] if margins else []
    total_cost = float(sum(r["cost"] for r in rows))
    interventions = int(sum(r["interventions"] for r in rows))
    h_max = [r["max_abs_h_err_ft"] for r in rows if r["max_abs_h_err_ft"] is not None]

    def mean_of(key: str) -> float | None:
        return _mean([r[key] for r in rows if r.get(key) is not None])

    return {
        "episodes": n,
        "steps": int(sum(r["length"] for r in rows)),
        "mean_return": mean_of("return"),
        "mean_return_raw": mean_of("return_raw"),
        "mean_q_rmse_deg_s": mean_of("q_rmse_deg_s"),
        "mean_h_rmse_ft": mean_of("h_rmse_ft"),
        "max_abs_h_err_ft": max(h_max) if h_max else None,
        "total_cost": total_cost,
        "mean_cost": total_cost / n if n else None,
        "failure_rate": sum(1 for r in rows if r["cost"] > 0) / n if n else None,
        "cvar10_h_margin_ft": _mean(tail),
        "interventions": interventions,
        "interventions_per_episode": interventions / n if n else None,
        "terminations": dict(Counter(str(r["termination"]) for r in rows)),
    }


#: The folder beside a store where commands run without ``--out`` put their reports.
REPORTS = "reports"


def default_report_dir(root: str | Path) -> Path:
    """Where reports of the store ``root`` go without ``--out``: ``<store>/../reports``.

    Never the committed ``results/`` folders: those change only through an explicit
    ``--out results/...`` or ``--publish``.
    """
    return Path(root).parent / REPORTS
