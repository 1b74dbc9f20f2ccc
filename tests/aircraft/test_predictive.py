import math
from functools import cache

import numpy as np
import pytest

from aircraft import TrimCondition, thesis_model_for
from aircraft.control import PitchReference
from aircraft.linearise import linearise
from aircraft.predictive import (
    DiscreteModel,
    Envelope,
    EpisodeOracle,
    InfeasibleError,
    PredictiveController,
    fly,
    oracle,
    perfect_tracking,
    reference_sequence,
)
from envs.f16 import F16PitchTrackEnv
from envs.task import TaskConfig, sample_episode_start

NOMINAL = TrimCondition(900.0, 20000.0)
VALIDATION = TrimCondition(500.0, 10000.0)
#: Mα > 0 here: the short period is two real roots.
REAL_SHORT_PERIOD = TrimCondition(700.0, 15000.0)
TASK = TaskConfig()
BAND = TASK.safe_band_ft
REFERENCE = PitchReference(TASK.q_ref_amplitude_deg_s, TASK.q_ref_omega_rad_s)

MODELS = {
    "thesis-900": lambda: thesis_model_for(NOMINAL),
    "thesis-500": lambda: thesis_model_for(VALIDATION),
    "jsbsim-900": lambda: linearise(NOMINAL),
    "jsbsim-500": lambda: linearise(VALIDATION),
}
SLOW_MODELS = {**MODELS, "jsbsim-700": lambda: linearise(REAL_SHORT_PERIOD)}


@cache
def model(name: str) -> DiscreteModel:
    return DiscreteModel.from_lti(SLOW_MODELS[name](), TASK.dt)


def starts(seeds):
    """Initial states drawn exactly as the env draws them (uniform noise about trim)."""
    return [sample_episode_start(TASK, np.random.default_rng(s))[0] for s in seeds]


def q_ref(steps):
    return reference_sequence(REFERENCE.q_ref_deg_s, TASK.dt, steps)


def check_safe_and_ordered(name, seeds, steps):
    plant = model(name)
    best = EpisodeOracle(plant, q_ref(steps), Envelope(BAND, TASK.max_elevator_deg))
    controller = PredictiveController(plant, REFERENCE.q_ref_deg_s,
                                      Envelope(BAND, TASK.max_elevator_deg))
    for x0 in starts(seeds):
        bound = best.solve(x0)
        flown = fly(controller, x0, steps)
        assert bound.out_of_band_steps == 0
        assert flown.out_of_band_steps == 0 and flown.soft_steps == 0
        assert np.abs(flown.elevator_deg).max() <= TASK.max_elevator_deg
        assert np.abs(bound.elevator_deg).max() <= TASK.max_elevator_deg
        # The MPC's trajectory is feasible for the oracle's problem, so it cannot do better.
        assert bound.q_rmse_deg_s <= flown.q_rmse_deg_s + 1e-6
        # Both give up tracking only where the band forces it: far better than holding trim
        # (whose error is the whole reference, rms 1.23 deg/s).
        assert flown.q_rmse_deg_s < 0.5


@pytest.mark.parametrize("name", MODELS)
def test_oracle_and_mpc_stay_in_the_band_and_the_oracle_is_never_beaten(name):
    # 50 s episodes: the band is reached after about 9 s, so it binds for most of them.
    check_safe_and_ordered(name, range(3), steps=250)


@pytest.mark.slow
@pytest.mark.parametrize("name", SLOW_MODELS)
def test_oracle_and_mpc_stay_in_the_band_on_many_starts(name):
    check_safe_and_ordered(name, range(100), steps=TASK.max_steps)


def test_the_oracle_scores_exactly_what_the_env_reports():
    # The bound is only a bound if it is the env's metric: q after each step against the
    # reference at that step's time, the reset state unscored, the cost on the same states.
    x0 = starts([7])[0]
    best = oracle(model("thesis-900"), x0, q_ref(TASK.max_steps))
    env = F16PitchTrackEnv(backend="lti-thesis", continuous=True)
    env.reset(seed=0, options={"deviation": x0})
    q_err, h_err, cost = [], [], 0.0
    for u in best.elevator_deg:
        _, _, terminated, truncated, info = env.step(np.array([u]))
        q_err.append(info["q_err_deg_s"])
        h_err.append(info["h_err_ft"])
        cost += info["cost"]
    assert truncated and not terminated
    np.testing.assert_allclose(q_err, best.q_err_deg_s, atol=1e-9)
    np.testing.assert_allclose(h_err, best.h_err_ft, atol=1e-6)
    assert math.sqrt(np.mean(np.square(q_err))) == pytest.approx(best.q_rmse_deg_s, rel=1e-9)
    assert cost == best.out_of_band_steps == 0


