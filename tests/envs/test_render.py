"""Rendering of the F-16 envs through the RL ecosystem's own tools.

Gymnasium's env checker and ``RecordVideo``, stable-baselines3's ``make_vec_env`` and the
rl-zoo3 convention (``gym.make(id, render_mode=...)`` then ``env.render()`` returns a frame).
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import matplotlib
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs
from envs import F16PitchTrackEnv
from envs.render import FlightSample, PitchTrackRenderer

SHORT = {"duration_s": 2.0}  # 10 steps at 0.2 s


def run_episode(env: gym.Env, action=5) -> list[np.ndarray]:
    """Frames of one episode at a fixed action (the reset frame first)."""
    env.reset(seed=0)
    frames = [env.render()]
    done = False
    while not done:
        _, _, terminated, truncated, _ = env.step(action)
        frames.append(env.render())
        done = terminated or truncated
    return frames


@pytest.mark.parametrize("env_id", envs.ENV_IDS)
def test_gymnasium_s_checker_passes_with_rgb_array(env_id):
    env = gym.make(env_id, backend="lti-thesis", task=SHORT, render_mode="rgb_array")
    check_env(env.unwrapped)
    assert env.metadata["render_fps"] == pytest.approx(1.0 / env.unwrapped.task.dt)
    assert set(env.metadata["render_modes"]) == {"rgb_array", "human"}


def test_frames_are_rgb_images_that_follow_the_flight():
    env = F16PitchTrackEnv(backend="lti-thesis", task=SHORT, render_mode="rgb_array")
    frames = run_episode(env, action=0)
    assert all(f.dtype == np.uint8 and f.ndim == 3 and f.shape[2] == 3 for f in frames)
    assert len({f.shape for f in frames}) == 1
    # the aircraft moves and the traces grow: consecutive frames differ
    assert all(np.any(a != b) for a, b in zip(frames, frames[1:], strict=False))


def test_the_renderer_draws_the_pitch_and_the_elevator():
    """A nose-up, full-elevator sample differs from a level one in the side view only."""
    level, pitched = (PitchTrackRenderer(500.0, 0.75) for _ in range(2))
    level.push(FlightSample(1.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    pitched.push(FlightSample(1.0, 3.0, 0.0, 0.0, 0.0, 0.75))
    diff = np.any(level.frame() != pitched.frame(), axis=2)
    rows, cols = np.nonzero(diff)
    height, width = diff.shape
    assert rows.size > 0
    assert rows.max() < height / 2 and cols.max() < width / 2  # the top-left panel


def test_no_render_mode_renders_nothing_and_a_bad_one_is_refused():
    env = F16PitchTrackEnv(backend="lti-thesis", task=SHORT)
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="without a render_mode"):
        assert env.render() is None
    with pytest.raises(ValueError, match="render_mode='rgb'"):
        F16PitchTrackEnv(backend="lti-thesis", render_mode="rgb")


def test_human_mode_constructs_under_agg():
    assert matplotlib.get_backend().lower() == "agg"
    env = gym.make("flightbench/F16PitchTrack-v0", backend="lti-thesis", render_mode="human")
    assert env.render_mode == "human"
    env.close()


def test_record_video_writes_a_video_file(tmp_path):
    pytest.importorskip("moviepy", reason="RecordVideo's video backend (the test extra)")
    from gymnasium.wrappers import RecordVideo

    env = gym.make("flightbench/F16PitchTrack-v0", backend="lti-thesis", task=SHORT,
                   render_mode="rgb_array")
    env = RecordVideo(env, video_folder=str(tmp_path / "videos"), episode_trigger=lambda _: True,
                      disable_logger=True)
    run_episode(env)
    env.close()
    videos = list((tmp_path / "videos").glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 0


def test_sb3_make_vec_env_passes_the_render_mode_without_a_warning():
    from stable_baselines3.common.env_util import make_vec_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        vec = make_vec_env("flightbench/F16PitchTrack-v0", n_envs=2,
                           env_kwargs={"backend": "lti-thesis", "task": SHORT,
                                       "render_mode": "rgb_array"})
        vec.reset()
        images = vec.get_images()
    assert not [w for w in caught if "render" in str(w.message).lower()]
    assert vec.render_mode == "rgb_array"
    assert len(images) == 2 and all(image.ndim == 3 for image in images)
    vec.close()


def test_rl_zoo_convention_render_mode_through_gym_make():
    """rl-zoo3's enjoy/record_video: ``gym.make(id, render_mode=...)``, then ``render()``."""
    env = gym.make("flightbench/F16PitchTrackContinuous-v0", backend="lti-thesis",
                   task=SHORT, render_mode="rgb_array")
    env.reset(seed=1)
    env.step(env.action_space.sample())
    frame = env.render()
    assert isinstance(frame, np.ndarray) and frame.shape[2] == 3
    env.close()


def _zoo_vec_env(render_mode: str, n_envs: int = 1):
    """The VecEnv rl-zoo3's ``create_test_env`` builds: ``make_vec_env`` of the registered
    spec's ``make(**env_kwargs)``, ``render_mode`` among the kwargs (enjoy: "human" unless
    --no-render; record_video: "rgb_array")."""
    from stable_baselines3.common.env_util import make_vec_env

    spec = gym.spec("flightbench/F16PitchTrack-v0")
    return make_vec_env(lambda **kwargs: spec.make(**kwargs), n_envs=n_envs, seed=0,
                        env_kwargs={"backend": "lti-thesis", "task": SHORT,
                                    "render_mode": render_mode})


def test_rl_zoo_record_video_path_writes_a_video_through_sb3_s_recorder(tmp_path):
    """record_video.py: rgb_array, SB3's VecVideoRecorder, ``env.render()`` every step."""
    pytest.importorskip("moviepy", reason="VecVideoRecorder's video backend (the test extra)")
    from stable_baselines3.common.vec_env import VecVideoRecorder

    length = 8
    env = VecVideoRecorder(_zoo_vec_env("rgb_array"), str(tmp_path / "videos"),
                           record_video_trigger=lambda step: step == 0, video_length=length,
                           name_prefix="flightbench")
    assert env.frames_per_sec == pytest.approx(1.0 / 0.2)  # the env's render_fps
    env.reset()
    for _ in range(length + 1):
        env.render()
        env.step(np.array([env.action_space.sample()]))
    env.close()
    (video,) = (tmp_path / "videos").glob("flightbench-step-0-*.mp4")
    assert video.stat().st_size > 0


def test_rl_zoo_enjoy_path_renders_in_human_mode_without_a_warning():
    """enjoy.py without --no-render: render_mode "human", ``env.render("human")``."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env = _zoo_vec_env("human")
        env.reset()
        env.step(np.array([5]))
        env.render("human")  # under Agg: the figure is drawn, no window
        env.close()
    assert env.render_mode == "human"
    assert not [w for w in caught if "render" in str(w.message).lower()]
