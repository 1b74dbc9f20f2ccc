"""Both pitch-tracking envs take one argument list (PitchTrackArgs) and check it alike."""

from __future__ import annotations

import inspect
import math

import pytest

from envs import BatchedLTIVectorEnv, F16PitchTrackEnv
from envs.f16 import PitchTrackArgs


@pytest.mark.parametrize(("kwargs", "error", "match"), [
    ({"vt_fps": math.nan}, ValueError, "vt_fps=nan"),
    ({"h_ft": "high"}, TypeError, "h_ft='high'"),
    ({"rate_hz": 0.0}, ValueError, "rate_hz=0.0"),
    ({"continuous": 1}, ValueError, "continuous=1"),
    ({"pitch_mode": "alpha"}, ValueError, "pitch_mode='alpha'"),
    ({"thesis_corrected": "no"}, TypeError, "thesis_corrected='no'"),
    ({"task": {"w_g": 1.0}}, ValueError, "w_g"),
    ({"wings": True}, TypeError, "wings"),
])
def test_both_envs_refuse_the_same_bad_arguments_by_name(kwargs, error, match):
    with pytest.raises(error, match=match):
        F16PitchTrackEnv(backend="lti-thesis", **kwargs)
    with pytest.raises(error, match=match):
        BatchedLTIVectorEnv(1, **kwargs)


def test_the_vector_env_flies_only_the_linear_backends_and_no_lateral_hold():
    with pytest.raises(ValueError, match="backend='jsbsim'"):
        BatchedLTIVectorEnv(1, backend="jsbsim")
    with pytest.raises(TypeError, match="lateral_hold"):
        BatchedLTIVectorEnv(1, lateral_hold=None)


def test_the_single_env_shows_and_accepts_the_shared_arguments():
    assert list(inspect.signature(F16PitchTrackEnv).parameters) == [
        *inspect.signature(PitchTrackArgs).parameters, "render_mode"]
    env = F16PitchTrackEnv("lti-thesis", 500.0, 10000.0)  # by position, as before
    assert env.settings == PitchTrackArgs("lti-thesis", 500.0, 10000.0)
    vec = BatchedLTIVectorEnv(2, "lti-thesis", vt_fps=500.0, h_ft=10000.0)
    assert vec.settings == env.settings
    assert (vec.aircraft.Ad == env.aircraft.Ad).all()
