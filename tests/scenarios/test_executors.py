"""Executors: the local process pool and a real local Ray runtime give the same results."""

from __future__ import annotations

import pytest
from rich.console import Console

from scenarios.errors import UserError
from scenarios.executors import Job, LocalExecutor, _square, make_executor
from scenarios.runner import run_scenarios
from scenarios.sweeps import plan_sweep, run_sweep
from tests.scenarios.test_sweeps import assert_same_results, small, task_results


def quiet() -> Console:
    return Console(file=open("/dev/null", "w"), width=200)  # noqa: SIM115


def collect(executor, jobs):
    results, progress = {}, []
    executor.run(jobs, lambda job, value, err: results.__setitem__(job.key, (value, err)),
                 progress.append)
    return results, progress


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
    from scenarios.executors import RayExecutor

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
    from scenarios import store
    from scenarios.schema import validate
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
