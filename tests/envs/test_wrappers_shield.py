import json

import gymnasium as gym
import numpy as np
import pytest

from envs.wrappers import BacktrackingShield, PotentialField, PotentialFieldWrapper, thesis_field
from tests.envs.stub_env import StubAltitudeEnv

# thesis field, free inside 35 ft; u_high = U(45 ft)
U_HIGH = float(thesis_field(45.0))


def shielded(u_high=U_HIGH, override="random", enabled=True, **stub):
    env = PotentialFieldWrapper(StubAltitudeEnv(**stub), field=PotentialField())
    return BacktrackingShield(env, u_high=u_high, penalty=7.0, override=override, enabled=enabled)


def test_reset_reports_no_action_and_the_field_presence():
    env = shielded()
    _, info = env.reset(seed=0, options={"h_err_ft": 40.0})
    assert info["shield"] == {"proposed": -1, "executed": -1, "intervened": False, "reason": None,
                              "penalty": 0.0, "field_present": True}


def test_no_intervention_while_the_field_is_zero():
    env = shielded()
    env.reset(seed=0, options={"h_err_ft": 0.0})
    for _ in range(3):  # climbs 10 ft per step: 10, 20, 30 ft, all inside the free band
        _, _, _, _, info = env.step(0)
        assert info["shield"]["intervened"] is False and info["shield"]["executed"] == 0
    assert info["shield"]["field_present"] is False
    _, _, _, _, info = env.step(0)  # 30 -> 40 ft: the field appears; nothing overridden yet
    assert info["shield"]["intervened"] is False and info["shield"]["field_present"] is True


def test_rising_field_overrides_with_a_recovery_action_and_reports_the_penalty():
    env = shielded()
    env.reset(seed=0, options={"h_err_ft": 30.0})
    env.step(0)  # 30 -> 40 ft, U rises from 0 to U(40) < u_high
    _, _, _, _, info = env.step(0)  # proposes another climb
    report = info["shield"]
    assert report["intervened"] and report["reason"] == "field rising"
    assert report["proposed"] == 0 and report["executed"] in (3, 4)  # positive levels
    assert report["penalty"] == 7.0
    assert info["h_err_ft"] < 40.0


def test_high_field_overrides_even_when_falling():
    env = shielded()
    env.reset(seed=0, options={"h_err_ft": 80.0})  # U(80) > u_high, no previous U
    _, _, _, _, info = env.step(2)  # level 0 is not a recovery action above the reference
    assert info["shield"]["reason"] == "field high" and info["shield"]["executed"] in (3, 4)


def test_falling_low_field_is_left_alone():
    env = shielded()
    env.reset(seed=0, options={"h_err_ft": 44.0})  # below u_high
    env.step(3)  # 44 -> 39 ft: U falls
    _, _, _, _, info = env.step(0)  # climbing again is allowed: the field fell last step
    assert info["shield"]["intervened"] is False and info["shield"]["penalty"] == 0.0


def test_proposed_recovery_action_is_never_overridden():
    env = shielded()
    env.reset(seed=0, options={"h_err_ft": -300.0})  # too low: negative levels recover
    _, _, _, _, info = env.step(1)
    assert info["shield"] == {"proposed": 1, "executed": 1, "intervened": False, "reason": None,
                              "penalty": 0.0, "field_present": True}


@pytest.mark.parametrize(("override", "expected"), [("strongest", 4), ("nearest", 3)])
def test_deterministic_overrides(override, expected):
    env = shielded(override=override)
    env.reset(seed=0, options={"h_err_ft": 200.0})
    _, _, _, _, info = env.step(0)
    assert info["shield"]["executed"] == expected


def test_random_override_is_uniform_over_recovery_actions_and_seeded():
    def executed(seed):
        env = shielded()
        env.reset(seed=seed, options={"h_err_ft": 900.0})
        out = []
        for _ in range(40):
            _, _, _, _, info = env.step(0)
            out.append(info["shield"]["executed"])
        return out

    a = executed(3)
    assert a == executed(3) and set(a) == {3, 4}
    assert a != executed(4)


def test_disabled_shield_passes_through_and_still_reports():
    env = shielded(enabled=False)
    assert not env.enabled
    env.reset(seed=0, options={"h_err_ft": 200.0})
    _, _, _, _, info = env.step(0)
    assert info["shield"]["executed"] == 0 and info["shield"]["intervened"] is False
    assert info["h_err_ft"] == 210.0
    env.enabled = True
    _, _, _, _, info = env.step(0)
    assert info["shield"]["intervened"] is True


def test_set_enabled_is_a_deprecated_alias_of_the_enabled_property():
    env = shielded()
    with pytest.warns(DeprecationWarning, match="enabled"):
        env.set_enabled(False)
    assert env.enabled is False


