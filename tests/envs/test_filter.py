import itertools
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs
from envs import F16PitchTrackEnv
from envs.task import TaskConfig
from envs.wrappers import PredictiveSafetyFilter
from envs.wrappers.filter import (
    QP_SOLVERS,
    REASON_INADMISSIBLE,
    admissible_interval,
    admissible_set,
)

#: The linear models the filter is designed on in the tests: backend, airspeed, altitude.
MODELS = [("lti-thesis", 900.0, 20000.0), ("lti-thesis", 500.0, 10000.0),
          ("lti-jsbsim", 900.0, 20000.0), ("lti-jsbsim", 500.0, 10000.0),
          ("lti-jsbsim", 700.0, 15000.0)]


def filtered(backend="lti-thesis", vt=900.0, h=20000.0, continuous=False, **kwargs):
    return PredictiveSafetyFilter(F16PitchTrackEnv(backend, vt, h, continuous=continuous),
                                  **kwargs)


@pytest.mark.parametrize("env_id", envs.ENV_IDS)
def test_check_env_passes_around_the_filter(env_id):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # the checker's note that it is checking a wrapper, which is the point here
        warnings.filterwarnings("ignore", message=".*different from the unwrapped version")
        check_env(PredictiveSafetyFilter(gym.make(env_id, backend="lti-thesis").unwrapped))


@pytest.mark.parametrize(("backend", "vt", "h"), MODELS)
def test_task_start_box_lies_inside_the_admissible_set(backend, vt, h):
    # The guarantee needs the episode to start in the set: every corner of the initial box
    # (a polytope's convexity does the rest).
    env = filtered(backend, vt, h)
    widths = env.task.init_half_widths
    for signs in itertools.product((-1.0, 1.0), repeat=5):
        assert env.admissible.contains(np.array(signs) * widths)


@pytest.mark.parametrize(("backend", "vt", "h"), MODELS)
def test_the_backups_own_level_stays_admissible_recursive_feasibility(backend, vt, h):
    # From states in the set, the level nearest the backup's -K x takes the model into the
    # set again: the filter never runs out of admissible actions on its model.
    env = filtered(backend, vt, h)
    adm, levels = env.admissible, env.unwrapped.action_levels_deg
    rng = np.random.default_rng(0)
    x = np.zeros(5)
    visited = 0
    for _ in range(3000):  # a random admissible walk, to visit the set's far corners too
        lo, hi = admissible_interval(env._rows_ad, env._rows_bd, env._bounds, x,
                                     env.task.max_elevator_deg)
        choices = levels[(levels >= lo) & (levels <= hi)]
        assert choices.size > 0
        backup_level = levels[np.argmin(np.abs(levels + adm.gain @ x))]
        assert adm.contains(adm.Ad @ x + adm.Bd * backup_level)
        x = adm.Ad @ x + adm.Bd * rng.choice(choices)
        assert adm.contains(x)
        visited += 1
    assert visited == 3000


def test_short_period_with_real_roots_and_positive_m_alpha_is_handled():
    env = filtered("lti-jsbsim", 700.0, 15000.0)
    model = env.unwrapped.linear_model()
    short_period = np.sort(model.eigenvalues.real)[:2]
    assert np.all(model.eigenvalues[:2].imag == 0) and np.all(short_period < -0.1)
    assert model.A[3, 1] > 0  # M_alpha
    assert env.admissible.horizon > 0


def test_an_admissible_proposal_passes_unchanged():
    env = filtered()
    _, info = env.reset(seed=0)
    assert info["filter"]["proposed"] == -1 and not info["filter"]["intervened"]
    lo, hi = env.interval()
    inside = int(np.flatnonzero((env.unwrapped.action_levels_deg >= lo)
                                & (env.unwrapped.action_levels_deg <= hi))[0])
    _, _, _, _, info = env.step(inside)
    assert info["filter"] == {"proposed": inside, "executed": inside, "intervened": False,
                              "reason": None, "penalty": 0.0,
                              "predicted_max_abs_h_err_ft": pytest.approx(
                                  info["filter"]["predicted_max_abs_h_err_ft"])}
    assert info["filter"]["predicted_max_abs_h_err_ft"] < env.task.safe_band_ft