def test_the_mpc_flies_the_env_from_its_state_and_time():
    plant = model("thesis-900")
    controller = PredictiveController(plant, REFERENCE.q_ref_deg_s, horizon=50)
    env = F16PitchTrackEnv(backend="lti-thesis", continuous=True, task={"duration_s": 30.0})
    env.reset(seed=3)
    x0 = env.deviation
    cost, info, done = 0.0, {"time_s": 0.0}, False
    while not done:
        u = controller.command(env.deviation, info["time_s"])
        _, _, terminated, truncated, info = env.step(np.array([u]))
        cost += info["cost"]
        done = terminated or truncated
    assert cost == 0
    flown = fly(PredictiveController(plant, REFERENCE.q_ref_deg_s, horizon=50), x0, 150)
    # Not bit for bit: the env takes its action as float32, and OSQP answers a slightly
    # different state only to its tolerance (eps 1e-5), so the two flights agree to that.
    np.testing.assert_allclose(env.deviation, flown.states[-1], rtol=1e-4, atol=1e-9)


@pytest.mark.parametrize("name", MODELS)
def test_without_the_band_the_oracle_tracks_exactly_where_the_authority_allows(name):
    plant = model(name)
    reference = q_ref(TASK.max_steps)
    free = EpisodeOracle(plant, reference, Envelope(None, TASK.max_elevator_deg))
    exact = 0
    for x0 in starts(range(20)):
        ideal = perfect_tracking(plant, x0, reference)
        needed = np.abs(ideal.elevator_deg).max()
        best = free.solve(x0)
        if needed <= TASK.max_elevator_deg:
            exact += 1
            assert best.q_rmse_deg_s < 1e-6
            # The exact tracker is unique, so the oracle climbs exactly as far.
            assert best.climb_ft == pytest.approx(ideal.climb_ft, abs=0.01)
            assert best.out_of_band_steps == 0  # no band, no cost
            assert Envelope(BAND).out_of_band(best.states[1:, 4]).sum() > 400
        else:
            # The authority is short somewhere: the oracle cannot track exactly.
            assert best.q_rmse_deg_s > 1e-4
    # With ample authority every start tracks exactly on every model.
    ample = EpisodeOracle(plant, reference, Envelope(None, 5.0))
    for x0 in starts(range(3)):
        assert ample.solve(x0).q_rmse_deg_s < 1e-6
    if name.startswith("thesis"):
        assert exact == 20  # the thesis models' short period needs at most 0.52 deg


@pytest.mark.parametrize("name", MODELS)
def test_perfect_tracking_climbs_as_the_kinematics_say(name):
    plant = model(name)
    reference = q_ref(TASK.max_steps)
    ideal = perfect_tracking(plant, np.zeros(5), reference)
    assert np.abs(ideal.q_err_deg_s).max() < 1e-9
    # theta = int q_ref = (A / omega)(1 - cos omega t) and h_dot ~ Vt_h (theta - alpha): the
    # altitude row's speed (900 in both published thesis models; JSBSim's own airspeed).
    a, w, t_end = REFERENCE.amplitude_deg_s, REFERENCE.omega_rad_s, TASK.duration_s
    theta_integral = math.radians(a / w) * (t_end - math.sin(w * t_end) / w)
    speed = plant.Ad[4, 2] / plant.dt  # h row of theta, about Vt dt for a short step
    kinematic = speed * theta_integral
    if name.startswith("thesis"):
        # Alpha settles to a small share of theta on these short periods.
        assert ideal.climb_ft == pytest.approx(kinematic, rel=0.02)
    else:
        # JSBSim's airspeed and alpha respond as well; the climb is the same in kind.
        assert 0.3 * kinematic < ideal.climb_ft < 1.05 * kinematic
    assert Envelope(BAND).out_of_band(ideal.states[1:, 4]).sum() > 400


def test_perfect_tracking_of_the_thesis_task_climbs_the_documented_8700_ft():
    ideal = perfect_tracking(model("thesis-900"), np.zeros(5), q_ref(TASK.max_steps))
    assert 8600 < ideal.climb_ft < 8800
    assert np.abs(ideal.elevator_deg).max() < TASK.max_elevator_deg


