"""The scenario file: a typed, validated description of a grid of training runs.

A scenario is a YAML mapping with these top-level keys (every one optional; the defaults are
the thesis flight study on one seed grid):

==============  ===========================================================================
``name``        slug that prefixes every run directory (default: the file's stem)
``description`` free text
``preset``      the task preset supplying the defaults of the reward weights and the field
                gains (:mod:`scenarios.config.presets`): ``benchmark`` (default) | ``thesis``
``backends``    aircraft backends, each one of :data:`aircraft.BACKENDS`
``conditions``  trim conditions, each ``{vt_fps, h_ft}``
``task``        overrides of :class:`envs.task.TaskConfig` (reward, timing, bands)
``env``         backend settings: ``pitch_mode``, ``rate_hz``, ``thesis_corrected``, and
                the disturbances ``turbulence``, ``gust``, ``sensor_noise`` (off by default)
``safety``      the potential field, the shaping gains and the shield's parameters
``agents``      agents: ``name``, ``kind`` (``tabular`` | ``dqn`` | ``sac`` | ``lqr`` |
                ``reference`` | ``external`` | ``sb3``), ``params``, ``safety``
``protocol``    episodes (or steps), greedy cadence, ε decay, seeds, checkpoint cadence
``log``         what to record besides the metrics (telemetry)
``sweep``       a parameter sweep (:class:`SweepSection`; run by ``flightbench sweep``)
``executor``    where runs execute: ``local`` (process pool, default) or ``ray``
==============  ===========================================================================

It expands (:func:`expand`) into one run per backend × condition × agent × safety
integration × training seed. Values are layered: the defaults of the models below, then the
preset's, then the file, then ``--set key.path=value`` overrides (each value read as YAML).
Everything is checked before anything runs; a problem raises :class:`ScenarioError` (a
:class:`~scenarios.errors.UserError`, exit status 2) whose lines name the file, the key path,
the bad value and what was expected. Unknown keys are errors.

Files are read strictly (:func:`read_yaml_file`): a regular UTF-8 file of at most
:data:`MAX_FILE_BYTES`, plain YAML data only (a safe loader), no key twice in one mapping,
nesting at most :data:`MAX_NESTING` deep, and not empty. No float may be NaN or infinite.
Sizes are counted before anything is built (sweep ranges, grid points, runs: at most
:data:`MAX_SWEEP_VALUES`, :data:`MAX_SWEEP_POINTS`, :data:`MAX_RUNS`). What needs more than
the values (trim, memory, file-name lengths) is checked by :mod:`scenarios.config.preflight`.

The task, tabular and field sections are generated from the dataclasses that use them
(:class:`~envs.task.TaskConfig`, :class:`~agents.tabular.TabularConfig`,
:class:`~envs.wrappers.PotentialField`), so their fields, defaults, descriptions and range
checks have one source.

>>> s = validate({"backends": ["lti-thesis"], "protocol": {"episodes": 10, "greedy_last": 2}})
>>> len(expand(s)), expand(s)[0].run_id
(5, 'scenario__lti-thesis__vt900-h20000__q-learning__pure__seed0')
"""

from __future__ import annotations

import copy
import dataclasses
import importlib
import itertools
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, Field, ValidationError, model_validator

from agents.schedule import Schedule
from aircraft import BACKENDS
from envs.task import TaskConfig
from scenarios.config.agent_specs import SAFETY_BY_KIND, AgentSpec, default_agents
from scenarios.config.generated import TaskSection, section_model
from scenarios.config.limits import MAX_EPISODES, MAX_RUNS, SLUG, STRICT
from scenarios.config.names import EXECUTORS, THESIS_CONDITIONS, condition_slug
from scenarios.config.presets import DEFAULT_PRESET, PRESETS, apply_preset
from scenarios.config.problems import (
    Overrides,
    ScenarioError,
    describe,
    error_lines,
    format_path,
    parse_path,
    problem_line,
)
from scenarios.config.sections import Condition, EnvSection, LogSection, Protocol, SafetySection
from scenarios.config.sweep_sections import SweepSection
from scenarios.config.yamlio import parse_yaml, read_yaml_file, yaml_problem

__all__ = [
    "DEFAULT_SCENARIO",
    "RunSpec",
    "Scenario",
    "ScenarioError",
    "apply_overrides",
    "expand",
    "load_scenario",
    "sweep_conditions",
    "sweep_points",
    "validate",
]

