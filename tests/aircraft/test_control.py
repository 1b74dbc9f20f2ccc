import math

import numpy as np
import pytest

from aircraft import LTIAircraft, TrimCondition, thesis_model_for
from aircraft.control import LQRWeights, PitchReference, design_lqr
from aircraft.linearise import linearise
from envs.task import TaskConfig, evaluate, sample_episode_start

NOMINAL = TrimCondition(900.0, 20000.0)
VALIDATION = TrimCondition(500.0, 10000.0)


def fly_thesis_task(condition, seeds, controller=None, task=None):
    """The thesis task on the thesis LTI, one aircraft per seed, flown by the LQR."""
    task = task or TaskConfig()
    model = thesis_model_for(condition)
    controller = controller or design_lqr(model, task.dt)
    plane = LTIAircraft(model, task.dt, len(seeds))
    starts = [sample_episode_start(task, np.random.default_rng(s))[0] for s in seeds]
    x = plane.reset(np.array(starts))
    q_err, h_err, u_all = [], [], []
    for k in range(task.max_steps):
        u = controller.command(x, k * task.dt)
        x = plane.step(u).state
        signals = evaluate(task, x, np.full(len(seeds), (k + 1) * task.dt))
        q_err.append(signals.q_err_deg_s)
        h_err.append(signals.h_err_ft)
        u_all.append(u)
    return np.array(q_err), np.array(h_err), np.array(u_all)


@pytest.mark.parametrize("condition", [NOMINAL, VALIDATION])
def test_lqr_keeps_the_thesis_lti_inside_the_safe_band_and_tracks_q(condition):
    q_err, h_err, u = fly_thesis_task(condition, seeds=range(32))
    assert np.abs(h_err).max() < TaskConfig().safe_band_ft
    q_rmse = np.sqrt(np.mean(q_err**2))
    # Holding trim would leave the whole reference as error: rms of 1.745 sin is 1.23 deg/s.
    assert q_rmse < 0.5
    assert np.abs(u).max() <= 0.75 + 1e-12


def test_holding_trim_would_not_track_or_stay_inside_the_band():
    # The comparison the LQR test relies on: the task is not trivially satisfied.
    task = TaskConfig()
    model = thesis_model_for(NOMINAL)
    plane = LTIAircraft(model, task.dt, 32)
    x = plane.reset(np.array([sample_episode_start(task, np.random.default_rng(s))[0]
                              for s in range(32)]))
    for _ in range(task.max_steps):
        x = plane.step(0.0).state
    assert np.abs(x[:, 4]).max() > task.safe_band_ft


def test_command_is_saturated_and_snaps_to_levels():
    levels = TaskConfig().action_levels_deg
    ctl = design_lqr(thesis_model_for(NOMINAL), levels_deg=levels)
    big = np.array([[0.0, 0.3, -0.3, 0.5, 2000.0], [0.0, -0.3, 0.3, -0.5, -2000.0]])
    assert np.all(np.abs(ctl.unsaturated(big, 0.0)) > 0.75)
    u = ctl.command(big, 0.0)
    assert sorted(u.tolist()) == [-0.75, 0.75]
    small = np.array([0.0, 0.001, 0.0, 0.0, 3.0])
    assert ctl.command(small, 1.0)[0] in levels
    assert levels[ctl.nearest_level([0.11])[0]] == pytest.approx(0.15)


def test_a_larger_limit_is_honoured():
    ctl = design_lqr(thesis_model_for(NOMINAL), limit_deg=5.0)
    u = ctl.command(np.array([0.0, 0.2, -0.2, 0.3, 800.0]), 0.0)
    assert 0.75 < abs(u[0]) <= 5.0


def test_gains_do_not_depend_on_amplitude_or_h_ref_but_the_command_does():
    model = thesis_model_for(NOMINAL)
    a = design_lqr(model)
    b = design_lqr(model, reference=PitchReference(amplitude_deg_s=3.0, h_ref_ft=100.0))
    np.testing.assert_allclose(a.K_x, b.K_x)
    np.testing.assert_allclose(a.K_r, b.K_r)
    x = np.zeros(5)
    assert a.command(x, 2.0)[0] != b.command(x, 2.0)[0]


def test_altitude_reference_is_held():
    # With h_ref 200 ft above trim and no pitch-rate reference, the aircraft climbs to it.
    model = thesis_model_for(NOMINAL)
    ctl = design_lqr(model, reference=PitchReference(amplitude_deg_s=0.0, h_ref_ft=200.0))
    plane = LTIAircraft(model, 0.2)
    x = plane.reset()
    for k in range(500):
        x = plane.step(ctl.command(x, 0.2 * k)).state
    assert x[0, 4] == pytest.approx(200.0, abs=5.0)


def test_design_is_stable_and_ignores_airspeed_on_the_thesis_model():
    ctl = design_lqr(thesis_model_for(NOMINAL))
    assert np.all(ctl.closed_loop_poles.real < 0)
    assert not ctl.uses_airspeed
    assert design_lqr(linearise(NOMINAL)).uses_airspeed


@pytest.mark.parametrize("kwargs, match", [
    ({"limit_deg": -1.0}, "limit_deg"),
    ({"limit_deg": math.nan}, "limit_deg"),
    ({"levels_deg": [0.5]}, "levels_deg"),
])
def test_bad_design_arguments_name_the_value(kwargs, match):
    with pytest.raises(ValueError, match=match):
        design_lqr(thesis_model_for(NOMINAL), **kwargs)


def test_bad_weights_are_rejected():
    with pytest.raises(ValueError, match="h_err=-1"):
        LQRWeights(h_err=-1)
    with pytest.raises(ValueError, match="elevator=0"):
        LQRWeights(elevator=0.0)


def test_bad_state_shape_is_rejected():
    with pytest.raises(ValueError, match="expected"):
        design_lqr(thesis_model_for(NOMINAL)).command(np.zeros(4), 0.0)