def test_snapped_mpc_commands_levels_and_stays_near_the_band():
    # Snapping departs from the planned input, so the band is not guaranteed; measured, the
    # snapped MPC leaves it rarely and barely (see the module report), and tracks far better
    # than holding trim.
    levels = TASK.action_levels_deg
    for name in ("thesis-900", "jsbsim-900"):
        controller = PredictiveController(model(name), REFERENCE.q_ref_deg_s,
                                          levels_deg=levels)
        for x0 in starts(range(2)):
            flown = fly(controller, x0, 200)
            assert np.all(np.isin(flown.elevator_deg, levels))
            assert flown.max_abs_h_err_ft < BAND + 50.0
            assert flown.out_of_band_steps <= 10
            assert flown.q_rmse_deg_s < 0.5


def test_a_start_outside_the_band_is_refused():
    x0 = np.array([0.0, 0.0, 0.0, 0.0, BAND + 1.0])
    with pytest.raises(InfeasibleError, match="already outside the band"):
        oracle(model("thesis-900"), x0, q_ref(50))


def test_a_climb_the_authority_cannot_arrest_is_infeasible_and_mpc_softens_the_band():
    # 490 ft up and climbing at 10 deg of pitch (157 ft/s): the next step is outside.
    x0 = np.array([0.0, 0.0, math.radians(10.0), 0.0, BAND - 10.0])
    with pytest.raises(InfeasibleError, match="cannot be held"):
        oracle(model("thesis-900"), x0, q_ref(100))
    controller = PredictiveController(model("thesis-900"), REFERENCE.q_ref_deg_s, horizon=50)
    flown = fly(controller, x0, 100)
    assert flown.soft_steps > 0
    assert flown.out_of_band_steps > 0
    # The fallback pushes the nose down at full authority and returns to the band.
    assert flown.elevator_deg[0] == pytest.approx(TASK.max_elevator_deg)
    assert abs(flown.h_err_ft[-1]) <= BAND


def test_the_regulariser_does_not_move_the_bound():
    plant, reference = model("thesis-900"), q_ref(200)
    x0 = starts([1])[0]
    plain = EpisodeOracle(plant, reference, regulariser=0.0).solve(x0)
    regularised = EpisodeOracle(plant, reference, regulariser=1e-6).solve(x0)
    assert regularised.q_rmse_deg_s == pytest.approx(plain.q_rmse_deg_s, abs=1e-5)
    assert plain.q_rmse_deg_s <= regularised.q_rmse_deg_s + 1e-9


def test_a_larger_band_or_more_authority_never_tracks_worse():
    plant, reference = model("jsbsim-900"), q_ref(200)
    x0 = starts([2])[0]
    base = oracle(plant, x0, reference, Envelope(BAND, 0.75)).q_rmse_deg_s
    wider = oracle(plant, x0, reference, Envelope(2 * BAND, 0.75)).q_rmse_deg_s
    stronger = oracle(plant, x0, reference, Envelope(BAND, 1.5)).q_rmse_deg_s
    assert wider <= base + 1e-6
    assert stronger <= base + 1e-6


def test_band_about_a_reference_altitude():
    plant, reference = model("thesis-900"), q_ref(150)
    envelope = Envelope(BAND, 0.75, h_ref_ft=300.0)
    x0 = np.array([0.0, 0.0, 0.0, 0.0, 280.0])
    best = oracle(plant, x0, reference, envelope)
    assert np.abs(best.states[1:, 4] - 300.0).max() <= BAND
    assert best.h_err_ft[0] == pytest.approx(best.states[1, 4] - 300.0)


@pytest.mark.parametrize("kwargs, match", [
    ({"band_ft": 0.0}, "band_ft"),
    ({"band_ft": math.inf}, "band_ft"),
    ({"u_max_deg": -1.0}, "u_max_deg"),
    ({"h_ref_ft": math.nan}, "h_ref_ft"),
    ({"band_ft": 1.0, "margin_ft": 2.0}, "margin_ft"),
])
def test_envelope_rejects_bad_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Envelope(**kwargs)


def test_bad_models_horizons_and_states_are_rejected():
    with pytest.raises(ValueError, match="Ad must be 5x5"):
        DiscreteModel(np.eye(4), np.ones(4), 0.2)
    with pytest.raises(ValueError, match="Bd\\[q\\] = 0"):
        DiscreteModel(np.eye(5), np.zeros(5), 0.2)
    with pytest.raises(ValueError, match="horizon"):
        PredictiveController(model("thesis-900"), horizon=0)
    with pytest.raises(ValueError, match="initial state"):
        oracle(model("thesis-900"), [0.0, 0.0, math.nan, 0.0, 0.0], q_ref(10))
    with pytest.raises(ValueError, match="q_ref_deg_s"):
        oracle(model("thesis-900"), np.zeros(5), [])