#: The quick scenario ``flightbench run`` uses when given no file.
DEFAULT_SCENARIO = Path(str(resources.files("scenarios") / "default.yaml"))


class Scenario(BaseModel):
    """A whole scenario file (see the module docstring)."""

    model_config = STRICT
    name: str = Field(
        default="scenario", pattern=SLUG, description="Prefix of every run directory."
    )
    description: str = Field(default="", description="What the scenario is for.")
    preset: Literal[tuple(PRESETS)] = Field(  # type: ignore[valid-type]
        default=DEFAULT_PRESET,
        description=f"Task preset, one of {tuple(PRESETS)}: the defaults of the reward "
        "weights, the QPF and RPF gains and the shield's settings (scenarios.config.presets); "
        "a value the file writes wins.",
    )
    backends: list[Literal[BACKENDS]] = Field(  # type: ignore[valid-type]
        default=["jsbsim"], min_length=1, description=f"Aircraft backends, any of {BACKENDS}."
    )
    conditions: list[Condition] = Field(
        default_factory=lambda: [Condition()], min_length=1, description="Trim conditions."
    )
    task: TaskSection = Field(  # type: ignore[valid-type]
        default_factory=TaskSection, description="Task parameters (envs.task.TaskConfig)."
    )
    env: EnvSection = Field(default_factory=EnvSection, description="Backend settings.")
    safety: SafetySection = Field(
        default_factory=SafetySection, description="Parameters of the safety integrations."
    )
    agents: list[AgentSpec] = Field(
        default_factory=default_agents, min_length=1, description="The learners."
    )
    protocol: Protocol = Field(default_factory=Protocol, description="Training and evaluation.")
    log: LogSection = Field(default_factory=LogSection, description="What to record.")
    sweep: SweepSection | None = Field(
        default=None, description="A parameter sweep; such a file runs with flightbench sweep."
    )
    executor: Literal[EXECUTORS] = Field(  # type: ignore[valid-type]
        default="local",
        description=f"Where runs execute, one of {EXECUTORS} (--executor overrides).",
    )

    @model_validator(mode="after")
    def _cross_checks(self) -> Scenario:
        names = [a.name for a in self.agents]
        if len(set(names)) != len(names):
            raise ValueError(f"agents names {names!r}: expected distinct names")
        if "lti-thesis" in self.backends:
            thesis = {(t.vt_fps, t.h_ft) for t in THESIS_CONDITIONS}
            for c in self.conditions:
                if (c.vt_fps, c.h_ft) not in thesis:
                    raise ValueError(
                        f"conditions entry {c.vt_fps:g} ft/s @ {c.h_ft:g} ft with backend "
                        "lti-thesis: expected one of the thesis conditions 900 ft/s @ 20000 ft "
                        "or 500 ft/s @ 10000 ft (use lti-jsbsim or jsbsim elsewhere)"
                    )
        episodes = self.schedule_kwargs()["n_episodes"]
        if episodes > MAX_EPISODES:
            raise ValueError(f"protocol steps={self.protocol.steps!r} make {episodes} episodes "
                             f"of {self.task_config().max_steps} steps: expected at most "
                             f"{MAX_EPISODES}")
        Schedule(**self.schedule_kwargs())  # ValueError names the protocol field
        runs = self.n_runs()  # counted before any list of runs or conditions is built
        if runs > MAX_RUNS:
            sweep_seeds = self.sweep.seeds if self.sweep is not None else None
            key = "sweep.seeds" if sweep_seeds is not None else "protocol.train_seeds"
            seeds = sweep_seeds if sweep_seeds is not None else self.protocol.train_seeds
            raise ValueError(
                f"{key}: {len(seeds)} seeds x {len(self.backends)} backends x "
                f"{len(self.conditions)} conditions x the agents' safety integrations"
                f"{' x the sweep points' if self.sweep else ''} make {runs:.3g} runs; "
                f"expected at most {MAX_RUNS} in one scenario")
        if self.sweep is not None:
            self._check_sweep(self.sweep)
        return self

    def n_runs(self) -> int:
        """Training runs of the grid (of the sweep when there is one), counted, not listed."""
        if self.sweep is None:
            per_agent = sum(len(a.safety) for a in self.agents)
            return (len(self.backends) * len(self.conditions) * per_agent
                    * len(self.protocol.train_seeds))
        sweep = self.sweep
        per_agent = sum(len(sweep.integrations or a.safety) for a in self.agents)
        seeds = sweep.seeds or self.protocol.train_seeds
        return (len(self.backends) * len(self.conditions) * per_agent * sweep.n_points()
                * len(seeds))

    def _check_sweep(self, sweep: SweepSection) -> None:
        hyper = [p.name for p in sweep.parameters if p.section == "agent"]
        for agent in self.agents:
            if hyper and agent.kind != "tabular":
                raise ValueError(
                    f"sweep parameters {hyper!r} with agent {agent.name!r} of kind "
                    f"{agent.kind!r}: expected tabular agents (hyperparameter sweeps are tabular)"
                )
            allowed = SAFETY_BY_KIND[agent.kind]
            for name in sweep.integrations or ():
                if name not in allowed:
                    raise ValueError(f"sweep integrations entry {name!r} for agent "
                                     f"{agent.name!r}: expected one of {allowed}")
        if "lti-thesis" in self.backends:
            thesis = {(t.vt_fps, t.h_ft) for t in THESIS_CONDITIONS}
            for vt, h in sweep_conditions(self.conditions, sweep):
                if (vt, h) not in thesis:
                    raise ValueError(
                        f"sweep parameters reach the condition {vt:g} ft/s @ {h:g} ft with "
                        "backend lti-thesis: "
                        "expected only the thesis conditions (use lti-jsbsim or jsbsim)")

    def task_config(self) -> TaskConfig:
        """The task of every run."""
        task: BaseModel = self.task  # a model built at import time from TaskConfig
        return TaskConfig(**task.model_dump())

    def schedule_kwargs(self) -> dict[str, Any]:
        """Arguments of :class:`~agents.schedule.Schedule` for one training run."""
        p = self.protocol
        episodes = p.episodes
        if p.steps is not None:
            episodes = math.ceil(p.steps / self.task_config().max_steps)
        return {"n_episodes": episodes, "greedy_every": p.greedy_every,
                "greedy_last": p.greedy_last, "decay_at": tuple(p.decay_at),
                "decay_factor": p.decay_factor}

    def schedule(self) -> Schedule:
        """The training schedule of every run."""
        return Schedule(**self.schedule_kwargs())


