import math

import numpy as np
import pytest

from aircraft import (
    BACKENDS,
    DivergenceReason,
    JSBSimF16,
    LateralHold,
    StateIndex,
    TrimCondition,
    TrimFailureError,
    UnknownBackendError,
    jsbsim_trim,
    make_aircraft,
)
from aircraft.jsbsim_model import (
    ALPHA_TABLE_DEG,
    ALTITUDE_RANGE_FT,
    ELEVATOR_ACTUATOR_LAG_RAD_S,
    ELEVATOR_ACTUATOR_RATE_DEG_S,
    ELEVATOR_FULL_SCALE_DEG,
    STICK_LIMITS,
)

from ..conftest import NOMINAL, VALIDATION


@pytest.mark.parametrize("pitch_mode", ["direct", "fbw"])
@pytest.mark.parametrize("condition", [NOMINAL, VALIDATION], ids=str)
def test_trim_holds_for_one_second(condition, pitch_mode):
    plane = JSBSimF16(condition, pitch_mode=pitch_mode)
    plane.reset()
    for _ in range(5):  # 5 x 0.2 s
        state, divergence = plane.step(0.0)
    assert divergence is None
    assert abs(state[0, StateIndex.Q]) < 1e-3
    assert abs(math.degrees(state[0, StateIndex.ALPHA])) < 0.1


#: JSBSim's body accelerations, as FGTrim's axes read them (FGAccelerations' UVWdot, PQRdot).
TRANSLATIONAL = ("accelerations/udot-ft_sec2", "accelerations/vdot-ft_sec2",
                 "accelerations/wdot-ft_sec2")
ROTATIONAL = ("accelerations/pdot-rad_sec2", "accelerations/qdot-rad_sec2",
              "accelerations/rdot-rad_sec2")
#: Body rates (rad/s) and velocities (ft/s), the quantities JSBSim's CheckTrim watches.
BODY_VELOCITIES = ("velocities/p-rad_sec", "velocities/q-rad_sec", "velocities/r-rad_sec",
                   "velocities/u-fps", "velocities/v-fps", "velocities/w-fps")
#: FGTrimAxis's own tolerances: DEFAULT_TOLERANCE = 1e-3 for udot, vdot, wdot (ft/s^2) and a
#: tenth of it for pdot, qdot, rdot (rad/s^2); a trim passes when |state| < tolerance.
FGTRIM_TRANSLATIONAL, FGTRIM_ROTATIONAL = 1e-3, 1e-4
#: JSBSim's CheckTrim.test_trim_on_ground: body velocities within 1e-4 of trim for 1 s.
CHECK_TRIM_TOLERANCE = 1e-4
TRIM_FLIGHT_S = 3.0


def fly_from_trim(condition, pitch_mode, names, seconds=TRIM_FLIGHT_S):
    """The properties ``names`` on every integration frame after a reset to trim, no input.

    Returns ``(start, frames)``: their values at the reset, shape ``(len(names),)``, and
    after each frame, shape ``(frames, len(names))``.
    """
    plane = JSBSimF16(condition, pitch_mode=pitch_mode)
    plane.reset()
    start = np.array([plane.fdm[name] for name in names])
    rows = []
    for _ in range(round(seconds * plane.rate_hz)):
        plane.fdm.run()
        rows.append([plane.fdm[name] for name in names])
    return start, np.array(rows)


def accelerations_at_trim(condition, pitch_mode, seconds=TRIM_FLIGHT_S):
    """|acceleration| on every integration frame after a reset to trim, no input: (frames, 6)."""
    return np.abs(fly_from_trim(condition, pitch_mode, TRANSLATIONAL + ROTATIONAL, seconds)[1])


@pytest.mark.parametrize("pitch_mode", ["direct", "fbw"])
@pytest.mark.parametrize("condition", [NOMINAL, VALIDATION], ids=str)
def test_first_frame_after_reset_meets_fgtrims_translational_tolerance(condition, pitch_mode):
    """What JSBSim's trim accepts, checked on the state every episode starts from."""
    first = accelerations_at_trim(condition, pitch_mode, seconds=1 / 120)[0]
    assert np.all(first[:3] < FGTRIM_TRANSLATIONAL), first[:3]


