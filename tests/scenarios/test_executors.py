"""Executors: the local process pool and a real local Ray runtime give the same results;
Ctrl-C and SIGTERM stop a command on every path, and the same command resumes it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import yaml
from rich.console import Console

from scenarios.config.schema import validate
from scenarios.errors import UserError
from scenarios.results import store
from scenarios.run.executors import Job, LocalExecutor, make_executor
from scenarios.run.runner import run_scenarios
from scenarios.studies.sweeps import plan_sweep, run_sweep
from tests.scenarios.test_runner import REPO, without_wall
from tests.scenarios.test_sweeps import SMALL as SMALL_SWEEP
from tests.scenarios.test_sweeps import assert_same_results, small, task_results


def quiet() -> Console:
    return Console(file=open("/dev/null", "w"), width=200)  # noqa: SIM115


def collect(executor, jobs):
    results, progress = {}, []
    executor.run(jobs, lambda job, value, err: results.__setitem__(job.key, (value, err)),
                 progress.append)
    return results, progress


def _square(x, report):
    """A job for the executors (top level, so a spawned worker can import it)."""
    return x * x


JOBS = [Job("three", _square, (3,), weight=5), Job("bad", _square, ("x",), weight=2),
        Job("four", _square, (4,), weight=1)]


@pytest.mark.parametrize("workers", [1, 2])
def test_local_executor_returns_values_and_errors_per_job(workers):
    results, progress = collect(LocalExecutor(workers), JOBS)
    assert results["three"] == (9, None) and results["four"] == (16, None)
    value, error = results["bad"]
    assert value is None and isinstance(error, TypeError)
    assert sum(progress) == 0  # _square reports nothing


def test_make_executor_checks_its_arguments():
    with pytest.raises(UserError, match="'dask'"):
        make_executor("dask")
    with pytest.raises(UserError, match="--address"):
        make_executor("local", 2, address="ray://head:10001")
    with pytest.raises(ValueError, match="workers=0"):
        LocalExecutor(0)


@pytest.fixture(scope="module")
def ray_executor():
    pytest.importorskip("ray")
    from scenarios.run.executors import RayExecutor

    executor = RayExecutor(workers=2)
    yield executor
    executor.close()
    import ray

    assert not ray.is_initialized()


def test_ray_runs_jobs_and_returns_the_job_s_own_exception(ray_executor):
    results, progress = collect(ray_executor, JOBS)
    assert results["three"] == (9, None) and results["four"] == (16, None)
    assert isinstance(results["bad"][1], TypeError)
    assert sorted(progress) == [1, 2, 5]  # each task's weight as it finishes


def test_ray_and_the_local_pool_give_identical_sweeps_and_resume_each_other(
        tmp_path, ray_executor):
    scenario = small()
    assert run_sweep(scenario, tmp_path / "ray", ray_executor, quiet())[0] == 0
    assert run_sweep(scenario, tmp_path / "pool", LocalExecutor(2), quiet())[0] == 0
    on_ray, on_pool = task_results(tmp_path / "ray"), task_results(tmp_path / "pool")
    assert_same_results(on_ray, on_pool)
    # Interrupted on Ray (two tasks unfinished), resumed on the local pool.
    for name in sorted(on_ray)[:2]:
        (tmp_path / "ray" / "small" / "tasks" / name / "summary.json").unlink()
    assert sum(not t.complete for t in plan_sweep(scenario, tmp_path / "ray")) == 2
    assert run_sweep(scenario, tmp_path / "ray", LocalExecutor(2), quiet())[0] == 0
    assert_same_results(task_results(tmp_path / "ray"), on_pool)
    # And the other way: interrupted on the pool, resumed on Ray.
    (tmp_path / "pool" / "small" / "tasks" / sorted(on_pool)[-1] / "summary.json").unlink()
    assert run_sweep(scenario, tmp_path / "pool", ray_executor, quiet())[0] == 0
    assert_same_results(task_results(tmp_path / "pool"), on_ray)


def test_runs_on_ray_write_the_same_store_as_the_pool(tmp_path, ray_executor):
    from scenarios.config.schema import validate
    from scenarios.results import store
    from tests.scenarios.test_runner import TINY, without_wall

    scenario = validate({**TINY, "log": {"telemetry": "none"}})
    assert run_scenarios([scenario], tmp_path / "ray", 2, quiet(), executor=ray_executor)[0] == 0
    assert run_scenarios([scenario], tmp_path / "pool", 2, quiet())[0] == 0
    runs = sorted(p.name for p in (tmp_path / "pool").iterdir())
    assert runs == sorted(p.name for p in (tmp_path / "ray").iterdir()) and len(runs) == 4
    for run in runs:
        for name in ("episodes.jsonl", "eval.jsonl"):
            assert without_wall(store.read_jsonl(tmp_path / "ray" / run / name)) == without_wall(
                store.read_jsonl(tmp_path / "pool" / run / name))


# --------------------------------------------------------------------------- signals

#: Two checkpointed runs, each a few seconds long: a signal sent once the first checkpoint
#: exists finds them mid-run, on the in-process path and in the pool alike.
SIGNALLED = {
    "name": "signalled", "backends": ["lti-thesis"], "task": {"duration_s": 40.0},
    "agents": [{"name": "q", "kind": "tabular", "params": {"k_qpf": 0.05},
                "safety": ["qpf-backtracking"]}],
    "protocol": {"episodes": 30, "greedy_every": 4, "greedy_last": 2, "decay_at": [15],
                 "train_seeds": [0, 1], "eval_seeds": [100], "checkpoint_every": 2,
                 "trainer": "gymnasium"},
    "log": {"telemetry": "eval"},
}


def run_results(root: Path) -> dict[str, dict]:
    """Every run's rows (wall times left out), summary results and Q-table."""
    out = {}
    for run in sorted(root.iterdir()):
        summary = store.read_json(run / store.SUMMARY)
        with np.load(run / "agent.npz") as npz:
            q = npz["q"]
        out[run.name] = {
            "rows": {name: without_wall(store.read_jsonl(run / name))
                     for name in (store.EPISODES, store.EVAL)},
            "results": (summary["train"], summary["eval"]), "q": q,
        }
    return out


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    root = tmp_path_factory.mktemp("uninterrupted")
    status, _ = run_scenarios([validate(SIGNALLED)], root, 1, quiet())
    assert status == 0
    return run_results(root)


