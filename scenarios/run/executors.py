"""Where runs and sweep tasks execute: a local process pool or Ray, behind one interface.

A :class:`Job` is a top-level (so picklable) function, its arguments and a weight (its
episodes, for the progress bar). The function is called as ``fn(*args, report=report)``,
where ``report(n)`` says that ``n`` more episodes are done. Jobs are independent: each one
writes its own results into the results store with atomic files and returns a small value.
No executor carries state between jobs, so any executor can fill a store that another one
started, and the numbers do not depend on which executor ran them or on how many workers.

``local`` (:class:`LocalExecutor`, the default)
    ``workers`` processes of a ``spawn`` process pool; with one worker, or one job, the jobs
    run in this process. Progress is reported per episode through a queue.
``ray`` (:class:`RayExecutor`, the optional extra ``flightbench[ray]``)
    One Ray task per job (``num_cpus=1``, no retries). With ``address`` (or ``RAY_ADDRESS``)
    it connects to an existing cluster, whose nodes need flightbench installed and the
    results folder on a shared file system; otherwise it starts a local Ray runtime with
    ``workers`` CPUs and shuts it down on :meth:`RayExecutor.close`. Progress is reported as
    each task finishes.

>>> def square(x, report):  # one worker: the job runs here, so it need not be importable
...     return x * x
>>> with make_executor("local", workers=1) as ex:
...     ex.run([Job("a", square, (3,))], on_done=lambda job, value, err: print(value))
9
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import multiprocessing
import os
import queue as queue_mod
import signal
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

from scenarios.config.names import EXECUTORS
from scenarios.errors import UserError

if TYPE_CHECKING:
    from scenarios.config.schema import Scenario

__all__ = [
    "EXECUTORS", "Executor", "Job", "LocalExecutor", "RayExecutor", "add_executor_arguments",
    "executor_from_args", "executor_workers", "make_executor",
]

#: ``on_done(job, value, error)``: called in the calling process once per finished job.
DoneCallback = Callable[["Job", Any, "BaseException | None"], None]


@dataclass(frozen=True)
class Job:
    """One unit of work: ``fn(*args, report=...)``; ``weight`` episodes for the progress bar."""

    key: str
    fn: Callable[..., Any]
    args: tuple[Any, ...] = ()
    weight: int = 1


class Executor(Protocol):
    """Runs jobs and calls back as each one finishes; usable as a context manager."""

    name: str

    def run(self, jobs: Sequence[Job], on_done: DoneCallback,
            progress: Callable[[int], None] | None = None) -> None:
        """Run every job; ``on_done`` gets each result or exception, ``progress`` episodes."""

    def close(self) -> None:
        """Release what the executor started."""

    def __enter__(self) -> Executor:
        """Return the executor."""

    def __exit__(self, *exc: object) -> None:
        """Close the executor."""


class _Closing:
    def __enter__(self) -> Any:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Nothing to release."""


def _nothing(n: int) -> None:
    pass


# --------------------------------------------------------------------------- local pool

_QUEUE: Any = None


def _init_worker(q: Any) -> None:
    global _QUEUE
    _QUEUE = q
    # The parent alone handles Ctrl-C and SIGTERM, which a terminal or a batch system sends
    # to the whole process group: a worker that died of them first would break the pool and
    # show up as a failed job with a traceback. The parent kills the workers itself.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


def _queue_report(n: int) -> None:
    _QUEUE.put(n)


def _pool_call(fn: Callable[..., Any], args: tuple[Any, ...]) -> Any:
    return fn(*args, report=_queue_report)


class LocalExecutor(_Closing):
    """The jobs in a ``spawn`` process pool of ``workers`` processes (1: in this process)."""

    name = "local"

    def __init__(self, workers: int = 1) -> None:
        if not isinstance(workers, int) or workers < 1:
            raise ValueError(f"workers={workers!r}: expected an integer >= 1")
        self.workers = workers

    def run(self, jobs: Sequence[Job], on_done: DoneCallback,
            progress: Callable[[int], None] | None = None) -> None:
        """Run the jobs; a job's ``Exception`` goes to ``on_done``.

        Anything else (``KeyboardInterrupt``, the runner's SIGTERM interrupt) is not a job's
        failure: it stops every job and propagates.
        """
        progress = progress or _nothing
        if self.workers <= 1 or len(jobs) <= 1:
            for job in jobs:
                try:
                    value = job.fn(*job.args, report=progress)
                except Exception as exc:  # the caller reports it with the others
                    on_done(job, None, exc)
                else:
                    on_done(job, value, None)
            return
        ctx = multiprocessing.get_context("spawn")
        q = ctx.Queue()
        pool = cf.ProcessPoolExecutor(max_workers=min(self.workers, len(jobs)), mp_context=ctx,
                                      initializer=_init_worker, initargs=(q,))
        try:
            futures = {pool.submit(_pool_call, job.fn, job.args): job for job in jobs}
            pending = set(futures)
            while pending:
                ready, pending = cf.wait(pending, timeout=0.2, return_when=cf.FIRST_COMPLETED)
                _drain(q, progress)
                for fut in ready:
                    error = fut.exception()
                    on_done(futures[fut], None if error else fut.result(), error)
            _drain(q, progress)
        except BaseException:
            # Stop the workers now (SIGKILL: they ignore SIGTERM); their jobs keep only what
            # their atomic files already hold, and resume from there.
            workers = multiprocessing.active_children()
            for child in workers:
                child.kill()
            for child in workers:
                child.join(timeout=5)
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        pool.shutdown()


