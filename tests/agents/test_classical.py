"""The LQR agent flies exactly the law of aircraft.control, through the Agent surface."""

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401  (registers the ids)
from agents.base import Agent, StoredFileError
from agents.classical import LQRAgent, LQRConfig
from agents.schedule import Schedule
from aircraft import TrimCondition, thesis_model_for
from aircraft.control import design_lqr
from aircraft.linearise import linearise
from envs import F16PitchTrackEnv

SHORT = {"duration_s": 20.0}
SEEDS = (10_000, 10_001, 10_002)
ONE_PASS = Schedule(n_episodes=3, greedy_every=0, greedy_last=3, decay_at=())


def reference_law(design_on, env):
    """The baseline law built from aircraft.control alone: the design model named here, the
    deviation read from the env itself, the command snapped to the task's levels."""
    condition = TrimCondition(900.0, 20000.0)
    model = thesis_model_for(condition) if design_on == "thesis" else linearise(condition)
    controller = design_lqr(model, env.task.dt, levels_deg=env.action_levels_deg)
    return lambda info: int(controller.nearest_level(
        controller.command(env.deviation, info["time_s"]))[0])


@pytest.mark.parametrize("backend, design_on, model", [
    ("lti-thesis", "env", "thesis"),
    ("lti-jsbsim", "env", "jsbsim"),
    ("jsbsim", "env", "jsbsim"),
    # as `flightbench baseline` designs its rows (scenarios.baselines.evaluate_lqr)
    ("lti-jsbsim", "thesis", "thesis"),
    ("jsbsim", "thesis", "thesis"),
])
def test_agent_gives_the_actions_of_the_aircraft_control_lqr(backend, design_on, model):
    env = F16PitchTrackEnv(backend, task=SHORT)
    agent = LQRAgent(LQRConfig(design_on=design_on))
    agent.design(env)
    law = reference_law(model, env)
    used = set()
    for seed in SEEDS:
        obs, info = env.reset(seed=seed)
        done = False
        while not done:
            action = agent.act(obs, True, info)
            assert action == law(info)
            used.add(action)
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
    assert len(used) > 2  # the law really moved the elevator across levels


def test_box_env_gets_the_clipped_continuous_command():
    env = gym.make("flightbench/F16PitchTrackContinuous-v0", backend="lti-thesis",
                   task=SHORT)
    agent = LQRAgent(LQRConfig(limit_deg=0.5))
    agent.design(env)
    controller = design_lqr(thesis_model_for(TrimCondition(900.0, 20000.0)), 0.2,
                            limit_deg=0.5)
    obs, info = env.reset(seed=3)
    for _ in range(40):
        action = agent.act(obs, True, info)
        assert env.action_space.contains(action)
        expected = controller.command(info["state"], info["time_s"])
        np.testing.assert_array_equal(action, expected.astype(np.float32))
        obs, _, _, _, info = env.step(action)
    assert agent.controller.levels_deg is None


def test_saved_agent_acts_the_same_and_is_plain_data(tmp_path):
    env = F16PitchTrackEnv("lti-thesis", task=SHORT)
    agent = LQRAgent()
    agent.train(env, ONE_PASS, seed=0)
    path = tmp_path / "lqr.npz"
    agent.save(path)
    loaded = LQRAgent.load(path)
    np.testing.assert_array_equal(loaded.controller.K_x, agent.controller.K_x)
    np.testing.assert_array_equal(loaded.controller.K_r, agent.controller.K_r)
    obs, info = env.reset(seed=7)
    for _ in range(50):
        assert loaded.act(obs, True, info) == agent.act(obs, True, info)
        obs, _, _, _, info = env.step(agent.act(obs, True, info))
    with np.load(path, allow_pickle=False) as npz:  # no object members
        assert "meta" in npz.files


def test_broken_agent_files_are_refused_naming_the_file(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(StoredFileError, match="bad.npz"):
        LQRAgent.load(bad)
    env = F16PitchTrackEnv("lti-thesis", task=SHORT)
    agent = LQRAgent()
    agent.design(env)
    agent.save(tmp_path / "ok.npz")
    with np.load(tmp_path / "ok.npz", allow_pickle=False) as npz:
        arrays = {name: npz[name] for name in npz.files}
    np.savez(tmp_path / "short.npz", **{**arrays, "K_x": np.zeros(4)})
    with pytest.raises(StoredFileError, match="K_x"):
        LQRAgent.load(tmp_path / "short.npz")


def test_training_flies_every_episode_greedily_from_other_starts():
    schedule = Schedule(n_episodes=4, greedy_every=0, greedy_last=4, decay_at=())
    history = LQRAgent().train(F16PitchTrackEnv("lti-thesis", task=SHORT), schedule, seed=5)
    assert [m.episode for m in history] == [0, 1, 2, 3]
    assert all(m.greedy and m.epsilon == 0.0 and m.length == 100 for m in history)
    assert len({m.episode_return for m in history}) == 4  # each episode starts elsewhere


def _stop_after(metrics, episode):
    if metrics.episode == episode:
        raise _Interrupted


class _Interrupted(Exception):
    pass


def test_interrupted_training_resumes_bit_for_bit(tmp_path):
    schedule = Schedule(n_episodes=4, greedy_every=0, greedy_last=4, decay_at=())
    full = LQRAgent().train(F16PitchTrackEnv("lti-thesis", task=SHORT), schedule, seed=5)
    path = tmp_path / "ckpt.npz"
    with pytest.raises(_Interrupted):
        LQRAgent().train(F16PitchTrackEnv("lti-thesis", task=SHORT), schedule, seed=5,
                         checkpoint_path=path, checkpoint_every=1,
                         callback=lambda m: _stop_after(m, 2))
    resumed = LQRAgent().train(F16PitchTrackEnv("lti-thesis", task=SHORT), schedule, seed=5,
                               checkpoint_path=path)
    assert resumed == full
    with pytest.raises(ValueError, match="seed"):
        LQRAgent().train(F16PitchTrackEnv("lti-thesis", task=SHORT), schedule, seed=6,
                         checkpoint_path=path)


def test_bad_config_and_env_are_refused_before_a_run():
    with pytest.raises(ValueError, match="limit_deg"):
        LQRConfig(limit_deg=0.0)
    with pytest.raises(ValueError, match="elevator"):
        LQRConfig(elevator=0.0)
    with pytest.raises(ValueError, match="design_on"):
        LQRConfig(design_on="jsbsim")
    with pytest.raises(ValueError, match="unknown lqr config keys"):
        LQRConfig.from_dict({"gain": 1})
    with pytest.raises(ValueError, match="linear_model"):
        LQRAgent().design(gym.make("CliffWalking-v1"))
    agent = LQRAgent()
    agent.design(F16PitchTrackEnv("lti-thesis"))
    with pytest.raises(ValueError, match="info\\['state'\\]"):
        agent.act(np.zeros(6), True, {"time_s": 0.0})


def test_lqr_agent_is_an_agent():
    assert isinstance(LQRAgent(), Agent)


def test_thesis_design_falls_back_to_the_env_model_where_the_thesis_has_none():
    env = F16PitchTrackEnv("lti-jsbsim", vt_fps=700.0, h_ft=15000.0, task=SHORT)
    by_thesis = LQRAgent(LQRConfig(design_on="thesis")).design(env)
    assert by_thesis.model is env.linear_model()
