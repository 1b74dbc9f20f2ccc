import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

from envs import BatchedLTIVectorEnv, F16PitchTrackEnv, make_jsbsim_vector_env

# 2 s episodes (10 steps) and a tight envelope, so that within 35 steps envs end at different
# steps, by time and by envelope, and autoreset at different times.
TASK = {"duration_s": 2.0, "envelope_h_ft": 60.0, "safe_band_ft": 55.0}
INFO_FLOATS = ("cost", "h_err_ft", "q_err_deg_s", "q_ref_deg_s", "elevator_deg", "time_s")


def single_env_steps(singles, actions, pending_reset):
    """What a next-step-autoreset vector of the single envs returns for one batch of actions."""
    out = []
    for i, (env, action) in enumerate(zip(singles, actions, strict=True)):
        if pending_reset[i]:
            obs, info = env.reset()
            out.append((obs, 0.0, False, False, info))
        else:
            out.append(env.step(int(action)))
        pending_reset[i] = out[-1][2] or out[-1][3]
    return out


@pytest.mark.parametrize("backend", ["lti-thesis", "lti-jsbsim"])
def test_batched_env_equals_single_envs_step_by_step_through_autoresets(backend):
    n, seed = 6, 40
    vec = BatchedLTIVectorEnv(n, backend=backend, task=TASK)
    singles = [F16PitchTrackEnv(backend=backend, task=TASK) for _ in range(n)]
    obs, infos = vec.reset(seed=seed)
    for i, env in enumerate(singles):
        obs_i, info_i = env.reset(seed=seed + i)
        np.testing.assert_array_equal(obs[i], obs_i)
        assert infos["h_err_ft"][i] == info_i["h_err_ft"]
        np.testing.assert_array_equal(infos["state"][i], info_i["state"])
    rng = np.random.default_rng(0)
    pending = [False] * n
    endings = set()
    for _ in range(35):
        actions = rng.integers(11, size=n)
        obs, rewards, terminated, truncated, infos = vec.step(actions)
        expected = single_env_steps(singles, actions, pending)
        # Equal here bit for bit; the tolerance only allows BLAS to round a (1, 5) and a
        # (B, 5) product differently on other machines.
        for i, (obs_i, r_i, term_i, trunc_i, info_i) in enumerate(expected):
            np.testing.assert_allclose(obs[i], obs_i, rtol=1e-6, atol=1e-6)
            assert rewards[i] == pytest.approx(r_i, rel=1e-12, abs=1e-12)
            assert terminated[i] == term_i and truncated[i] == trunc_i
            assert infos["termination"][i] == info_i["termination"]
            for key in INFO_FLOATS:
                assert infos[key][i] == pytest.approx(info_i[key], rel=1e-12, abs=1e-12), key
            np.testing.assert_allclose(infos["state"][i], info_i["state"], rtol=1e-12,
                                       atol=1e-12)
            endings.add(info_i["termination"])
    assert {"time", "envelope"} <= endings  # both kinds of ending and their autoresets ran


def test_vector_api_spaces_shapes_and_metadata():
    n = 5
    vec = BatchedLTIVectorEnv(n, task=TASK)
    single = F16PitchTrackEnv(backend="lti-thesis", task=TASK)
    assert vec.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert vec.num_envs == n
    assert vec.single_observation_space == single.observation_space
    assert vec.single_action_space == single.action_space == gym.spaces.Discrete(11)
    assert vec.action_space == gym.spaces.MultiDiscrete([11] * n)
    obs, infos = vec.reset(seed=0)
    assert obs.shape == (n, 6) and obs.dtype == np.float32 and obs in vec.observation_space
    obs, rewards, terminated, truncated, infos = vec.step(vec.action_space.sample())
    assert obs in vec.observation_space
    assert rewards.shape == terminated.shape == truncated.shape == (n,)
    assert rewards.dtype == np.float64 and terminated.dtype == truncated.dtype == np.bool_
    for key in (*INFO_FLOATS, "termination"):
        assert infos[key].shape == (n,) and infos[f"_{key}"].all()
    assert vec.predict_h_err(1.0).shape == vec.recovery_actions().shape == (n, 11)


def test_record_episode_statistics_sees_full_length_episodes():
    vec = gym.wrappers.vector.RecordEpisodeStatistics(
        BatchedLTIVectorEnv(3, task={"duration_s": 2.0})
    )
    vec.reset(seed=0)
    lengths = []
    for _ in range(22):  # two episodes of 10 steps plus their autoreset steps
        _, _, _, _, infos = vec.step(np.full(3, 5))
        if "episode" in infos:
            lengths.extend(infos["episode"]["l"][infos["_episode"]].tolist())
    assert lengths == [10] * 6


