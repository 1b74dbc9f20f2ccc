"""Disturbances on both backends: seeds, the Dryden spectrum, the 1-cos gust, still air.

The spectral margins were measured first (900 ft/s, 20 000 ft, moderate): over six groups
of three 58 s JSBSim records, sigma_w / target was 0.90-1.14 and the 1-4 Hz band of the
Welch spectrum relative to the Dryden form 0.97-1.14, against 1.30-1.54 for JSBSim's
first-order ``turb-type = 3``; the 0.3-1 Hz band 0.78-1.07. The linear backends' filter
over 300 s records: sigma 0.95-1.07, bands 0.84-1.17.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal

from aircraft import make_aircraft
from aircraft.disturbances import (
    TURBULENCE_LEVELS,
    Disturbances,
    DrydenFilter,
    Gust,
    dryden_w_psd,
    gust_alpha_column,
    turbulence_scales,
)
from aircraft.lti import LTIAircraft, thesis_model

VT, H = 900.0, 20000.0
RATE = 120.0


def band_ratios(records: list[np.ndarray], sigma: float, length: float,
                bands: tuple[tuple[float, float], ...]) -> list[float]:
    """Mean Welch PSD over each band, relative to the Dryden form's mean over the same bins."""
    spectra = [scipy.signal.welch(w, fs=RATE, nperseg=2048) for w in records]
    f = spectra[0][0]
    psd = np.mean([p for _, p in spectra], axis=0)
    target = dryden_w_psd(f, sigma, length, VT)
    ratios = []
    for lo, hi in bands:
        m = (f >= lo) & (f < hi)
        ratios.append(float(psd[m].mean() / target[m].mean()))
    return ratios


def jsbsim_up_wind(level: str, seed: int, seconds: float) -> np.ndarray:
    """JSBSim's vertical air velocity (ft/s, up) each frame of a fixed-stick flight."""
    plane = make_aircraft("jsbsim", (VT, H), dt=1 / RATE, disturbances=Disturbances(level))
    plane.reset(seed=seed)
    w = np.empty(round(seconds * RATE))
    for k in range(w.size):
        plane.step(0.0)
        w[k] = -plane.fdm["atmosphere/total-wind-down-fps"]  # type: ignore[attr-defined]
    return w


def test_levels_follow_the_probabilities_of_exceedance():
    assert {name: lvl.exceedance for name, lvl in TURBULENCE_LEVELS.items()} == {
        "light": 1e-2, "moderate": 1e-3, "severe": 1e-5}
    assert [lvl.severity for lvl in TURBULENCE_LEVELS.values()] == [3, 4, 6]
    sig = [turbulence_scales(name, H)[0] for name in TURBULENCE_LEVELS]
    assert sig == pytest.approx([3.65, 7.3, 21.05])
    assert turbulence_scales("light", 500.0) == pytest.approx((0.1 * 15 * 1.68781, 500.0),
                                                              rel=1e-4)


def test_jsbsim_turbulence_matches_the_dryden_spectrum():
    sigma, length = turbulence_scales("moderate", H)
    records = [jsbsim_up_wind("moderate", seed, 60.0)[240:] for seed in range(3)]
    measured = math.sqrt(np.mean([w.var() for w in records]))
    assert measured == pytest.approx(sigma, rel=0.25)
    mid, high = band_ratios(records, sigma, length, ((0.3, 1.0), (1.0, 4.0)))
    assert 0.6 < mid < 1.5
    assert 0.8 < high < 1.25  # the first-order model (turb-type 3) measured 1.30-1.54


def test_lti_dryden_filter_matches_its_spectrum():
    sigma, length = turbulence_scales("moderate", H)
    records = [DrydenFilter(sigma, length, VT, 1 / RATE, np.random.default_rng(s))
               .advance(round(300 * RATE))[240:] for s in range(4)]
    measured = math.sqrt(np.mean([w.var() for w in records]))
    assert measured == pytest.approx(sigma, rel=0.1)
    for ratio in band_ratios(records, sigma, length, ((0.05, 0.3), (0.3, 1.0), (1.0, 4.0))):
        assert 0.8 < ratio < 1.25


