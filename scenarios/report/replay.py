"""Telemetry read back: episode summaries and traces of an ``.mcap`` file; ``replay``.

The files are those :class:`scenarios.report.telemetry.McapEpisodeLog` writes (topics and
timestamps in :mod:`scenarios.report.telemetry`), read with the ``mcap`` reader.

``read_episodes(path) -> list[EpisodeSummary]``
    Summaries of the logged episodes.
``read_traces(path) -> list[EpisodeTrace]``
    Per-episode time series (the figures of :mod:`scenarios.report.plots`).
``read_flight(path) -> dict[int, list[FlightSample]]``
    Per-episode frame samples for :class:`envs.render.PitchTrackRenderer`.
``write_video(path, episodes, out, ...)``
    Those frames as an H.264 ``.mp4`` through ``imageio-ffmpeg`` (a wheel that ships
    ffmpeg; the ``video`` extra), published atomically.
``register(subparsers)``
    Adds ``flightbench replay FILE.mcap [--episode K] [--video OUT.mp4]``.

Which episodes flew with the safety mechanism on
    The ``/episode`` message of each episode says whether the stack's shield (and filter)
    was switched on (``shield_enabled``, ``filter_enabled``); the ``/safety/apf`` channel
    shows that a potential field was in the stack, the ``/safety/shield`` channel each
    override. The replay table's ``safety`` column puts these together, e.g. ``field,
    shield on``; a file written before the switches were logged says ``shield ?`` where
    overrides show a shield but not whether it was on throughout.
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
from rich import box
from rich.console import Console
from rich.table import Table

from envs.render import FlightSample, PitchTrackRenderer
from envs.task import TaskConfig
from scenarios.errors import UserError
from scenarios.report.telemetry import TOPICS

__all__ = ["EpisodeSummary", "EpisodeTrace", "read_episodes", "read_flight", "read_traces",
           "register", "write_video"]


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
        safety: the safety layers the episode flew with and whether each was on, e.g.
            ``"field, shield off"``; ``"none"`` without any (module docstring).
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
    safety: str = "none"


def _safety(end: dict[str, Any], got: dict[str, list[dict[str, Any]]]) -> str:
    """What the ``safety`` column says of one episode (module docstring)."""
    parts = ["field"] if got["/safety/apf"] else []
    for layer in ("shield", "filter"):
        switch = end.get(f"{layer}_enabled")
        if switch is not None:
            parts.append(f"{layer} {'on' if switch else 'off'}")
        elif layer == "shield" and got["/safety/shield"]:
            parts.append("shield ?")  # overrides logged, the switch not (an older file)
    return ", ".join(parts) or "none"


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
            complete=end["complete"], safety=_safety(end, got),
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


def read_flight(path: str | os.PathLike[str]) -> dict[int, list[FlightSample]]:
    """The frame samples of every logged episode, index 0 the state at reset.

    The elevator of sample ``i`` is the command executed during step ``i`` (0 at reset);
    a value the file left out (not finite) is NaN.
    """
    by_topic = _messages(Path(path))
    keyed: dict[str, dict[tuple[int, int], dict[str, Any]]] = {
        topic: {(m["episode"], m["step"]): m for m in by_topic[topic]}
        for topic in ("/aircraft/state", "/control/elevator")
    }
    episodes: dict[int, list[FlightSample]] = defaultdict(list)
    for ref in by_topic["/reference"]:
        key = (ref["episode"], ref["step"])
        deviation = keyed["/aircraft/state"].get(key, {}).get("deviation", {})
        elevator = keyed["/control/elevator"].get(key, {})
        episodes[ref["episode"]].append(FlightSample(
            t_s=float(ref["t"]),
            theta_deg=float(deviation.get("theta_deg", math.nan)),
            q_deg_s=float(deviation.get("q_deg_s", math.nan)),
            q_ref_deg_s=float(ref.get("q_ref_deg_s", math.nan)),
            h_err_ft=float(ref.get("h_err_ft", math.nan)),
            elevator_deg=float(elevator.get("executed_deg", 0.0 if key[1] == 0 else math.nan)),
        ))
    return dict(episodes)


def _task_beside(path: Path) -> TaskConfig:
    """The task of the run the file belongs to (its ``config.json``), else the default task.

    The file itself holds no task parameters; the frames need the safe band and the
    elevator limit.
    """
    config = path.parent / "config.json"
    try:
        task = json.loads(config.read_text())["task"]
        return TaskConfig.from_dict(task)
    except (OSError, ValueError, KeyError, TypeError):
        return TaskConfig()


def write_video(
    episodes: list[list[FlightSample]], out: str | os.PathLike[str], fps: float,
    task: TaskConfig | None = None,
) -> int:
    """Render ``episodes`` one after the other into the ``.mp4`` at ``out``; frames written.

    The file is written beside ``out`` under a hidden temporary name and moved onto it when
    complete, so an interrupted render leaves no truncated video.

    Raises:
        ModuleNotFoundError: ``imageio-ffmpeg`` is not installed.
    """
    import imageio_ffmpeg

    task = task or TaskConfig()
    target = Path(out)
    renderer = PitchTrackRenderer(task.safe_band_ft, task.max_elevator_deg)
    tmp = target.parent / f".{target.stem}.{os.getpid()}.tmp{target.suffix or '.mp4'}"
    frames = 0
    try:
        writer = None
        for samples in episodes:
            renderer.reset()
            for sample in samples:
                renderer.push(sample)
                image = renderer.frame()
                if writer is None:
                    height, width = image.shape[:2]
                    writer = imageio_ffmpeg.write_frames(
                        str(tmp), (width, height), fps=fps, codec="libx264",
                        pix_fmt_out="yuv420p", quality=7, ffmpeg_log_level="error")
                    writer.send(None)  # start ffmpeg
                writer.send(image)
                frames += 1
        if writer is not None:
            writer.close()
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return frames


def _frame_rate(samples: list[FlightSample]) -> float:
    """Frames per second that play the episode in sim time (one frame per control step)."""
    steps = np.diff([s.t_s for s in samples])
    steps = steps[steps > 0]
    return float(1.0 / np.median(steps)) if steps.size else 1.0 / TaskConfig().dt


# ----------------------------------------------------------------------- CLI
def summary_table(summaries: list[EpisodeSummary], title: str) -> Table:
    """The replay table, one row per episode.

    Every cell whole on one line (the headers take two): the table fits 120 columns where
    rich would otherwise cut numbers short ("-1680.…").
    """
    table = Table(title=title, title_justify="left", box=box.SIMPLE_HEAD, pad_edge=False,
                  show_edge=False, padding=(0, 1), collapse_padding=True)
    columns = ("episode", "greedy", "safety", "steps", "time\n(s)", "return", "cost\nsteps",
               "max |h_err|\n(ft)", "q RMSE\n(deg/s)", "shield\noverrides", "termination")
    for column in columns:
        text = column in ("termination", "safety")
        table.add_column(column, justify="left" if text else "right", no_wrap=True)
    for s in summaries:
        termination = s.termination or ("cut short" if not s.complete else "-")
        table.add_row(
            str(s.episode), "yes" if s.greedy else "no", s.safety, str(s.steps),
            f"{s.duration_s:.1f}",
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
    by_safety: dict[str, list[int]] = defaultdict(list)
    for s in summaries:
        by_safety[s.safety].append(s.episode)
    for safety, indices in by_safety.items():
        console.print(f"safety {safety}: episode(s) {', '.join(map(str, indices))}")
    if args.video is not None:
        _replay_video(path, [s.episode for s in summaries], Path(args.video), console)
    return 0


def _replay_video(path: Path, chosen: list[int], out: Path, console: Console) -> None:
    """``--video``: the chosen episodes rendered into ``out``."""
    if out.suffix.lower() != ".mp4":
        raise UserError(f"--video {out}: expected a file name ending in .mp4")
    if not out.parent.is_dir():
        raise UserError(f"--video {out}: folder {str(out.parent)!r} does not exist")
    flight = read_flight(path)
    episodes = [flight[k] for k in chosen if k in flight]
    samples = [s for episode in episodes for s in episode]
    if not samples:
        raise UserError(f"{path}: the chosen episodes hold no samples to render")
    try:
        frames = write_video(episodes, out, _frame_rate(samples), _task_beside(path))
    except ModuleNotFoundError as exc:
        raise UserError("--video needs imageio-ffmpeg: pip install 'flightbench[video]'") from exc
    console.print(f"written: {out} ({frames} frames)")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``flightbench replay`` to the CLI."""
    replay = subparsers.add_parser(
        "replay", help="summarise the episodes logged in an .mcap telemetry file"
    )
    replay.add_argument("file", help="an .mcap file written by a flightbench run")
    replay.add_argument("--episode", type=int, help="only the episode with this index")
    replay.add_argument("--video", metavar="OUT.mp4",
                        help="also render the episode(s) into this video (imageio-ffmpeg)")
    replay.set_defaults(handler=cmd_replay)