@pytest.mark.parametrize("pitch_mode", ["direct", "fbw"])
def test_rotational_accelerations_stay_within_fgtrims_tolerance_on_every_frame(pitch_mode):
    """Regression: in fbw the first frame had qdot = 1.13e-4 rad/s^2, from the g-load
    integrator that a new model's first initial-condition pass leaves behind."""
    rows = accelerations_at_trim(NOMINAL, pitch_mode)
    assert np.all(rows[:, 3:] < FGTRIM_ROTATIONAL), rows[:, 3:].max(axis=0)


@pytest.mark.parametrize("pitch_mode", ["direct", "fbw"])
@pytest.mark.parametrize("condition", [NOMINAL, VALIDATION], ids=str)
def test_body_accelerations_stay_within_1e_4_on_every_frame_at_trim(condition, pitch_mode):
    """The strict check: all six accelerations below 1e-4 for 3 s at trim, no input.

    Regression: FGTrim's answer left udot 1e-4..5e-4 ft/s^2 on the first frame, growing to
    4.4e-3 in 3 s as the round Earth's horizon turned away from a path trimmed tangent to
    it, and wdot up to 5.5e-3 in fbw. (Measured after the refinement: the first axis to
    reach 1e-4 is vdot at 18 s at 900 ft/s, from the Coriolis force without a lateral hold.)
    """
    rows = accelerations_at_trim(condition, pitch_mode)
    assert np.all(rows < 1e-4), rows.max(axis=0)


@pytest.mark.parametrize("pitch_mode", ["direct", "fbw"])
@pytest.mark.parametrize("condition", [NOMINAL, VALIDATION], ids=str)
def test_body_velocities_stay_within_1e_4_of_the_start_for_one_second(condition, pitch_mode):
    """JSBSim's CheckTrim, in flight: p, q, r, u, v, w within 1e-4 of their start for 1 s."""
    start, rows = fly_from_trim(condition, pitch_mode, BODY_VELOCITIES, seconds=1.0)
    excursion = np.abs(rows - start).max(axis=0)
    assert np.all(excursion < CHECK_TRIM_TOLERANCE), dict(
        zip(BODY_VELOCITIES, excursion, strict=True))


@pytest.mark.parametrize("condition", [NOMINAL, VALIDATION], ids=str)
def test_level_flight_holds_pitch_and_altitude_over_the_round_earth(condition):
    """Regression: trimmed with q = 0, the aircraft kept its attitude relative to the Earth
    while the horizon turned under it, and theta drifted by V / R (4.3e-5 rad/s)."""
    start, rows = fly_from_trim(condition, "direct",
                                ("attitude/theta-rad", "position/h-sl-ft"), seconds=3.0)
    theta_drift, climb = np.abs(rows - start).max(axis=0)
    assert theta_drift < 1e-7 and climb < 1e-3, (theta_drift, climb)


def test_a_trim_that_does_not_refine_names_the_condition_and_the_residual(monkeypatch):
    monkeypatch.setattr(jsbsim_trim, "_SOLVED_TRIMS", {})  # trim again, even if solved before
    monkeypatch.setattr(jsbsim_trim, "_TRIM_TOLERANCE", 0.0)
    with pytest.raises(TrimFailureError,
                       match=r"700 ft/s @ 15000 ft \(direct.*accelerations/[\w-]+=.*below 0"):
        JSBSimF16(TrimCondition(700.0, 15000.0))


def test_trim_values_match_the_measured_reference():
    """The SPEC's JSBSim 1.3.3 trim table, as a guard against a wrong IC or mode.

    The table is FGTrim's; level flight over the round Earth needs 0.12 % less lift, which
    takes 0.0024 deg off the nominal alpha (0.0017 deg off the validation one), hence the
    wider alpha tolerance.
    """
    nominal = JSBSimF16(NOMINAL).trim.as_row()
    validation = JSBSimF16(VALIDATION).trim.as_row()
    assert nominal["alpha_deg"] == pytest.approx(0.461, abs=3e-3)
    assert nominal["elevator_deg"] == pytest.approx(-1.184, abs=2e-3)
    assert nominal["throttle"] == pytest.approx(0.466, abs=2e-3)
    assert validation["alpha_deg"] == pytest.approx(3.251, abs=3e-3)
    assert validation["theta_deg"] == pytest.approx(validation["alpha_deg"], abs=1e-6)


