"""The progress bar of ``flightbench run`` and ``flightbench sweep``, and how they stop.

Ctrl-C or SIGTERM stops the executor (exit status 130): finished jobs are stored, the others
resume when the same command runs again, on this executor or another. SIGTERM is raised in
the main thread as :class:`Interrupted`, a ``KeyboardInterrupt``, so both stop alike.
"""

from __future__ import annotations

import signal
import traceback
from collections.abc import Sequence
from typing import Any

from rich.console import Console
from rich.progress import (
    BarColumn,
    Progress,
    ProgressColumn,
    Task,
    TextColumn,
    TimeRemainingColumn,
)
from rich.text import Text

from scenarios.run.executors import Executor, Job

__all__ = ["Interrupted", "progress_bar", "run_jobs"]


class _RateColumn(ProgressColumn):
    def render(self, task: Task) -> Text:
        speed = task.finished_speed or task.speed
        return Text("-- ep/s" if speed is None else f"{speed:.1f} ep/s")


class Interrupted(KeyboardInterrupt):
    """SIGTERM, raised in the main thread the way Ctrl-C raises ``KeyboardInterrupt``.

    A subclass of it, so that everything that treats Ctrl-C as a stop treats SIGTERM alike:
    a job's error handling (``except Exception``) does not take it for that job's failure,
    and Ray's blocking calls, which turn only a ``KeyboardInterrupt`` from a signal handler
    into a clean return, raise it instead of a ``SystemError``.
    """


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise Interrupted(signal.Signals(signum).name)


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
    except KeyboardInterrupt:  # Ctrl-C, or SIGTERM as Interrupted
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