# --------------------------------------------------------------------------- grid


def sweep_points(sweep: SweepSection) -> list[dict[str, float]]:
    """The sweep's points as ``{parameter: value}`` (one-at-a-time: one key each; grid: all)."""
    if sweep.mode == "grid":
        names = [p.name for p in sweep.parameters]
        return [dict(zip(names, combo, strict=True))
                for combo in itertools.product(*(p.points() for p in sweep.parameters))]
    return [{p.name: v} for p in sweep.parameters for v in p.points()]


def sweep_conditions(
    conditions: Sequence[Condition], sweep: SweepSection
) -> list[tuple[float, float]]:
    """Every trim condition ``(vt_fps, h_ft)`` the sweep's points fly, in order, once each."""
    out: dict[tuple[float, float], None] = {}  # an ordered set
    points = sweep_points(sweep)
    for c in conditions:
        for point in points:
            out[(point.get("vt_fps", c.vt_fps), point.get("h_ft", c.h_ft))] = None
    return list(out)



@dataclass(frozen=True)
class RunSpec:
    """One point of the grid: everything that tells one run from another."""

    scenario: str
    backend: str
    vt_fps: float
    h_ft: float
    agent: str
    kind: str
    safety: str
    seed: int

    @property
    def run_id(self) -> str:
        """Directory name: ``scenario__backend__vtV-hH__agent__safety__seedN``."""
        condition = condition_slug(self.vt_fps, self.h_ft)
        return "__".join((self.scenario, self.backend, condition, self.agent, self.safety,
                          f"seed{self.seed}"))


def expand(scenario: Scenario) -> list[RunSpec]:
    """The runs of a scenario: backend × condition × agent × safety × seed, in that order."""
    return [
        RunSpec(scenario.name, backend, c.vt_fps, c.h_ft, agent.name, agent.kind, safety, seed)
        for backend in scenario.backends
        for c in scenario.conditions
        for agent in scenario.agents
        for safety in agent.safety
        for seed in scenario.protocol.train_seeds
    ]


# --------------------------------------------------------------------------- loading