def test_trim_is_cached_until_the_condition_changes(jsbsim_nominal):
    before = jsbsim_nominal._controls
    jsbsim_nominal.set_condition(NOMINAL)
    assert jsbsim_nominal._controls is before
    jsbsim_nominal.set_condition(VALIDATION)
    assert jsbsim_nominal.trim.condition == VALIDATION
    jsbsim_nominal.set_condition(NOMINAL)


def test_impossible_trim_names_the_condition():
    with pytest.raises(TrimFailureError, match="100 ft/s @ 45000 ft"):
        JSBSimF16(TrimCondition(100.0, 45000.0))


def test_unknown_backend_lists_the_known_ones():
    with pytest.raises(UnknownBackendError, match="'xplane'.*lti-thesis, lti-jsbsim, jsbsim"):
        make_aircraft("xplane", NOMINAL)
    assert BACKENDS == ("lti-thesis", "lti-jsbsim", "jsbsim")


@pytest.mark.parametrize("dt", [0.0, -1.0, 0.201])
def test_bad_dt_rejected(dt):
    with pytest.raises(ValueError, match="dt="):
        JSBSimF16(NOMINAL, dt=dt)


def test_elevator_command_respects_the_stick_clip(jsbsim_nominal):
    jsbsim_nominal.reset()
    jsbsim_nominal.step(40.0)
    trim_stick = jsbsim_nominal._controls.pitch_trim_norm
    expected = (STICK_LIMITS[1] - trim_stick) * ELEVATOR_FULL_SCALE_DEG
    assert jsbsim_nominal.elevator_cmd_deg == pytest.approx(expected)
    assert jsbsim_nominal.elevator_cmd_deg < 40.0
    jsbsim_nominal.reset()


def test_positive_elevator_pitches_nose_down(jsbsim_nominal):
    jsbsim_nominal.reset()
    state, _ = jsbsim_nominal.step(1.0)
    assert state[0, StateIndex.Q] < 0
    jsbsim_nominal.reset()


def fly(plane, seconds, elevator=lambda t: 0.0):
    bank = []
    for k in range(round(seconds / plane.dt)):
        _, divergence = plane.step(elevator(k * plane.dt))
        bank.append(abs(plane.bank_deg))
        if divergence is not None:
            break
    return np.array(bank), divergence


def test_lateral_hold_keeps_wings_level_for_100s():
    """Why the hold exists: with fbw-override the roll law is bypassed and the F-16 spirals.

    Under the task's own kind of input (a 20 s-period elevator sine) the free aircraft banks
    past 100 deg and is lost before 100 s; held, it stays wings-level.
    """
    def sine(t):
        return 0.5 * math.sin(0.1 * math.pi * t)

    held = JSBSimF16(NOMINAL)
    held.reset()
    bank, divergence = fly(held, 100.0, sine)
    assert divergence is None and bank.max() < 1.0

    free = JSBSimF16(NOMINAL, lateral_hold=LateralHold(enabled=False))
    free.reset()
    bank, _ = fly(free, 100.0, sine)
    assert np.nanmax(bank) > 10.0