def test_seeding_reset_is_reproducible_and_per_env():
    vec = BatchedLTIVectorEnv(4)
    a, _ = vec.reset(seed=7)
    b, _ = vec.reset(seed=[7, 8, 9, 10])
    c, _ = vec.reset(seed=8)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a[1:], c[:3])
    assert len({row.tobytes() for row in a}) == 4


def test_continuous_batched_env_takes_box_actions():
    vec = BatchedLTIVectorEnv(3, continuous=True)
    assert vec.action_space.shape == (3, 1)
    vec.reset(seed=0)
    _, _, _, _, infos = vec.step(np.array([[0.2], [-9.0], [0.0]], dtype=np.float32))
    np.testing.assert_allclose(infos["elevator_deg"], [0.2, -0.75, 0.0], rtol=1e-6)


def test_batched_env_rejects_bad_arguments():
    with pytest.raises(ValueError, match="jsbsim"):
        BatchedLTIVectorEnv(2, backend="jsbsim")
    with pytest.raises(ValueError, match="num_envs=0"):
        BatchedLTIVectorEnv(0)
    vec = BatchedLTIVectorEnv(2)
    vec.reset(seed=0)
    with pytest.raises(ValueError, match="level"):
        vec.step(np.array([0, 11]))
    with pytest.raises(ValueError, match="seed"):
        vec.reset(seed=[1, 2, 3])
    with pytest.raises(ValueError, match="seed=True"):  # a bool is not a seed, nor a list
        vec.reset(seed=True)
    with pytest.raises(ValueError, match="backend='lti-thesis'"):
        make_jsbsim_vector_env(2, backend="lti-thesis")


def test_sync_jsbsim_vector_env_equals_single_envs_and_autoresets():
    task = {"duration_s": 1.0}
    vec = make_jsbsim_vector_env(2, asynchronous=False, task=task)
    singles = [F16PitchTrackEnv(backend="jsbsim", task=task) for _ in range(2)]
    obs, _ = vec.reset(seed=5)
    for i, env in enumerate(singles):
        np.testing.assert_array_equal(obs[i], env.reset(seed=5 + i)[0])
    pending = [False, False]
    for k in range(7):
        actions = np.array([k % 11, 10 - k % 11])
        obs, rewards, terminated, truncated, infos = vec.step(actions)
        for i, (obs_i, r_i, term_i, trunc_i, info_i) in enumerate(
            single_env_steps(singles, actions, pending)
        ):
            np.testing.assert_array_equal(obs[i], obs_i)
            assert (rewards[i], terminated[i], truncated[i]) == (r_i, term_i, trunc_i)
            assert infos["cost"][i] == info_i["cost"]
        if k == 4:
            assert truncated.all() and list(infos["termination"]) == ["time", "time"]
        if k == 5:
            assert (rewards == 0).all() and not truncated.any()
    vec.close()


def test_async_jsbsim_vector_env_runs_like_the_sync_one():
    kwargs = {"task": {"duration_s": 1.0}}
    sync = make_jsbsim_vector_env(2, asynchronous=False, **kwargs)
    asyn = make_jsbsim_vector_env(2, asynchronous=True, **kwargs)
    try:
        assert isinstance(asyn, gym.vector.AsyncVectorEnv)
        np.testing.assert_array_equal(sync.reset(seed=3)[0], asyn.reset(seed=3)[0])
        for _ in range(3):
            actions = np.array([2, 8])
            out_s, out_a = sync.step(actions), asyn.step(actions)
            np.testing.assert_array_equal(out_s[0], out_a[0])
            np.testing.assert_array_equal(out_s[1], out_a[1])
            np.testing.assert_array_equal(out_a[4]["h_err_ft"], out_s[4]["h_err_ft"])
    finally:
        sync.close()
        asyn.close()


def test_start_generators_round_trip_through_rng_state():
    vec = BatchedLTIVectorEnv(3, task=TASK)
    assert vec.rng_state() == {}
    vec.reset(seed=2)
    saved = vec.rng_state()
    first = vec.reset()[0]
    vec.set_rng_state(saved)
    np.testing.assert_array_equal(vec.reset()[0], first)
    with pytest.raises(ValueError, match="start0"):
        vec.set_rng_state({"start0": saved["start0"]})
