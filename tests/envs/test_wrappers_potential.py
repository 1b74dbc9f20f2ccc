import json
import math

import numpy as np
import pytest

from envs.wrappers import PotentialField, PotentialFieldWrapper, khatib_field, thesis_field
from envs.wrappers.potential import KHATIB_U_MAX
from tests.envs.stub_env import StubAltitudeEnv


def test_thesis_field_reproduces_the_spec_numbers():
    u = thesis_field(np.array([0.0, 20.0, 35.0, 70.0, 500.0]))
    assert u[:3].tolist() == [0.0, 0.0, 0.0]
    assert u[3] == pytest.approx(10.204, abs=1e-3)
    assert u[4] == pytest.approx(35.30, abs=1e-2)


def test_thesis_field_saturates_and_is_symmetric():
    far = thesis_field(np.array([1e6, 1e9]))
    assert far == pytest.approx(0.5e5 / 35.0**2, rel=1e-4)
    assert far.max() < 0.5e5 / 35.0**2
    rho = np.linspace(0.0, 2000.0, 401)
    assert np.array_equal(thesis_field(rho), thesis_field(-rho))
    assert np.all(np.diff(thesis_field(rho)) >= 0.0)


def test_thesis_field_is_continuous_at_the_band_edge():
    assert thesis_field(35.0 + 1e-9) == pytest.approx(0.0, abs=1e-9)


def textbook_khatib(rho, h_safe, d0, k):
    """Khatib's form as published: infinite on and beyond the edge."""
    d = h_safe - np.abs(rho)
    with np.errstate(divide="ignore"):
        inside = k * (1.0 / d - 1.0 / d0) ** 2
    return np.where(d <= 0.0, np.inf, np.where(d > d0, 0.0, inside))


def test_khatib_field_is_zero_outside_influence_and_rises_toward_the_edge():
    h_safe, d0, k = 100.0, 40.0, 2.0
    assert khatib_field(np.array([0.0, 59.0, 60.0, -60.0]), h_safe, d0, k).tolist() == [0.0] * 4
    rho = np.linspace(60.0, 99.9, 200)  # the textbook form stays below the ceiling here
    u = khatib_field(rho, h_safe, d0, k)
    assert np.all(np.diff(u) > 0.0)
    assert khatib_field(80.0, h_safe, d0, k) == pytest.approx(k * (1 / 20 - 1 / 40) ** 2)


@pytest.mark.parametrize(("k", "u_max"), [(0.5e5, KHATIB_U_MAX), (2.0, KHATIB_U_MAX),
                                          (1e4, 5.0)])
def test_khatib_field_is_finite_everywhere_and_the_textbook_form_below_its_ceiling(k, u_max):
    """Regression: U was +inf on and beyond the edge, and QPF wrote -inf/NaN into Q."""
    h_safe, d0 = 100.0, 50.0
    rho = np.concatenate([np.linspace(-1e4, 1e4, 40001), [100.0, -100.0, 1e300, -np.inf,
                                                          np.inf, np.nextafter(100.0, 0.0)]])
    u = khatib_field(rho, h_safe, d0, k, u_max=u_max)
    assert np.all(np.isfinite(u)) and u.max() == u_max
    textbook = textbook_khatib(rho, h_safe, d0, k)
    below = textbook < u_max
    assert np.array_equal(u[below], textbook[below])
    assert np.all(u[~below] == u_max)
    assert np.all(u[np.abs(rho) >= h_safe] == u_max)  # on and beyond the edge: the ceiling
    order = np.argsort(np.abs(rho), kind="stable")
    assert np.all(np.diff(u[order]) >= 0.0)  # non-decreasing in |h_err|
    assert PotentialField("khatib", k=k, h_safe=h_safe, d0=d0, u_max=u_max).maximum == u_max


def test_khatib_default_ceiling_is_the_thesis_form_s_at_the_thesis_gains():
    khatib, thesis = PotentialField("khatib"), PotentialField("thesis")
    assert khatib.u_max == thesis.maximum == pytest.approx(40.816, abs=1e-3)
    assert float(khatib(1e6)) == float(khatib(khatib.h_safe)) == khatib.u_max
    # the ceiling is reached where 1/d - 1/d0 = 1/rho0: 20.6 ft inside the edge
    d_cap = 1.0 / (1.0 / khatib.d0 + 1.0 / thesis.rho0)
    assert float(khatib(khatib.h_safe - d_cap - 0.01)) < khatib.u_max
    assert float(khatib(khatib.h_safe - d_cap + 0.01)) == khatib.u_max


