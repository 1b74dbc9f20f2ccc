"""A run's resolved config: made from a scenario, compared with the stored one, built from.

Each grid point (:class:`~scenarios.config.schema.RunSpec`) is first *resolved* into a plain
JSON-able config (:func:`resolve`): the task, the env stack of its safety integration
(:mod:`scenarios.config.integrations`), the agent config after the integration, the
schedule and the evaluation seeds. That config is all a worker needs, it is saved as
``config.json``, and a run can be rebuilt from it alone (:func:`build_env`,
:func:`build_agent`).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Any

import gymnasium as gym

from envs.wrappers import WrapperStack
from envs.wrappers.potential import KHATIB_U_MAX
from scenarios.config.integrations import integration
from scenarios.config.names import AGENT_KINDS
from scenarios.config.schema import RunSpec, Scenario, sb3_continuous
from scenarios.results import store
from scenarios.run.episodes import EpisodeStats

__all__ = ["build_agent", "build_env", "disturbance_kwargs", "episodes_of", "holds_config",
           "load_agent", "resolve"]


def resolve(scenario: Scenario, spec: RunSpec) -> dict[str, Any]:
    """The plain config of one run (``config.json``; see :mod:`scenarios.results.store`)."""
    agent = next(a for a in scenario.agents if a.name == spec.agent)
    params, stack = integration(spec.safety, scenario, agent)
    env = scenario.env.model_dump()
    if agent.kind == "reference":
        from agents.reference import acts_continuously

        if acts_continuously(params):  # only then: every other config stays as it was
            env["continuous"] = True
    if agent.kind == "sac":  # SAC flies the elevator continuously
        env["continuous"] = True
    if agent.kind == "external" and agent.actions == "continuous":
        env["continuous"] = True
    if agent.kind == "sb3" and sb3_continuous(agent):
        env["continuous"] = True
    schedule = scenario.schedule_kwargs()
    schedule["decay_at"] = list(schedule["decay_at"])
    return {
        "format": store.CONFIG_FORMAT,
        "run_id": spec.run_id,
        "scenario": scenario.name,
        "preset": scenario.preset,
        "grid": asdict(spec),
        "task": asdict(scenario.task_config()),
        "env": env,
        "safety": scenario.safety.model_dump(),
        "agent": {"name": agent.name, "kind": agent.kind, "params": params},
        "wrappers": stack.to_layers(),
        "schedule": schedule,
        "eval_seeds": list(scenario.protocol.eval_seeds),
        "checkpoint_every": scenario.protocol.checkpoint_every,
        "trainer": scenario.protocol.trainer,
        "log": scenario.log.model_dump(),
    }


def disturbance_kwargs(env_cfg: Mapping[str, Any]) -> dict[str, Any]:
    """The env's disturbance arguments of a config's ``env`` section (absent while off)."""
    return {name: env_cfg[name] for name in ("turbulence", "gust", "sensor_noise")
            if name in env_cfg}


def build_env(
    config: Mapping[str, Any], telemetry: Callable[[gym.Env], gym.Env] | None = None
) -> EpisodeStats:
    """The env stack of a resolved config, topped by :class:`EpisodeStats`.

    ``env.continuous`` (set by :func:`resolve` for SAC and the reference controllers that
    command the elevator continuously) builds the env with ``Box`` actions in degrees.
    """
    from envs.f16 import F16PitchTrackEnv

    grid, env_cfg = config["grid"], config["env"]
    env: gym.Env = F16PitchTrackEnv(
        backend=grid["backend"], vt_fps=grid["vt_fps"], h_ft=grid["h_ft"],
        task=dict(config["task"]), pitch_mode=env_cfg["pitch_mode"],
        rate_hz=env_cfg["rate_hz"], thesis_corrected=env_cfg["thesis_corrected"],
        continuous=bool(env_cfg.get("continuous", False)),
        actuator=bool(env_cfg.get("actuator", False)), **disturbance_kwargs(env_cfg),
    )
    env = WrapperStack.from_layers(config["wrappers"]).wrap(env)
    if telemetry is not None:
        env = telemetry(env)
    return EpisodeStats(env)


def _config_class(kind: str) -> Any:
    """The agent config class of ``kind`` (no torch import for DQN's and SAC's)."""
    if kind == "tabular":
        from agents.tabular import TabularConfig

        return TabularConfig
    if kind == "lqr":
        from agents.classical import LQRConfig

        return LQRConfig
    if kind == "reference":
        from agents.reference import ReferenceConfig

        return ReferenceConfig
    if kind == "sac":
        from agents.sac import SACConfig

        return SACConfig
    from agents.dqn import DQNConfig

    return DQNConfig


def build_agent(config: Mapping[str, Any]) -> Any:
    """A fresh agent for a resolved config (DQN and SAC imported only when needed).

    An external agent comes from its factory, called with its params and the run's seed.
    """
    agent = config["agent"]
    if agent["kind"] == "external":
        from agents.external import make_external

        return make_external(agent["params"]["entry_point"], agent["params"]["params"],
                             int(config["grid"]["seed"]), agent["name"])
    if agent["kind"] in ("sb3", "dqn", "sac"):
        # The one SB3 agent (torch and SB3, only for such a run); dqn and sac are its presets.
        from agents.sb3_generic import SB3AlgorithmAgent, SB3AlgorithmConfig

        if agent["kind"] == "sb3":
            return SB3AlgorithmAgent(SB3AlgorithmConfig.from_dict(agent["params"]))
        return SB3AlgorithmAgent(_config_class(agent["kind"]).from_dict(agent["params"]))
    if agent["kind"] == "tabular":
        from agents.tabular import TabularAgent

        return TabularAgent(_config_class("tabular").from_dict(agent["params"]))
    if agent["kind"] == "lqr":
        from agents.classical import LQRAgent

        return LQRAgent(_config_class("lqr").from_dict(agent["params"]))
    if agent["kind"] == "reference":
        from agents.reference import ReferenceAgent

        return ReferenceAgent(_config_class("reference").from_dict(agent["params"]))
    raise ValueError(f"agent kind {agent['kind']!r}: expected one of {AGENT_KINDS}")


def load_agent(config: Mapping[str, Any], path: str | os.PathLike[str]) -> Any:
    """The agent of a resolved config, read back from ``path`` by its own ``load``.

    A built-in agent's class reads its file without unpickling anything; an external agent
    is made by its factory and loads what its ``save`` wrote.
    """
    agent = config["agent"]
    if agent["kind"] == "external":
        from agents.external import load_external

        return load_external(agent["params"]["entry_point"], agent["params"]["params"],
                             int(config["grid"]["seed"]), path, agent["name"])
    return type(build_agent(config)).load(path)


def holds_config(run_dir: Path, config: Mapping[str, Any]) -> bool:
    """Whether ``run_dir``'s stored config is ``config``.

    Agent parameters added to the agent's config class after a run was written count at
    their defaults, which keep the behaviour the run had: upgrading flightbench does not
    orphan a results store (likewise the field's ``u_max`` in a thesis-form field, on which
    it does not act). A ``config.json`` that cannot be read holds no other config
    (``True``): the run is corrupt, and the runner starts it again with ``config``.
    """
    try:
        stored = _with_thesis_ceiling(store.read_json(Path(run_dir) / store.CONFIG))
    except (OSError, ValueError):
        return True
    wanted = store.normalise(config)
    if stored == wanted:
        return True
    agent = stored.get("agent") if isinstance(stored, dict) else None
    if not isinstance(agent, dict) or not isinstance(agent.get("params"), dict):
        return False
    if agent.get("kind") not in AGENT_KINDS or agent.get("kind") in ("external", "sb3"):
        return False  # no config class whose later fields could count at their defaults
    try:
        params = _config_class(agent["kind"]).from_dict(agent["params"]).to_dict()
    except (TypeError, ValueError):
        return False
    return store.normalise({**stored, "agent": {**agent, "params": params}}) == wanted


def _with_thesis_ceiling(value: Any) -> Any:
    """``value`` with ``u_max`` in each thesis-form field dict written before it existed.

    The ceiling acts on Khatib's form only, so such a run is the run asked for; a stored
    Khatib-form field without it is not (its field was infinite past the edge).
    """
    if isinstance(value, list):
        return [_with_thesis_ceiling(v) for v in value]
    if not isinstance(value, dict):
        return value
    value = {k: _with_thesis_ceiling(v) for k, v in value.items()}
    if value.get("form") == "thesis" and "rho0" in value and "u_max" not in value:
        value["u_max"] = KHATIB_U_MAX
    return value


def episodes_of(config: Mapping[str, Any]) -> int:
    """How many episodes a run plays, training and evaluation (its progress-bar weight)."""
    seeds = len(config["eval_seeds"])
    stack = WrapperStack.from_layers(config["wrappers"])
    shielded = stack.shield or stack.filter  # evaluated with the mechanism on and off
    return int(config["schedule"]["n_episodes"]) + seeds * (2 if shielded else 1)
