"""The scenario file: a typed, validated description of a grid of training runs.

A scenario is a YAML mapping with these top-level keys (every one optional; the defaults are
the thesis flight study on one seed grid):

==============  ===========================================================================
``name``        slug that prefixes every run directory (default: the file's stem)
``description`` free text
``backends``    aircraft backends, each one of :data:`aircraft.BACKENDS`
``conditions``  trim conditions, each ``{vt_fps, h_ft}``
``task``        overrides of :class:`envs.task.TaskConfig` (reward, timing, bands)
``env``         backend settings: ``pitch_mode``, ``rate_hz``, ``thesis_corrected``
``safety``      the potential field, the shaping gains and the shield's parameters
``agents``      learners: ``name``, ``kind`` (``tabular`` | ``dqn``), ``params``, ``safety``
``protocol``    episodes (or steps), greedy cadence, ε decay, seeds, checkpoint cadence
``log``         what to record besides the metrics (telemetry)
``sweep``       a parameter sweep (:class:`SweepSection`; run by ``flightbench sweep``)
``executor``    where runs execute: ``local`` (process pool, default) or ``ray``
==============  ===========================================================================

It expands (:func:`expand`) into one run per backend × condition × agent × safety
integration × training seed. Values are layered: the defaults of the models below, then the
file, then ``--set key.path=value`` overrides (each value read as YAML). Everything is checked
before anything runs; a problem raises :class:`ScenarioError` (a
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

import ast
import codecs
import dataclasses
import inspect
import itertools
import math
import os
import re
import stat
import textwrap
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    create_model,
    model_validator,
)

from agents.schedule import Schedule
from agents.tabular import TabularConfig
from aircraft import BACKENDS
from envs.task import OBS_HIGH, TaskConfig
from envs.wrappers import DEFAULT_LOOKAHEAD_S, DEFAULT_PENALTY, DEFAULT_U_HIGH, OVERRIDES
from envs.wrappers.discretise import THESIS_TABLE1, BinSpec
from envs.wrappers.potential import PotentialField
from scenarios.config.integrations import DQN_SAFETY, TABULAR_SAFETY
from scenarios.config.names import EXECUTORS, THESIS_CONDITIONS, condition_slug
from scenarios.errors import UserError

__all__ = [
    "DEFAULT_SCENARIO",
    "SWEEP_CONDITION_PARAMETERS",
    "SWEEP_PARAMETERS",
    "RunSpec",
    "Scenario",
    "ScenarioError",
    "SweepParameter",
    "SweepRange",
    "SweepSection",
    "apply_overrides",
    "expand",
    "load_scenario",
    "read_yaml_file",
    "sweep_conditions",
    "sweep_points",
    "validate",
]

#: The quick scenario ``flightbench run`` uses when given no file.
DEFAULT_SCENARIO = Path(str(resources.files("scenarios") / "default.yaml"))

#: Tabular hyperparameters a sweep may vary (the numeric fields of TabularConfig).
SWEEP_PARAMETERS = ("alpha", "gamma", "epsilon", "tau", "k_softmax", "k_qpf", "q_init")
#: Trim-condition fields a sweep may vary.
SWEEP_CONDITION_PARAMETERS = ("vt_fps", "h_ft")

_SLUG = r"^[a-z0-9][a-z0-9._-]*$"
# allow_inf_nan=False: no float field of a scenario has a meaning for NaN or an infinity (a
# NaN airspeed would otherwise fail a range check with a message about the range).
_STRICT = ConfigDict(extra="forbid", strict=True, use_attribute_docstrings=True,
                     allow_inf_nan=False)

#: Largest scenario or study file read (a YAML file of a few kilobytes is typical).
MAX_FILE_BYTES = 1 << 20
#: Deepest nesting of mappings and lists in a file or a --set value (a scenario needs 4).
MAX_NESTING = 32
#: Most keys in one --set path.
MAX_PATH_KEYS = 16
#: Shortest and longest agent time step, s (JSBSim at the highest rate_hz steps 1e-4 s).
DT_RANGE_S = (1e-4, 10.0)
#: Most agent steps in one episode (the thesis task has 500).
MAX_EPISODE_STEPS = 1_000_000
#: Most training episodes of one run (the thesis trains 3000).
MAX_EPISODES = 10_000_000
#: Most values in one sweep range, and most points in a whole sweep.
MAX_SWEEP_VALUES = 10_000
MAX_SWEEP_POINTS = 100_000
#: Most seeds in a seed list.
MAX_SEEDS = 10_000
#: Most training runs one scenario (or sweep) expands into.
MAX_RUNS = 20_000


class ScenarioError(UserError):
    """A scenario that failed validation; one line per problem (exit status 2)."""


# --------------------------------------------------------------------------- generated sections


def _field_docs(cls: type) -> dict[str, str]:
    """Per-field descriptions of a dataclass: attribute docstrings or its ``Attributes:`` list."""
    docs: dict[str, str] = {}
    lines = inspect.cleandoc(cls.__doc__ or "").splitlines()
    if "Attributes:" in lines:
        current = None
        for line in lines[lines.index("Attributes:") + 1:]:
            if line and not line.startswith(" "):
                break
            match = re.match(r"^    (\w+): (.*)$", line)
            if match:
                current = match.group(1)
                docs[current] = match.group(2)
            elif current and line.strip():
                docs[current] += " " + line.strip()
    body = ast.parse(textwrap.dedent(inspect.getsource(cls))).body[0]
    assert isinstance(body, ast.ClassDef)
    for node, after in zip(body.body, body.body[1:], strict=False):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                and isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant)
                and isinstance(after.value.value, str)):
            docs[node.target.id] = inspect.cleandoc(after.value.value)
    return docs


def _listify(hint: Any) -> Any:
    """YAML has lists, not tuples: accept a list wherever the dataclass holds a tuple."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
        return list[_listify(args[0])]
    if origin in (typing.Union, types.UnionType):
        return typing.Union[tuple(_listify(a) for a in args)]  # noqa: UP007
    return hint


