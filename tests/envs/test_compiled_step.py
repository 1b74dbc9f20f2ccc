"""The single jsbsim env's compiled step against its Python step (envs.compiled_step)."""

import math
import os

import numpy as np
import pytest

from aircraft import JSBSimF16
from envs import F16PitchTrackEnv
from envs.compiled_step import compiled_step_available

needs_the_extension = pytest.mark.skipif(
    not compiled_step_available(), reason="the compiled step's extension is not built")


def test_the_extension_is_built_where_the_build_is_checked():
    """CI builds the extension and sets FLIGHTBENCH_REQUIRE_COMPILED_STEP: a build that
    silently fell back to the Python step fails here."""
    if os.environ.get("FLIGHTBENCH_REQUIRE_COMPILED_STEP") != "1":
        pytest.skip("FLIGHTBENCH_REQUIRE_COMPILED_STEP is not set")
    assert compiled_step_available()
    env = F16PitchTrackEnv("jsbsim", 900, 20000)
    env.reset(seed=0)
    assert env._compiled_step is not None


def _snapshot(value):
    """``value`` with every array as its dtype, shape and bytes, for exact comparison."""
    if isinstance(value, np.ndarray):
        return ("array", value.dtype.str, value.shape, value.tobytes())
    if isinstance(value, dict):
        return {key: _snapshot(item) for key, item in value.items()}
    if isinstance(value, tuple):
        return tuple(_snapshot(item) for item in value)
    return (type(value).__name__, value)


def _episode(monkeypatch, compiled, make, actions, seed=4):
    """Every step's tuple and the env's and backend's state after it, on the chosen step."""
    monkeypatch.setenv("FLIGHTBENCH_PYTHON_STEP", "0" if compiled else "1")
    env = make()
    first = env.reset(seed=seed)
    assert (env._compiled_step is not None) == compiled
    steps = [_snapshot(first)]
    for action in actions:
        try:
            flown = env.step(action)
        except (ValueError, IndexError, TypeError) as error:
            steps.append(("raised", type(error).__name__, str(error)))
            continue
        steps.append((_snapshot(flown), _snapshot(env.deviation), env.aircraft.elevator_cmd_deg,
                      env.aircraft._t, env._steps, env._last_errors))
    return steps


def _terminations(steps):
    """The ``info["termination"]`` of every step flown (after the reset)."""
    return [step[0][4]["termination"][1] for step in steps[1:] if step[0] != "raised"]


def _levels(n, seed=0):
    return [int(a) for a in np.random.default_rng(seed).integers(0, 11, size=n)]


_EPISODES = {
    "120 Hz, a whole episode to its last step": (
        lambda: F16PitchTrackEnv("jsbsim", 900, 20000), _levels(500)),
    "60 Hz fbw": (
        lambda: F16PitchTrackEnv("jsbsim", 900, 20000, rate_hz=60, pitch_mode="fbw"),
        _levels(200)),
    "severe turbulence, actuator": (
        lambda: F16PitchTrackEnv("jsbsim", 500, 10000, turbulence="severe", actuator=True),
        _levels(200, seed=1)),
    # the steps while the gust is armed go through Python, the rest are compiled
    "gust": (
        lambda: F16PitchTrackEnv("jsbsim", 900, 20000, rate_hz=60,
                                 gust={"amplitude_fps": 30.0, "onset_s": 2.0,
                                       "length_ft": 800.0}), _levels(150)),
    # the stick held forward: the state leaves the aerodynamic tables (a divergence)
    "a divergence": (lambda: F16PitchTrackEnv("jsbsim", 900, 20000), [0] * 400),
    "the envelope": (
        lambda: F16PitchTrackEnv("jsbsim", 900, 20000, task={"envelope_h_ft": 600.0}),
        [0] * 400),
    # numpy integers of several kinds, a 0-d array and out-of-range levels (which raise),
    # and steps after the episode's last (the steps after an episode's end are flown too,
    # as the env flies them)
    "every kind of action": (
        lambda: F16PitchTrackEnv("jsbsim", 900, 20000, task={"duration_s": 4.0}),
        [np.int64(3), np.int32(7), np.uint8(5), np.array(2), np.array(2.0), np.array([2]),
         np.array(True), 11, -1, np.int64(11), 2.5, True, 10 ** 30, *_levels(20), 4, 4]),
}


