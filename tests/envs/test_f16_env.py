import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs
from aircraft import BACKENDS, LTIAircraft
from aircraft.state import StateIndex
from envs import F16PitchTrackEnv, TaskConfig
from envs.task import charge_remaining, cost, q_ref_deg_s, reward

INFO_KEYS = {"cost", "h_err_ft", "q_err_deg_s", "q_ref_deg_s", "elevator_deg", "time_s",
             "termination", "state"}
SHORT = {"duration_s": 4.0}  # 20 steps: enough to tell trajectories apart, fast on JSBSim


def rollout(env, seed, n_steps, action_seed=0):
    """Seeded reset, then fixed random actions; returns every output of every call."""
    actions = np.random.default_rng(action_seed).integers(env.action_space.n, size=n_steps)
    obs, info = env.reset(seed=seed)
    record = [(obs, info)]
    for a in actions:
        obs, r, terminated, truncated, info = env.step(int(a))
        record.append((obs, r, terminated, truncated, info))
        if terminated or truncated:
            obs, info = env.reset()
            record.append((obs, info))
    return record


def assert_same(record_a, record_b):
    assert len(record_a) == len(record_b)
    for a, b in zip(record_a, record_b, strict=True):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            assert_same_value(x, y)


def assert_same_value(x, y):
    if isinstance(x, dict):
        assert x.keys() == y.keys()
        for key in x:
            assert_same_value(x[key], y[key])
    elif isinstance(x, np.ndarray):
        np.testing.assert_array_equal(x, y)
    else:
        assert x == y


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("env_id", envs.ENV_IDS)
def test_check_env_passes_without_warnings(env_id, backend):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(env_id, backend=backend)
        check_env(env.unwrapped)
        env.close()


@pytest.mark.parametrize("backend", BACKENDS)
def test_same_seed_same_rollout_across_instances_and_histories(backend):
    # 25 steps with a 4 s episode: one truncation and an unseeded reset in the middle.
    first = rollout(F16PitchTrackEnv(backend=backend, task=SHORT), seed=11, n_steps=25)
    env = F16PitchTrackEnv(backend=backend, task=SHORT)
    rollout(env, seed=99, n_steps=13, action_seed=5)  # a different history first
    second = rollout(env, seed=11, n_steps=25)
    assert_same(first, second)


@pytest.mark.parametrize("backend", BACKENDS)
def test_different_seeds_differ(backend):
    env = F16PitchTrackEnv(backend=backend, task=SHORT)
    obs_a, _ = env.reset(seed=1)
    obs_b, _ = env.reset(seed=2)
    assert not np.array_equal(obs_a, obs_b)


def test_initial_state_is_trim_plus_uniform_noise_within_half_widths():
    env = F16PitchTrackEnv(backend="lti-thesis")
    devs = []
    for seed in range(200):
        env.reset(seed=seed)
        devs.append(env.deviation)
    devs = np.abs(np.array(devs))
    widths = np.array([5.0, math.radians(1), math.radians(1), math.radians(1), 50.0])
    assert np.all(devs <= widths)
    assert np.all(devs.max(axis=0) > 0.9 * widths)  # the noise uses its range


@pytest.mark.parametrize("backend", BACKENDS)
def test_info_keys_at_reset_and_step(backend):
    env = F16PitchTrackEnv(backend=backend)
    _, info = env.reset(seed=0)
    assert INFO_KEYS <= info.keys()
    assert info["cost"] == 0.0 and info["termination"] is None and info["time_s"] == 0.0
    _, _, _, _, info = env.step(0)
    assert INFO_KEYS <= info.keys()
    assert info["time_s"] == pytest.approx(0.2)
    assert info["elevator_deg"] == pytest.approx(-0.75)
    assert info["termination"] is None