def _section_model(
    cls: type, name: str, doc: str, exclude: tuple[str, ...] = (),
    bounds: Callable[[BaseModel], None] | None = None,
) -> type[BaseModel]:
    """A strict pydantic model mirroring dataclass ``cls``; its own checks run after the types.

    ``bounds`` runs first: limits the dataclass does not know (and that keep its own checks
    from overflowing), raising ``ValueError`` naming the field.
    """
    hints = typing.get_type_hints(cls)
    docs = _field_docs(cls)
    fields: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.name in exclude:
            continue
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        if isinstance(default, tuple):
            default = list(default)
        fields[f.name] = (_listify(hints[f.name]),
                          Field(default=default, description=docs.get(f.name)))

    def build(self: BaseModel) -> BaseModel:
        if bounds is not None:
            bounds(self)
        cls(**self.model_dump())  # raises ValueError naming the field and the bad value
        return self

    return create_model(
        name,
        __config__=_STRICT,
        __doc__=doc,
        __validators__={"_dataclass_checks": model_validator(mode="after")(build)},
        **fields,
    )


def _task_bounds(task: Any) -> None:
    """A usable time step, and an episode of at least one and at most MAX_EPISODE_STEPS steps."""
    low, high = DT_RANGE_S
    if not low <= task.dt <= high:
        raise ValueError(f"dt={task.dt!r}: expected a time step in [{low:g}, {high:g}] s")
    steps = task.duration_s / task.dt
    if not steps <= MAX_EPISODE_STEPS:
        raise ValueError(f"duration_s={task.duration_s!r}: expected at most "
                         f"{MAX_EPISODE_STEPS} steps of dt={task.dt!r} s per episode "
                         f"(this is {steps:.3g})")
    if round(steps) < 1:
        raise ValueError(f"duration_s={task.duration_s!r}: expected at least one step of "
                         f"dt={task.dt!r} s per episode")


TaskSection = _section_model(
    TaskConfig, "TaskSection", "Task parameters: overrides of envs.task.TaskConfig.",
    bounds=_task_bounds,
)
TabularParams = _section_model(
    TabularConfig, "TabularParams", "Hyperparameters of the tabular agent (TabularConfig)."
)
FieldSection = _section_model(
    PotentialField, "FieldSection", "The potential field over the altitude error (SPEC §5)."
)


# --------------------------------------------------------------------------- written sections


class Condition(BaseModel):
    """One trim condition of the aircraft."""

    model_config = _STRICT
    vt_fps: float = Field(900.0, gt=0, le=2000, description="Trim true airspeed, ft/s.")
    h_ft: float = Field(20000.0, ge=0, le=60000, description="Trim altitude, ft.")

    @property
    def label(self) -> str:
        """The condition in a run id: ``vt900-h20000``."""
        return condition_slug(self.vt_fps, self.h_ft)


class EnvSection(BaseModel):
    """Settings of the aircraft backend shared by every run."""

    model_config = _STRICT
    pitch_mode: Literal["direct", "fbw"] = Field(
        "direct", description="JSBSim pitch channel (also which linearisation lti-jsbsim uses)."
    )
    rate_hz: float = Field(120.0, gt=0, le=10000, description="JSBSim integration rate, Hz.")
    thesis_corrected: bool = Field(
        False, description="lti-thesis at 500 ft/s uses the altitude-row-corrected model."
    )


