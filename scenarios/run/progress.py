"""The progress bar of ``flightbench run`` and ``flightbench sweep``, and how they stop.

In a terminal it is rich's live bar. Anywhere else (output to a pipe or a file, a CI log),
where rich's bar prints nothing until the end, it is :class:`PlainProgress`: one plain line
per finished run and at least one every :data:`PLAIN_INTERVAL_S` seconds while runs go on.

Ctrl-C or SIGTERM stops the executor (exit status 130): finished jobs are stored, the others
resume when the same command runs again, on this executor or another. SIGTERM is raised in
the main thread as :class:`Interrupted`, a ``KeyboardInterrupt``, so both stop alike.

Neither is raised while numba compiles a kernel or loads it from its cache
(:class:`_StopAtSafePoint`): the compiler calls back into Python through ctypes, and an
exception raised in such a callback is printed and dropped ("Exception ignored on calling
ctypes callback function"), leaving the half-built kernel behind: the run then failed with a
traceback instead of stopping, or the process died of SIGSEGV. A signal that arrives then
stops the command the moment the compiler lets go.

Nor is one raised inside ``ctypes.cast`` (:data:`_UNCHECKED_CALLEES`): numba's unboxing of a
numpy ``Generator``, on every call of a compiled function that takes one (the shield's
random override, each episode's start), calls it from compiled code and uses the result
without checking for an exception; an interrupt raised there killed the process with
SIGSEGV. Such a signal is sent again :data:`REDELIVER_S` later, out of that call.
"""

from __future__ import annotations

import ctypes
import os
import queue
import signal
import threading
import time
import traceback
from collections.abc import Sequence
from typing import Any

from rich.console import Console
from rich.progress import (
    BarColumn,
    Progress,
    ProgressColumn,
    Task,
    TaskID,
    TextColumn,
    TimeRemainingColumn,
)
from rich.text import Text

from scenarios.run.executors import Executor, Job

__all__ = ["PLAIN_INTERVAL_S", "REDELIVER_S", "Interrupted", "PlainProgress", "progress_bar",
           "run_jobs"]

#: Longest gap between two lines of :class:`PlainProgress` while nothing finishes.
PLAIN_INTERVAL_S = 10.0

#: Python functions that compiled code calls without checking for an exception, so a stop
#: must not be raised in them: ``ctypes.cast``, which numba's unboxing of a numpy
#: ``Generator`` calls three times and whose result it dereferences unchecked.
_UNCHECKED_CALLEES = frozenset({ctypes.cast.__code__})

#: How long a stop that arrived inside one of :data:`_UNCHECKED_CALLEES` waits before it is
#: delivered again (by then the compiled call has moved on).
REDELIVER_S = 0.001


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


def _interrupt(signum: int) -> KeyboardInterrupt:
    """The exception a stop signal raises: Ctrl-C's own for SIGINT (Ray re-raises only that)."""
    if signum == signal.SIGINT:
        return KeyboardInterrupt()
    return Interrupted(signal.Signals(signum).name)


class _StopAtSafePoint:
    """Raises a stop signal only where the code it lands in can take an exception.

    Two places cannot (see the module docstring):

    - while numba holds its compiler lock. A numba event listener on ``numba:compiler_lock``
      counts the nested acquisitions of the lock (compiling a kernel, or loading it from the
      cache); when the outermost one is released it raises the stop that arrived meanwhile,
      in ordinary Python code again.
    - inside one of :data:`_UNCHECKED_CALLEES`. The signal is sent again
      :data:`REDELIVER_S` later by a helper thread, by when the compiled call has moved on;
      a handler cannot send it itself (``os.kill`` runs the handler again at once, in the
      same callee) nor start a thread (it waits for the thread, and the signal can come back
      while it waits).
    """

    def __init__(self) -> None:
        from numba.core import event

        class Listener(event.Listener):
            def on_start(listener, evt: Any) -> None:
                self.depth += 1

            def on_end(listener, evt: Any) -> None:
                self.depth -= 1
                if self.depth == 0 and self.pending is not None:
                    signum, self.pending = self.pending, None
                    raise _interrupt(signum)

        self.depth = 0
        self.pending: int | None = None
        self._listener = Listener()
        self._event = event
        # SimpleQueue.put is reentrant: a signal handler may call it (queue module docs)
        self._resend: queue.SimpleQueue[int | None] = queue.SimpleQueue()
        self._open = False
        self._resender: threading.Thread | None = None

    def __enter__(self) -> _StopAtSafePoint:
        self.pending = None
        self._open = True
        self._resender = threading.Thread(target=self._resend_loop, daemon=True,
                                          name="flightbench-stop-resend")
        self._resender.start()
        self._event.register("numba:compiler_lock", self._listener)
        return self

    def __exit__(self, *exc: object) -> None:
        self._event.unregister("numba:compiler_lock", self._listener)
        self._open = False  # the command is over: a stop still on its way has nothing to stop
        self._resend.put(None)
        if self._resender is not None:
            self._resender.join()

    def _resend_loop(self) -> None:
        while (signum := self._resend.get()) is not None:
            time.sleep(REDELIVER_S)
            if self._open:
                os.kill(os.getpid(), signum)

    def deferred(self, signum: int, frame: Any) -> bool:
        """Whether the signal landed in an unchecked callee (then this delivery is ignored).

        If so it is sent again shortly. The callee is looked for in every frame under
        ``frame``, not only the innermost: a signal that comes while this handler runs for
        an earlier one, inside the callee, must not raise either.
        """
        while frame is not None:
            if frame.f_code in _UNCHECKED_CALLEES:
                self._resend.put(signum)
                return True
            frame = frame.f_back
        return False

    def stop(self, signum: int) -> None:
        """Raise the stop now, or once the compiler is done if it is at work."""
        if self.depth > 0:
            self.pending = signum
        else:
            raise _interrupt(signum)