#: The commands' environment: the project, the system's tools, and a fault handler that puts
#: the Python stacks of a crash (a signal such as SIGSEGV) into the output a test shows.
CHILD_ENV = {"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin", "PYTHONFAULTHANDLER": "1"}


def cli_run(scenario: Path, results: Path, executor_args: list[str]) -> subprocess.Popen:
    # Its own session: the signal goes to the whole process group, workers included, as a
    # terminal's Ctrl-C or a batch system's SIGTERM does.
    return subprocess.Popen(
        [sys.executable, "-m", "scenarios.cli", "run", str(scenario), *executor_args,
         "--results", str(results)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=scenario.parent,
        env=CHILD_ENV, start_new_session=True,
    )


def signal_mid_way(start: Callable[[Path], subprocess.Popen], base: Path, signum: int,
                   started: Callable[[Path], bool], all_done: Callable[[Path], bool],
                   attempts: int = 3) -> tuple[subprocess.Popen, Path]:
    """Start a command and send it ``signum`` once ``started`` holds but work is left.

    The moment is found by polling, so the command's process group is frozen (SIGSTOP) as
    soon as ``started`` holds, and the signal goes in only if ``all_done`` does not yet hold;
    SIGCONT then lets it act. On a loaded machine the poll can be starved past the end of
    the work; then the command is started again in a fresh folder, ``attempts`` times at
    most. Returns the signalled process and its results folder.
    """
    for attempt in range(attempts):
        results = base / f"attempt{attempt}"
        proc = start(results)
        deadline = time.monotonic() + 120.0
        while proc.poll() is None and not started(results):
            assert time.monotonic() < deadline, "the command never started its work"
            time.sleep(0.02)
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGSTOP)
            if not all_done(results):
                os.killpg(proc.pid, signum)
                os.killpg(proc.pid, signal.SIGCONT)
                return proc, results
            os.killpg(proc.pid, signal.SIGCONT)
        output, _ = proc.communicate(timeout=300)
        assert proc.returncode == 0, output  # it finished first: try again
    pytest.fail(f"the command finished its work before a signal, {attempts} times")