@pytest.mark.parametrize("rate_hz", [120.0, 60.0])
@pytest.mark.parametrize("pitch_mode", ["direct", "fbw"])
def test_lateral_hold_in_jsbsim_flies_as_the_python_loop_did(pitch_mode, rate_hz):
    """The hold moved from a Python loop into a JSBSim system: the trajectory is bit-identical.

    The reference is that loop: an aircraft without the hold, stepped one integration frame
    at a time, its aileron set from the state before each frame. The gains are not the
    defaults, so the test also sees that the system reads the ones it is given.
    """
    hold = LateralHold(k_phi=3.0, k_p=0.7)
    start = np.array([2.0, 0.01, -0.01, 0.005, 30.0])

    def elevator(k):
        return 0.5 * math.sin(0.3 * k) + 0.3 * math.sin(0.07 * k)

    held = JSBSimF16(NOMINAL, rate_hz=rate_hz, pitch_mode=pitch_mode, lateral_hold=hold)
    held.reset(start, seed=3)
    in_jsbsim = [(held.step(elevator(k)).state[0], held.bank_deg) for k in range(150)]

    frames = JSBSimF16(NOMINAL, dt=1.0 / rate_hz, rate_hz=rate_hz, pitch_mode=pitch_mode,
                       lateral_hold=LateralHold(enabled=False))
    frames.reset(start, seed=3)
    in_python = []
    for k in range(150):
        for _ in range(held.substeps):
            frames.fdm["fcs/aileron-cmd-norm"] = (-hold.k_phi * frames.fdm["attitude/phi-rad"]
                                                 - hold.k_p * frames.fdm["velocities/p-rad_sec"])
            state = frames.step(elevator(k)).state[0]
        in_python.append((state, frames.bank_deg))
    for (a, bank_a), (b, bank_b) in zip(in_jsbsim, in_python, strict=True):
        np.testing.assert_array_equal(a, b)
        assert bank_a == bank_b
    assert held.fdm["fcs/aileron-cmd-norm"] != 0.0  # the system did command the aileron
    assert held.fdm["fcs/aileron-cmd-norm"] == held.fdm["flightbench/lateral-hold/aileron-cmd-norm"]


def step_response(actuator, command_deg, rate_hz=120.0, seconds=0.5):
    """Elevator position (deg) at trim and on every frame after a step of ``command_deg``."""
    plane = JSBSimF16(NOMINAL, dt=1.0 / rate_hz, rate_hz=rate_hz, actuator=actuator)
    plane.reset()
    positions = [plane.fdm["fcs/elevator-pos-deg"]]
    for _ in range(round(seconds * rate_hz)):
        plane.step(command_deg)  # one frame a step
        positions.append(plane.fdm["fcs/elevator-pos-deg"])
    return np.array(positions)


@pytest.mark.parametrize("rate_hz", [120.0, 60.0])
def test_flight_controls_run_at_the_integration_rate(rate_hz):
    """Regression: set after loading, the rate did not reach the flight-control components,
    and at 60 Hz the elevator moved at half its 166.5 deg/s rate limit (0.3 s, -1 to +1)."""
    rates = np.abs(np.diff(step_response(False, -10.0, rate_hz, seconds=0.2))) * rate_hz
    assert rates.max() == pytest.approx(2.0 / 0.3 * ELEVATOR_FULL_SCALE_DEG, rel=1e-6)


@pytest.mark.parametrize("rate_hz", [120.0, 60.0])
def test_actuator_limits_the_surface_rate_to_the_f16s(rate_hz):
    """A 10 deg step: the F-16's stabilator servo (``actuator=True``) moves the surface at its
    60 deg/s limit (the model's own moves it at 166.5, tested above) and ends at the command."""
    positions = step_response(True, -10.0, rate_hz)
    rates = np.abs(np.diff(positions)) * rate_hz
    assert rates.max() == pytest.approx(ELEVATOR_ACTUATOR_RATE_DEG_S, rel=1e-6)
    assert positions[-1] - positions[0] == pytest.approx(-10.0, abs=1e-3)


def test_actuator_lags_a_small_step_by_its_time_constant():
    """Below the rate limit the servo is a first-order lag of 20.2 rad/s: what is left of a
    0.5 deg step shrinks by exp(-20.2 dt) a frame. Without it the surface follows in a frame."""
    positions = step_response(True, 0.5)
    left = 1.0 - (positions - positions[0]) / 0.5
    np.testing.assert_allclose(left[2:12] / left[1:11],
                               math.exp(-ELEVATOR_ACTUATOR_LAG_RAD_S / 120.0), rtol=1e-3)
    direct = step_response(False, 0.5)
    assert direct[1] - direct[0] == pytest.approx(0.5, rel=1e-9)


def test_actuator_is_refused_in_fbw_and_off_by_default():
    with pytest.raises(ValueError, match="actuator=True with pitch_mode='fbw'"):
        JSBSimF16(NOMINAL, pitch_mode="fbw", actuator=True)
    assert JSBSimF16(NOMINAL).actuator is False