class PlainProgress:
    """Progress as plain lines, for output that is not a terminal.

    The part of rich's :class:`~rich.progress.Progress` that :func:`run_jobs` uses (one
    task): a line whenever the count of finished runs changes, and from a timer thread at
    least every ``interval_s`` seconds, so a log shows the command is alive.
    """

    def __init__(self, console: Console, interval_s: float = PLAIN_INTERVAL_S) -> None:
        self.console, self.interval_s = console, interval_s
        self.description, self.total, self.completed = "", 1.0, 0.0
        self.fields: dict[str, Any] = {}
        self._began = self._last = time.monotonic()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._shown: tuple[float, Any] | None = None
        self._timer = threading.Thread(target=self._tick, daemon=True)

    def __enter__(self) -> PlainProgress:
        self._began = self._last = time.monotonic()
        self._timer.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._timer.join()
        if self._shown != (self.completed, self.fields.get("runs")):
            self._line()  # the count the last line did not show yet

    def add_task(self, description: str, total: float, **fields: Any) -> TaskID:
        """Start the (one) task: what it counts, out of how many, the fields of its line."""
        self.description, self.total, self.fields = description, total, dict(fields)
        return TaskID(0)

    def update(self, task: TaskID, **fields: Any) -> None:
        """Set fields of the line; a changed one (a run finished) prints a line at once."""
        changed = any(self.fields.get(k) != v for k, v in fields.items())
        self.fields.update(fields)
        if changed:
            self._line()

    def advance(self, task: TaskID, advance: float = 1) -> None:
        """Count ``advance`` more finished episodes."""
        self.completed += advance

    def _tick(self) -> None:
        while not self._stop.wait(min(1.0, self.interval_s)):
            if time.monotonic() - self._last >= self.interval_s:
                self._line()

    def _line(self) -> None:
        with self._lock:
            now = time.monotonic()
            elapsed = now - self._began
            rate = self.completed / elapsed if elapsed > 0 else 0.0
            self._last = now
            self._shown = (self.completed, self.fields.get("runs"))
            self.console.print(
                f"{self.description} {self.completed:.0f}/{self.total:.0f} "
                f"({100 * self.completed / max(self.total, 1):.0f} %), "
                f"{self.fields.get('unit', '')} {self.fields.get('runs', '')}, "
                f"{rate:.1f} ep/s, {elapsed:.0f} s elapsed",
                markup=False, highlight=False)


def progress_bar(console: Console) -> Progress | PlainProgress:
    """The episode progress of ``flightbench run`` and ``flightbench sweep``.

    Rich's live bar in a terminal, :class:`PlainProgress` lines elsewhere.
    """
    if not console.is_terminal:
        return PlainProgress(console)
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
    resume when the same command runs again, on this executor or another. With nothing to
    run there is no progress to show (the caller has said what is complete already).
    """
    if not jobs:
        return 0, []
    failures: list[str] = []
    total = skipped + len(jobs)
    received: list[str] = []  # what stopped the command: Ray re-raises a plain Ctrl-C

    safe_stop = _StopAtSafePoint()

    def on_stop(signum: int, frame: Any) -> None:
        if safe_stop.deferred(signum, frame):
            return
        received.append(signal.Signals(signum).name)
        safe_stop.stop(signum)

    # Ctrl-C is left ignored where the command was started with it ignored (in the background).
    handled = [signal.SIGTERM] + ([signal.SIGINT] if signal.getsignal(signal.SIGINT)
                                  is not signal.SIG_IGN else [])
    previous = {signum: signal.signal(signum, on_stop) for signum in handled}
    status = 0
    try:
        with safe_stop, progress_bar(console) as progress:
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
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    for line in failures:
        console.print(f"[red]failed:[/red] {line}", markup=True)
    if failures and status == 0:
        status = 1
    return status, failures