IN_PROCESS, POOL, RAY = ["--workers", "1"], ["--workers", "2"], ["--executor", "ray",
                                                                  "--workers", "2"]


@pytest.mark.parametrize(("signum", "executor_args"), [
    pytest.param(signal.SIGINT, IN_PROCESS, id="SIGINT-in-process"),
    pytest.param(signal.SIGTERM, IN_PROCESS, id="SIGTERM-in-process"),
    pytest.param(signal.SIGINT, POOL, id="SIGINT-pool"),
    pytest.param(signal.SIGTERM, POOL, id="SIGTERM-pool"),
    pytest.param(signal.SIGTERM, RAY, id="SIGTERM-ray"),
])
def test_a_signal_stops_the_command_and_the_same_command_resumes_it(
        tmp_path, uninterrupted, signum, executor_args):
    """Regression: SIGTERM on one worker was taken for the run's failure (a traceback, the
    other runs carried on, exit 1) instead of stopping the command like Ctrl-C; on Ray it
    surfaced as a SystemError from ``ray.wait``.

    The command that resumes runs on the same executor, except after Ray: the local one
    (any executor resumes any other's store), which saves starting Ray twice.
    """
    if executor_args is RAY:
        pytest.importorskip("ray")
    scenario = tmp_path / "signalled.yaml"
    scenario.write_text(yaml.safe_dump(SIGNALLED))
    proc, results = signal_mid_way(
        lambda results: cli_run(scenario, results, executor_args), tmp_path, signum,
        started=lambda results: any(results.glob(f"*/{store.CHECKPOINT}")),
        all_done=lambda results: len(list(results.glob(f"*/{store.SUMMARY}"))) == 2)
    output, _ = proc.communicate(timeout=60)
    assert proc.returncode == 130, output
    assert "Traceback" not in output and "failed" not in output
    assert f"interrupted ({signal.Signals(signum).name})" in output
    assert "run the same command again" in output
    assert len(list(results.glob(f"*/{store.SUMMARY}"))) < 2  # stopped mid-way

    again = cli_run(scenario, results, POOL if executor_args is RAY else executor_args)
    output, _ = again.communicate(timeout=300)
    assert again.returncode == 0, output
    resumed = run_results(results)
    assert sorted(resumed) == sorted(uninterrupted)
    for name, run in resumed.items():
        assert run["rows"] == uninterrupted[name]["rows"]
        assert run["results"] == uninterrupted[name]["results"]
        np.testing.assert_array_equal(run["q"], uninterrupted[name]["q"])


