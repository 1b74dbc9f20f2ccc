"""Telemetry read back: episode summaries and traces of an ``.mcap`` file; ``replay``.

The files are those :class:`scenarios.report.telemetry.McapEpisodeLog` writes (topics and
timestamps in :mod:`scenarios.report.telemetry`), read with the ``mcap`` reader.

``read_episodes(path) -> list[EpisodeSummary]``
    Summaries of the logged episodes.
``read_traces(path) -> list[EpisodeTrace]``
    Per-episode time series (the figures of :mod:`scenarios.report.plots`).
``register(subparsers)``
    Adds ``flightbench replay FILE.mcap [--episode K]``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import struct
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import make_reader
from rich.console import Console
from rich.table import Table

from scenarios.errors import UserError
from scenarios.report.telemetry import TOPICS

__all__ = ["EpisodeSummary", "EpisodeTrace", "read_episodes", "read_traces", "register"]


# ------------------------------------------------------------------- reading
@dataclass(frozen=True)
class EpisodeSummary:
    """What ``flightbench replay`` prints for one logged episode.

    Attributes:
        episode: index in the run.
        greedy: whether it ran without exploration.
        steps: number of steps.
        duration_s: sim time of its last step, s.
        episode_return: sum of the logged rewards.
        cost: sum of the per-step costs.
        cost_steps: steps with a cost > 0 (outside the safe band).
        max_abs_h_err_ft: largest ``|h_err|`` after any step, ft (NaN without steps).
        q_rmse_deg_s: RMS pitch-rate error over the steps (not the reset state), deg/s.
        interventions: steps on which the shield overrode the agent.
        termination: ``info["termination"]`` of the last step (``None`` if cut short).
        complete: the episode ended by termination or truncation, not by a reset or close.
    """

    episode: int
    greedy: bool
    steps: int
    duration_s: float
    episode_return: float
    cost: float
    cost_steps: int
    max_abs_h_err_ft: float
    q_rmse_deg_s: float
    interventions: int
    termination: str | None
    complete: bool


def _messages(path: Path) -> dict[str, list[dict[str, Any]]]:
    """Decoded messages per topic in log-time order; ``ValueError`` for a non-MCAP file."""
    by_topic: dict[str, list[dict[str, Any]]] = defaultdict(list)
    try:
        with path.open("rb") as fh:
            for _schema_record, channel, message in make_reader(fh).iter_messages():
                if channel.topic in TOPICS:
                    by_topic[channel.topic].append(json.loads(message.data))
    except (McapError, struct.error, ValueError) as exc:  # JSON errors are ValueErrors
        raise ValueError(f"{path}: not a readable flightbench MCAP file ({exc})") from exc
    return by_topic


def read_episodes(path: str | os.PathLike[str]) -> list[EpisodeSummary]:
    """Summaries of the episodes logged in ``path``, in file order.

    Raises:
        FileNotFoundError: ``path`` does not exist.
        ValueError: ``path`` is not an MCAP file, or holds no flightbench episodes.
    """
    path = Path(path)
    by_topic = _messages(path)
    if not by_topic["/episode"]:
        raise ValueError(f"{path}: holds no flightbench episodes (no /episode messages)")
    per_episode: dict[int, dict[str, list[dict[str, Any]]]] = defaultdict(
        lambda: defaultdict(list)
    )
    for topic, messages in by_topic.items():
        for m in messages:
            per_episode[m["episode"]][topic].append(m)
    summaries = []
    for end in by_topic["/episode"]:
        got = per_episode[end["episode"]]
        after_steps = [m for m in got["/reference"] if m["step"] > 0]
        h = [abs(m["h_err_ft"]) for m in after_steps if "h_err_ft" in m]
        q = [m["q_err_deg_s"] for m in after_steps if "q_err_deg_s" in m]
        costs = [m.get("cost", 0.0) for m in got["/task"]]
        summaries.append(EpisodeSummary(
            episode=end["episode"], greedy=end["greedy"], steps=end["steps"],
            duration_s=end["t"],
            episode_return=end.get("return", math.nan),
            cost=float(sum(costs)), cost_steps=sum(c > 0 for c in costs),
            max_abs_h_err_ft=max(h) if h else math.nan,
            q_rmse_deg_s=math.sqrt(sum(v * v for v in q) / len(q)) if q else math.nan,
            interventions=len(got["/safety/shield"]), termination=end.get("termination"),
            complete=end["complete"],
        ))
    return summaries


@dataclass(frozen=True)
class EpisodeTrace:
    """One logged episode as per-step arrays (index 0 is the state at reset)."""

    episode: int
    greedy: bool
    t_s: np.ndarray
    q_ref_deg_s: np.ndarray
    q_deg_s: np.ndarray
    h_err_ft: np.ndarray
    apf: np.ndarray


def read_traces(path: str | os.PathLike[str]) -> list[EpisodeTrace]:
    """The per-step reference, pitch rate, altitude error and field of every logged episode.

    ``apf`` is NaN where no field was published.
    """
    by_topic = _messages(Path(path))
    field = {(m["episode"], m["step"]): m["U"] for m in by_topic["/safety/apf"] if "U" in m}
    greedy = {m["episode"]: m["greedy"] for m in by_topic["/episode"]}
    rows: dict[int, list[dict[str, Any]]] = defaultdict(list)
    for m in by_topic["/reference"]:
        rows[m["episode"]].append(m)
    traces = []
    for episode, steps in rows.items():
        def column(key: str, steps: list[dict[str, Any]] = steps) -> np.ndarray:
            return np.array([m.get(key, math.nan) for m in steps], dtype=float)

        q_ref = column("q_ref_deg_s")
        traces.append(EpisodeTrace(
            episode=episode, greedy=bool(greedy.get(episode, False)), t_s=column("t"),
            q_ref_deg_s=q_ref, q_deg_s=column("q_err_deg_s") + q_ref,
            h_err_ft=column("h_err_ft"),
            apf=np.array([field.get((episode, m["step"]), math.nan) for m in steps]),
        ))
    return traces


# ----------------------------------------------------------------------- CLI
def summary_table(summaries: list[EpisodeSummary], title: str) -> Table:
    """The replay table, one row per episode."""
    table = Table(title=title)
    columns = ("episode", "greedy", "steps", "time (s)", "return", "cost steps",
               "max |h_err| (ft)", "q RMSE (deg/s)", "shield overrides", "termination")
    for column in columns:
        table.add_column(column, justify="left" if column == "termination" else "right",
                         no_wrap=column == "termination")
    for s in summaries:
        termination = s.termination or ("cut short" if not s.complete else "-")
        table.add_row(
            str(s.episode), "yes" if s.greedy else "no", str(s.steps), f"{s.duration_s:.1f}",
            f"{s.episode_return:.2f}", str(s.cost_steps), f"{s.max_abs_h_err_ft:.1f}",
            f"{s.q_rmse_deg_s:.3f}", str(s.interventions), termination,
        )
    return table


def cmd_replay(args: argparse.Namespace, console: Console) -> int:
    """Print a summary of each episode logged in an ``.mcap`` file."""
    path = Path(args.file)
    try:
        summaries = read_episodes(path)
    except FileNotFoundError as exc:
        raise UserError(f"{path}: no such file") from exc
    except (OSError, ValueError) as exc:
        raise UserError(str(exc) if str(path) in str(exc) else f"{path}: {exc}") from exc
    if args.episode is not None:
        chosen = [s for s in summaries if s.episode == args.episode]
        if not chosen:
            raise UserError(f"--episode {args.episode}: {path} holds episodes "
                            f"{[s.episode for s in summaries]}")
        summaries = chosen
    console.print(summary_table(summaries, f"{path.name}: {len(summaries)} episode(s)"))
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``flightbench replay`` to the CLI."""
    replay = subparsers.add_parser(
        "replay", help="summarise the episodes logged in an .mcap telemetry file"
    )
    replay.add_argument("file", help="an .mcap file written by a flightbench run")
    replay.add_argument("--episode", type=int, help="only the episode with this index")
    replay.set_defaults(handler=cmd_replay)

