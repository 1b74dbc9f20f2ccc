"""Scenario runs in disturbed air: switched on by name, recorded, reproducible, off by default."""

from __future__ import annotations

from rich.console import Console

from scenarios.config.schema import expand, validate
from scenarios.results import store
from scenarios.run.configs import build_env, resolve
from scenarios.run.runner import run_scenarios
from scenarios.run.training import uses_lockstep

ROUGH_ENV = {"turbulence": "light", "sensor_noise": "low",
             "gust": {"amplitude_fps": 10.0, "onset_s": 1.0, "duration_s": 0.6}}
TINY = {
    "name": "rough",
    "backends": ["lti-thesis", "jsbsim"],
    "task": {"duration_s": 4.0},
    "env": ROUGH_ENV,
    "agents": [{"name": "q", "kind": "tabular", "safety": ["pure"]}],
    "protocol": {"episodes": 4, "greedy_every": 0, "greedy_last": 1, "decay_at": [],
                 "train_seeds": [0], "eval_seeds": [100, 101], "checkpoint_every": 0},
    "log": {"telemetry": "none"},
}


def quiet() -> Console:
    return Console(file=open("/dev/null", "w"), width=200)  # noqa: SIM115


def without_wall(rows):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


def test_still_air_configs_carry_no_disturbance_keys():
    scenario = validate({**TINY, "env": {}})
    for spec in expand(scenario):
        config = resolve(scenario, spec)
        assert set(config["env"]) == {"pitch_mode", "rate_hz", "thesis_corrected"}
        assert uses_lockstep(config) == (spec.backend == "lti-thesis")


def test_disturbed_runs_record_the_air_and_repeat_exactly(tmp_path):
    scenario = validate(TINY)
    for spec in expand(scenario):
        config = resolve(scenario, spec)
        assert {k: config["env"][k] for k in ROUGH_ENV} == {
            **ROUGH_ENV, "gust": {**ROUGH_ENV["gust"], "length_ft": None}}
        assert not uses_lockstep(config)
        env = build_env(config).unwrapped
        assert env.settings.turbulence == "light" and env.settings.sensor_noise == "low"
    rows = {}
    for name in ("first", "second"):
        status, _ = run_scenarios([scenario], tmp_path / name, 1, quiet())
        assert status == 0
        rows[name] = {run.name: without_wall(store.read_jsonl(run / "eval.jsonl"))
                      for run in sorted((tmp_path / name).iterdir())}
    assert rows["first"] == rows["second"]
    calm = validate({**TINY, "env": {}})
    status, _ = run_scenarios([calm], tmp_path / "calm", 1, quiet())
    assert status == 0
    for run in sorted((tmp_path / "calm").iterdir()):
        still = without_wall(store.read_jsonl(run / "eval.jsonl"))
        assert still != rows["first"][run.name]


def test_the_actuator_key_reaches_the_jsbsim_env_and_is_recorded():
    scenario = validate({**TINY, "backends": ["jsbsim"], "env": {"actuator": True}})
    (spec,) = expand(scenario)
    config = resolve(scenario, spec)
    assert config["env"]["actuator"] is True
    assert build_env(config).unwrapped.settings.actuator is True