def test_dryden_psd_integrates_to_the_variance():
    f = np.linspace(0.0, 2000.0, 2_000_001)
    assert np.trapezoid(dryden_w_psd(f, 7.3, 1750.0, VT), f) == pytest.approx(7.3**2, rel=1e-3)


@pytest.mark.parametrize("backend", ["jsbsim", "lti-thesis"])
def test_same_seed_same_turbulent_flight_other_seed_other(backend):
    def fly(seed: int, turbulence: str = "moderate") -> np.ndarray:
        plane = make_aircraft(backend, (VT, H), disturbances=Disturbances(turbulence))
        plane.reset(np.zeros(5), seed=seed)
        return np.array([plane.step(0.1).state[0] for _ in range(25)])

    first = fly(3)
    np.testing.assert_array_equal(first, fly(3))
    assert np.abs(first - fly(4)).max() > 1e-3
    assert np.abs(first - fly(3, "none")).max() > 1e-3
    assert np.all(fly(3, "none") == fly(4, "none"))  # still air ignores the seed


def test_the_air_does_not_depend_on_the_agent():
    """The same seed gives the same air under other inputs: exactly on a linear model (its
    turbulence response adds to the calm one), on JSBSim up to the airspeed and altitude
    the standard's sigma and tau follow (measured: 0.66 of 17.8 ft/s over 10 s)."""
    def lti(u: float, turbulence: str) -> np.ndarray:
        plane = make_aircraft("lti-thesis", (VT, H), disturbances=Disturbances(turbulence))
        plane.reset(np.zeros(5), seed=2)
        return np.array([plane.step(u).state[0] for _ in range(50)])

    response_up = lti(0.5, "moderate") - lti(0.5, "none")
    response_down = lti(-0.5, "moderate") - lti(-0.5, "none")
    np.testing.assert_allclose(response_up, response_down, rtol=0, atol=1e-9)

    def jsbsim_wind(u: float, seed: int) -> np.ndarray:
        plane = make_aircraft("jsbsim", (VT, H), disturbances=Disturbances("moderate"))
        plane.reset(np.zeros(5), seed=seed)
        wind = []
        for _ in range(50):
            plane.step(u)
            wind.append(plane.fdm["atmosphere/total-wind-down-fps"])  # type: ignore[attr-defined]
        return np.array(wind)

    up, down, other = jsbsim_wind(0.5, 2), jsbsim_wind(-0.5, 2), jsbsim_wind(0.5, 3)
    peak = np.abs(up).max()
    assert np.abs(up - down).max() < 0.08 * peak
    assert np.abs(up - other).max() > 0.3 * peak


def test_jsbsim_gust_has_the_one_minus_cosine_shape():
    gust = Gust(20.0, onset_s=0.4, length_ft=450.0)
    plane = make_aircraft("jsbsim", (VT, H), dt=1 / RATE, disturbances=Disturbances(gust=gust))
    plane.reset(seed=0)
    up = []
    for _ in range(150):
        plane.step(0.0)
        up.append(-plane.fdm["atmosphere/total-wind-down-fps"])  # type: ignore[attr-defined]
    t = np.arange(150) / RATE  # frame k evaluates the wind at its start, t = k / RATE
    expected = gust.up_fps(t, VT)
    # JSBSim 1.3.3 ends the gust one frame early: its last frame (0.27 % of the peak) is 0
    last = int(np.flatnonzero(expected)[-1])
    assert up[last] == 0.0 and expected[last] < 0.003 * 20.0
    expected[last] = 0.0
    np.testing.assert_allclose(up, expected, atol=1e-9)
    assert max(up) == pytest.approx(20.0, abs=0.01)
    assert gust.up_fps([0.39, 0.4, 0.65, 0.9, 0.91], VT).tolist() == pytest.approx(
        [0.0, 0.0, 20.0, 0.0, 0.0], abs=1e-9)