class ShieldSection(BaseModel):
    """Parameters of the backtracking shield (envs.wrappers.BacktrackingShield)."""

    model_config = _STRICT
    u_high: float = Field(
        DEFAULT_U_HIGH, gt=0, description="Field strength at which the shield always overrides."
    )
    penalty: float = Field(
        DEFAULT_PENALTY, ge=0, description="Penalty the agent charges to an overridden action."
    )
    override: Literal[OVERRIDES] = Field(  # type: ignore[valid-type]
        "random", description="How the executed recovery action is picked."
    )


class SafetySection(BaseModel):
    """Everything the safety integrations share: the field, shaping gains, the shield."""

    model_config = _STRICT
    field: FieldSection = Field(  # type: ignore[valid-type]
        default_factory=FieldSection, description="The potential field U(h_err) >= 0."
    )
    lookahead_s: float = Field(
        DEFAULT_LOOKAHEAD_S, gt=0, le=60,
        description="Horizon of the per-action field prediction (softmax), s.",
    )
    rpf_k: float = Field(
        0.1, ge=0, description="Gain of reward shaping r' = r - k U(s') (tabular rpf, dqn shaping)."
    )
    dqn_shaping: Literal["rpf", "potential"] = Field(
        "potential",
        description="Form of the DQN 'shaping' integration: thesis RPF or potential-based "
        "(Ng et al.), which keeps the optimal policy.",
    )
    potential_k: float = Field(
        0.1, ge=0, description="Scale of Phi = -k U for potential-based shaping."
    )
    shield: ShieldSection = Field(
        default_factory=ShieldSection, description="The backtracking shield."
    )


_Seeds = Annotated[list[Annotated[int, Field(ge=0, lt=2**32)]],
                   Field(min_length=1, max_length=MAX_SEEDS)]


class Protocol(BaseModel):
    """How long each run trains, when it is greedy, and on which seeds it trains and is scored."""

    model_config = _STRICT
    episodes: int = Field(3000, ge=1, le=MAX_EPISODES,
                          description="Training episodes per run (thesis 3000).")
    steps: int | None = Field(
        None, ge=1, le=MAX_EPISODES * MAX_EPISODE_STEPS,
        description="Alternative to episodes: training steps per run, rounded up to whole "
        "episodes of the task's length. Set one of episodes and steps.",
    )
    greedy_every: int = Field(
        50, ge=0, description="Every greedy_every-th training episode is greedy (0: none)."
    )
    greedy_last: int = Field(300, ge=0, description="The last greedy_last episodes are greedy.")
    decay_at: list[Annotated[int, Field(ge=1)]] = Field(
        [500, 1000], description="Episodes at which ε is multiplied by decay_factor."
    )
    decay_factor: float = Field(0.5, gt=0, le=1, description="Factor of each ε decay.")
    train_seeds: _Seeds = Field(
        [0, 1, 2, 3, 4], description="Training seeds; one run per seed (at least 5 for CIs)."
    )
    eval_seeds: _Seeds = Field(
        list(range(10_000, 10_010)),
        description="Fixed seeds of the greedy evaluation episodes after training, shared by "
        "every run so that runs are scored on the same initial states.",
    )
    checkpoint_every: int = Field(
        100, ge=0, description="Episodes between resumable checkpoints (0: only at the end)."
    )
    trainer: Literal["auto", "gymnasium"] = Field(
        "auto",
        description="auto: tabular runs on the LTI backends train on the fused lock-step "
        "kernel, which reproduces the Gymnasium stack bit for bit a few hundred times faster "
        "but keeps no checkpoint (an interrupted run is repeated); everything else, and every "
        "run under gymnasium, trains episode by episode through the env stack, checkpointed.",
    )

    @model_validator(mode="after")
    def _one_length(self) -> Protocol:
        if "steps" in self.model_fields_set and "episodes" in self.model_fields_set:
            raise ValueError("steps and episodes are both set: expected one of them")
        for name in ("train_seeds", "eval_seeds"):
            seeds = getattr(self, name)
            if len(set(seeds)) != len(seeds):
                raise ValueError(f"{name}={seeds!r}: expected distinct seeds")
        if self.steps is None:
            Schedule(self.episodes, self.greedy_every, self.greedy_last, tuple(self.decay_at),
                     self.decay_factor)  # ValueError names the field
        return self


class LogSection(BaseModel):
    """What each run records besides its metrics, summary and checkpoint."""

    model_config = _STRICT
    telemetry: Literal["none", "eval", "all"] = Field(
        "eval",
        description="Per-step telemetry (scenarios.report.telemetry, MCAP): none, the evaluation "
        "episodes, or every episode. ('none', not 'off': YAML reads off as false.)",
    )


