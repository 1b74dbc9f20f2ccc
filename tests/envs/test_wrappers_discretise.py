import gymnasium as gym
import numpy as np
import pytest

from envs.wrappers import THESIS_TABLE1, BinSpec, TableDiscretisation
from tests.envs.stub_env import StubAltitudeEnv


def test_thesis_table_has_20000_states():
    assert THESIS_TABLE1.n_states == 20_000
    assert THESIS_TABLE1.counts == (10, 10, 10, 20)
    assert TableDiscretisation(StubAltitudeEnv()).observation_space == gym.spaces.Discrete(20_000)


@pytest.mark.parametrize(
    ("obs", "index"),
    [
        ([-4.0, -4.0, -2.0, -500.0], 0),  # lowest corner
        ([3.99, 3.99, 1.99, 499.0], 19_999),  # highest corner, inside
        ([4.0, 4.0, 2.0, 500.0], 19_999),  # the upper edge belongs to the last bin
        ([-4.0, -4.0, -2.0, 450.0], 19),  # h_err fastest: 50-ft bins
        ([-4.0, -4.0, -1.6, -500.0], 20),  # then q_err: 0.4 deg/s bins
        ([-4.0, -3.2, -2.0, -500.0], 200),  # then theta: 0.8 deg bins
        ([-3.2, -4.0, -2.0, -500.0], 2000),  # alpha slowest
        ([0.1, -0.1, 0.0, 10.0], ((5 * 10 + 4) * 10 + 5) * 20 + 10),
    ],
)
def test_known_observations_map_to_known_indices(obs, index):
    assert int(THESIS_TABLE1.encode(np.array(obs))) == index


def test_values_outside_a_range_clip_to_the_edge_bin():
    far = THESIS_TABLE1.encode(np.array([[-90.0, -90.0, -90.0, -1e6], [90.0, 90.0, 90.0, 1e6]]))
    assert far.tolist() == [0, 19_999]
    # only h_err out of range: it lands in its edge bin, the others keep their bins
    assert int(THESIS_TABLE1.encode(np.array([0.1, -0.1, 0.0, 7000.0]))) == (
        ((5 * 10 + 4) * 10 + 5) * 20 + 19
    )


def test_vectorised_encode_equals_the_per_observation_path():
    env = TableDiscretisation(StubAltitudeEnv())
    rng = np.random.default_rng(0)
    batch = rng.uniform([-6, -6, -3, -700, -1, -1], [6, 6, 3, 700, 1, 1], size=(2000, 6))
    vectorised = env.encode(batch)
    one_by_one = np.array([env.observation(row) for row in batch])
    assert vectorised.dtype == np.int64 and vectorised.shape == (2000,)
    np.testing.assert_array_equal(vectorised, one_by_one)
    assert len(np.unique(vectorised)) > 1000
    np.testing.assert_array_equal(env.encode(batch.reshape(40, 50, 6)), vectorised.reshape(40, 50))


def test_wrapper_returns_table_indices_from_the_env():
    env = TableDiscretisation(StubAltitudeEnv(gain_ft=60.0))
    obs, _ = env.reset(seed=0, options={"h_err_ft": -480.0})
    assert env.observation_space.contains(obs)
    assert obs == ((5 * 10 + 5) * 10 + 5) * 20 + 0
    obs, *_ = env.step(0)  # level -1 climbs 60 ft: -420 ft, bin 1
    assert obs == ((5 * 10 + 5) * 10 + 5) * 20 + 1


def test_other_bins_can_be_passed_and_rebuilt_from_the_spec():
    bins = BinSpec(lows=(-1.0, -1.0, -1.0, -100.0), highs=(1.0, 1.0, 1.0, 100.0),
                   counts=(2, 2, 2, 4))
    env = TableDiscretisation(StubAltitudeEnv(), bins=bins)
    assert env.observation_space.n == 32
    assert TableDiscretisation(StubAltitudeEnv(), **env._saved_kwargs).bins == bins


def test_bad_bins_and_spaces_are_rejected():
    with pytest.raises(ValueError, match=r"\[1.0, 1.0\]"):
        BinSpec(lows=(1.0,), highs=(1.0,), counts=(3,))
    with pytest.raises(ValueError, match="0"):
        BinSpec(lows=(0.0,), highs=(1.0,), counts=(0,))
    with pytest.raises(ValueError, match="2 lows"):
        BinSpec(lows=(0.0, 0.0), highs=(1.0,), counts=(3,))
    with pytest.raises(ValueError, match="1-D Box"):
        TableDiscretisation(_discrete_env())
    with pytest.raises(ValueError, match="shape"):
        THESIS_TABLE1.encode(np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        THESIS_TABLE1.encode(np.array([0.0, np.nan, 0.0, 0.0]))


def _discrete_env():
    env = StubAltitudeEnv()
    env.observation_space = gym.spaces.Discrete(3)
    return env