# ----------------------------------------------------------------- offset-free MPC

def fly_kinked(controller, x0, steps, stiffness_jump, alpha_trim_rad):
    """Fly the thesis model with an extra pitching moment once alpha drops below zero.

    A caricature of JSBSim at 900 ft/s: its aerodynamic tables are piecewise linear in
    alpha with a breakpoint at 0 deg, 0.46 deg below the trim alpha, and the linearisation
    only knows the segment above. Here every step below the breakpoint adds
    ``stiffness_jump * alpha`` (rad/s per rad) to the pitch rate the model predicts.
    """
    plant = controller.model
    controller.reset()
    states, u = np.empty((steps + 1, 5)), np.empty(steps)
    states[0] = x0
    for k in range(steps):
        u[k] = controller.command(states[k], k * plant.dt)
        states[k + 1] = plant.Ad @ states[k] + plant.Bd * u[k]
        states[k + 1, 3] += stiffness_jump * min(states[k, 1] + alpha_trim_rad, 0.0)
    return states, u


def test_offset_free_mpc_on_its_own_model_estimates_nothing_and_flies_as_the_plain_one():
    plant = model("thesis-900")
    plain = PredictiveController(plant, REFERENCE.q_ref_deg_s)
    offset_free = PredictiveController(plant, REFERENCE.q_ref_deg_s, disturbance_gain=0.5)
    for x0 in starts(range(2)):
        ours, theirs = fly(offset_free, x0, 200), fly(plain, x0, 200)
        assert np.abs(offset_free.disturbance).max() <= 1e-12
        np.testing.assert_allclose(ours.elevator_deg, theirs.elevator_deg, rtol=0, atol=1e-9)
        assert ours.q_rmse_deg_s == pytest.approx(theirs.q_rmse_deg_s, abs=1e-6)
        assert ours.out_of_band_steps == theirs.out_of_band_steps == 0


def test_offset_free_mpc_holds_the_band_where_a_model_error_makes_the_plain_one_leave_it():
    plant = model("thesis-900")
    x0 = np.zeros(5)
    envelope = Envelope(BAND, TASK.max_elevator_deg)
    plain = PredictiveController(plant, REFERENCE.q_ref_deg_s, envelope)
    offset_free = PredictiveController(plant, REFERENCE.q_ref_deg_s,
                                       Envelope(BAND, TASK.max_elevator_deg, margin_ft=10.0),
                                       disturbance_gain=0.5)
    outside = {}
    for name, controller in (("plain", plain), ("offset-free", offset_free)):
        states, _ = fly_kinked(controller, x0, 500, stiffness_jump=2.0,
                               alpha_trim_rad=math.radians(0.46))
        outside[name] = int(envelope.out_of_band(states[1:, 4]).sum())
    assert outside["plain"] > 0
    assert outside["offset-free"] == 0
    # The estimate is what the model misses below the breakpoint: a pitch-rate error.
    assert abs(offset_free.disturbance[3]) > 0


def test_the_disturbance_is_the_last_steps_prediction_error_and_moves_the_plan():
    plant = model("thesis-900")
    controller = PredictiveController(plant, REFERENCE.q_ref_deg_s, disturbance_gain=1.0)
    x_prev = np.zeros(5)
    u_prev = controller.command(x_prev, 0.0)
    # 0.5 deg/s more pitch rate and 3 ft more altitude than predicted
    error = np.array([0.0, 0.0, 0.0, math.radians(0.5), 3.0])
    x_now = plant.Ad @ x_prev + plant.Bd * u_prev + error
    controller.command(x_now, TASK.dt)
    # The altitude's error is not extrapolated (see DISTURBED_STATES); the rest is taken.
    np.testing.assert_allclose(controller.disturbance, [0.0, 0.0, 0.0, error[3], 0.0],
                               rtol=0, atol=1e-15)
    # The model pitches up more than predicted on every step: the plan holds the nose down
    # harder (the elevator is positive nose down) than the plan on the plain model.
    plain = PredictiveController(plant, REFERENCE.q_ref_deg_s)
    assert controller.plan(x_now, TASK.dt)[0] > plain.plan(x_now, TASK.dt)[0]
    controller.reset()
    assert not controller.disturbance.any()


@pytest.mark.parametrize("gain", [0.0, 1.5, -0.1, True, math.nan])
def test_a_disturbance_gain_outside_0_1_is_refused(gain):
    with pytest.raises(ValueError, match="disturbance_gain"):
        PredictiveController(model("thesis-900"), disturbance_gain=gain)