def apply_overrides(
    raw: dict[str, Any], overrides: Sequence[str]
) -> list[tuple[tuple[str | int, ...], str]]:
    """Apply ``key.path=value`` overrides to ``raw`` in place; values are read as YAML.

    Returns the parsed paths with their original text, so errors can be traced to them.
    """
    applied = []
    defaults = Scenario().model_dump() if overrides else {}
    for text in overrides:
        key, sep, value_text = text.partition("=")
        if not sep or not key.strip():
            raise ScenarioError(f"--set {text!r}: expected key.path=value")
        try:
            path = parse_path(key.strip())
        except ValueError as exc:
            raise ScenarioError(f"--set {describe(text)}: {exc}") from None
        try:
            value = parse_yaml(value_text)
        except yaml.YAMLError as exc:
            raise ScenarioError(f"--set {describe(text)}: the value is {yaml_problem(exc)}"
                                ) from None
        if (len(path) > 1 and isinstance(path[0], str) and isinstance(path[1], int)
                and path[0] not in raw):
            # Overriding an entry of a list the file leaves out: start from the default list.
            raw[path[0]] = defaults[path[0]]
        node: Any = raw
        for depth, part in enumerate(path[:-1]):
            nxt = path[depth + 1]
            if isinstance(node, dict) and not isinstance(part, int):
                node = node.setdefault(part, [] if isinstance(nxt, int) else {})
            elif isinstance(node, list) and isinstance(part, int) and part < len(node):
                node = node[part]
            elif isinstance(node, list) and isinstance(part, int):
                raise ScenarioError(_index_error(text, path[:depth + 1], len(node)))
            else:
                raise ScenarioError(
                    f"--set {text!r}: {format_path(path[:depth + 1])} does not exist in the "
                    "scenario: expected an existing list entry or a mapping key"
                )
        last = path[-1]
        if isinstance(node, dict) and not isinstance(last, int):
            node[last] = value
        elif isinstance(node, list) and isinstance(last, int) and last < len(node):
            node[last] = value
        elif isinstance(node, list) and isinstance(last, int):
            raise ScenarioError(_index_error(text, path, len(node)))
        else:
            raise ScenarioError(
                f"--set {text!r}: {format_path(path)} does not exist in the scenario"
            )
        applied.append((path, text))
    return applied


def _index_error(text: str, path: tuple[str | int, ...], length: int) -> str:
    return (f"--set {describe(text)}: {format_path(path)}: index {path[-1]} is out of range; "
            f"expected an index in [0, {length}) (the list has {length} "
            f"{'entry' if length == 1 else 'entries'})")


def validate(
    raw: Any,
    source: str = "<scenario>",
    overrides: Overrides = (),
) -> Scenario:
    """Validate a parsed scenario mapping; raise :class:`ScenarioError` listing every problem."""
    if not isinstance(raw, dict):
        raise ScenarioError(
            f"{source}: (top level): got {describe(raw)}; expected a mapping of scenario keys"
        )
    # The preset's defaults go into a copy, not the caller's dict, and into each section of
    # its own: a YAML anchor (or one dict given twice) would otherwise carry one agent's
    # defaults into another's section.
    raw = _unshared(raw)
    apply_preset(raw, source, overrides)
    try:
        scenario = Scenario.model_validate(raw)
    except ValidationError as exc:
        raise ScenarioError("\n".join(error_lines(exc, raw, source, overrides, root=Scenario))
                            ) from None
    lines = []
    for i, agent in enumerate(scenario.agents):
        if agent.kind in _SB3_CONFIGS:
            loc = ("agents", i, "params")
            lines += _check_sb3_params(agent.kind, agent.params, raw, source, overrides, loc)
    lines += _check_sb3_algorithms(scenario, raw, source, overrides)
    lines += _check_integration_steps(scenario, raw, source, overrides)
    lines += _check_filter_margin(scenario, raw, source, overrides)
    lines += _check_gust_onset(scenario, raw, source, overrides)
    lines += _check_actuator(scenario, raw, source, overrides)
    if lines:
        raise ScenarioError("\n".join(lines))
    return scenario


def _check_integration_steps(
    scenario: Scenario, raw: Any, source: str,
    overrides: Overrides,
) -> list[str]:
    """JSBSim integrates at env.rate_hz: the agent step must be a whole number of its steps."""
    if "jsbsim" not in scenario.backends:
        return []
    dt, rate = scenario.task_config().dt, scenario.env.rate_hz
    substeps = dt * rate
    if round(substeps) >= 1 and abs(substeps - round(substeps)) <= 1e-9 * max(1.0, substeps):
        return []
    return [problem_line(
        ("task", "dt"), f"expected a whole number (>= 1) of the backend jsbsim's 1/{rate:g} s "
        f"integration steps (env.rate_hz={rate:g}; dt x rate_hz = {substeps:.6g})",
        {"task": {"dt": dt}}, source, overrides)]