class SweepRange(BaseModel):
    """Evenly spaced values from ``start`` to ``stop`` inclusive, ``step`` apart."""

    model_config = _STRICT
    start: float = Field(description="First value.")
    stop: float = Field(description="Last value (included when a whole number of steps away).")
    step: float = Field(gt=0, description="Spacing of the values, > 0.")

    @model_validator(mode="after")
    def _ordered(self) -> SweepRange:
        if self.stop < self.start:
            raise ValueError(f"stop={self.stop!r} < start={self.start!r}: expected stop >= start")
        # Counted before any list is built: a range of 10**9 values is refused, not listed.
        steps = (self.stop - self.start) / self.step
        if not steps < MAX_SWEEP_VALUES:
            raise ValueError(f"step={self.step!r}: expected at most {MAX_SWEEP_VALUES} values "
                             f"in the range (this one has {steps + 1:.3g})")
        return self

    def count(self) -> int:
        """How many values the range holds (arithmetic; no list is built)."""
        return math.floor((self.stop - self.start) / self.step + 1e-9) + 1

    def values(self) -> list[float]:
        """The values, rounded to 10 decimals: 0.05 steps give 0.15, not 0.15000000000000002."""
        return [round(self.start + i * self.step, 10) for i in range(self.count())]


class SweepParameter(BaseModel):
    """One swept parameter: a tabular hyperparameter or a trim-condition field."""

    model_config = _STRICT
    name: Literal[SWEEP_PARAMETERS + SWEEP_CONDITION_PARAMETERS] = Field(  # type: ignore[valid-type]
        description=f"What varies: one of {SWEEP_PARAMETERS + SWEEP_CONDITION_PARAMETERS}."
    )
    values: list[float] | None = Field(None, min_length=1, description="The values, listed.")
    range: SweepRange | None = Field(None, description="The values as start, stop, step.")

    @model_validator(mode="after")
    def _checked(self) -> SweepParameter:
        if (self.values is None) == (self.range is None):
            raise ValueError(f"sweep parameter {self.name}: expected exactly one of values and "
                             "range")
        points = self.points()
        if len(set(points)) != len(points):
            raise ValueError(f"values={points!r}: expected distinct values")
        for value in points:
            if self.name in SWEEP_CONDITION_PARAMETERS:
                Condition.model_validate({self.name: value})
            else:
                TabularConfig(**{self.name: value})  # ValueError names the field and value
        return self

    @property
    def is_condition(self) -> bool:
        """Whether the parameter is a trim-condition field (it changes the physics)."""
        return self.name in SWEEP_CONDITION_PARAMETERS

    def points(self) -> list[float]:
        """The swept values."""
        return list(self.values) if self.values is not None else self.range.values()

    def count(self) -> int:
        """How many values the parameter takes (arithmetic for a range)."""
        if self.values is not None:
            return len(self.values)
        assert self.range is not None  # exactly one of the two, checked above
        return self.range.count()


class SweepSection(BaseModel):
    """A parameter sweep over the scenario (see :mod:`scenarios.studies.sweeps`)."""

    model_config = _STRICT
    mode: Literal["one-at-a-time", "grid"] = Field(
        "one-at-a-time",
        description="one-at-a-time: each parameter varies alone, the others at the scenario's "
        "values (a sensitivity analysis); grid: every combination of the parameters' values.",
    )
    parameters: list[SweepParameter] = Field(min_length=1, description="The swept parameters.")
    integrations: list[str] | None = Field(
        None, min_length=1,
        description="Safety integrations swept (default: each agent's safety list); each must "
        "suit every agent's kind.",
    )
    seeds: _Seeds | None = Field(
        None, description="Training seeds of every sweep point (default: protocol.train_seeds)."
    )

    @model_validator(mode="after")
    def _distinct(self) -> SweepSection:
        names = [p.name for p in self.parameters]
        if len(set(names)) != len(names):
            raise ValueError(f"parameters {names!r}: expected distinct parameter names")
        if self.seeds is not None and len(set(self.seeds)) != len(self.seeds):
            raise ValueError(f"seeds={self.seeds!r}: expected distinct seeds")
        if self.integrations is not None and len(set(self.integrations)) != len(
                self.integrations):
            raise ValueError(f"integrations={self.integrations!r}: expected distinct names")
        if self.n_points() > MAX_SWEEP_POINTS:
            raise ValueError(f"parameters {names!r} make {self.n_points():.3g} {self.mode} "
                             f"points: expected at most {MAX_SWEEP_POINTS}")
        return self

    def n_points(self) -> int:
        """How many points the sweep has (arithmetic: the grid is not built)."""
        counts = [p.count() for p in self.parameters]
        return math.prod(counts) if self.mode == "grid" else sum(counts)


class _AgentBase(BaseModel):
    model_config = _STRICT
    name: str = Field(
        pattern=_SLUG, description="Name of the agent in run ids and the leaderboard."
    )