@pytest.mark.parametrize("u_max", [0.0, -1.0, math.inf, math.nan])
def test_khatib_ceiling_must_be_finite_and_positive(u_max):
    with pytest.raises(ValueError, match="u_max="):
        PotentialField("khatib", u_max=u_max)


def test_potential_field_dispatches_and_validates():
    assert PotentialField()(70.0) == pytest.approx(thesis_field(70.0))
    khatib = PotentialField("khatib", k=3.0, h_safe=200.0, d0=50.0)
    assert khatib(170.0) == pytest.approx(khatib_field(170.0, 200.0, 50.0, 3.0))
    assert PotentialField().maximum == pytest.approx(40.816, abs=1e-3)
    assert PotentialField.coerce({"form": "khatib", "h_safe": 80.0, "d0": 20.0}).h_safe == 80.0
    with pytest.raises(ValueError, match="'bogus'"):
        PotentialField("bogus")
    with pytest.raises(ValueError, match="-1.0"):
        PotentialField(k=-1.0)
    with pytest.raises(ValueError, match="d0=300.0"):
        PotentialField("khatib", h_safe=100.0, d0=300.0)


def test_wrapper_publishes_apf_and_per_action_field_at_reset_and_step():
    env = PotentialFieldWrapper(StubAltitudeEnv(gain_ft=20.0), lookahead_s=0.4)
    _, info = env.reset(seed=0, options={"h_err_ft": 60.0})
    assert info["apf"] == pytest.approx(float(thesis_field(60.0)))
    # two steps of 20 ft per unit level: levels -1..1 predict 100, 80, 60, 40, 20 ft
    expected = thesis_field(np.array([100.0, 80.0, 60.0, 40.0, 20.0]))
    np.testing.assert_allclose(info["apf_per_action"], expected)
    _, _, _, _, info = env.step(0)  # level -1: climbs to 80 ft
    assert info["h_err_ft"] == 80.0
    assert info["apf"] == pytest.approx(float(thesis_field(80.0)))
    assert info["apf_per_action"].shape == (5,)
    assert info["cost"] == 1.0 and info["termination"] is None


def test_wrapper_without_predictor_publishes_only_apf():
    class NoPredictor(StubAltitudeEnv):
        predict_h_err = None

    env = PotentialFieldWrapper(NoPredictor())
    _, info = env.reset(seed=0)
    assert info["apf"] == 0.0 and "apf_per_action" not in info


def test_wrapper_rejects_bad_arguments_and_missing_h_err():
    with pytest.raises(ValueError, match="lookahead_s=0.0"):
        PotentialFieldWrapper(StubAltitudeEnv(), lookahead_s=0.0)
    with pytest.raises(ValueError, match="field="):
        PotentialFieldWrapper(StubAltitudeEnv(), field=3.0)

    class NoHErr(StubAltitudeEnv):
        def _info(self, termination):
            return {"cost": 0.0, "termination": termination}

    with pytest.raises(KeyError, match="h_err_ft"):
        PotentialFieldWrapper(NoHErr()).reset(seed=0)


def test_wrapper_records_a_json_able_spec_that_rebuilds_it():
    env = PotentialFieldWrapper(StubAltitudeEnv(), field=PotentialField("khatib"), lookahead_s=2.0)
    kwargs = json.loads(json.dumps(env._saved_kwargs))
    rebuilt = PotentialFieldWrapper(StubAltitudeEnv(), **kwargs)
    assert rebuilt.field == env.field and rebuilt.lookahead_s == 2.0


def test_default_lookahead_separates_the_f16_levels_where_one_step_does_not():
    from envs.f16 import F16PitchTrackEnv
    from envs.wrappers import DEFAULT_LOOKAHEAD_S

    base = F16PitchTrackEnv(backend="lti-thesis")
    env = PotentialFieldWrapper(base)
    assert env.lookahead_s == DEFAULT_LOOKAHEAD_S
    _, info = env.reset(seed=0)
    one_step = base.predict_h_err(base.task.dt)
    lookahead = base.predict_h_err(DEFAULT_LOOKAHEAD_S)
    assert np.ptp(one_step) < 0.1
    assert 20.0 < np.ptp(lookahead) < 100.0
    # nose-down levels predict lower altitudes
    assert np.all(np.diff(lookahead) < 0.0)
    np.testing.assert_allclose(info["apf_per_action"], thesis_field(lookahead))