def test_gust_response_agrees_between_jsbsim_and_its_linearisation():
    """An updraft raises the air-relative alpha; the stable airframe weathercocks nose-down.

    Measured (deg, deg/s): JSBSim's alpha peaks at 0.83 and q at -1.38, ``lti-jsbsim`` at
    0.87 and -1.37, the traces within 0.13 of each other over 2 s.
    """
    gust = Gust(20.0, onset_s=0.2, duration_s=0.6)
    traces = {}
    for backend in ("jsbsim", "lti-thesis", "lti-jsbsim"):
        plane = make_aircraft(backend, (VT, H), disturbances=Disturbances(gust=gust))
        plane.reset(np.zeros(5), seed=0)
        states = np.array([plane.step(0.0).state[0] for _ in range(10)])
        traces[backend] = np.degrees(states[:, [1, 3]])
    for alpha_q in traces.values():
        assert 0.4 < alpha_q[:, 0].max() < 20 / VT * 180 / math.pi  # alpha_g peaks at 1.27
        assert alpha_q[:, 1].min() < -0.5  # nose-down first
        assert alpha_q[:, 1].argmin() < alpha_q[:, 1].argmax()
    np.testing.assert_allclose(traces["lti-jsbsim"], traces["jsbsim"], atol=0.15)


def test_jsbsim_flown_through_the_linear_backends_gust_sequence_agrees_with_it():
    """The vertical Dryden sequence of ``lti-jsbsim``, fed to JSBSim frame by frame as a
    vertical wind, gives the same short-period response: this checks how the gust enters
    the linear model. Measured over 20 s (seed 0, moderate): alpha RMS 0.35 deg and q RMS
    0.80 deg/s; their differences' RMS 0.056 deg (16 %) and 0.036 deg/s (5 %)."""
    sigma, length = turbulence_scales("moderate", H)
    linear = make_aircraft("lti-jsbsim", (VT, H), disturbances=Disturbances("moderate"))
    linear.reset(np.zeros(5), seed=0)
    expected = np.degrees([linear.step(0.0).state[0, [1, 3]] for _ in range(100)])
    stream = np.random.SeedSequence(0, spawn_key=(1,))  # the linear backend's stream
    up = DrydenFilter(sigma, length, VT, 1 / RATE, np.random.default_rng(stream)).advance(
        round(20 * RATE))
    plane = make_aircraft("jsbsim", (VT, H), dt=1 / RATE)
    plane.reset(np.zeros(5), seed=0)
    flown = []
    for k, w in enumerate(up):
        plane.fdm["atmosphere/gust-down-fps"] = -w  # type: ignore[attr-defined]
        state = plane.step(0.0).state[0]
        if k % 24 == 23:
            flown.append(np.degrees(state[[1, 3]]))
    difference = np.array(flown) - expected
    rms = np.sqrt((expected**2).mean(axis=0))
    assert np.all(rms > [0.1, 0.2])
    assert np.all(np.sqrt((difference**2).mean(axis=0)) < 0.2 * rms)


def test_a_rising_air_mass_carries_the_trimmed_aircraft_with_it():
    """Galilean invariance: in air rising at w, the still-air trim flown relative to the air
    (ground-relative alpha -w/V, path climbing at w) is an equilibrium but for the climb."""
    for model in (thesis_model("nominal"), thesis_model("validation-corrected")):
        v = model.trim.condition.vt_fps
        alpha_g = 10.0 / v
        x = np.array([0.0, -alpha_g, 0.0, 0.0, 0.0])
        x_dot = model.A @ x + gust_alpha_column(model.A) * alpha_g
        np.testing.assert_allclose(x_dot[:4], 0.0, atol=1e-12)
        assert x_dot[4] == pytest.approx(10.0)  # h_dot = w