@needs_the_extension
@pytest.mark.parametrize("name", list(_EPISODES))
def test_the_compiled_step_is_the_python_step_bit_for_bit(monkeypatch, name):
    """Same observations, rewards, flags and infos (arrays by their bytes), the same state,
    command, clock and step count after every step, and the same errors."""
    make, actions = _EPISODES[name]
    compiled = _episode(monkeypatch, True, make, actions)
    python = _episode(monkeypatch, False, make, actions)
    assert compiled == python
    ends = {term for term in _terminations(python) if term is not None}
    expected = {"a divergence": {"divergence"}, "the envelope": {"envelope"}}
    assert ends >= expected.get(name, {"time"} if "last step" in name else set())


@needs_the_extension
def test_no_two_compiled_steps_share_an_array(monkeypatch):
    """An observation or info state kept by the caller is never overwritten by a later step."""
    monkeypatch.delenv("FLIGHTBENCH_PYTHON_STEP", raising=False)
    env = F16PitchTrackEnv("jsbsim", 900, 20000)
    env.reset(seed=1)
    assert env._compiled_step is not None
    kept = [env.step(action) for action in _levels(40)]
    copies = [(obs.copy(), info["state"].copy()) for obs, _, _, _, info in kept]
    env.reset(seed=2)
    for action in _levels(40, seed=3):
        env.step(action)
    for (obs, _, _, _, info), (obs_then, state_then) in zip(kept, copies, strict=True):
        assert np.array_equal(obs, obs_then) and np.array_equal(info["state"], state_then)
    assert len({id(obs) for obs, *_ in kept}) == len(kept)


@needs_the_extension
@pytest.mark.parametrize("kwargs, why", [
    ({"continuous": True}, "a continuous action"),
    ({"sensor_noise": "low"}, "sensor noise"),
    ({"render_mode": "rgb_array"}, "a render mode"),
    ({"backend": "lti-jsbsim"}, "a linear backend"),
])
def test_envs_the_compiled_step_does_not_cover_step_in_python(monkeypatch, kwargs, why):
    monkeypatch.delenv("FLIGHTBENCH_PYTHON_STEP", raising=False)
    backend = kwargs.pop("backend", "jsbsim")
    env = F16PitchTrackEnv(backend, 900, 20000, **kwargs)
    env.reset(seed=0)
    assert env._compiled_step is None, why


@needs_the_extension
@pytest.mark.parametrize("switch", ["FLIGHTBENCH_PYTHON_STEP", "FLIGHTBENCH_PYTHON_FRAMES"])
def test_either_switch_keeps_the_python_step(monkeypatch, switch):
    monkeypatch.setenv(switch, "1")
    env = F16PitchTrackEnv("jsbsim", 900, 20000)
    env.reset(seed=0)
    assert env._compiled_step is None
    monkeypatch.setenv(switch, "0")
    env.reset(seed=0)
    assert env._compiled_step is not None


def test_the_stick_command_is_the_one_every_path_flies():
    """The backend's own step sets the command of aircraft.jsbsim_frames.stick_command."""
    from aircraft.jsbsim_frames import stick_command

    plane = JSBSimF16(F16PitchTrackEnv("jsbsim", 900, 20000).aircraft.trim.condition)
    plane.reset()
    for elevator in (0.0, 3.0, -7.5, 40.0, -40.0):
        plane.step(elevator)
        command, command_deg = stick_command(plane._hot.trim_stick, elevator)
        assert plane.elevator_cmd_deg == command_deg
        assert math.isclose(plane._nodes.elevator_cmd.get_double_value(), command)


@needs_the_extension
def test_a_model_placed_behind_the_envs_back_is_never_flown_by_its_old_addresses(monkeypatch):
    """The backend reset directly (a new model, new buffers) mid-episode: the next steps go
    through Python on the new model, as they do without the compiled step."""

    def flown(compiled):
        monkeypatch.setenv("FLIGHTBENCH_PYTHON_STEP", "0" if compiled else "1")
        env = F16PitchTrackEnv("jsbsim", 900, 20000, rate_hz=60)
        env.reset(seed=0)
        steps = [_snapshot(env.step(action)) for action in _levels(5)]
        env.aircraft.reset()
        steps += [_snapshot(env.step(action)) for action in _levels(5, seed=1)]
        return steps

    assert flown(True) == flown(False)