class BinsSection(BaseModel):
    """The table's discretisation: equal-width bins per observation component, from obs[0]."""

    model_config = _STRICT
    lows: list[float] = Field(
        list(THESIS_TABLE1.lows), min_length=1, description="Lower edge per component.")
    highs: list[float] = Field(
        list(THESIS_TABLE1.highs), min_length=1, description="Upper edge per component.")
    counts: list[Annotated[int, Field(ge=1)]] = Field(
        list(THESIS_TABLE1.counts), min_length=1, description="Bins per component.")
    names: list[str] = Field(
        list(THESIS_TABLE1.names), description="Component names, for messages and docs.")

    @model_validator(mode="after")
    def _check(self) -> BinsSection:
        if len(self.counts) > OBS_HIGH.shape[0]:
            raise ValueError(f"counts={self.counts!r}: the observation has only "
                             f"{OBS_HIGH.shape[0]} components")
        if self.names == list(THESIS_TABLE1.names) and len(self.counts) != len(self.names):
            object.__setattr__(self, "names", [f"obs[{j}]" for j in range(len(self.counts))])
        BinSpec(**self.model_dump())  # raises ValueError naming the component and the value
        return self

    def spec(self) -> BinSpec:
        """As the wrapper's :class:`~envs.wrappers.discretise.BinSpec`."""
        return BinSpec(**self.model_dump())


class TabularAgentSpec(_AgentBase):
    """A tabular learner on a table discretisation (thesis Table 1 unless ``bins`` says)."""

    kind: Literal["tabular"] = Field(description="Agent family.")
    params: TabularParams = Field(  # type: ignore[valid-type]
        default_factory=TabularParams,
        description="Hyperparameters; the integration sets policy and qpf where it needs to.",
    )
    safety: list[Literal[TABULAR_SAFETY]] = Field(  # type: ignore[valid-type]
        ["pure"], min_length=1, description=f"Safety integrations, any of {TABULAR_SAFETY}."
    )
    bins: BinsSection = Field(
        default_factory=BinsSection,
        description="The discretisation; changing one list means giving all three.",
    )


class DQNAgentSpec(_AgentBase):
    """A DQN learner (agents.dqn) on the continuous observation."""

    kind: Literal["dqn"] = Field(description="Agent family.")
    params: dict[str, Any] = Field(
        default_factory=dict,
        description="Hyperparameters, checked against agents.dqn's config after the schema.",
    )
    safety: list[Literal[DQN_SAFETY]] = Field(  # type: ignore[valid-type]
        ["none"], min_length=1, description=f"Safety integrations, any of {DQN_SAFETY}."
    )


AgentSpec = Annotated[TabularAgentSpec | DQNAgentSpec, Field(discriminator="kind")]


def _default_agents() -> list[Any]:
    return [TabularAgentSpec(name="q-learning", kind="tabular")]


