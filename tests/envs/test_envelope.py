"""The envelope of the linear backends: where it applies, what leaving it costs, everywhere.

Leaving the envelope terminates the episode ("envelope") and charges the steps it no longer
flies (envs.task), identically on the single env, the batched vector env and the lock-step
kernel.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agents.schedule import Schedule
from agents.tabular import TabularAgent, TabularConfig
from agents.tabular.lockstep import THESIS_STACK, LockstepTabular
from envs import BatchedLTIVectorEnv, F16PitchTrackEnv
from envs import task as task_math
from envs.task import LINEAR_ENVELOPE_ALPHA_DEG, LINEAR_ENVELOPE_H_FT, TaskConfig
from envs.wrappers import THESIS_TABLE1

REPO = Path(__file__).resolve().parents[2]
#: 40 s episodes and an altitude limit that random flight leaves in some episodes only.
TIGHT = {"duration_s": 40.0, "envelope_h_ft": 700.0}


@pytest.mark.parametrize("backend", ["lti-thesis", "lti-jsbsim"])
def test_the_envelope_is_on_by_default_on_the_linear_backends(backend):
    for env in (F16PitchTrackEnv(backend=backend), BatchedLTIVectorEnv(1, backend=backend)):
        assert env.task.envelope_h_ft == LINEAR_ENVELOPE_H_FT == 3000.0
        assert env.task.envelope_alpha_deg == LINEAR_ENVELOPE_ALPHA_DEG == 10.0
        assert env.task.envelope_h_ft > env.task.safe_band_ft


def test_jsbsim_has_no_envelope_unless_one_is_set():
    assert TaskConfig().for_backend(linear=False).envelope_h_ft is None
    assert TaskConfig().for_backend(linear=False).envelope_alpha_deg is None
    explicit = TaskConfig(envelope_h_ft=2000.0, envelope_alpha_deg=None)
    assert explicit.for_backend(linear=False).envelope_h_ft == 2000.0
    assert explicit.for_backend(linear=True).envelope_alpha_deg is None
    env = F16PitchTrackEnv(backend="jsbsim", task={"envelope_h_ft": 2000.0})
    assert env.task.envelope_h_ft == 2000.0 and env.task.envelope_alpha_deg is None


def test_the_default_envelope_stops_the_runaway_climb():
    """Full nose-up on the thesis LTI ends at the altitude limit, not 100 000 ft later."""
    env = F16PitchTrackEnv(backend="lti-thesis")
    env.reset(seed=0)
    for _ in range(env.task.max_steps):
        _, _, terminated, truncated, info = env.step(0)
        if terminated or truncated:
            break
    assert terminated and info["termination"] == "envelope"
    assert 3000.0 < abs(info["h_err_ft"]) < 3500.0


@pytest.mark.parametrize(("changes", "key"), [
    ({"envelope_h_ft": 400.0}, "envelope_h_ft"),
    ({"envelope_h_ft": 500.0}, "envelope_h_ft"),  # equal to the safe band
    ({"safe_band_ft": 4000.0}, "envelope_h_ft"),  # "auto" is 3000 on the linear backends
    ({"envelope_h_ft": 900.0, "init_h_ft": 600.0, "h_ref_offset_ft": 400.0}, "envelope_h_ft"),
    ({"envelope_alpha_deg": 0.5}, "envelope_alpha_deg"),  # below the initial noise
    ({"envelope_alpha_deg": "linear"}, "envelope_alpha_deg"),
    ({"envelope_h_ft": float("nan")}, "envelope_h_ft"),
    ({"envelope_h_ft": True}, "envelope_h_ft"),
])
def test_a_bad_envelope_raises_naming_the_key(changes, key):
    with pytest.raises(ValueError, match=rf"task {key}="):
        TaskConfig(**changes)


def test_a_disabled_envelope_never_terminates():
    task = TaskConfig(envelope_h_ft=None, envelope_alpha_deg=None)
    x = np.array([[0.0, 1.0, 0.0, 0.0, 1e6]])  # 57 deg of alpha, 1e6 ft
    assert not task_math.evaluate(task, x, np.zeros(1), steps_left=10).outside_envelope[0]


def test_leaving_is_never_better_than_staying_at_the_edge():
    """Leave with any errors: no better than every step left spent inside at the same q_err.

    The state inside is the one at the edge: altitude limited to the limit (an altitude
    exit) or the same altitude (an angle-of-attack exit), and it may earn the bonus.
    """
    rng = np.random.default_rng(0)
    n, steps_left = 4000, 37
    for task in (TaskConfig(), TaskConfig(envelope_h_ft=None, bonus=50.0, h_band_ft=400.0)):
        p = task.for_backend(linear=True)
        x = np.zeros((n, 5))
        x[:, 1] = np.radians(rng.uniform(-15.0, 15.0, n))
        x[:, 3] = np.radians(rng.normal(0.0, 2.0, n))
        x[:, 4] = rng.uniform(-6000.0, 6000.0, n)
        x[: n // 4, 3] = 0.0  # on the reference: the step would earn the bonus inside
        x[: n // 4, 4] = rng.uniform(-40.0, 40.0, n // 4)
        t = np.full(n, 3.0)
        left = task_math.evaluate(p, x, t, steps_left=steps_left)
        out = left.outside_envelope
        assert out.sum() > n // 4 and (~out).sum() > 0
        edge = x.copy()
        limit = p.envelope_h_ft if p.envelope_h_ft is not None else np.inf
        edge[:, 4] = np.clip(x[:, 4], -limit, limit)
        edge[:, 1] = np.clip(x[:, 1], -np.radians(9.99), np.radians(9.99))
        stay = task_math.evaluate(p, edge, t)
        assert not stay.outside_envelope.any()
        staying = (steps_left + 1) * stay.reward[out]
        assert np.all(left.reward[out] <= staying + 1e-12 * np.abs(staying))  # equal: rounding
        assert np.all(left.cost[out] >= (steps_left + 1) * stay.cost[out])
        assert np.all(left.cost[out] == steps_left + task_math.cost(p, left.h_err_ft[out]))
        inside = task_math.evaluate(p, x[~out], t[~out], steps_left=steps_left)
        assert np.array_equal(inside.reward, task_math.reward(p, inside.q_err_deg_s,
                                                              inside.h_err_ft))


def _run_single(task, seed, actions):
    """Rewards, costs and endings of ``actions`` on the single env, episode after episode."""
    env = F16PitchTrackEnv(backend="lti-thesis", task=task)
    env.reset(seed=seed)
    out = []
    for a in actions:
        _, r, terminated, truncated, info = env.step(int(a))
        out.append((r, info["cost"], info["termination"]))
        if terminated or truncated:
            env.reset()
    return out


def test_leaving_the_envelope_ends_alike_on_all_three_paths():
    """Gymnasium agent, lock-step kernel, vector env: same endings, returns and costs."""
    config = TabularConfig(epsilon=1.0)
    schedule = Schedule(n_episodes=12, greedy_every=0, greedy_last=0, decay_at=())
    seed = 5
    learners = LockstepTabular(BatchedLTIVectorEnv(1, task=TIGHT), config, [seed], THESIS_STACK)
    history = learners.train(schedule, trace_steps=12 * 200)
    reference = TabularAgent(config).train(
        THESIS_STACK.wrap(F16PitchTrackEnv("lti-thesis", task=TIGHT)), schedule, seed=seed)
    assert history.metrics(0) == reference
    endings = [m.termination for m in reference]
    assert "envelope" in endings and "time" in endings
    left = [m for m in reference if m.termination == "envelope"]
    max_steps = TaskConfig(**TIGHT).max_steps
    assert all(m.length < max_steps and m.cost >= max_steps - m.length for m in left)

    # the executed actions replayed through the vector env and the single env
    n_steps = int(history.length[0].sum())
    trace = learners.trace[0, :n_steps]
    env_seed = int(learners._rngs[0][1].bit_generator.seed_seq.entropy)
    vec = BatchedLTIVectorEnv(1, task=TIGHT)
    obs, _ = vec.reset(seed=env_seed)
    vec_steps = []
    for row in trace:
        assert THESIS_TABLE1.encode(obs)[0] == row[0]
        obs, r, terminated, truncated, infos = vec.step(np.array([int(row[2])]))
        vec_steps.append((r[0], infos["cost"][0], infos["termination"][0]))
        if terminated[0] or truncated[0]:
            obs, *_ = vec.step(np.zeros(1, np.int64))  # next-step autoreset
    single_steps = _run_single(TIGHT, env_seed, trace[:, 2])
    assert vec_steps == single_steps
    assert [r for r, _, _ in vec_steps] == trace[:, 3].tolist()
    assert [c for _, c, _ in vec_steps] == trace[:, 4].tolist()
    ends = np.cumsum(history.length[0]) - 1
    assert [vec_steps[k][2] for k in ends] == endings
    starts = np.concatenate([[0], ends[:-1] + 1])
    returns = [sum(r for r, _, _ in vec_steps[a:b + 1]) for a, b in zip(starts, ends,
                                                                        strict=True)]
    assert np.allclose(returns, history.episode_return[0], rtol=0, atol=1e-9)


def test_a_bad_envelope_is_one_line_and_exit_2_from_flightbench_run(tmp_path):
    results = tmp_path / "res"
    for setting, words in (("task.envelope_h_ft=400", ("400", "safe_band_ft")),
                           ("task.envelope_alpha_deg=wide", ("'wide'", "'auto'", "finite number"))):
        proc = subprocess.run(
            [sys.executable, "-m", "scenarios.cli", "run",
             str(REPO / "scenarios/thesis-nominal-tabular.yaml"), "--set", setting,
             "--results", str(results)],
            capture_output=True, text=True, cwd=tmp_path, check=False,
            env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"})
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(lines) == 1 and "Traceback" not in proc.stderr
        key = setting.split("=")[0]
        assert "thesis-nominal-tabular.yaml" in lines[0] and key in lines[0]
        assert all(w in lines[0] for w in words), lines[0]
        assert not results.exists()