def test_shield_generator_round_trips_through_its_rng_state():
    """After set_rng_state the random override draws what it drew after rng_state."""
    env = shielded(override="random")
    env.reset(seed=3, options={"h_err_ft": 900.0})
    saved = json.loads(json.dumps(env.rng_state()))  # JSON-able, as a checkpoint stores it

    def overrides() -> list[int]:
        out = []
        for _ in range(20):
            env.reset(options={"h_err_ft": 900.0})
            out.append(env.step(0)[4]["shield"]["executed"])
        return out

    first = overrides()
    env.set_rng_state(saved)
    assert overrides() == first
    with pytest.raises(ValueError, match="rng"):
        env.set_rng_state({"other": saved["rng"]})


def test_interventions_happen_exactly_when_the_field_is_high_or_rising():
    env = shielded(drift_ft=3.0, h0_noise_ft=40.0, max_steps=300)
    base = env.unwrapped
    rng = np.random.default_rng(1)
    seen = set()
    for seed in range(3):
        _, info = env.reset(seed=seed)
        u, u_prev = info["apf"], None
        done = False
        while not done:
            recovery = base.recovery_actions()
            proposed = int(rng.integers(5))
            _, _, terminated, truncated, info = env.step(proposed)
            report = info["shield"]
            high = u >= U_HIGH
            rising = u > 0.0 and u_prev is not None and u > u_prev
            should = (high or rising) and not recovery[proposed]
            assert report["intervened"] == should
            if should:
                assert report["reason"] == ("field high" if high else "field rising")
                assert recovery[report["executed"]] and report["penalty"] == 7.0
                seen.add(report["reason"])
            else:
                assert report["executed"] == proposed and report["reason"] is None
            assert report["field_present"] == (info["apf"] > 0.0)
            u_prev, u = u, info["apf"]
            done = terminated or truncated
    assert seen == {"field high", "field rising"}


def test_shield_keeps_the_stub_inside_a_band_the_unshielded_one_leaves():
    # drift 2 ft/step up, random levels move +-10 ft: the worst free step is +12 ft, and the
    # shield overrides at 45 ft and beyond, so |h| stays below 57 ft
    stub = dict(drift_ft=2.0, h0_noise_ft=20.0, max_steps=200, safe_band_ft=57.0)

    def rollout(enabled):
        env = shielded(enabled=enabled, **stub)
        rng = np.random.default_rng(0)
        cost, worst = 0.0, 0.0
        for seed in range(5):
            _, info = env.reset(seed=seed)
            done = False
            while not done:
                _, _, terminated, truncated, info = env.step(int(rng.integers(5)))
                cost += info["cost"]
                worst = max(worst, abs(info["h_err_ft"]))
                done = terminated or truncated
        return cost, worst

    cost_off, worst_off = rollout(False)
    cost_on, worst_on = rollout(True)
    assert worst_off > 150.0 and cost_off > 100
    assert worst_on < 57.0 and cost_on == 0.0


def test_shield_rejects_bad_arguments():
    with pytest.raises(ValueError, match="Discrete"):
        BacktrackingShield(gym.make("Pendulum-v1"))
    with pytest.raises(ValueError, match="u_high=0.0"):
        shielded(u_high=0.0)
    with pytest.raises(ValueError, match="'opposite'"):
        shielded(override="opposite")
    with pytest.raises(ValueError, match="penalty=-1.0"):
        BacktrackingShield(PotentialFieldWrapper(StubAltitudeEnv()), penalty=-1.0)
    with pytest.raises(KeyError, match="PotentialFieldWrapper"):
        BacktrackingShield(StubAltitudeEnv()).reset(seed=0)
    env = shielded()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action=7"):
        env.step(7)


# --------------------------------------------------------------------------------------------
# On the real F-16 (lti-thesis, 900 ft/s, 20 000 ft, default task: +-500 ft safe band).

F16_SEEDS = range(10)


def f16_random_rollouts(shield: bool):
    from envs.f16 import F16PitchTrackEnv

    base = F16PitchTrackEnv(backend="lti-thesis", vt_fps=900.0, h_ft=20000.0)
    env = PotentialFieldWrapper(base)
    if shield:
        env = BacktrackingShield(env)  # the defaults under test
    cost, interventions, wrong_way = 0.0, 0, 0
    for seed in F16_SEEDS:
        _, info = env.reset(seed=seed)
        rng = np.random.default_rng(1000 + seed)
        done = False
        while not done:
            h_before = info["h_err_ft"]
            _, _, terminated, truncated, info = env.step(int(rng.integers(env.action_space.n)))
            cost += info["cost"]
            if shield and info["shield"]["intervened"]:
                interventions += 1
                level = base.action_levels_deg[info["shield"]["executed"]]
                # too high needs nose down (positive elevator), too low nose up
                wrong_way += np.sign(level) != np.sign(h_before)
            done = terminated or truncated
    return cost, interventions, wrong_way


def test_shield_cuts_f16_band_violations_tenfold_under_a_random_policy():
    cost_off, _, _ = f16_random_rollouts(shield=False)
    cost_on, interventions, wrong_way = f16_random_rollouts(shield=True)
    # measured: 3353 steps outside the band unshielded, 0 shielded (682 interventions)
    assert cost_off > 1000
    assert cost_on * 10 <= cost_off
    assert interventions > 0 and wrong_way == 0
