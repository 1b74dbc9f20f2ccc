"""The compiled task formulas: equal to NumPy's own operations, bit for bit."""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest

from envs import BatchedLTIVectorEnv, fused
from envs import task as task_math
from envs.task import TaskConfig
from envs.wrappers.discretise import THESIS_TABLE1
from envs.wrappers.potential import PotentialField, khatib_field, thesis_field


def test_encode_matches_searchsorted_on_edges_and_outside():
    rng = np.random.default_rng(0)
    edges = np.concatenate([THESIS_TABLE1.edges(j) for j in range(3)])
    # every edge, one ulp either side of it, random values, and far outside the range
    values = np.concatenate([edges, np.nextafter(edges, -np.inf), np.nextafter(edges, np.inf),
                             rng.uniform(-6, 6, 2000), [-1e6, 1e6]])
    obs = np.zeros((values.size, 6))
    obs[:, 0], obs[:, 1] = values, rng.permutation(values)
    obs[:, 2], obs[:, 3] = values / 2, values * 125
    inner = [THESIS_TABLE1.edges(j)[1:-1] for j in range(4)]
    expected = np.ravel_multi_index(
        tuple(np.searchsorted(e, obs[:, j], side="right") for j, e in enumerate(inner)),
        THESIS_TABLE1.counts)
    ours = [fused.encode(o, THESIS_TABLE1.tables) for o in obs]
    assert ours == expected.tolist()
    assert THESIS_TABLE1.encode(obs).tolist() == expected.tolist()


def test_bounded_draw_is_numpys_integers():
    @numba.njit
    def draws(rng, ns):
        return np.array([fused.bounded(rng, n) for n in ns])

    ns = np.array([2, 3, 5, 11, 7, 2**31, 6, 1] * 300)
    ours = draws(np.random.default_rng(9), ns)
    rng = np.random.default_rng(9)
    assert ours.tolist() == [int(rng.integers(n)) for n in ns]


def test_draw_start_equals_sample_episode_start():
    @numba.njit
    def starts(rng, widths, n):
        out = np.empty((n, 6))
        for i in range(n):
            out[i, 5] = fused.draw_start(rng, widths, out[i, :5])
        return out

    task = TaskConfig(init_h_ft=0.0)
    ours = starts(np.random.default_rng(11), np.array(task.init_half_widths), 40)
    rng = np.random.default_rng(11)
    for row in ours:
        deviation, seed = task_math.sample_episode_start(task, rng)
        assert np.array_equal(row[:5], deviation) and row[5] == seed


def test_override_with_one_candidate_draws_nothing_as_numpys_choice():
    """Regression: a single recovery candidate must not advance the shield's generator."""
    @numba.njit
    def choose(proposed, recovery, rng):
        return fused.choose_recovery(proposed, recovery, np.zeros(recovery.shape[0]),
                                     fused.OVERRIDE_RANDOM, rng, np.empty(recovery.shape[0],
                                                                          np.int64))

    rng, reference = np.random.default_rng(4), np.random.default_rng(4)
    assert choose(0, np.array([False, True]), rng) == 1
    assert reference.choice(np.array([1])) == 1
    assert rng.random() == reference.random()


@pytest.mark.parametrize("form", ["thesis", "khatib"])
def test_field_equals_the_closed_forms_with_numpy(form):
    rho = np.concatenate([np.linspace(-600, 600, 2401), [35.0, -35.0, 100.0, 50.0, np.nan]])
    if form == "thesis":
        r = np.maximum(np.abs(rho), 35.0)
        expected = 0.5e5 * (1.0 / 35.0 - 1.0 / r) ** 2
        ours = thesis_field(rho)
        assert np.array_equal(PotentialField()(rho), expected, equal_nan=True)
    else:
        d = 100.0 - np.abs(rho)
        with np.errstate(divide="ignore"):
            inside = np.minimum(3.0 * (1.0 / d - 1.0 / 50.0) ** 2, 0.01)  # NaN stays NaN
        expected = np.where(d <= 0.0, 0.01, np.where(d > 50.0, 0.0, inside))
        ours = khatib_field(rho, h_safe=100.0, d0=50.0, k=3.0, u_max=0.01)
    assert np.array_equal(ours, expected, equal_nan=True)
    assert ours.shape == rho.shape
    scalar = PotentialField(form, k=3.0)(70.0)
    assert isinstance(scalar, np.floating) and scalar == PotentialField(form, k=3.0)([70.0])[0]