def test_same_seed_and_inputs_are_bit_identical():
    def trajectory(plane, seed):
        plane.reset(np.array([2.0, 0.01, -0.01, 0.005, 30.0]), seed=seed)
        return np.array([plane.step(0.5 * math.sin(0.3 * k)).state[0] for k in range(60)])

    first, second = JSBSimF16(NOMINAL), JSBSimF16(NOMINAL)
    a = trajectory(first, 7)
    b = trajectory(second, 7)
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("pitch_mode", ["direct", "fbw"])
def test_reset_forgets_the_previous_episode(pitch_mode):
    """Regression: run_ic alone kept fuel burn, FCS integrators and one-frame-old accelerations.

    Before the fix a reused aircraft drifted from a fresh one by about 2 ft within 12 s.
    """
    def trajectory(plane):
        plane.reset(np.array([2.0, 0.01, -0.01, 0.005, 30.0]), seed=3)
        return np.array([plane.step(0.5 * math.sin(0.3 * k)).state[0] for k in range(60)])

    fresh = trajectory(JSBSimF16(NOMINAL, pitch_mode=pitch_mode))
    used = JSBSimF16(NOMINAL, pitch_mode=pitch_mode)
    for k in range(300):
        used.step(0.7 * math.sin(0.05 * k))
    np.testing.assert_array_equal(trajectory(used), fresh)


def test_ground_contact_is_a_typed_event_not_a_crash():
    plane = JSBSimF16(TrimCondition(600.0, 1000.0))
    plane.reset(np.array([0.0, 0.0, np.radians(-3.0), 0.0, -950.0]))  # 50 ft up, descending
    divergence = None
    for _ in range(100):
        state, divergence = plane.step(0.0)
        if divergence is not None:
            break
    assert divergence is not None and divergence.reason is DivergenceReason.GROUND_CONTACT
    assert np.all(np.isfinite(state))
    frozen, again = plane.step(0.0)
    assert again is divergence
    np.testing.assert_array_equal(frozen, state)
    plane.reset()
    assert plane.step(0.0).divergence is None


def _tracking_episode(plane, seed=3, steps=300):
    plane.reset(np.array([2.0, 0.01, -0.01, 0.005, 30.0]), seed=seed)
    return np.array([plane.step(0.5 * math.sin(0.3 * k)).state[0] for k in range(steps)])


@pytest.mark.parametrize("pitch_mode", ["direct", "fbw"])
def test_an_episode_depends_only_on_its_seed_and_inputs(pitch_mode):
    """Regression: the Nth episode of an aircraft differed from a fresh one's first in the
    last bits (1e-14 relative), which broke bit-identical resumes of JSBSim runs.

    The episodes in between start elsewhere and fly hard enough to deploy the leading-edge
    flaps and spool the engine, whose states a re-initialisation of the same model kept.
    """
    first = _tracking_episode(JSBSimF16(NOMINAL, pitch_mode=pitch_mode))
    used = JSBSimF16(NOMINAL, pitch_mode=pitch_mode)
    rng = np.random.default_rng(0)
    for _ in range(4):
        np.testing.assert_array_equal(_tracking_episode(used), first)
        used.reset(rng.uniform(-1, 1, 5) * np.array([5.0, 0.01, 0.01, 0.01, 50.0]))
        for _ in range(300):
            used.step(float(rng.uniform(-2.0, 2.0)))


def test_a_start_below_the_ground_is_ground_contact_at_t0():
    """Regression: flown from below the terrain, the state went NaN and the step reported a
    non-finite state instead of the ground."""
    plane = JSBSimF16(NOMINAL)
    start = plane.reset(np.array([0.0, 0.0, 0.0, 0.0, -25000.0]))
    state, divergence = plane.step(0.0)
    assert divergence is not None and divergence.reason is DivergenceReason.GROUND_CONTACT
    assert divergence.time_s == 0.0
    np.testing.assert_array_equal(state, start)
    assert plane.reset()[0, StateIndex.H] == 0.0 and plane.step(0.0).divergence is None


