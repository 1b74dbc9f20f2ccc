import numpy as np
import pytest

from aircraft import (
    LTIAircraft,
    TrimCondition,
    UnknownConditionError,
    discretise_zoh,
    thesis_model,
    thesis_model_for,
)


def rk4_trajectory(A, B, x0, u_of_step, dt, n_steps, substeps=200):
    """Fine-step RK4 of x_dot = A x + B u with u held over each dt (the ZOH assumption)."""
    h = dt / substeps
    x = x0.copy()
    out = []
    for k in range(n_steps):
        u = u_of_step(k)

        def f(y, u=u):
            return A @ y + B * u

        for _ in range(substeps):
            k1 = f(x)
            k2 = f(x + 0.5 * h * k1)
            k3 = f(x + 0.5 * h * k2)
            k4 = f(x + h * k3)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append(x.copy())
    return np.array(out)


@pytest.mark.parametrize("variant", ["nominal", "validation"])
def test_zoh_matches_fine_rk4_over_100s(variant):
    model = thesis_model(variant)
    dt, n = 0.2, 500
    x0 = np.array([3.0, np.radians(0.5), np.radians(-0.5), np.radians(0.3), 20.0])
    elevator = lambda k: 0.5 * np.sin(0.1 * np.pi * k * dt)  # noqa: E731
    plane = LTIAircraft(model, dt=dt)
    plane.reset(x0)
    zoh = np.array([plane.step(elevator(k)).state[0] for k in range(n)])
    reference = rk4_trajectory(model.A, model.B, x0, elevator, dt, n)
    scale = np.maximum(1.0, np.abs(reference).max(axis=0))
    assert np.max(np.abs(zoh - reference) / scale) < 1e-6


def test_zoh_is_not_euler():
    """Regression guard: an Euler discretisation differs visibly at dt = 0.2 s."""
    model = thesis_model("nominal")
    Ad, _ = discretise_zoh(model.A, model.B, 0.2)
    euler = np.eye(5) + model.A * 0.2
    assert np.max(np.abs(Ad - euler)) > 1e-2


def test_batch_equals_single_aircraft():
    model = thesis_model("nominal")
    rng = np.random.default_rng(0)
    x0 = rng.normal(size=(7, 5)) * [5, 0.01, 0.01, 0.01, 50]
    inputs = rng.uniform(-0.75, 0.75, size=(50, 7))
    batch = LTIAircraft(model, batch_size=7)
    batch.reset(x0)
    batch_states = np.array([batch.step(u).state for u in inputs])
    for i in range(7):
        single = LTIAircraft(model)
        single.reset(x0[i])
        states = np.array([single.step(u[i]).state[0] for u in inputs])
        np.testing.assert_array_equal(states, batch_states[:, i])


def test_thesis_models_stored_as_published():
    nominal, validation = thesis_model("nominal"), thesis_model("validation")
    assert nominal.A[0, 1] == 37.06 and nominal.A[3, 1] == -4.276
    assert validation.A[4].tolist() == [0.0, -900.0, 900.0, 0.0, 0.0]  # the published quirk
    np.testing.assert_array_equal(validation.B, nominal.B)  # B copied, as published
    assert any("900" in q for q in validation.quirks)
    corrected = thesis_model_for(TrimCondition(500, 10000), corrected=True)
    assert corrected.A[4].tolist() == [0.0, -500.0, 500.0, 0.0, 0.0]
    np.testing.assert_array_equal(corrected.A[:4], validation.A[:4])


def test_thesis_short_period_is_stable():
    ev = thesis_model("nominal").eigenvalues
    short_period = ev[np.abs(ev.imag) > 1.0]
    np.testing.assert_allclose(short_period, [-1.146 - 2.009j, -1.146 + 2.009j], atol=2e-3)


def test_unknown_thesis_condition_names_it():
    with pytest.raises(UnknownConditionError, match="700 ft/s @ 15000 ft"):
        thesis_model_for(TrimCondition(700, 15000))


@pytest.mark.parametrize("dt", [0.0, -0.2, float("nan")])
def test_non_positive_dt_rejected(dt):
    with pytest.raises(ValueError, match="dt="):
        LTIAircraft(thesis_model("nominal"), dt=dt)


def test_deviation_shape_checked():
    plane = LTIAircraft(thesis_model("nominal"), batch_size=2)
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        plane.reset(np.zeros(3))
