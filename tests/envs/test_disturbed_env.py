"""The pitch-tracking env with disturbances: checker, seeds, sensor noise, refusals."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs  # noqa: F401  (registers the envs)
from envs import BatchedLTIVectorEnv
from envs.f16 import F16PitchTrackEnv
from envs.noise import NOISE_LEVELS, SensorNoise

SHORT = {"duration_s": 4.0}
GUST = {"amplitude_fps": 15.0, "onset_s": 1.0, "length_ft": 900.0}
ALL_ON = {"turbulence": "moderate", "gust": GUST, "sensor_noise": "low"}


def rollout(env: gym.Env, seed: int, n_steps: int = 20) -> tuple[np.ndarray, ...]:
    obs, info = env.reset(seed=seed)
    observations, states, rewards = [obs], [info["state"]], []
    for _ in range(n_steps):
        obs, reward, terminated, truncated, info = env.step(7)
        observations.append(obs)
        states.append(info["state"])
        rewards.append(reward)
        if terminated or truncated:
            obs, info = env.reset()
            observations.append(obs)
            states.append(info["state"])
    return np.array(observations), np.array(states), np.array(rewards)


@pytest.mark.parametrize("backend", ["lti-thesis", "jsbsim"])
@pytest.mark.parametrize("env_id", ["flightbench/F16PitchTrack-v0",
                                    "flightbench/F16PitchTrackContinuous-v0"])
def test_check_env_passes_with_disturbances_on(env_id, backend):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(env_id, backend=backend, task=SHORT, **ALL_ON)
        check_env(env.unwrapped)
        env.close()


@pytest.mark.parametrize("backend", ["lti-thesis", "jsbsim"])
def test_disturbances_leave_the_start_states_and_repeat_by_seed(backend):
    calm = rollout(F16PitchTrackEnv(backend=backend, task=SHORT), seed=7)
    rough = F16PitchTrackEnv(backend=backend, task=SHORT, **ALL_ON)
    first = rollout(rough, seed=7)
    # the start of each episode (index 0, and 21 after the truncation at step 20) is unchanged
    np.testing.assert_array_equal(first[1][[0, 21]], calm[1][[0, 21]])
    assert np.abs(first[1][1:20] - calm[1][1:20]).max() > 1e-4  # the flight is not
    second = rollout(rough, seed=7)
    for a, b in zip(first, second, strict=True):
        np.testing.assert_array_equal(a, b)
    other = rollout(rough, seed=8)
    assert np.abs(other[1][1:20] - first[1][1:20]).max() > 1e-4


def test_sensor_noise_has_its_sigma_and_leaves_the_scoring_alone():
    n = 500
    clean = F16PitchTrackEnv(backend="lti-thesis", task={"duration_s": n * 0.2})
    noisy = F16PitchTrackEnv(backend="lti-thesis", task={"duration_s": n * 0.2},
                             sensor_noise="high")
    obs_c, states_c, rewards_c = rollout(clean, seed=3, n_steps=n - 1)
    obs_n, states_n, rewards_n = rollout(noisy, seed=3, n_steps=n - 1)
    np.testing.assert_array_equal(states_c, states_n)
    np.testing.assert_array_equal(rewards_c, rewards_n)
    error = (obs_n - obs_c).astype(float)
    sigma = [NOISE_LEVELS["high"][name] for name in
             ("alpha_dev_deg", "theta_dev_deg", "q_err_deg_s", "h_err_ft")]
    # 500 draws: the sample sigma is within 10 % with probability > 0.998
    np.testing.assert_allclose(error[:, :4].std(axis=0), sigma, rtol=0.1)
    assert np.all(error[:, 4:] == 0.0)  # the reference phase is exact
    assert abs(error[:, 3].mean()) < 4 * sigma[3] / np.sqrt(n)


def test_sensor_noise_per_channel_and_refusals():
    noise = SensorNoise({"h_err_ft": 2.0})
    assert noise.sigma.tolist() == [0.0, 0.0, 0.0, 2.0]
    assert not SensorNoise("none").active
    for bad, match in ((("loud",), "sensor_noise='loud'"), (({"vt": 1.0},), "unknown channel"),
                       (({"h_err_ft": -1.0},), "sigma >= 0")):
        with pytest.raises(ValueError, match=match):
            SensorNoise(*bad)


@pytest.mark.parametrize("kwargs, match", [
    ({"turbulence": "extreme"}, "turbulence='extreme'"),
    ({"gust": {"amplitude_fps": 5.0, "onset_s": 0.3, "duration_s": 1.0}}, "whole number"),
    ({"gust": {"amplitude": 5.0}}, "unknown key"),
    ({"sensor_noise": "loud"}, "sensor_noise='loud'"),
])
def test_malformed_disturbances_are_refused_by_name(kwargs, match):
    with pytest.raises(ValueError, match=match):
        F16PitchTrackEnv(backend="lti-thesis", **kwargs)


def test_batched_vector_env_refuses_disturbances():
    with pytest.raises(ValueError, match="still air"):
        BatchedLTIVectorEnv(2, turbulence="light")


def test_the_actuator_option_slows_the_surface_and_passes_the_checker():
    """``actuator=True`` reaches JSBSim: after a full-down command the surface has moved less
    in the first step than without the servo, and the same seed flies the same again."""
    def first_steps(actuator: bool) -> np.ndarray:
        env = F16PitchTrackEnv("jsbsim", task=SHORT, actuator=actuator)
        env.reset(seed=5)
        return np.array([env.step(0)[4]["state"] for _ in range(3)])

    with_servo, without = first_steps(True), first_steps(False)
    np.testing.assert_array_equal(with_servo, first_steps(True))
    q = 3  # pitch rate: the servo's lag delays the pitch-up of a full negative command
    assert abs(with_servo[0, q]) < abs(without[0, q])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(F16PitchTrackEnv("jsbsim", task=SHORT, actuator=True), skip_render_check=True)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"backend": "lti-thesis", "actuator": True}, "expected backend 'jsbsim'"),
    ({"backend": "jsbsim", "pitch_mode": "fbw", "actuator": True}, "in 'direct' pitch mode"),
    ({"backend": "jsbsim", "actuator": "yes"}, "actuator="),
])
def test_the_actuator_option_is_refused_where_it_is_not_modelled(kwargs, message):
    with pytest.raises((ValueError, TypeError), match=message):
        F16PitchTrackEnv(task=SHORT, **kwargs)
