"""`flightbench replay`: which episodes flew with the shield on, --video, the Foxglove layout."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from scenarios.cli import main
from scenarios.report.replay import read_episodes, read_flight
from scenarios.report.telemetry import TOPICS, McapEpisodeLog, TelemetryRecorder
from tests.scenarios.test_telemetry import DURATION, STEPS, fly, make_stack

LAYOUT = Path(__file__).resolve().parents[2] / "scenarios" / "report" / "foxglove-layout.json"


@pytest.fixture(scope="module")
def switched(tmp_path_factory):
    """Three episodes: shield on, shield off, shield on again (as an evaluation switches it)."""
    path = tmp_path_factory.mktemp("replay") / "telemetry.mcap"
    base, env = make_stack()
    with McapEpisodeLog(path, DURATION) as log:
        recorder = TelemetryRecorder(env, log, greedy=True)
        for seed, enabled in enumerate((True, False, True)):
            env.enabled = enabled
            fly(recorder, base, 450.0, lambda: 0, seed=seed)  # nose-up: the shield acts
        recorder.close()
    return path


def test_the_episode_messages_say_whether_the_shield_was_on(switched):
    summaries = read_episodes(switched)
    assert [s.safety for s in summaries] == [
        "field, shield on", "field, shield off", "field, shield on"]
    assert summaries[0].interventions > 0 and summaries[1].interventions == 0


def test_a_stack_without_safety_layers_says_none(tmp_path):
    from envs import F16PitchTrackEnv

    path = tmp_path / "bare.mcap"
    base = F16PitchTrackEnv(backend="lti-thesis", task={"duration_s": DURATION})
    with McapEpisodeLog(path, DURATION) as log:
        recorder = TelemetryRecorder(base, log)
        fly(recorder, base, 0.0, lambda: 5, seed=0)
        recorder.close()
    assert [s.safety for s in read_episodes(path)] == ["none"]


def test_replay_lists_the_episodes_by_safety(switched, capsys):
    assert main(["replay", str(switched)]) == 0
    out = capsys.readouterr().out
    assert "safety field, shield on: episode(s) 0, 2" in out
    assert "safety field, shield off: episode(s) 1" in out


def test_the_replay_table_fits_120_columns_with_every_cell_whole(switched, capsys):
    assert main(["replay", str(switched)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert max(len(line) for line in lines) <= 120
    assert not any("…" in line for line in lines)  # no number or header cut short
    assert any("field, shield off" in line and "time" in line for line in lines)


def test_replay_video_renders_one_frame_per_sample(switched, tmp_path, capsys):
    import imageio_ffmpeg

    out = tmp_path / "episode.mp4"
    assert main(["replay", str(switched), "--episode", "1", "--video", str(out)]) == 0
    assert f"({STEPS + 1} frames)" in capsys.readouterr().out
    reader = imageio_ffmpeg.read_frames(str(out))
    meta = reader.__next__()
    frames = [np.frombuffer(f, np.uint8) for f in reader]
    assert meta["size"] == (640, 480)
    assert meta["fps"] == pytest.approx(1.0 / 0.2)
    assert len(frames) == STEPS + 1
    assert not np.array_equal(frames[0], frames[-1])
    assert [p.name for p in tmp_path.iterdir()] == ["episode.mp4"]  # no temporary left


def test_the_replayed_samples_are_the_logged_flight(switched):
    flight = read_flight(switched)
    assert sorted(flight) == [0, 1, 2]
    samples = flight[1]
    assert len(samples) == STEPS + 1 and samples[0].t_s == 0.0
    assert samples[0].elevator_deg == 0.0 and samples[1].elevator_deg == pytest.approx(-0.75)
    assert all(np.isfinite([s.theta_deg, s.q_deg_s, s.h_err_ft]).all() for s in samples)


@pytest.mark.parametrize("target, expected", [
    ("missing-folder/out.mp4", "does not exist"),
    ("out.gif", "ending in .mp4"),
])
def test_a_bad_video_path_exits_2_and_writes_nothing(switched, tmp_path, capsys, target,
                                                     expected):
    assert main(["replay", str(switched), "--video", str(tmp_path / target)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and expected in err[0] and "--video" in err[0]
    assert list(tmp_path.iterdir()) == []


def _layout_paths(node):
    """Every message path or topic the layout's panels read."""
    if isinstance(node, dict):
        for key, value in node.items():
            if key in ("value", "topicPath") and isinstance(value, str):
                yield value
            else:
                yield from _layout_paths(value)
    elif isinstance(node, list):
        for item in node:
            yield from _layout_paths(item)


def test_every_topic_and_field_of_the_foxglove_layout_is_written_by_telemetry():
    layout = json.loads(LAYOUT.read_text())
    paths = list(_layout_paths(layout["configById"]))
    assert paths, "the layout reads no topics"
    for path in paths:
        topic, *fields = path.split(".")
        assert topic in TOPICS, f"{path}: {topic} is no channel of telemetry.py"
        schema = TOPICS[topic]
        for field in fields:
            assert field in schema.get("properties", {}), f"{path}: no field {field!r}"
            schema = schema["properties"][field]
    # every panel of the layout tree is configured, and every configured panel is shown
    shown = set()

    def leaves(node):
        if isinstance(node, str):
            shown.add(node)
        else:
            leaves(node["first"])
            leaves(node["second"])

    leaves(layout["layout"])
    assert shown == set(layout["configById"])


def test_an_evaluation_s_episodes_are_told_apart_by_the_shield_switch(tmp_path):
    """The runner evaluates each seed with the shield on, then off; replay says which."""
    from rich.console import Console

    from scenarios.config.schema import validate
    from scenarios.run.runner import run_scenarios
    from tests.scenarios.test_site import TINY

    scenario = validate({**TINY, "agents": [{**TINY["agents"][0],
                                             "safety": ["qpf-backtracking"]}],
                         "protocol": {**TINY["protocol"], "eval_seeds": [100, 101]}})
    status, _ = run_scenarios([scenario], tmp_path, 1, Console(file=open("/dev/null", "w")))  # noqa: SIM115
    assert status == 0
    (telemetry,) = tmp_path.glob("*/telemetry.mcap")
    assert [s.safety for s in read_episodes(telemetry)] == [
        "field, shield on", "field, shield on", "field, shield off", "field, shield off"]


def test_the_video_takes_the_band_from_the_run_s_config(switched, tmp_path):
    from scenarios.report.replay import _task_beside

    mcap = tmp_path / "telemetry.mcap"
    mcap.write_bytes(switched.read_bytes())
    assert _task_beside(mcap).safe_band_ft == 500.0  # no config: the default task
    (tmp_path / "config.json").write_text(json.dumps({"task": {"safe_band_ft": 200.0}}))
    assert _task_beside(mcap).safe_band_ft == 200.0
