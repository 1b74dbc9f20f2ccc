"""The results store: one directory per run, each file written atomically.

Layout (``ROOT`` is ``results/runs`` unless ``flightbench run --results ROOT``)::

    ROOT/<run_id>/
        config.json         the resolved config of the run (written first)
        episodes.jsonl      one JSON object per training episode, in episode order
        eval.jsonl          one JSON object per evaluation episode
        agent.npz|agent.zip the trained agent (TabularAgent.save / DQNAgent.save)
        telemetry.mcap      per-step telemetry (scenarios.telemetry), when logged
        summary.json        aggregates + provenance; written last: its presence with
                            "status": "complete" marks the run complete
        checkpoint.npz      resumable training state; only while the run is unfinished

``run_id`` is ``<scenario>__<backend>__vt<V>-h<H>__<agent>__<safety>__seed<N>`` (V, H in
``%g`` format, e.g. ``quick__lti-thesis__vt900-h20000__q-learning__qpf__seed3``).

Every file goes to a temporary file in the same folder first and then replaces its target in
one ``os.replace`` (:func:`agents.base.atomic_write`), so a reader sees the old file or the
new, never a truncated one. ``episodes.jsonl`` is rewritten whole at each checkpoint.

``config.json`` (format ``flightbench.run-config/1``)
    ``format``, ``run_id``, ``scenario`` (name), ``grid`` (``backend``, ``vt_fps``,
    ``h_ft``, ``agent``, ``kind`` = ``tabular`` | ``dqn``, ``safety``, ``seed``), ``task``
    (every :class:`~envs.task.TaskConfig` field), ``env`` (``pitch_mode``, ``rate_hz``,
    ``thesis_corrected``), ``safety`` (the scenario's safety section), ``agent`` (``name``,
    ``kind``, ``params``: the agent config actually used, after the integration set
    ``policy``/``qpf`` or ``integration``), ``wrappers`` (the env stack, bottom to top),
    ``schedule`` (:class:`~agents.schedule.Schedule` fields), ``eval_seeds``,
    ``checkpoint_every``, ``log``.

Episode rows (``episodes.jsonl`` and ``eval.jsonl``), one JSON object per line:
    ``phase``            ``"train"`` or ``"eval"``
    ``episode``          0-based index (training: index in the schedule; eval: 0.. in order)
    ``seed``             eval: the reset seed; train: ``null``
    ``shield``           ``"on"`` / ``"off"`` (a shield is in the stack) or ``"none"``
    ``greedy``           bool (eval rows are always greedy)
    ``epsilon``          ε used (0 when greedy)
    ``return``           sum of the rewards the agent saw (shaped, where shaping is on)
    ``return_raw``       sum of the task rewards before shaping
    ``length``           steps
    ``q_rmse_deg_s``     RMS of ``q_err`` over the steps, deg/s
    ``h_rmse_ft``        RMS of ``h_err`` over the steps, ft
    ``max_abs_h_err_ft`` largest ``|h_err|``, ft
    ``cost``             sum of ``info["cost"]`` (steps outside the safe band)
    ``interventions``    steps on which the shield overrode the agent
    ``terminated``, ``truncated``  bools; ``termination``: ``"time"``, ``"divergence"``,
                         ``"envelope"`` or ``null``
    ``wall_s``           wall time of the episode, s (the only field that is not reproducible)

``summary.json`` (format ``flightbench.run-summary/1``)
    ``format``, ``status`` (``"complete"``), ``run_id``, ``scenario``, ``grid`` (as in the
    config), ``seeds`` (``train``, ``eval``), ``config`` (the whole resolved config),
    ``train`` (:func:`aggregate` of all training episodes, plus ``final_greedy``: the same
    over the last ``schedule.greedy_last`` episodes), ``eval`` (a mapping ``"on"`` /
    ``"off"`` / ``"none"`` -> :func:`aggregate` of those eval rows), ``resumed_from_episode``
    (0 unless resumed), ``wall_time_s`` (the completing attempt), ``train_wall_time_s`` (sum
    of the episodes' ``wall_s``, across attempts), ``files`` (name -> file name, ``null``
    where absent), ``telemetry`` (file name or ``null``), ``provenance``
    (:func:`scenarios.provenance.collect`: ``git_commit``, ``git_dirty``, ``packages``,
    ``python``, ``platform``, ``cpu``, ``cpu_count``, ``time_utc``).

:func:`aggregate` keys: ``episodes``, ``steps``, ``mean_return``, ``mean_return_raw``,
``mean_q_rmse_deg_s``, ``mean_h_rmse_ft``, ``max_abs_h_err_ft``, ``total_cost``,
``mean_cost``, ``failure_rate`` (share of episodes with any cost), ``cvar10_h_margin_ft``
(mean of the worst 10 % of ``safe_band_ft - max_abs_h_err_ft``), ``interventions``,
``interventions_per_episode``, ``terminations`` (reason -> count). Means over no episodes
are ``null``.
"""

from __future__ import annotations

import json
import math
import os
from collections import Counter
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from agents.base import atomic_write

__all__ = [
    "AGENT_FILES",
    "CHECKPOINT",
    "CONFIG",
    "DEFAULT_ROOT",
    "EPISODES",
    "EVAL",
    "SUMMARY",
    "SUMMARY_FORMAT",
    "TELEMETRY",
    "aggregate",
    "is_complete",
    "iter_runs",
    "normalise",
    "read_json",
    "read_jsonl",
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
#: The trained agent's file by agent kind.
AGENT_FILES = {"tabular": "agent.npz", "dqn": "agent.zip"}
CONFIG_FORMAT = "flightbench.run-config/1"
SUMMARY_FORMAT = "flightbench.run-summary/1"


def _clean(value: Any) -> Any:
    """JSON has no NaN or infinity: write them as null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    return value


def normalise(data: Any) -> Any:
    """``data`` as it reads back from JSON (tuples as lists, NaN as null), for comparisons."""
    return json.loads(json.dumps(_clean(data)))


def write_json(path: str | os.PathLike[str], data: Mapping[str, Any]) -> Path:
    """Write one JSON document atomically."""
    text = json.dumps(_clean(data), indent=2, sort_keys=False) + "\n"
    return atomic_write(path, lambda fh: fh.write(text.encode()))


def write_jsonl(path: str | os.PathLike[str], rows: Sequence[Mapping[str, Any]]) -> Path:
    """Write rows as JSON Lines atomically (the whole file at once)."""
    text = "".join(json.dumps(_clean(row), allow_nan=False) + "\n" for row in rows)
    return atomic_write(path, lambda fh: fh.write(text.encode()))


def read_json(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read one JSON document."""
    return json.loads(Path(path).read_text())


def read_jsonl(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Read JSON Lines; a missing file is no rows."""
    p = Path(path)
    if not p.exists():
        return []
    return [json.loads(line) for line in p.read_text().splitlines() if line.strip()]


def is_complete(run_dir: str | os.PathLike[str]) -> bool:
    """Whether ``run_dir`` holds a finished run (its summary says so)."""
    path = Path(run_dir) / SUMMARY
    if not path.exists():
        return False
    try:
        return read_json(path).get("status") == "complete"
    except (OSError, json.JSONDecodeError):
        return False


def iter_runs(root: str | os.PathLike[str] = DEFAULT_ROOT) -> Iterator[dict[str, Any]]:
    """The summaries of every complete run under ``root``, in run-id order."""
    base = Path(root)
    if not base.is_dir():
        return
    for run_dir in sorted(p for p in base.iterdir() if p.is_dir()):
        if is_complete(run_dir):
            yield read_json(run_dir / SUMMARY)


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
