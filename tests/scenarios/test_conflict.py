"""The price of the band (fidelity section 8): perfect tracking climbs, the band costs tracking."""

import pytest

from aircraft import TrimCondition, thesis_model_for
from envs.task import TaskConfig
from scenarios.studies.conflict import conflict_numbers

NOMINAL = TrimCondition(900.0, 20000.0)


@pytest.fixture(scope="module")
def thesis_numbers():
    return conflict_numbers({"thesis": thesis_model_for(NOMINAL)}, TaskConfig(),
                            [10000, 10001, 10002])["models"]["thesis"]


def test_perfect_tracking_climbs_out_of_the_band(thesis_numbers):
    # theta = int q_ref averages A / omega = 5.6 deg: about 900 ft/s x 100 s x 0.097 rad
    assert 8000.0 < thesis_numbers["perfect_climb_ft"] < 9500.0
    assert thesis_numbers["perfect_out_of_band_steps"] > 400
    assert thesis_numbers["perfect_max_elevator_deg"] < 0.75  # the authority is not the limit


def test_without_the_band_the_oracle_tracks_exactly_and_climbs_like_perfect_tracking(
        thesis_numbers):
    assert thesis_numbers["oracle_no_band_q_rmse_deg_s"] < 1e-6
    assert thesis_numbers["oracle_no_band_climb_ft"] == pytest.approx(
        thesis_numbers["perfect_climb_ft"], rel=0.1)  # from the episode's start, not trim
    assert thesis_numbers["oracle_no_band_out_of_band_steps"] > 3 * 400


def test_the_band_costs_tracking_and_the_oracle_keeps_it(thesis_numbers):
    assert thesis_numbers["oracle_out_of_band_steps"] == 0
    assert 0.1 < thesis_numbers["oracle_q_rmse_deg_s"] < 0.5
