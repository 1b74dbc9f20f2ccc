import numpy as np

from aircraft import StateIndex, thesis_model
from aircraft.linearise import linearise

from ..conftest import NOMINAL, VALIDATION


def test_alpha_row_agrees_with_the_thesis_within_one_percent():
    jsb = linearise(NOMINAL, "direct").A[StateIndex.ALPHA]
    thesis = thesis_model("nominal").A[StateIndex.ALPHA]
    assert np.max(np.abs(jsb - thesis)) <= 0.01 * np.max(np.abs(thesis))
    for col in (StateIndex.ALPHA, StateIndex.Q):
        assert abs(jsb[col] - thesis[col]) <= 0.01 * abs(thesis[col])


def test_short_period_is_stable_in_every_mode():
    for condition in (NOMINAL, VALIDATION):
        for mode in ("direct", "fbw"):
            ev = linearise(condition, mode).eigenvalues
            fastest = ev[np.argsort(np.abs(ev))[-2:]]
            assert np.all(fastest.real < 0), (condition, mode, ev)


def test_elevator_column_is_per_degree_and_pitches_nose_down():
    model = linearise(NOMINAL, "direct")
    assert -0.32 < model.B[StateIndex.Q] < -0.25  # thesis -0.314, JSBSim about -0.284
    assert model.trim.condition == NOMINAL


def test_fbw_adds_pitch_damping():
    direct = linearise(NOMINAL, "direct").A[StateIndex.Q, StateIndex.Q]
    fbw = linearise(NOMINAL, "fbw").A[StateIndex.Q, StateIndex.Q]
    assert fbw < 5 * direct < 0
