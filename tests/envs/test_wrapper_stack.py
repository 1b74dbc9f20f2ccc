"""The whole safety stack on the real F-16 env (lti-thesis backend)."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs  # noqa: F401  (registers flightbench/*)
from envs.wrappers import (
    BacktrackingShield,
    PotentialFieldWrapper,
    RewardShaping,
    TableDiscretisation,
)

ENV_ID = "flightbench/F16PitchTrack-v0"
STACK = ("PotentialFieldWrapper", "RewardShaping", "BacktrackingShield", "TableDiscretisation")


def make_stack(**base_kwargs):
    env = gym.make(ENV_ID, backend="lti-thesis", **base_kwargs)
    env = PotentialFieldWrapper(env)
    env = RewardShaping(env, mode="potential", k=0.1, gamma=0.5)
    env = BacktrackingShield(env)
    return TableDiscretisation(env)


def check_info(info, n_actions):
    assert info["cost"] in (0.0, 1.0)
    assert np.isfinite(info["apf"]) and info["apf"] >= 0.0
    assert info["apf_per_action"].shape == (n_actions,)
    assert set(info["shield"]) >= {"proposed", "executed", "intervened", "reason", "penalty"}
    assert "termination" in info


def test_info_survives_to_the_top_at_reset_and_step():
    env = make_stack(task={"duration_s": 20.0})
    n = env.action_space.n
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    check_info(info, n)
    assert info["termination"] is None
    rng = np.random.default_rng(0)
    done, steps, intervened = False, 0, 0
    while not done:
        obs, reward, terminated, truncated, info = env.step(int(rng.integers(n)))
        check_info(info, n)
        assert env.observation_space.contains(obs)
        assert reward == pytest.approx(info["reward_raw"] + info["shaping"])
        intervened += info["shield"]["intervened"]
        steps += 1
        done = terminated or truncated
    assert steps == 100 and info["termination"] == "time" and truncated
    assert intervened > 0  # the stack is live: a random policy trips the shield in 20 s


def test_check_env_passes_on_the_stack_without_warnings():
    env = make_stack()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    # check_env always notes that it was handed a wrapped env; that notice is the point here,
    # every other warning is a failure
    messages = [str(w.message) for w in caught]
    assert [m for m in messages if "has a wrapper applied to it" not in m] == []
    assert len(messages) == 1


def test_spec_shows_the_stack_and_rebuilds_it():
    env = make_stack()
    spec = env.spec
    assert spec.id == ENV_ID and spec.kwargs["backend"] == "lti-thesis"
    names = [w.name for w in spec.additional_wrappers]
    assert names[-4:] == list(STACK)
    shield_spec = spec.additional_wrappers[names.index("BacktrackingShield")]
    assert shield_spec.kwargs["u_high"] == env.get_wrapper_attr("u_high")
    rebuilt = gym.make(gym.envs.registration.EnvSpec.from_json(spec.to_json()))
    assert [w.name for w in rebuilt.spec.additional_wrappers][-4:] == list(STACK)
    a, _ = env.reset(seed=3)
    b, _ = rebuilt.reset(seed=3)
    assert a == b
    for action in (0, 10, 3):
        assert env.step(action)[0] == rebuilt.step(action)[0]

