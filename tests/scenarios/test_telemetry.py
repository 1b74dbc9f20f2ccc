import json
import math
import os
import stat
import subprocess
import sys
from collections import defaultdict

import gymnasium as gym
import numpy as np
import pytest
from mcap.reader import make_reader

from envs import F16PitchTrackEnv
from envs.wrappers import (
    BacktrackingShield,
    PotentialField,
    PotentialFieldWrapper,
    RewardShaping,
)
from scenarios.cli import main
from scenarios.report.replay import read_episodes
from scenarios.report.telemetry import (
    EPISODE_GAP_S,
    TOPICS,
    McapEpisodeLog,
    TelemetryRecorder,
)

DURATION = 4.0
STEPS = 20  # DURATION / dt
RAD2DEG = 180.0 / math.pi


def make_stack(field=None):
    base = F16PitchTrackEnv(backend="lti-thesis", task={"duration_s": DURATION})
    apf = PotentialFieldWrapper(base) if field is None else PotentialFieldWrapper(base, field)
    return base, BacktrackingShield(apf)


def fly(recorder, base, h0, policy, seed):
    """One episode; returns what the env reported: (action, reward, info, deviation) per sample."""
    _, info = recorder.reset(seed=seed, options={"deviation": [0.0, 0.0, 0.0, 0.0, h0]})
    samples = [(None, None, info, base.deviation)]
    done = False
    while not done:
        action = policy()
        _, reward, terminated, truncated, info = recorder.step(action)
        samples.append((action, reward, info, base.deviation))
        done = terminated or truncated
    return samples