class Scenario(BaseModel):
    """A whole scenario file (see the module docstring)."""

    model_config = _STRICT
    name: str = Field("scenario", pattern=_SLUG, description="Prefix of every run directory.")
    description: str = Field("", description="What the scenario is for.")
    backends: list[Literal[BACKENDS]] = Field(  # type: ignore[valid-type]
        ["jsbsim"], min_length=1, description=f"Aircraft backends, any of {BACKENDS}."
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
        default_factory=_default_agents, min_length=1, description="The learners."
    )
    protocol: Protocol = Field(default_factory=Protocol, description="Training and evaluation.")
    log: LogSection = Field(default_factory=LogSection, description="What to record.")
    sweep: SweepSection | None = Field(
        None, description="A parameter sweep; such a file runs with flightbench sweep."
    )
    executor: Literal[EXECUTORS] = Field(  # type: ignore[valid-type]
        "local", description=f"Where runs execute, one of {EXECUTORS} (--executor overrides)."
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
        hyper = [p.name for p in sweep.parameters if not p.is_condition]
        for agent in self.agents:
            if hyper and agent.kind != "tabular":
                raise ValueError(
                    f"sweep parameters {hyper!r} with agent {agent.name!r} of kind "
                    f"{agent.kind!r}: expected tabular agents (hyperparameter sweeps are tabular)"
                )
            allowed = TABULAR_SAFETY if agent.kind == "tabular" else DQN_SAFETY
            for name in sweep.integrations or ():
                if name not in allowed:
                    raise ValueError(f"sweep integrations entry {name!r} for agent "
                                     f"{agent.name!r}: expected one of {allowed}")
        if "lti-thesis" in self.backends:
            thesis = {(900.0, 20000.0), (500.0, 10000.0)}
            for vt, h in sweep_conditions(self.conditions, sweep):
                if (vt, h) not in thesis:
                    raise ValueError(
                        f"sweep parameters reach the condition {vt:g} ft/s @ {h:g} ft with "
                        "backend lti-thesis: "
                        "expected only the thesis conditions (use lti-jsbsim or jsbsim)")

    def task_config(self) -> TaskConfig:
        """The task of every run."""
        return TaskConfig(**self.task.model_dump())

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


class _ScenarioLoader(yaml.SafeLoader):
    """PyYAML's safe loader (plain data only), stricter about what a config file may hold.

    * A key given twice in one mapping is an error naming both lines (PyYAML keeps the last
      one silently, and a duplicated section then shows defaults the user never wrote).
    * Nesting deeper than :data:`MAX_NESTING` is an error (PyYAML's composer recurses and
      would raise ``RecursionError`` at a few thousand levels).
    * ``1e-3`` is a float, as in YAML 1.2 (YAML 1.1 reads a number without a dot as text).
    """

    _depth = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        """Compose one node, counting how deep the collections nest."""
        self._depth += 1
        try:
            if self._depth > MAX_NESTING:
                raise yaml.composer.ComposerError(
                    problem=f"mappings and lists nested deeper than {MAX_NESTING} levels; "
                    "expected a scenario's few levels",
                    problem_mark=self.peek_event().start_mark)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        """Build a mapping, refusing a key given twice."""
        if isinstance(node, yaml.MappingNode):
            first_line: dict[Any, int] = {}
            for key_node, _ in node.value:
                if not isinstance(key_node, yaml.ScalarNode) or key_node.tag.endswith(":merge"):
                    continue
                key = self.construct_object(key_node)
                line = key_node.start_mark.line + 1
                if key in first_line:
                    lines = (f"twice on line {line}" if first_line[key] == line
                             else f"at lines {first_line[key]} and {line}")
                    raise yaml.constructor.ConstructorError(
                        problem=f"duplicate key {key!r} {lines}; expected each key once",
                        problem_mark=key_node.start_mark)
                first_line[key] = line
        return super().construct_mapping(node, deep)


_ScenarioLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def parse_yaml(text: str) -> Any:
    """Parse YAML text into plain data with :class:`_ScenarioLoader` (raises yaml.YAMLError)."""
    loader = _ScenarioLoader(text)
    try:
        return loader.get_single_data()
    finally:
        loader.dispose()


def _yaml_problem(exc: yaml.YAMLError) -> str:
    mark = getattr(exc, "problem_mark", None)
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
    problem = getattr(exc, "problem", None) or str(exc).replace("\n", " ")
    return f"not valid YAML{where}: {problem}"


_OTHER_ENCODINGS = ((codecs.BOM_UTF32_LE, "UTF-32"), (codecs.BOM_UTF32_BE, "UTF-32"),
                    (codecs.BOM_UTF16_LE, "UTF-16"), (codecs.BOM_UTF16_BE, "UTF-16"))


def read_yaml_file(path: str | Path, what: str = "scenario file") -> Any:
    """Read a YAML config file into plain data; every problem is one :class:`ScenarioError`.

    Only a regular file of at most :data:`MAX_FILE_BYTES` in UTF-8 is read (a device such as
    ``/dev/zero`` would be read until memory runs out).
    """
    source = str(path)
    try:
        info = os.stat(path)
        if not stat.S_ISREG(info.st_mode):
            kind = "a directory" if stat.S_ISDIR(info.st_mode) else "not a regular file"
            raise ScenarioError(f"{source}: cannot read the {what}: it is {kind}; expected a "
                                "YAML file")
        with open(path, "rb") as fh:
            data = fh.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ScenarioError(f"{source}: cannot read the {what} "
                            f"({exc.strerror or exc})") from None
    if len(data) > MAX_FILE_BYTES:
        raise ScenarioError(f"{source}: the {what} is larger than {MAX_FILE_BYTES} bytes; "
                            "expected a YAML file of a few kilobytes")
    for bom, encoding in _OTHER_ENCODINGS:
        if data.startswith(bom):
            raise ScenarioError(f"{source}: the {what} is {encoding} text; expected UTF-8")
    try:
        text = data.removeprefix(codecs.BOM_UTF8).decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[:exc.start].count(b"\n") + 1
        raise ScenarioError(f"{source}: byte {data[exc.start]:#04x} at line {line} is not "
                            f"UTF-8 text; expected a UTF-8 {what}") from None
    try:
        return parse_yaml(text)
    except yaml.YAMLError as exc:
        raise ScenarioError(f"{source}: {_yaml_problem(exc)}") from None


def _parse_path(path: str) -> tuple[str | int, ...]:
    """``agents[0].params.alpha`` or ``agents.0.params.alpha`` -> ``('agents', 0, ...)``."""
    parts: list[str | int] = []
    for token in re.sub(r"\[(-?\d+)\]", r".\1", path).split("."):
        if not token:
            raise ValueError(f"key path {path!r}: expected dot-separated keys like a.b.c")
        if re.fullmatch(r"-\d+", token):
            raise ValueError(f"index {token}: negative indices are not supported; expected "
                             "an index >= 0")
        parts.append(int(token) if token.isdigit() else token)
    if len(parts) > MAX_PATH_KEYS:
        raise ValueError(f"key path with {len(parts)} keys: expected at most {MAX_PATH_KEYS}")
    return tuple(parts)


def _format_path(loc: Sequence[str | int]) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "(top level)"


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
            path = _parse_path(key.strip())
        except ValueError as exc:
            raise ScenarioError(f"--set {_describe(text)}: {exc}") from None
        try:
            value = parse_yaml(value_text)
        except yaml.YAMLError as exc:
            raise ScenarioError(f"--set {_describe(text)}: the value is {_yaml_problem(exc)}"
                                ) from None
        if len(path) > 1 and isinstance(path[1], int) and path[0] not in raw:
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
                    f"--set {text!r}: {_format_path(path[:depth + 1])} does not exist in the "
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
                f"--set {text!r}: {_format_path(path)} does not exist in the scenario"
            )
        applied.append((path, text))
    return applied