def test_an_inadmissible_level_is_replaced_by_the_nearest_admissible_one():
    env = filtered(penalty=3.0)
    levels = env.unwrapped.action_levels_deg
    # climbing with the nose coming up: the highest start from which the backup can still
    # arrest the climb refuses full nose-up elevator (level 0), but admits some level
    for h_ft in np.arange(300.0, 480.0, 2.0):
        env.reset(seed=0, options={"deviation": [0.0, 0.0, np.radians(2.0), np.radians(2.0),
                                                 h_ft]})
        lo, hi = env.interval()
        if lo > levels[0] and np.any((levels >= lo) & (levels <= hi)):
            break
    else:
        pytest.fail("no start refuses level 0 while admitting another")
    _, _, _, _, info = env.step(0)
    report = info["filter"]
    executed = report["executed"]
    assert report["intervened"] and report["reason"] == REASON_INADMISSIBLE
    assert report["penalty"] == 3.0 and lo <= levels[executed] <= hi
    nearer = np.abs(levels - levels[0]) < abs(levels[executed] - levels[0])
    assert not np.any(nearer & (levels >= lo) & (levels <= hi))


@pytest.mark.parametrize("qp_solver", QP_SOLVERS)
def test_box_actions_take_the_minimal_change_the_qp_and_the_interval_agree(qp_solver):
    env = filtered("lti-jsbsim", 700.0, 15000.0, continuous=True, qp_solver=qp_solver)
    rng = np.random.default_rng(1)
    replaced = 0
    for episode in range(3):
        env.reset(seed=episode)
        for _ in range(200):
            lo, hi = env.interval()
            proposal = rng.uniform(-0.75, 0.75)
            _, _, terminated, truncated, info = env.step(np.array([proposal], np.float32))
            report = info["filter"]
            proposal = float(np.float32(proposal))
            assert report["executed"] == pytest.approx(min(max(proposal, lo), hi), abs=1e-6)
            assert report["intervened"] == (not lo <= proposal <= hi)
            replaced += report["intervened"]
            assert abs(info["h_err_ft"]) <= env.task.safe_band_ft
    assert replaced > 0


def test_the_filter_reads_the_state_from_info():
    class HideState(gym.Wrapper):
        def reset(self, **kwargs):
            obs, info = self.env.reset(**kwargs)
            del info["state"]
            return obs, info

    env = PredictiveSafetyFilter(HideState(F16PitchTrackEnv("lti-thesis")))
    with pytest.raises(KeyError, match='info\\["state"\\]'):
        env.reset(seed=0)


def test_switched_off_the_filter_passes_actions_and_still_reports():
    env = filtered(enabled=False)
    env.reset(seed=0, options={"deviation": [0.0, 0.0, np.radians(3.0), np.radians(2.0), 420.0]})
    assert env.interval()[0] > env.unwrapped.action_levels_deg[0]  # level 0 inadmissible
    _, _, _, _, info = env.step(0)
    assert info["filter"]["executed"] == 0 and not info["filter"]["intervened"]


@pytest.mark.parametrize(("kwargs", "match"), [({"margin_ft": -1.0}, "margin_ft"),
                                               ({"margin_ft": 500.0}, "margin_ft"),
                                               ({"penalty": float("nan")}, "penalty"),
                                               ({"qp_solver": "cvx"}, "qp_solver")])
def test_bad_arguments_name_the_value(kwargs, match):
    with pytest.raises(ValueError, match=match):
        filtered(**kwargs)


def test_a_backup_that_cannot_hold_the_band_is_refused():
    env = F16PitchTrackEnv("lti-thesis")
    # a quantisation error as large as the authority leaves the backup no input to spare
    with pytest.raises(ValueError, match="cannot hold the band"):
        admissible_set(env.linear_model(), TaskConfig(), 1.0, 0.75)


def test_the_set_follows_a_reference_offset():
    task = {"h_ref_offset_ft": 300.0}
    env = PredictiveSafetyFilter(F16PitchTrackEnv("lti-thesis", task=task))
    assert env.admissible.contains(np.array([0, 0, 0, 0, 300.0 + 450.0]))
    assert not env.admissible.contains(np.array([0, 0, 0, 0, -450.0]))