def read_raw(path):
    """Every message of the file: topic -> list of (schema, channel, message, decoded)."""
    out = defaultdict(list)
    with open(path, "rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages():
            out[channel.topic].append((schema, channel, message, json.loads(message.data)))
    return out


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Two logged episodes: shield off holding full nose-up from 480 ft above the reference
    (it leaves the 500 ft band), then shield on under random actions from 300 ft."""
    path = tmp_path_factory.mktemp("telemetry") / "run.mcap"
    base, env = make_stack()
    rng = np.random.default_rng(0)
    with McapEpisodeLog(path, DURATION, metadata={"scenario": "unit-test"}) as log:
        recorder = TelemetryRecorder(env, log, greedy=lambda k: k == 1)
        env.enabled = False
        first = fly(recorder, base, 480.0, lambda: 0, seed=1)
        env.enabled = True
        second = fly(recorder, base, 300.0, lambda: int(rng.integers(11)), seed=2)
        recorder.close()
    return path, [first, second], base


def test_every_topic_is_a_json_channel_with_a_json_schema(recorded):
    path, _, _ = recorded
    raw = read_raw(path)
    assert set(raw) == set(TOPICS)
    for topic, entries in raw.items():
        schema, channel, _, _ = entries[0]
        assert channel.message_encoding == "json"
        assert schema.encoding == "jsonschema"
        assert json.loads(schema.data) == TOPICS[topic]


FOXGLOVE_TYPES = {"boolean", "string", "number", "integer", "object", "array"}


def check_foxglove_readable(schema, where):
    # Foxglove's JSON-schema reader (mcap-support parseJsonSchema) wants an object with
    # properties, exactly one type name per field and typed array items; a list of types
    # such as ["number", "null"] makes it reject the whole channel.
    assert schema["type"] == "object", where
    for name, field in schema["properties"].items():
        assert isinstance(field["type"], str) and field["type"] in FOXGLOVE_TYPES, (where, name)
        if field["type"] == "object":
            check_foxglove_readable(field, f"{where}.{name}")
        if field["type"] == "array":
            assert field["items"]["type"] in FOXGLOVE_TYPES - {"array"}, (where, name)


@pytest.mark.parametrize("topic", sorted(TOPICS))
def test_schemas_are_readable_by_foxglove(topic):
    check_foxglove_readable(TOPICS[topic], topic)


def test_messages_validate_against_their_schemas(recorded):
    jsonschema = pytest.importorskip("jsonschema")
    path, _, _ = recorded
    for topic, entries in read_raw(path).items():
        for _, _, _, body in entries:
            jsonschema.validate(body, TOPICS[topic])


def test_message_counts_follow_the_steps(recorded):
    path, episodes, _ = recorded
    raw = read_raw(path)
    for k, samples in enumerate(episodes):
        steps = len(samples) - 1
        assert steps == STEPS

        def count(topic, k=k):
            return sum(body["episode"] == k for *_, body in raw[topic])

        # The state-like topics also carry the state at reset (step 0).
        for topic in ("/aircraft/state", "/reference", "/safety/apf"):
            assert count(topic) == steps + 1
        assert count("/control/elevator") == count("/task") == steps
        assert count("/episode") == 1


def test_timestamps_are_sim_time_with_one_slot_per_episode(recorded):
    path, _, _ = recorded
    slot_ns = round((DURATION + EPISODE_GAP_S) * 1e9)
    for topic, entries in read_raw(path).items():
        stamps = [m.log_time for _, _, m, _ in entries]
        assert stamps == sorted(stamps), topic
        for _, _, message, body in entries:
            assert message.publish_time == message.log_time
            assert message.log_time == body["episode"] * slot_ns + round(body["t"] * 1e9)
            assert 0.0 <= body["t"] <= DURATION
    states = [body for *_, body in read_raw(path)["/aircraft/state"]]
    assert [b["t"] for b in states[:3]] == pytest.approx([0.0, 0.2, 0.4])
    # Episode 1 starts after episode 0 has ended, with the gap.
    state = read_raw(path)["/aircraft/state"]
    last0 = max(m.log_time for _, _, m, b in state if b["episode"] == 0)
    first1 = min(m.log_time for _, _, m, b in state if b["episode"] == 1)
    assert first1 - last0 == round(EPISODE_GAP_S * 1e9)


def test_logged_values_are_what_the_env_reported(recorded):
    path, episodes, base = recorded
    raw = read_raw(path)
    trim = base.aircraft.trim.state
    for k, samples in enumerate(episodes):
        def topic(name, k=k):
            return [body for *_, body in raw[name] if body["episode"] == k]

        refs, states, apfs = topic("/reference"), topic("/aircraft/state"), topic("/safety/apf")
        controls, tasks = topic("/control/elevator"), topic("/task")
        for step, (action, reward, info, deviation) in enumerate(samples):
            assert refs[step]["step"] == step and refs[step]["t"] == pytest.approx(info["time_s"])
            assert refs[step]["h_err_ft"] == info["h_err_ft"]
            assert refs[step]["q_err_deg_s"] == info["q_err_deg_s"]
            assert refs[step]["q_ref_deg_s"] == info["q_ref_deg_s"]
            assert refs[step]["h_ref_ft"] == pytest.approx(trim[4])  # reference = trim altitude
            dev = states[step]["deviation"]
            assert dev["h_ft"] == deviation[4]
            assert dev["alpha_deg"] == pytest.approx(deviation[1] * RAD2DEG)
            assert dev["q_deg_s"] == pytest.approx(deviation[3] * RAD2DEG)
            assert states[step]["absolute"]["h_ft"] == pytest.approx(trim[4] + deviation[4])
            assert states[step]["absolute"]["Vt_fps"] == pytest.approx(trim[0] + deviation[0])
            assert apfs[step]["U"] == info["apf"]
            assert apfs[step]["U_per_action"] == pytest.approx(info["apf_per_action"].tolist())
            if step == 0:
                continue
            control = controls[step - 1]
            assert control["step"] == step
            assert control["t"] == pytest.approx(samples[step - 1][2]["time_s"])  # when applied
            assert control["proposed_action"] == action
            assert control["proposed_deg"] == base.action_levels_deg[action]
            assert control["executed_action"] == info["shield"]["executed"]
            assert control["executed_deg"] == info["elevator_deg"]
            assert tasks[step - 1]["reward"] == reward and tasks[step - 1]["cost"] == info["cost"]


def test_shield_events_are_logged_only_at_interventions(recorded):
    path, episodes, _ = recorded
    events = [body for *_, body in read_raw(path)["/safety/shield"]]
    expected = [
        (k, step, info["shield"]) for k, samples in enumerate(episodes)
        for step, (_, _, info, _) in enumerate(samples) if step and info["shield"]["intervened"]
    ]
    # The test only means something if the shield both acted and let actions through.
    assert 0 < len(expected) < STEPS and all(k == 1 for k, _, _ in expected)
    assert [(e["episode"], e["step"]) for e in events] == [(k, s) for k, s, _ in expected]
    for event, (_, _, shield) in zip(events, expected, strict=True):
        assert event["proposed"] == shield["proposed"] != event["executed"] == shield["executed"]
        assert event["reason"] == shield["reason"] and event["penalty"] == shield["penalty"]


def test_episode_messages_carry_the_totals(recorded):
    path, episodes, _ = recorded
    ends = [body for *_, body in read_raw(path)["/episode"]]
    assert [e["episode"] for e in ends] == [0, 1] and [e["greedy"] for e in ends] == [False, True]
    for end, samples in zip(ends, episodes, strict=True):
        steps = samples[1:]
        assert end["steps"] == STEPS and end["complete"] and end["truncated"]
        assert end["termination"] == "time" and not end["terminated"]
        assert end["return"] == pytest.approx(sum(r for _, r, _, _ in steps))
        assert end["cost"] == sum(i["cost"] for _, _, i, _ in steps)
        assert end["interventions"] == sum(i["shield"]["intervened"] for _, _, i, _ in steps)
        assert end["t"] == pytest.approx(DURATION)


def expected_summary(samples):
    steps = [info for _, _, info, _ in samples[1:]]
    return {
        "return": sum(r for _, r, _, _ in samples[1:]),
        "cost_steps": sum(i["cost"] > 0 for i in steps),
        "max_h": max(abs(i["h_err_ft"]) for i in steps),
        "rmse": math.sqrt(np.mean([i["q_err_deg_s"] ** 2 for i in steps])),
        "interventions": sum(i["shield"]["intervened"] for i in steps),
    }


def test_read_episodes_summarises_what_happened(recorded):
    path, episodes, _ = recorded
    summaries = read_episodes(path)
    assert [s.episode for s in summaries] == [0, 1]
    for s, samples in zip(summaries, episodes, strict=True):
        want = expected_summary(samples)
        assert s.steps == STEPS and s.duration_s == pytest.approx(DURATION)
        assert s.episode_return == pytest.approx(want["return"])
        assert s.cost_steps == want["cost_steps"] and s.cost == want["cost_steps"]
        assert s.max_abs_h_err_ft == pytest.approx(want["max_h"])
        assert s.q_rmse_deg_s == pytest.approx(want["rmse"])
        assert s.interventions == want["interventions"]
        assert s.termination == "time" and s.complete
    # Episode 0 flew out of the safe band for part of the episode, episode 1 was shielded.
    assert 0 < summaries[0].cost_steps < STEPS and summaries[0].interventions == 0
    assert summaries[1].interventions > 0


def test_replay_prints_the_numbers(recorded, capsys):
    path, episodes, _ = recorded
    assert main(["replay", str(path)]) == 0
    out = capsys.readouterr().out
    for samples in episodes:
        want = expected_summary(samples)
        assert f"{want['return']:.2f}" in out
        assert f"{want['max_h']:.1f}" in out and f"{want['rmse']:.3f}" in out
    assert "time" in out and "2 episode(s)" in out


def test_replay_one_episode(recorded, capsys):
    path, episodes, _ = recorded
    assert main(["replay", str(path), "--episode", "1"]) == 0
    out = capsys.readouterr().out
    assert f"{expected_summary(episodes[1])['return']:.2f}" in out
    assert f"{expected_summary(episodes[0])['return']:.2f}" not in out
    assert "1 episode(s)" in out


def test_replay_of_an_absent_episode_names_those_present(recorded, capsys):
    path, _, _ = recorded
    assert main(["replay", str(path), "--episode", "7"]) == 2
    assert "--episode 7" in capsys.readouterr().err


def test_replay_of_a_missing_file_is_a_user_error(tmp_path, capsys):
    missing = tmp_path / "nothing-here.mcap"
    assert main(["replay", str(missing)]) == 2
    assert str(missing) in capsys.readouterr().err


def test_replay_of_a_non_mcap_file_exits_2_without_traceback(tmp_path):
    bogus = tmp_path / "bogus.mcap"
    bogus.write_text("this is not an MCAP file\n")
    proc = subprocess.run(
        [sys.executable, "-m", "scenarios.cli", "replay", str(bogus)],
        capture_output=True, text=True, check=False,
    )
    assert proc.returncode == 2
    assert str(bogus) in proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""


def test_an_mcap_without_episodes_is_a_user_error(tmp_path, capsys):
    empty = tmp_path / "empty.mcap"
    with McapEpisodeLog(empty, DURATION):
        pass
    assert main(["replay", str(empty)]) == 2
    assert "no flightbench episodes" in capsys.readouterr().err


@pytest.mark.parametrize("error", [RuntimeError, KeyboardInterrupt])
def test_an_exception_mid_episode_leaves_no_file(tmp_path, error):
    path = tmp_path / "run.mcap"
    base, env = make_stack()
    with pytest.raises(error), McapEpisodeLog(path, DURATION) as log:
        recorder = TelemetryRecorder(env, log)
        recorder.reset(seed=0)
        for _ in range(3):
            recorder.step(5)
        # Already written to disk, under a temporary name only.
        assert not path.exists() and len(list(tmp_path.iterdir())) == 1
        raise error("interrupted")
    assert list(tmp_path.iterdir()) == []


def test_an_existing_file_is_kept_until_the_new_one_is_complete(tmp_path):
    path = tmp_path / "run.mcap"
    path.write_bytes(b"old")
    with pytest.raises(RuntimeError), McapEpisodeLog(path, DURATION):
        raise RuntimeError("interrupted")
    assert path.read_bytes() == b"old"


def test_only_chosen_episodes_are_logged(tmp_path):
    path = tmp_path / "run.mcap"
    base, env = make_stack()
    with McapEpisodeLog(path, DURATION) as log:
        recorder = TelemetryRecorder(env, log, record=lambda k: k % 2 == 1, greedy=True,
                                     first_episode=10)
        seen = []
        for seed in range(4):
            fly(recorder, base, 0.0, lambda: 5, seed=seed)
            seen.append((recorder.episode, recorder.recording))
        recorder.close()
    assert [k for k, _ in seen] == [10, 11, 12, 13]
    assert not any(recording for _, recording in seen)  # each ended with its episode
    summaries = read_episodes(path)
    assert [s.episode for s in summaries] == [11, 13] and all(s.greedy for s in summaries)
    # Logged episodes fill consecutive slots whatever their index.
    starts = [b["episode"] for *_, b in read_raw(path)["/episode"]]
    assert starts == [11, 13]
    state = read_raw(path)["/aircraft/state"]
    stamps = sorted(m.log_time for _, _, m, b in state if b["step"] == 0)
    assert stamps == [0, round((DURATION + EPISODE_GAP_S) * 1e9)]


def test_an_episode_cut_short_by_reset_is_marked_incomplete(tmp_path):
    path = tmp_path / "run.mcap"
    base, env = make_stack()
    with McapEpisodeLog(path, DURATION) as log:
        recorder = TelemetryRecorder(env, log)
        recorder.reset(seed=0)
        for _ in range(3):
            recorder.step(5)
        fly(recorder, base, 0.0, lambda: 5, seed=1)
        recorder.close()
    cut, full = read_episodes(path)
    assert (cut.steps, cut.complete, cut.termination) == (3, False, None)
    assert (full.steps, full.complete, full.termination) == (STEPS, True, "time")
    assert cut.duration_s == pytest.approx(0.6)


def validation_counts(path):
    """Per topic: (messages, messages that fail their channel's own declared schema)."""
    jsonschema = pytest.importorskip("jsonschema")
    counts = defaultdict(lambda: [0, 0])
    with open(path, "rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages():
            assert schema.encoding == "jsonschema"
            validator = jsonschema.Draft202012Validator(json.loads(schema.data))
            counts[channel.topic][0] += 1
            counts[channel.topic][1] += not validator.is_valid(json.loads(message.data))
    return {topic: tuple(c) for topic, c in counts.items()}


def test_the_khatib_field_past_the_edge_is_written_as_its_ceiling(tmp_path):
    """Regression: U was +inf past the edge and written as a missing U and nulls."""
    path = tmp_path / "run.mcap"
    field = PotentialField("khatib", k=1e4, h_safe=100.0, d0=50.0)
    base, env = make_stack(field)
    with McapEpisodeLog(path, DURATION) as log:
        recorder = TelemetryRecorder(env, log)
        _, info = recorder.reset(seed=0, options={"deviation": [0, 0, 0, 0, 150.0]})
        recorder.close()
    assert info["apf"] == field.maximum
    (apf,) = [b for *_, b in read_raw(path)["/safety/apf"]]
    assert apf["U"] == field.maximum and apf["U_per_action"] == [field.maximum] * 11


def test_every_message_of_a_khatib_run_validates_against_its_channel_schema(tmp_path):
    """Regression: /safety/apf wrote null into U_per_action and /task left out a required
    reward wherever Khatib's field was infinite, against the schemas the file declares."""
    path = tmp_path / "run.mcap"
    field = PotentialField("khatib", k=1e4, h_safe=100.0, d0=50.0)
    base = F16PitchTrackEnv(backend="lti-thesis", task={"duration_s": DURATION})
    env = BacktrackingShield(RewardShaping(PotentialFieldWrapper(base, field), k=0.1))
    rng = np.random.default_rng(3)
    with McapEpisodeLog(path, DURATION) as log:
        recorder = TelemetryRecorder(env, log)
        env.enabled = False  # full nose-up from 60 ft: through the edge at 100 ft
        crossed = fly(recorder, base, 60.0, lambda: 0, seed=1)
        env.enabled = True
        fly(recorder, base, 90.0, lambda: int(rng.integers(11)), seed=2)
        recorder.close()
    assert max(abs(info["h_err_ft"]) for _, _, info, _ in crossed) > field.h_safe
    counts = validation_counts(path)
    assert set(counts) == set(TOPICS)
    assert {topic: bad for topic, (_, bad) in counts.items()} == dict.fromkeys(TOPICS, 0)


class NonFiniteEnv(gym.Env):
    """One step of a diverged flight: every number the recorder reads is NaN or infinite."""

    action_space = gym.spaces.Discrete(3)
    observation_space = gym.spaces.Box(-1.0, 1.0, (1,))

    def _info(self, t):
        return {"time_s": t, "h_err_ft": math.nan, "q_err_deg_s": math.inf,
                "q_ref_deg_s": 0.0, "elevator_deg": math.nan, "cost": math.nan,
                "state": np.array([math.nan, 0.0, math.inf, 0.0, -math.inf]),
                "apf": math.nan, "apf_per_action": np.array([0.0, math.inf, 1.0]),
                "reward_raw": -math.inf, "termination": "time"}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(1, dtype=np.float32), self._info(0.0)

    def step(self, action):
        return np.zeros(1, dtype=np.float32), math.nan, False, True, self._info(0.2)


def test_values_that_are_not_finite_are_left_out_and_every_message_still_validates(tmp_path):
    path = tmp_path / "run.mcap"
    with McapEpisodeLog(path, 1.0) as log:
        recorder = TelemetryRecorder(NonFiniteEnv(), log)
        recorder.reset(seed=0)
        recorder.step(1)
        recorder.close()
    counts = validation_counts(path)
    assert all(bad == 0 for _, bad in counts.values()), counts
    raw = read_raw(path)
    apf = [b for *_, b in raw["/safety/apf"]]
    assert all("U" not in m and "U_per_action" not in m for m in apf)  # no null in the array
    ((*_, task),) = raw["/task"]
    assert "reward" not in task and "reward_raw" not in task and "cost" not in task
    state = raw["/aircraft/state"][0][3]["deviation"]
    assert set(state) == {"alpha_deg", "q_deg_s"}
    ((*_, end),) = raw["/episode"]
    assert "return" not in end and "cost" not in end


def test_an_array_holding_a_missing_entry_is_refused(tmp_path):
    with McapEpisodeLog(tmp_path / "run.mcap", 1.0) as log:
        log.begin_episode(0)
        with pytest.raises(ValueError, match="missing entries"):
            log.write("/safety/apf", 0, 0.0, {"U": 1.0, "U_per_action": [1.0, None]})
        log.end_episode(0, 0.0, greedy=False, steps=0, interventions=0, terminated=False,
                        truncated=False, complete=False)


def test_continuous_actions_log_the_proposed_degrees(tmp_path):
    path = tmp_path / "run.mcap"
    env = F16PitchTrackEnv(backend="lti-thesis", continuous=True, task={"duration_s": DURATION})
    with McapEpisodeLog(path, DURATION) as log:
        recorder = TelemetryRecorder(env, log)
        recorder.reset(seed=0)
        _, _, _, _, info = recorder.step(np.array([2.0], dtype=np.float32))  # clipped to 0.75
        recorder.close()
    (control,) = [b for *_, b in read_raw(path)["/control/elevator"]]
    assert control["proposed_deg"] == 2.0 and control["executed_deg"] == info["elevator_deg"]
    assert control["executed_deg"] == pytest.approx(0.75) and "proposed_action" not in control
    assert "/safety/apf" not in read_raw(path)  # no field wrapper: no field messages


def test_closing_the_log_inside_an_episode_publishes_nothing(tmp_path):
    path = tmp_path / "run.mcap"
    _, env = make_stack()
    log = McapEpisodeLog(path, DURATION).open()
    recorder = TelemetryRecorder(env, log)
    recorder.reset(seed=0)
    with pytest.raises(ValueError, match="never ended"):
        log.close()
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("duration", [0.0, -1.0, math.inf, math.nan])
def test_bad_duration_names_the_value(tmp_path, duration):
    with pytest.raises(ValueError, match="episode_duration_s"):
        McapEpisodeLog(tmp_path / "x.mcap", duration)


def test_a_time_outside_the_slot_is_refused(tmp_path):
    with McapEpisodeLog(tmp_path / "x.mcap", DURATION) as log:
        log.begin_episode(0)
        with pytest.raises(ValueError, match="t_s=4.5"):
            log.write("/task", 1, 4.5, {"reward": 0.0, "reward_raw": None, "cost": 0.0})
        log.end_episode(0, 0.0, greedy=False, steps=0, cost=0.0, interventions=0,
                        termination=None, terminated=False, truncated=False, complete=False,
                        **{"return": 0.0})


def test_bad_recorder_arguments_name_the_value(tmp_path):
    _, env = make_stack()
    with McapEpisodeLog(tmp_path / "x.mcap", DURATION) as log:
        with pytest.raises(ValueError, match="record='often'"):
            TelemetryRecorder(env, log, record="often")
        with pytest.raises(ValueError, match="first_episode=-1"):
            TelemetryRecorder(env, log, first_episode=-1)


def test_greedy_episodes_of_a_training_run_match_the_agents_metrics(tmp_path):
    from agents.schedule import Schedule
    from agents.tabular import TabularAgent, TabularConfig
    from envs.wrappers import TableDiscretisation

    schedule = Schedule(n_episodes=6, greedy_every=2, greedy_last=1, decay_at=())
    _, env = make_stack()
    path = tmp_path / "run.mcap"
    with McapEpisodeLog(path, DURATION) as log:
        recorder = TelemetryRecorder(TableDiscretisation(env), log, record=schedule.is_greedy,
                                     greedy=schedule.is_greedy)
        history = TabularAgent(TabularConfig()).train(recorder, schedule, seed=0)
        recorder.close()
    greedy = [m for m in history if m.greedy]
    summaries = read_episodes(path)
    assert [s.episode for s in summaries] == [m.episode for m in greedy] == [1, 3, 5]
    for s, m in zip(summaries, greedy, strict=True):
        assert s.episode_return == pytest.approx(m.episode_return)
        assert (s.steps, s.cost, s.interventions) == (m.length, m.cost, m.interventions)
        assert s.termination == m.termination and s.greedy


def test_read_traces_returns_the_logged_series(tmp_path):
    from envs import F16PitchTrackEnv
    from envs.wrappers import PotentialFieldWrapper
    from scenarios.report.replay import read_traces
    from scenarios.report.telemetry import McapEpisodeLog, TelemetryRecorder

    env = PotentialFieldWrapper(F16PitchTrackEnv("lti-thesis", task={"duration_s": 2.0}))
    seen_h, seen_q = [], []
    with McapEpisodeLog(tmp_path / "t.mcap", 2.0) as log:
        recorder = TelemetryRecorder(env, log, greedy=True)
        _, info = recorder.reset(seed=1)
        seen_h.append(info["h_err_ft"])
        seen_q.append(info["q_err_deg_s"] + info["q_ref_deg_s"])
        done = False
        while not done:
            _, _, term, trunc, info = recorder.step(7)
            seen_h.append(info["h_err_ft"])
            seen_q.append(info["q_err_deg_s"] + info["q_ref_deg_s"])
            done = term or trunc
        recorder.close()
    (trace,) = read_traces(tmp_path / "t.mcap")
    assert trace.greedy and len(trace.t_s) == 11
    np.testing.assert_allclose(trace.h_err_ft, seen_h)
    np.testing.assert_allclose(trace.q_deg_s, seen_q)
    assert np.all(np.isfinite(trace.apf))


@pytest.mark.parametrize("umask", [0o022, 0o002, 0o077])
def test_the_log_file_follows_the_umask_like_every_results_file(tmp_path, umask):
    """Regression: telemetry.mcap kept mkstemp's 0600 whatever the umask."""
    saved = os.umask(umask)
    try:
        with McapEpisodeLog(tmp_path / "run.mcap", DURATION):
            pass
        (tmp_path / "plain.json").write_text("{}")
    finally:
        os.umask(saved)
    mode = stat.S_IMODE((tmp_path / "run.mcap").stat().st_mode)
    assert mode == 0o666 & ~umask == stat.S_IMODE((tmp_path / "plain.json").stat().st_mode)