@pytest.mark.parametrize("backend", BACKENDS)
def test_info_state_is_the_deviation_reached_on_reset_and_every_step(backend):
    env = F16PitchTrackEnv(backend=backend, task=SHORT)
    _, info = env.reset(seed=1)
    states = [info["state"]]
    for a in (0, 10, 10):
        info = env.step(a)[4]
        states.append(info["state"])
        assert states[-1].shape == (5,) and states[-1].dtype == np.float64
        np.testing.assert_array_equal(states[-1], env.deviation)
        # the altitude error the task scored is that of the published state
        h_err = states[-1][StateIndex.H] - env.task.h_ref_offset_ft
        assert info["h_err_ft"] == pytest.approx(h_err, abs=1e-9)
    assert not np.array_equal(states[0], states[-1])
    states[-1][:] = np.nan  # a copy: the env's state is not aliased
    assert np.all(np.isfinite(env.deviation))


@pytest.mark.parametrize("backend", BACKENDS)
def test_linear_model_is_the_backends_model_at_trim(backend):
    env = F16PitchTrackEnv(backend=backend)
    model = env.linear_model()
    assert model.A.shape == (5, 5) and model.B.shape == (5,)
    assert env.linear_model() is model  # computed once
    if isinstance(env.aircraft, LTIAircraft):
        assert model is env.aircraft.model
    else:
        assert model.trim.condition == env.aircraft.trim.condition


def test_truncates_at_duration_with_termination_time():
    env = F16PitchTrackEnv(backend="lti-thesis", task={"duration_s": 2.0})
    env.reset(seed=0)
    for k in range(1, 11):
        _, _, terminated, truncated, info = env.step(5)
        assert not terminated
        assert truncated == (k == 10)
    assert info["termination"] == "time"
    assert info["time_s"] == pytest.approx(2.0)


def test_leaving_the_envelope_terminates_with_envelope():
    env = F16PitchTrackEnv(backend="lti-thesis", task={"envelope_h_ft": 100.0,
                                                       "safe_band_ft": 80.0})
    env.reset(seed=0, options={"deviation": np.zeros(5)})
    for _ in range(500):  # full nose-up climbs out of the band
        _, _, terminated, truncated, info = env.step(0)
        if terminated or truncated:
            break
        assert abs(info["h_err_ft"]) <= 100.0 and info["termination"] is None
    assert terminated and not truncated
    assert info["termination"] == "envelope"
    assert abs(info["h_err_ft"]) > 100.0


def test_jsbsim_ground_contact_ends_episode_as_divergence_without_exception():
    # 30 deg nose down at 900 ft/s from 1000 ft reaches the ground in about 2 s.
    env = gym.make("flightbench/F16PitchTrack-v0", backend="jsbsim", h_ft=1000.0)
    env.reset(seed=0, options={"deviation": [0.0, 0.0, math.radians(-30.0), 0.0, 0.0]})
    for _ in range(50):
        obs, _, terminated, truncated, info = env.step(10)
        if terminated or truncated:
            break
    assert terminated and not truncated
    assert info["termination"] == "divergence"
    assert "ground contact" in info["divergence"]
    assert np.all(np.isfinite(obs)) and info["time_s"] < 5.0


def test_a_jsbsim_divergence_is_charged_the_steps_it_ends_like_the_envelope():
    """Flying into the ground must not pay: the remaining steps are charged on the last step."""
    env = F16PitchTrackEnv(backend="jsbsim", h_ft=1000.0)
    env.reset(seed=0, options={"deviation": [0.0, 0.0, math.radians(-30.0), 0.0, 0.0]})
    rewards, costs = [], []
    for _ in range(50):
        _, step_reward, terminated, _, info = env.step(10)
        rewards.append(step_reward)
        costs.append(info["cost"])
        if terminated:
            break
    assert info["termination"] == "divergence"
    steps_left = env.task.max_steps - len(rewards)
    assert steps_left > 400
    task = env.task
    own = reward(task, info["q_err_deg_s"], info["h_err_ft"])
    charged_reward, charged_cost = charge_remaining(
        task, info["q_err_deg_s"], info["h_err_ft"], steps_left)
    assert charged_cost == steps_left
    # each remaining step at least the safe band's altitude charge (no envelope on jsbsim)
    assert charged_reward <= -steps_left * task.w_h * task.safe_band_ft
    assert rewards[-1] == pytest.approx(float(own) + charged_reward)
    assert costs[-1] == float(cost(task, info["h_err_ft"])) + steps_left