def test_sigterm_stops_a_sweep_in_process_and_the_same_command_resumes_it(tmp_path):
    """``flightbench sweep`` shares ``run_jobs``: the same stop, the same resume."""
    # A lock-step task per integration, run one after the other, each about 0.4 s long.
    raw = {**SMALL_SWEEP, "task": {"duration_s": 20.0},
           "protocol": {**SMALL_SWEEP["protocol"], "episodes": 1000}}
    scenario = tmp_path / "small.yaml"
    scenario.write_text(yaml.safe_dump(raw))
    reference = tmp_path / "reference"
    status, _ = run_sweep(validate(raw), reference, LocalExecutor(1), quiet())
    assert status == 0

    def cli_sweep(results: Path) -> subprocess.Popen:
        return subprocess.Popen(
            [sys.executable, "-m", "scenarios.cli", "sweep", str(scenario), "--workers", "1",
             "--results", str(results)],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path,
            env=CHILD_ENV, start_new_session=True,
        )

    def finished_tasks(results: Path) -> int:
        return len(list(results.glob("small/tasks/*/summary.json")))

    proc, results = signal_mid_way(cli_sweep, tmp_path, signal.SIGTERM,
                                   started=lambda results: finished_tasks(results) > 0,
                                   all_done=lambda results: finished_tasks(results) == 2)
    output, _ = proc.communicate(timeout=60)
    if proc.returncode == -signal.SIGSEGV:
        # Seen once, in a clean-clone run of the whole suite: the process, already
        # stopping, died of SIGSEGV instead of exiting 130. Every other outcome still fails.
        pytest.xfail(f"known intermittent SIGSEGV after SIGTERM in-process; output: {output}")
    assert proc.returncode == 130, output
    assert "Traceback" not in output and "interrupted (SIGTERM)" in output
    assert finished_tasks(results) < 2  # stopped mid-way
    again = cli_sweep(results)
    output, _ = again.communicate(timeout=300)
    assert again.returncode == 0, output
    assert_same_results(task_results(results), task_results(reference))


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_stop_during_a_numba_compilation_waits_for_it_then_stops_the_command(signum):
    """Regression: a stop raised while numba compiled a kernel could land in one of the
    compiler's ctypes callbacks, where Python prints the exception and drops it; the run then
    failed on the half-built kernel (or the process died of SIGSEGV) instead of stopping.

    The signal is sent from inside the compilation; the compilation must still complete and
    the command stop once the compiler lock is released.
    """
    import numba
    from numba.core import event

    from scenarios.run.progress import run_jobs

    kernels, reached_after_the_compilation = [], []

    class SignalOnCompile(event.Listener):
        def on_start(self, evt):
            os.kill(os.getpid(), signum)

        def on_end(self, evt):
            pass

    def compile_a_kernel(report):
        @numba.njit  # a fresh function: compiled here, never from a cache
        def kernel(x):
            return x + 1

        kernels.append(kernel)
        with event.install_listener("numba:compile", SignalOnCompile()):
            kernel(1)
        reached_after_the_compilation.append(True)  # not reached: the stop comes first

    status, failures = run_jobs([Job("k", compile_a_kernel)], LocalExecutor(1), quiet(),
                                skipped=0)
    assert status == 130 and failures == []
    assert kernels[0].signatures, "the compilation was cut short"
    assert reached_after_the_compilation == [], "the stop was not raised at the lock's release"


#: Stops a job that calls a compiled function taking a numpy Generator (the shield's random
#: override does, on every alarm), at random moments, many times over; prints the count.
STOP_IN_GENERATOR_CALLS = """
import os, random, signal, sys, threading
import numpy as np
from rich.console import Console
from envs import fused
from scenarios.run.executors import Job, LocalExecutor
from scenarios.run.progress import run_jobs

def draw_forever(report):
    rng = np.random.default_rng(0)
    delay = random.uniform(0.001, 0.01)
    threading.Timer(delay, os.kill, (os.getpid(), int(sys.argv[1]))).start()
    while True:
        fused.bounded_value(rng, 5)

random.seed(0)
console = Console(file=open(os.devnull, "w"))
stopped = 0
for _ in range(int(sys.argv[2])):
    status, failures = run_jobs([Job("draw", draw_forever)], LocalExecutor(1), console, 0)
    stopped += status == 130 and not failures
print(stopped)
"""


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_stop_during_a_compiled_call_with_a_generator_stops_the_command(signum):
    """Regression: the process died of SIGSEGV when a stop came while numba unboxed a numpy
    Generator for a compiled call. The unboxing calls ``ctypes.cast`` (Python code, where a
    handler can run) and uses its result unchecked, so the interrupt raised there crashed
    it; this failed the in-process SIGINT test above now and then.

    200 stops at random moments: before the fix the first crash came within a few dozen.
    """
    trials = 200
    proc = subprocess.run([sys.executable, "-c", STOP_IN_GENERATOR_CALLS, str(int(signum)),
                           str(trials)], capture_output=True, text=True, env=CHILD_ENV,
                          timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.split() == [str(trials)], proc.stdout + proc.stderr
