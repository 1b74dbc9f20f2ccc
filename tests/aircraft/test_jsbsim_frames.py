"""The compiled frames against the Python loop they replace (aircraft.jsbsim_frames)."""

import math

import jsbsim
import numpy as np
import pytest

from aircraft import DivergenceReason, JSBSimF16, TrimCondition
from aircraft.disturbances import Disturbances, Gust
from aircraft.jsbsim_frames import VERIFIED_JSBSIM_VERSIONS, bind, certainly_valid

from ..conftest import NOMINAL, VALIDATION
from .test_jsbsim_f16 import _Reading, _readings_on_the_edges


def _flown(monkeypatch, compiled: bool, make, start, elevators, seed=5):
    """``(states, divergences, commands)`` of one episode, on the chosen frame loop."""
    monkeypatch.setenv("FLIGHTBENCH_PYTHON_FRAMES", "0" if compiled else "1")
    plane = make()
    first = plane.reset(start, seed=seed)
    assert (plane._hot.compiled is not None) == compiled
    states, divergences, commands = [first], [], []
    for elevator in elevators:
        result = plane.step(elevator)
        states.append(result.state)
        divergences.append(result.divergence)
        commands.append(plane.elevator_cmd_deg)
    return np.array(states), divergences, commands


_SEVERE = Disturbances("severe")
_GUST = Disturbances(gust=Gust(amplitude_fps=30.0, onset_s=1.0, length_ft=800.0))

_EPISODES = {
    "120 Hz direct": (lambda: JSBSimF16(NOMINAL), np.array([2.0, 0.01, -0.01, 0.005, 30.0])),
    "60 Hz fbw": (lambda: JSBSimF16(NOMINAL, rate_hz=60.0, pitch_mode="fbw"), None),
    "severe turbulence, actuator": (
        lambda: JSBSimF16(VALIDATION, disturbances=_SEVERE, actuator=True), None),
    "gust": (lambda: JSBSimF16(NOMINAL, rate_hz=60.0, disturbances=_GUST), None),
    # 50 ft up and descending: ground contact within a few steps
    "into the ground": (lambda: JSBSimF16(TrimCondition(600.0, 1000.0)),
                        np.array([0.0, 0.0, math.radians(-3.0), 0.0, -950.0])),
}


@pytest.mark.skipif(jsbsim.__version__ not in VERIFIED_JSBSIM_VERSIONS,
                    reason="the compiled frames are used only on a verified wheel")
@pytest.mark.parametrize("name", list(_EPISODES))
def test_the_compiled_frames_fly_the_python_loops_episode_bit_for_bit(monkeypatch, name):
    """Same states, same divergence at the same time, same clipped commands, including the
    stick's clip (the +-40 deg demands), the frozen state after a divergence and the steps
    flown after it."""
    make, start = _EPISODES[name]
    elevators = [40.0 * math.sin(0.7 * k) if k % 9 == 0 else 1.5 * math.sin(0.3 * k)
                 for k in range(150)]
    compiled = _flown(monkeypatch, True, make, start, elevators)
    python = _flown(monkeypatch, False, make, start, elevators)
    np.testing.assert_array_equal(compiled[0], python[0])
    assert compiled[1] == python[1]
    assert compiled[2] == python[2]
    if name == "into the ground":
        reasons = {d.reason for d in compiled[1] if d is not None}
        assert reasons == {DivergenceReason.GROUND_CONTACT}


def test_the_compiled_frames_are_bound_exactly_on_a_verified_wheel(monkeypatch):
    plane = JSBSimF16(NOMINAL)
    plane.reset()
    bound = bind(plane.fdm, plane._nodes, plane._controls.pitch_trim_norm,
                 plane._controls.trim_readings, plane.substeps)
    assert (bound is not None) == (jsbsim.__version__ in VERIFIED_JSBSIM_VERSIONS)
    if bound is not None:
        assert bound.frames == plane.substeps
        assert bound.addresses.dtype == np.uint64 and np.all(bound.addresses != 0)


def test_an_object_of_another_layout_or_the_switch_keeps_the_python_loop(monkeypatch):
    plane = JSBSimF16(NOMINAL)
    plane.reset()
    args = (plane._controls.pitch_trim_norm, plane._controls.trim_readings, plane.substeps)
    assert bind(object(), plane._nodes, *args) is None  # not an FGFDMExec's size
    fake_node = plane._nodes._replace(agl=object())
    assert bind(plane.fdm, fake_node, *args) is None  # not an FGPropertyNode's size
    monkeypatch.setenv("FLIGHTBENCH_PYTHON_FRAMES", "1")
    assert bind(plane.fdm, plane._nodes, *args) is None
    plane.reset()
    assert plane._hot.compiled is None


def test_the_quick_test_passes_only_states_the_full_checks_pass():
    """Both frame loops clear a step with ``certainly_valid`` alone; on readings at and
    around every limit it must never pass one that ``_check`` would call a divergence, and
    it must pass the ordinary valid state."""
    plane = JSBSimF16(NOMINAL)
    plane.reset()
    passed = 0
    for readings in _readings_on_the_edges():
        agl, gear_force = readings[5], readings[6]
        plane._nodes = plane._nodes._replace(agl=_Reading(agl), gear_force=_Reading(gear_force))
        if certainly_valid(*readings):
            passed += 1
            assert plane._check(list(readings[:5])) is None, readings
    assert certainly_valid(900.0, 0.05, 0.05, 0.0, 20000.0, 20000.0, 0.0)
    assert passed > 1  # the edges inside the limits pass too