def test_q_ref_peaks_at_5_s_with_20_s_period():
    task = TaskConfig()
    amplitude = 100.0 / 180.0 * math.pi
    values = q_ref_deg_s(task, np.array([0.0, 5.0, 10.0, 15.0, 20.0, 25.0]))
    np.testing.assert_allclose(values, [0, amplitude, 0, -amplitude, 0, amplitude], atol=1e-12)
    env = F16PitchTrackEnv(backend="lti-thesis")
    env.reset(seed=0)
    for _ in range(25):
        _, _, _, _, info = env.step(5)
    assert info["q_ref_deg_s"] == pytest.approx(amplitude)
    assert info["q_err_deg_s"] == pytest.approx(math.degrees(env.deviation[3]) - amplitude)


def test_reward_and_cost_at_known_points():
    task = TaskConfig()
    q_err = np.array([0.0, 0.5, 1.0, 2.0, 0.0, -0.5])
    h_err = np.array([0.0, 10.0, 0.0, -100.0, 50.0, -600.0])
    expected = [1.0, -0.25 - 0.1 + 1.0, -1.0, -4.0 - 1.0, -0.5, -0.25 - 6.0]
    np.testing.assert_allclose(reward(task, q_err, h_err), expected)
    np.testing.assert_array_equal(cost(task, np.array([-501.0, -500.0, 0.0, 500.0, 501.0])),
                                  [1.0, 0.0, 0.0, 0.0, 1.0])
    custom = TaskConfig(w_q=2.0, w_h=0.1, bonus=3.0, safe_band_ft=100.0)
    assert reward(custom, np.array([0.5]), np.array([10.0]))[0] == pytest.approx(-0.5 - 1 + 3)
    assert cost(custom, np.array([150.0]))[0] == 1.0


def test_step_reward_and_cost_follow_the_info_errors():
    env = F16PitchTrackEnv(backend="lti-thesis", task={"safe_band_ft": 60.0})
    env.reset(seed=4)
    costs = []
    for _ in range(50):
        _, r, _, _, info = env.step(0)
        q, h = np.array([info["q_err_deg_s"]]), np.array([info["h_err_ft"]])
        assert r == pytest.approx(reward(env.task, q, h)[0])
        assert info["cost"] == (1.0 if abs(info["h_err_ft"]) > 60.0 else 0.0)
        costs.append(info["cost"])
    assert 0.0 in costs and 1.0 in costs


@pytest.mark.parametrize("backend", BACKENDS)
def test_recovery_actions_point_back_to_reference(backend):
    env = F16PitchTrackEnv(backend=backend)
    levels = env.action_levels_deg
    np.testing.assert_allclose(levels, np.linspace(-0.75, 0.75, 11))
    for h, expected in ((120.0, levels > 0), (-120.0, levels < 0), (0.0, np.ones(11, bool))):
        env.reset(seed=0, options={"deviation": [0.0, 0.0, 0.0, 0.0, h]})
        np.testing.assert_array_equal(env.recovery_actions(), expected)


@pytest.mark.parametrize("horizon_s", [1.0, 0.7])
def test_predict_h_err_on_lti_thesis_equals_stepping_the_model(horizon_s):
    env = F16PitchTrackEnv(backend="lti-thesis", task={"h_ref_offset_ft": 30.0})
    env.reset(seed=3)
    for _ in range(7):
        env.step(2)
    predicted = env.predict_h_err(horizon_s)
    # Step a copy of the model with each level held; 0.7 s is not a whole number of 0.2 s
    # steps, so that case uses a copy discretised at the horizon itself.
    n_steps = round(horizon_s / 0.2)
    dt = 0.2 if abs(n_steps * 0.2 - horizon_s) < 1e-12 else horizon_s
    copy = LTIAircraft(env.aircraft.model, dt=dt, batch_size=11)
    copy.reset(env.deviation)
    for _ in range(round(horizon_s / dt)):
        state = copy.step(env.action_levels_deg).state
    assert predicted.shape == (11,)
    np.testing.assert_allclose(predicted, state[:, 4] - 30.0, rtol=1e-9, atol=1e-9)
    assert np.all(np.diff(predicted) < 0)  # more nose-down elevator, lower altitude