def test_altitude_above_the_standard_atmosphere_is_refused_or_a_divergence():
    """Regression: above JSBSim's atmosphere tables the model flew on without a check."""
    top = ALTITUDE_RANGE_FT[1]
    with pytest.raises(TrimFailureError, match=f"h_ft=300000.*{top:g} ft"):
        JSBSimF16(TrimCondition(900.0, 300000.0))
    plane = JSBSimF16(NOMINAL)
    plane.reset(np.array([0.0, 0.0, 0.0, 0.0, top + 1000.0 - NOMINAL.h_ft]))
    divergence = plane.step(0.0).divergence
    assert divergence is not None
    assert divergence.reason is DivergenceReason.ALTITUDE_OUT_OF_ATMOSPHERE
    assert divergence.time_s == 0.0
    # Climbing through the top in flight: steeply nose-up just below it.
    plane.reset(np.array([0.0, 0.0, 0.5, 0.0, top - 100.0 - NOMINAL.h_ft]))
    for _ in range(10):
        state, divergence = plane.step(0.0)
        if divergence is not None:
            break
    assert divergence is not None
    assert divergence.reason is DivergenceReason.ALTITUDE_OUT_OF_ATMOSPHERE
    assert divergence.time_s > 0.0 and np.all(np.isfinite(state))


def _readings_on_the_edges():
    """JSBSim readings ``(vt, alpha, theta, q, h, agl, gear_force)`` around every check."""
    alpha_low, alpha_high = (math.radians(v) for v in ALPHA_TABLE_DEG)
    top = ALTITUDE_RANGE_FT[1]
    valid = (900.0, 0.05, 0.05, 0.0, 20000.0, 20000.0, 0.0)
    odd = {
        0: [math.nan, math.inf, -math.inf, 1e308],
        1: [math.nan, math.inf, alpha_low, alpha_high, math.nextafter(alpha_low, -1.0),
            math.nextafter(alpha_high, 1.0), math.nextafter(alpha_high, 0.0)],
        2: [math.nan, -math.inf, 1e308],
        3: [math.nan, math.inf, -1e308],
        4: [math.nan, math.inf, -math.inf, top, math.nextafter(top, math.inf), -1e308],
        5: [0.0, -1.0, math.nan, 1e-300],
        6: [1.0, -1e-300, math.nan],
    }
    yield valid
    for index, values in odd.items():
        for value in values:
            yield valid[:index] + (value,) + valid[index + 1:]
    yield (1e308, 0.05, 1e308, 1e308, 20000.0, 20000.0, 0.0)  # finite, but the sum overflows


def test_the_steps_quick_validity_test_agrees_with_the_full_checks():
    """The step clears a valid state with one conservative test and sends every other one
    through ``_check``; on readings at and around each limit (NaN, infinities, the alpha
    table's ends, the atmosphere's top, ground contact, an overflowing sum) the step must
    report exactly what the full checks report, and the last valid state after a divergence.
    """
    plane = JSBSimF16(NOMINAL)
    for readings in _readings_on_the_edges():
        plane.reset()
        plane._hot = plane._hot._replace(compiled=None)  # the Python loop (test_jsbsim_frames)
        before = plane.step(0.0).state
        state, agl, gear_force = readings[:5], readings[5], readings[6]
        plane._hot = plane._hot._replace(
            run=lambda: True, state_readers=tuple((lambda v=v: v) for v in state),
            read_agl=lambda agl=agl: agl, read_gear_force=lambda g=gear_force: g)
        plane._nodes = plane._nodes._replace(agl=_Reading(agl), gear_force=_Reading(gear_force))
        expected = plane._check(list(state))
        result = plane.step(0.0)
        if expected is None:
            assert result.divergence is None, readings
            trim = plane._controls.trim_readings
            np.testing.assert_array_equal(
                result.state[0], [value - t for value, t in zip(state, trim, strict=True)])
        else:
            assert result.divergence is not None, readings
            assert result.divergence.reason is expected.reason, readings
            np.testing.assert_array_equal(result.state, before)


class _Reading:
    """A stand-in property node that always reads ``value``."""

    def __init__(self, value: float) -> None:
        self.value = value

    def get_double_value(self) -> float:
        return self.value