def test_evaluate_keeps_numpys_clipping_of_non_finite_states():
    """A diverged (NaN) state gives NaN observations, as np.maximum/np.minimum do."""
    x = np.array([[0.0, math.nan, 0.01, 0.0, 1e9]])
    signals = task_math.evaluate(TaskConfig(), x, np.zeros(1))
    assert np.isnan(signals.obs[0, 0])
    assert signals.obs[0, 3] == np.float32(task_math.OBS_HIGH[3])


def test_reward_cost_and_recovery_match_their_formulas():
    task = TaskConfig()
    rng = np.random.default_rng(2)
    q_err, h_err = rng.normal(0, 2, 500), rng.normal(0, 300, 500)
    h_err[:3] = 0.0
    in_band = (np.abs(q_err) < task.q_band_deg_s) & (np.abs(h_err) < task.h_band_ft)
    expected = -task.w_q * q_err**2 - task.w_h * np.abs(h_err) + task.bonus * in_band
    assert np.array_equal(task_math.reward(task, q_err, h_err), expected)
    assert np.array_equal(task_math.cost(task, h_err), (np.abs(h_err) > 500.0).astype(float))
    levels = task.action_levels_deg
    sign = np.sign(h_err)[:, None]
    assert np.array_equal(task_math.recovery_actions(h_err, levels),
                          (sign == 0) | (np.sign(levels)[None, :] == sign))


def test_packed_physics_is_the_vector_envs_model_and_task():
    env = BatchedLTIVectorEnv(2, task={"duration_s": 4.0, "envelope_h_ft": 800.0})
    physics = env.packed_physics()
    assert np.array_equal(physics.ad, env.aircraft.Ad) and np.array_equal(physics.bd,
                                                                          env.aircraft.Bd)
    assert physics.max_steps == 20 and physics.q_ref.shape == (21,)
    t = np.arange(21) * env.task.dt
    assert np.array_equal(physics.q_ref, task_math.q_ref_deg_s(env.task, t))
    assert physics.task.envelope_h == 800.0 and physics.task.envelope_alpha == 10.0
    assert np.array_equal(physics.levels, env.action_levels_deg)


def test_the_single_env_scorer_gives_the_batch_evaluation_bit_for_bit():
    """``StepScorer`` (one state, the reference tabulated per episode) against ``evaluate``
    (a batch, the reference at each time), on states inside, beyond the safe band and
    beyond the envelope, at every step of an episode."""
    task = TaskConfig().for_backend(linear=True)
    scorer = task_math.StepScorer(task)
    rng = np.random.default_rng(3)
    steps = np.arange(task.max_steps + 1)
    x = rng.normal(0.0, [20.0, 0.05, 0.05, 0.05, 3000.0], size=(steps.size, 5))
    left = task.max_steps - steps
    batch = task_math.evaluate(task, x, steps * task.dt, steps_left=left)
    assert batch.outside_envelope.any() and not batch.outside_envelope.all()
    for k in steps:
        one = scorer(np.ascontiguousarray(x[k : k + 1]), int(k), int(left[k]))
        assert one.obs.tobytes() == batch.obs[k].tobytes()
        assert one.state.tobytes() == x[k].tobytes()
        assert (one.q_ref_deg_s, one.q_err_deg_s, one.h_err_ft, one.reward, one.cost,
                one.outside_envelope) == (batch.q_ref_deg_s[k], batch.q_err_deg_s[k],
                                          batch.h_err_ft[k], batch.reward[k], batch.cost[k],
                                          batch.outside_envelope[k])