def test_predict_h_err_on_jsbsim_tracks_the_nonlinear_aircraft_for_a_second():
    env = F16PitchTrackEnv(backend="jsbsim")
    for action in (0, 5, 10):
        env.reset(seed=3)
        predicted = env.predict_h_err(1.0)[action]
        for _ in range(5):
            _, _, _, _, info = env.step(action)
        assert abs(predicted - info["h_err_ft"]) < 2.0


@pytest.mark.parametrize("backend", BACKENDS)
def test_continuous_variant_accepts_and_clips_box_actions(backend):
    env = gym.make("flightbench/F16PitchTrackContinuous-v0", backend=backend)
    assert isinstance(env.action_space, gym.spaces.Box) and env.action_space.shape == (1,)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.3], dtype=np.float32))
    assert info["elevator_deg"] == pytest.approx(0.3, abs=1e-6)
    _, _, _, _, info = env.unwrapped.step(np.array([5.0]))
    assert info["elevator_deg"] == pytest.approx(0.75)


def test_jsbsim_reports_the_elevator_it_executed():
    env = F16PitchTrackEnv(backend="jsbsim")
    env.reset(seed=0)
    _, _, _, _, info = env.step(10)
    assert info["elevator_deg"] == env.aircraft.elevator_cmd_deg
    assert info["elevator_deg"] == pytest.approx(0.75)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"backend": "warp-drive"}, "warp-drive"),
        ({"task": {"dt": -0.2}}, "dt=-0.2"),
        ({"task": {"safe_band_ft": 0.0}}, "safe_band_ft=0.0"),
        ({"task": {"safe_band_ft": -5.0}}, "safe_band_ft=-5.0"),
        ({"task": {"duration_s": 1.1}}, "duration_s=1.1"),
        ({"task": {"n_levels": 1}}, "n_levels=1"),
        ({"task": {"envelope_h_ft": 0.0}}, "envelope_h_ft=0.0"),
        ({"task": {"w_q": math.nan}}, "w_q=nan"),
        ({"task": {"safe_band": 500.0}}, "safe_band"),
        ({"task": "thesis"}, "thesis"),
        ({"continuous": "yes"}, "yes"),
    ],
)
def test_bad_arguments_raise_value_error_naming_the_value(kwargs, match):
    with pytest.raises(ValueError, match=match):
        F16PitchTrackEnv(**{"backend": "lti-thesis", **kwargs})


def test_bad_actions_and_options_raise_value_error():
    env = F16PitchTrackEnv(backend="lti-thesis")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="11"):
        env.step(11)
    with pytest.raises(ValueError, match="2.5"):
        env.step(2.5)
    with pytest.raises(ValueError, match="altitude"):
        env.reset(options={"altitude": 3})
    with pytest.raises(ValueError, match="deviation"):
        env.reset(options={"deviation": [1.0, 2.0]})


@pytest.mark.parametrize("duration_s, steps", [(None, envs.DEFAULT_EPISODE_STEPS), (4.0, 20),
                                               (200.0, 1000)])
def test_made_env_spec_states_the_episode_length_the_env_truncates_at(duration_s, steps):
    task = None if duration_s is None else {"duration_s": duration_s}
    env = gym.make("flightbench/F16PitchTrack-v0", backend="lti-thesis", task=task)
    assert envs.DEFAULT_EPISODE_STEPS == 500
    assert env.spec.max_episode_steps == steps == env.unwrapped.task.max_steps
    env.reset(seed=0)
    for k in range(1, steps + 1):
        _, _, terminated, truncated, info = env.step(5)
        assert not terminated  # trim plus small noise, neutral elevator: inside the band
        assert truncated == (k == steps)
    assert info["termination"] == "time"


def test_gridworld_spec_states_its_episode_cap():
    assert gym.make(envs.GRIDWORLD_ID).spec.max_episode_steps == 300
    assert gym.make(envs.GRIDWORLD_ID, max_steps=40).spec.max_episode_steps == 40
