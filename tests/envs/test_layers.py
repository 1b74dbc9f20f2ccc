"""The layer contracts: finding a wrapper by class and saving the stack's generators."""

import json

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401  (registers the ids)
from envs.layers import (
    RandomStateful,
    find_wrapper,
    set_stack_rng_states,
    stack_rng_states,
)
from envs.wrappers import BacktrackingShield, PotentialFieldWrapper, RewardShaping


def stack():
    base = gym.make("flightbench/F16PitchTrack-v0", backend="lti-thesis")
    return BacktrackingShield(RewardShaping(PotentialFieldWrapper(base)))


def draws(env, n=3):
    """What the stack's generators produce next: the initial states and shield draws."""
    starts = [env.reset()[0].tolist() for _ in range(n)]
    shield = find_wrapper(env, BacktrackingShield)
    return starts, shield._rng.integers(1000, size=n).tolist()


def test_find_wrapper_finds_the_outermost_instance_or_none():
    env = stack()
    assert find_wrapper(env, BacktrackingShield) is env
    assert isinstance(find_wrapper(env, PotentialFieldWrapper), PotentialFieldWrapper)
    assert find_wrapper(env, gym.Wrapper) is env
    assert find_wrapper(env.unwrapped, BacktrackingShield) is None
    assert find_wrapper(env, envs.F16PitchTrackEnv) is env.unwrapped


def test_stack_states_are_json_and_restore_the_same_streams():
    env = stack()
    env.reset(seed=5)
    assert isinstance(env, RandomStateful)
    assert not isinstance(env.unwrapped, RandomStateful)  # its np_random is walked anyway
    saved = json.loads(json.dumps(stack_rng_states(env)))
    assert [key.split(".")[-1] for key in sorted(saved)] == ["rng", "np_random"]
    expected = draws(env)
    fresh = stack()  # never reset: no generator yet
    set_stack_rng_states(fresh, saved)
    assert draws(fresh) == expected


def test_attribute_named_keys_of_older_checkpoints_are_read():
    env = stack()
    env.reset(seed=7)
    old = {key.replace(".rng", "._rng").replace(".np_random", "._np_random"): state
           for key, state in stack_rng_states(env).items()}
    expected = draws(env)
    fresh = stack()
    set_stack_rng_states(fresh, old)
    assert draws(fresh) == expected


@pytest.mark.parametrize("key, match", [
    ("0:RewardShaping.rng", "no such layer"),
    ("9:BacktrackingShield.rng", "no such layer"),
    ("1:RewardShaping.rng", "owns no generators"),
    ("0:BacktrackingShield.spare", "'rng'"),
])
def test_generators_the_stack_lacks_are_refused(key, match):
    state = np.random.default_rng(0).bit_generator.state
    with pytest.raises(ValueError, match=match):
        set_stack_rng_states(stack(), {key: state})


def test_only_numpy_bit_generators_are_built():
    state = {**np.random.default_rng(0).bit_generator.state, "bit_generator": "seed"}
    with pytest.raises(ValueError, match="bit generators"):
        set_stack_rng_states(stack(), {"0:BacktrackingShield.rng": state})