def _check_gust_onset(
    scenario: Scenario, raw: Any, source: str, overrides: Overrides,
) -> list[str]:
    """A gust starts on an agent step (where JSBSim starts it): onset_s a whole number of dt."""
    gust = scenario.env.gust
    if gust is None:
        return []
    dt = scenario.task_config().dt
    steps = gust.onset_s / dt
    if abs(steps - round(steps)) <= 1e-9 * max(1.0, steps):
        return []
    return [problem_line(
        ("env", "gust", "onset_s"), f"expected a whole number of task.dt={dt:g} s agent steps",
        raw, source, overrides)]


def _check_actuator(
    scenario: Scenario, raw: Any, source: str, overrides: Overrides,
) -> list[str]:
    """Only JSBSim in the direct pitch mode models the elevator actuator."""
    env = scenario.env
    if not env.actuator:
        return []
    other = [b for b in scenario.backends if b != "jsbsim"]
    if not other and env.pitch_mode == "direct":
        return []
    where = (f"backends {other}" if other else f"env.pitch_mode={env.pitch_mode!r}")
    return [problem_line(("env", "actuator"), f"expected only backend jsbsim in the direct "
                         f"pitch mode, which alone models the actuator (here {where})",
                         {"env": {"actuator": True}}, source, overrides)]


def _unshared(value: Any) -> Any:
    """A deep copy in which no two places share a mapping or list (unlike ``copy.deepcopy``)."""
    if isinstance(value, dict):
        return {key: _unshared(item) for key, item in value.items()}
    if isinstance(value, list):
        return [_unshared(item) for item in value]
    return copy.deepcopy(value)


def _check_filter_margin(
    scenario: Scenario, raw: Any, source: str, overrides: Overrides,
) -> list[str]:
    """The filter holds the band ``margin_ft`` inside its edge: the margin must be below it."""
    margin, band = scenario.safety.filter.margin_ft, scenario.task_config().safe_band_ft
    if margin < band:
        return []
    return [problem_line(("safety", "filter", "margin_ft"),
                         f"expected a value below task.safe_band_ft={band:g}",
                         {"safety": {"filter": {"margin_ft": margin}}}, source, overrides)]


def _check_sb3_algorithms(
    scenario: Scenario, raw: Any, source: str, overrides: Overrides,
) -> list[str]:
    """Each ``kind: sb3`` agent: a known algorithm, its arguments, actions and integrations.

    Reads the agent's ``params_file`` (relative to the scenario file) and merges it under the
    agent's ``params``, so the runs and their configs hold the arguments actually used.
    Imports stable-baselines3 only when the scenario has such an agent.
    """
    lines: list[str] = []

    def problem(path: tuple[str | int, ...], text: str) -> None:
        lines.append(problem_line(path, text, raw, source, overrides))

    for i, agent in enumerate(scenario.agents):
        if agent.kind != "sb3":
            continue
        try:
            from agents import sb3_algorithms as algos
            cls = algos.algorithm_class(agent.algo)
        except ImportError as exc:
            problem(("agents", i, "kind"), "expected an agent kind whose package is installed "
                    f"(stable-baselines3: {exc})")
            continue
        except ValueError as exc:
            problem(("agents", i, "algo"), str(exc).partition(": ")[2])
            continue
        if agent.params_file is not None:
            file = Path(agent.params_file)
            if not file.is_absolute() and Path(source).is_file():
                file = Path(source).parent / file
            try:
                agent.params = {**algos.read_zoo_params(file, agent.params_entry),
                                **agent.params}
            except ValueError as exc:
                problem(("agents", i, "params_file"), f"{file} {exc}")
                continue
        names, _ = algos.constructor_arguments(cls)
        for key in algos.unknown_arguments(cls, agent.params):
            reason = ("is set by the runner" if key in algos.RESERVED_ARGUMENTS
                      else f"is no argument of {agent.algo}")
            problem(("agents", i, "params", key), f"{key} {reason}; expected one of "
                    f"{', '.join(sorted(names))} (or the agent's "
                    f"{', '.join(algos.AGENT_ARGUMENTS)})")
        kinds = algos.action_kinds(cls)
        if agent.actions != "auto" and agent.actions not in kinds:
            problem(("agents", i, "actions"),
                    f"{agent.algo} takes {' and '.join(kinds)} actions only")
        continuous = sb3_continuous(agent)
        bad_keys = bool(algos.unknown_arguments(cls, agent.params))
        if not bad_keys and agent.actions in (*kinds, "auto"):
            try:
                construction = algos.construction_problem(
                    cls, algos.SB3AlgorithmConfig(agent.algo, agent.params), continuous)
            except ValueError as exc:  # a value of the agent's own arguments (obs_scale)
                construction = str(exc)
            if construction is not None:
                problem(("agents", i, "params"),
                        f"{construction}; expected values {agent.algo} accepts")
        for name, settings in agent.mechanisms.items():
            why = algos.mechanism_problem(name, cls)
            if why is None:
                try:
                    algos.MECHANISMS[name].resolved(settings)
                except ValueError as exc:
                    why = str(exc)
            if why is not None:
                problem(("agents", i, "mechanisms", name),
                        f"{why}; expected a mechanism the algorithm fits, with its settings")
        for j, safety in enumerate(agent.safety):
            why = algos.unsupported_mechanism(safety, cls)
            if why is None and continuous and safety in ("backtracking", "shield"):
                why = (f"{agent.algo} flies continuous actions here, and the backtracking "
                       "shield picks among discrete levels")
            if why is not None:
                problem(("agents", i, "safety", j), f"{why}; expected another integration")
    return lines