def test_still_air_is_bit_identical_to_no_disturbances():
    model = thesis_model("nominal")
    plain, still = LTIAircraft(model), LTIAircraft(model, disturbances=Disturbances())
    x0 = np.array([1.0, 0.01, -0.01, 0.002, 20.0])
    plain.reset(x0)
    still.reset(x0, seed=5)
    for u in (0.3, -0.2, 0.0):
        np.testing.assert_array_equal(plain.step(u).state, still.step(u).state)


@pytest.mark.parametrize("bad, match", [
    ({"turbulence": "extreme"}, "turbulence='extreme'"),
    ({"gust": {"amplitude_fps": 5.0}}, "exactly one"),
])
def test_malformed_disturbances_are_refused(bad, match):
    with pytest.raises(ValueError, match=match):
        Disturbances(bad.get("turbulence", "none"), Gust.from_value(bad.get("gust")))


def test_gust_onset_must_fall_on_an_agent_step():
    with pytest.raises(ValueError, match="whole number"):
        make_aircraft("jsbsim", (VT, H), disturbances=Disturbances(
            gust=Gust(5.0, onset_s=0.3, duration_s=1.0)))
    with pytest.raises(ValueError, match="one at a time"):
        make_aircraft("lti-thesis", (VT, H), batch_size=2,
                      disturbances=Disturbances("light"))


def _fly_rms(flights: list[np.ndarray]) -> np.ndarray:
    """RMS of alpha (deg), q (deg/s) and h (ft) about their means over fixed-stick flights."""
    x = np.concatenate([f[10:] for f in flights])  # the first 2 s: turbulence building up
    return np.array([np.degrees(x[:, 1]).std(), np.degrees(x[:, 3]).std(), x[:, 4].std()])


@pytest.mark.slow
def test_turbulence_response_of_jsbsim_and_its_linearisation(capsys):
    """The README's numbers: 900 ft/s, 20 000 ft, moderate, fixed stick, 5 seeds x 60 s.

    ``pytest -m slow -s tests/aircraft/test_disturbances.py -k response_of`` prints them.
    """
    sigma, length = turbulence_scales("moderate", H)
    rows = {}
    for backend in ("jsbsim", "lti-jsbsim", "lti-thesis"):
        plane = make_aircraft(backend, (VT, H), disturbances=Disturbances("moderate"))
        flights = []
        for seed in range(5):
            plane.reset(np.zeros(5), seed=seed)
            flights.append(np.array([plane.step(0.0).state[0] for _ in range(300)]))
        rows[backend] = _fly_rms(flights)
    vertical = make_aircraft("jsbsim", (VT, H), dt=1 / RATE)
    flights = []
    for seed in range(5):  # JSBSim in the linear backends' own vertical gust sequence
        stream = np.random.SeedSequence(seed, spawn_key=(1,))
        up = DrydenFilter(sigma, length, VT, 1 / RATE, np.random.default_rng(stream)).advance(
            round(60 * RATE))
        vertical.reset(np.zeros(5), seed=seed)
        states = []
        for k, w in enumerate(up):
            vertical.fdm["atmosphere/gust-down-fps"] = -w  # type: ignore[attr-defined]
            state = vertical.step(0.0).state[0]
            if k % 24 == 23:
                states.append(state)
        flights.append(np.array(states))
    rows["jsbsim, vertical only"] = _fly_rms(flights)
    with capsys.disabled():
        for name, (alpha, q, h) in rows.items():
            print(f"\n{name:>22}: alpha {alpha:.2f} deg, q {q:.2f} deg/s, h {h:.0f} ft", end="")
        print()
    np.testing.assert_allclose(rows["lti-jsbsim"][:2], rows["jsbsim, vertical only"][:2],
                               rtol=0.1)
    assert rows["jsbsim"][0] > rows["jsbsim, vertical only"][0]  # u, v, p, q gusts add