def _index_error(text: str, path: tuple[str | int, ...], length: int) -> str:
    return (f"--set {_describe(text)}: {_format_path(path)}: index {path[-1]} is out of range; "
            f"expected an index in [0, {length}) (the list has {length} "
            f"{'entry' if length == 1 else 'entries'})")


def _value_at(raw: Any, loc: Sequence[str | int]) -> tuple[bool, Any]:
    node = raw
    for part in loc:
        try:
            node = node[part]
        except (KeyError, IndexError, TypeError):
            return False, None
    return True, node


def _describe(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


@cache
def _known_keys(model: type[BaseModel]) -> tuple[str, ...]:
    return tuple(model.model_fields)


def _model_at(loc: Sequence[str | int], raw: Any) -> type[BaseModel] | None:
    """The model that owns the mapping at ``loc`` (for listing the keys it accepts)."""
    model: Any = Scenario
    for depth, part in enumerate((*loc, None)):
        while typing.get_origin(model) in (list, typing.Annotated):
            model = typing.get_args(model)[0]
        if isinstance(part, int):
            continue
        if typing.get_origin(model) in (typing.Union, types.UnionType):
            options = [m for m in typing.get_args(model) if m is not type(None)]
            if all(isinstance(m, type) and issubclass(m, BaseModel) and "kind" in m.model_fields
                   for m in options):
                # The agents union: pick the member whose kind the file names.
                _, kind = _value_at(raw, (*loc[:depth], "kind"))
                members = [m for m in options
                           if m.model_fields["kind"].annotation == Literal[kind]]
                model = members[0] if members else None
            else:
                # An optional section (``X | None``): the non-None member.
                model = options[0] if len(options) == 1 else None
            while typing.get_origin(model) in (list, typing.Annotated):
                model = typing.get_args(model)[0]
        if part is None:
            break
        if not (isinstance(model, type) and issubclass(model, BaseModel)):
            return None
        if part not in model.model_fields:
            return None
        model = model.model_fields[part].annotation
    return model if isinstance(model, type) and issubclass(model, BaseModel) else None


def _strip_tags(loc: Sequence[str | int]) -> tuple[str | int, ...]:
    # A discriminated union puts the tag ("tabular", "dqn") after the list index.
    out = list(loc)
    if len(out) > 2 and out[0] == "agents" and out[2] in ("tabular", "dqn"):
        del out[2]
    return tuple(out)


def _error_lines(
    exc: ValidationError,
    raw: Any,
    source: str,
    overrides: Sequence[tuple[tuple[str | int, ...], str]],
    prefix: tuple[str | int, ...] = (),
    known_fields: Sequence[str] = (),
) -> list[str]:
    lines = []
    for err in exc.errors():
        loc = prefix + _strip_tags(err["loc"])
        msg = err["msg"]
        if err["type"] == "value_error":
            msg = msg.removeprefix("Value error, ")
            # A check may start its message with the key path it is about: "a.b[0]: ...".
            lead = re.match(r"^([a-z_]+(?:\.[a-z_]+|\[\d+\])*): (.*)$", msg)
            if lead and "." in lead.group(1):
                loc = (*loc, *_parse_path(lead.group(1)))
                lines.append(problem_line(loc, lead.group(2), raw, source, overrides))
                continue
            # A section's own checks name the field in their message: point at it.
            owner = _model_at(loc, raw)
            fields = list(owner.model_fields) if owner else list(known_fields)
            hits = [(m.start(), f) for f in fields
                    if (m := re.search(rf"\b{re.escape(f)}\b", msg))]
            if hits:
                loc = (*loc, min(hits)[1])
        where = source
        for path, text in overrides:
            n = min(len(path), len(loc))
            if tuple(path[:n]) == tuple(loc[:n]):
                where = f"{source} (with --set {text})"
        found, value = _value_at(raw, loc)
        if err["type"] == "extra_forbidden":
            owner = _model_at(loc[:-1], raw)
            keys = _known_keys(owner) if owner else tuple(known_fields)
            expected = f"expected one of the keys {', '.join(keys)}" if keys else "not allowed"
            lines.append(f"{where}: {_format_path(loc)}: unknown key; {expected}")
            continue
        if err["type"] in ("union_tag_invalid", "union_tag_not_found"):
            tags = "'tabular', 'dqn'"
            loc = (*loc, "kind")
            found, value = _value_at(raw, loc)
            got = f"got {_describe(value)}; " if found else "missing; "
            lines.append(f"{where}: {_format_path(loc)}: {got}expected one of {tags}")
            continue
        if err["type"] == "missing":
            lines.append(f"{where}: {_format_path(loc)}: missing; expected a value")
            continue
        expected = msg.replace("Input should be ", "expected ", 1)
        # A section's own checks already quote the value; repeat it only when it is short.
        scalar = not isinstance(value, dict | list)
        got = f"got {_describe(value)}; " if found and scalar else ""
        lines.append(f"{where}: {_format_path(loc)}: {got}{expected}")
    return lines


def validate(
    raw: Any,
    source: str = "<scenario>",
    overrides: Sequence[tuple[tuple[str | int, ...], str]] = (),
) -> Scenario:
    """Validate a parsed scenario mapping; raise :class:`ScenarioError` listing every problem."""
    if not isinstance(raw, dict):
        raise ScenarioError(
            f"{source}: (top level): got {_describe(raw)}; expected a mapping of scenario keys"
        )
    try:
        scenario = Scenario.model_validate(raw)
    except ValidationError as exc:
        raise ScenarioError("\n".join(_error_lines(exc, raw, source, overrides))) from None
    lines = []
    for i, agent in enumerate(scenario.agents):
        if agent.kind == "dqn":
            loc = ("agents", i, "params")
            lines += _check_dqn_params(agent.params, raw, source, overrides, loc)
    lines += _check_integration_steps(scenario, raw, source, overrides)
    if lines:
        raise ScenarioError("\n".join(lines))
    return scenario


def problem_line(
    loc: Sequence[str | int], expected: str, raw: Any, source: str,
    overrides: Sequence[tuple[tuple[str | int, ...], str]] = (),
) -> str:
    """One error line: the file (and the --set that wrote the key), the key path, the value."""
    where = source
    for path, text in overrides:
        n = min(len(path), len(loc))
        if tuple(path[:n]) == tuple(loc[:n]):
            where = f"{source} (with --set {text})"
    found, value = _value_at(raw, loc)
    got = f"got {_describe(value)}; " if found and not isinstance(value, dict | list) else ""
    return f"{where}: {_format_path(loc)}: {got}{expected}"


def _check_integration_steps(
    scenario: Scenario, raw: Any, source: str,
    overrides: Sequence[tuple[tuple[str | int, ...], str]],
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


def _check_dqn_params(
    params: Mapping[str, Any],
    raw: Any,
    source: str,
    overrides: Sequence[tuple[tuple[str | int, ...], str]],
    loc: tuple[str | int, ...],
) -> list[str]:
    """Check DQN hyperparameters against ``agents.dqn``'s config dataclass, imported lazily."""
    try:
        from agents import dqn
    except ImportError as exc:
        return [f"{source}: {_format_path(loc[:2])}.kind: got 'dqn'; expected an agent kind "
                f"whose package is installed (agents.dqn: {exc})"]
    config_cls = getattr(dqn, "DQNConfig", None)
    if config_cls is None or not dataclasses.is_dataclass(config_cls):
        return []  # nothing to check against; the agent's own constructor will check
    model = _dqn_model(config_cls)
    try:
        model.model_validate(dict(params))
    except ValidationError as exc:
        fields = [f.name for f in dataclasses.fields(config_cls) if f.name != "integration"]
        return _error_lines(exc, raw, source, overrides, prefix=loc, known_fields=fields)
    return []


@cache
def _dqn_model(config_cls: type) -> type[BaseModel]:
    # The integration comes from the agent's safety list, not from its hyperparameters.
    return _section_model(config_cls, "DQNParams", "Hyperparameters of the DQN agent.",
                          exclude=("integration",))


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