def sb3_continuous(agent: Any) -> bool:
    """Whether a ``kind: sb3`` agent flies the continuous env (its algorithm decides on auto)."""
    if agent.actions != "auto":
        return bool(agent.actions == "continuous")
    from agents.sb3_algorithms import action_kinds, algorithm_class

    return "discrete" not in action_kinds(algorithm_class(agent.algo))


#: The SB3 agents' config classes by kind: (module, class name, model name, description).
_SB3_CONFIGS = {
    "dqn": ("agents.dqn", "DQNConfig", "DQNParams", "Hyperparameters of the DQN agent."),
    "sac": ("agents.sac", "SACConfig", "SACParams", "Hyperparameters of the SAC agent."),
}


def _check_sb3_params(
    kind: str,
    params: Mapping[str, Any],
    raw: Any,
    source: str,
    overrides: Overrides,
    loc: tuple[str | int, ...],
) -> list[str]:
    """Check DQN or SAC hyperparameters against the agent's config dataclass, imported lazily."""
    module_name, class_name, model_name, description = _SB3_CONFIGS[kind]
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        return [f"{source}: {format_path(loc[:2])}.kind: got {kind!r}; expected an agent kind "
                f"whose package is installed ({module_name}: {exc})"]
    config_cls = getattr(module, class_name, None)
    if not isinstance(config_cls, type) or not dataclasses.is_dataclass(config_cls):
        return []  # nothing to check against; the agent's own constructor will check
    model = _sb3_model(config_cls, model_name, description)
    try:
        model.model_validate(dict(params))
    except ValidationError as exc:
        fields = [f.name for f in dataclasses.fields(config_cls) if f.name != "integration"]
        return error_lines(exc, raw, source, overrides, prefix=loc, known_fields=fields,
                           root=Scenario)
    return []


@cache
def _sb3_model(config_cls: type, model_name: str, description: str) -> type[BaseModel]:
    # The integration comes from the agent's safety list, not from its hyperparameters.
    return section_model(config_cls, model_name, description, exclude=("integration",))


def load_scenario(path: str | Path | None = None, overrides: Sequence[str] = ()) -> Scenario:
    """Read, layer and validate one scenario file (``None``: the quick default)."""
    file = Path(path) if path is not None else DEFAULT_SCENARIO
    source = str(path) if path is not None else str(DEFAULT_SCENARIO)
    raw = read_yaml_file(file)
    if raw is None or raw == {}:
        # An empty file would otherwise run the whole built-in default grid (JSBSim, 3000
        # episodes), which is never what an empty file means.
        raise ScenarioError(f"{source}: (top level): the file holds no scenario keys (empty "
                            "or only comments); expected a mapping such as 'backends: "
                            "[lti-thesis]'")
    if isinstance(raw, dict) and "name" not in raw:
        raw["name"] = re.sub(r"[^a-z0-9._-]+", "-", file.stem.lower()).strip("-") or "scenario"
    applied = apply_overrides(raw, overrides) if isinstance(raw, dict) else []
    return validate(raw, source, applied)