def _drain(q: Any, progress: Callable[[int], None]) -> None:
    while True:
        try:
            progress(q.get_nowait())
        except queue_mod.Empty:
            return


# --------------------------------------------------------------------------- Ray


def _ray_call(fn: Callable[..., Any], args: tuple[Any, ...]) -> Any:
    return fn(*args, report=_nothing)


class RayExecutor(_Closing):
    """One Ray task per job, on an existing cluster (``address``) or a local runtime.

    Args:
        address: a Ray cluster address (``ray://host:10001``, ``host:6379`` or ``auto``);
            ``None``: ``RAY_ADDRESS`` if set, else start a local runtime.
        workers: CPUs of a local runtime (default: the number of cores); ignored on a cluster.
        init_kwargs: more arguments of ``ray.init``.
    """

    name = "ray"

    def __init__(self, address: str | None = None, workers: int | None = None,
                 **init_kwargs: Any) -> None:
        try:
            import ray
        except ImportError:
            raise UserError("--executor ray: Ray is not installed; expected "
                            "pip install 'flightbench[ray]' (ray>=2.9)") from None
        self._ray = ray
        self._owns = False
        if ray.is_initialized():
            return
        address = address or os.environ.get("RAY_ADDRESS")
        kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                                  **init_kwargs}
        if address:
            kwargs["address"] = address
        else:
            kwargs["num_cpus"] = workers or os.cpu_count() or 1
        try:
            ray.init(**kwargs)
        except (ConnectionError, ValueError, RuntimeError) as exc:
            where = f"the cluster at {address!r}" if address else "a local Ray runtime"
            raise UserError(f"--executor ray: cannot start or reach {where}: {exc}") from None
        self._owns = True

    def run(self, jobs: Sequence[Job], on_done: DoneCallback,
            progress: Callable[[int], None] | None = None) -> None:
        """Submit every job as a task; results come back in the order they finish."""
        ray = self._ray
        progress = progress or _nothing
        remote = ray.remote(num_cpus=1, max_retries=0)(_ray_call)
        refs = {remote.remote(job.fn, job.args): job for job in jobs}
        pending = list(refs)
        try:
            while pending:
                ready, pending = ray.wait(pending, num_returns=1, timeout=0.5)
                for ref in ready:
                    job = refs[ref]
                    try:
                        value = ray.get(ref)
                    except ray.exceptions.RayTaskError as exc:
                        on_done(job, None, _cause(exc))
                    except ray.exceptions.RayError as exc:  # a dead worker, a lost node
                        on_done(job, None, exc)
                    else:
                        on_done(job, value, None)
                    progress(job.weight)
        except BaseException:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise

    def close(self) -> None:
        """Shut down the local runtime this executor started (a cluster keeps running)."""
        if self._owns and self._ray.is_initialized():
            self._ray.shutdown()
        self._owns = False


def _cause(exc: BaseException) -> BaseException:
    """The job's own exception inside Ray's wrapper, where Ray kept it."""
    cause = getattr(exc, "cause", None)
    return cause if isinstance(cause, BaseException) else exc


def make_executor(kind: str, workers: int = 1, address: str | None = None) -> Executor:
    """The executor named ``kind`` (one of :data:`EXECUTORS`)."""
    if kind not in EXECUTORS:
        raise UserError(f"--executor {kind!r}: expected one of {', '.join(EXECUTORS)}")
    if kind == "ray":
        return RayExecutor(address=address, workers=workers)
    if address is not None:
        raise UserError(f"--address {address!r}: only the ray executor connects to a cluster")
    return LocalExecutor(workers)


# --------------------------------------------------------------------------- CLI


def add_executor_arguments(p: argparse.ArgumentParser) -> None:
    """``--workers``, ``--executor`` and ``--address`` (shared by run and sweep)."""
    p.add_argument("--workers", type=int, default=None,
                   help="parallel jobs: pool processes, or CPUs of a local Ray runtime "
                   "(default: the number of cores)")
    p.add_argument("--executor", choices=EXECUTORS, default=None,
                   help="local process pool or Ray (default: the scenario's executor field, "
                   "else local)")
    p.add_argument("--address", default=None,
                   help="Ray cluster to connect to (with --executor ray; default: start a "
                   "local Ray runtime)")


def executor_workers(args: argparse.Namespace) -> int:
    """``--workers`` checked, defaulting to the number of cores."""
    if args.workers is not None and args.workers < 1:
        raise UserError(f"--workers {args.workers}: expected an integer >= 1")
    return args.workers or os.cpu_count() or 1


def executor_from_args(args: argparse.Namespace, scenarios: Sequence[Scenario]) -> Executor:
    """The executor ``--executor`` names, else the one the scenario files agree on."""
    kind = args.executor
    if kind is None:
        kinds = sorted({s.executor for s in scenarios})
        if len(kinds) > 1:
            raise UserError(f"the scenario files ask for executors {kinds}: expected one; "
                            "choose with --executor")
        kind = kinds[0] if kinds else "local"
    if args.address is not None and kind != "ray":
        raise UserError(f"--address {args.address!r}: expected --executor ray with it")
    return make_executor(kind, executor_workers(args), args.address)
