"""The sections of a scenario file, each a strict pydantic model.

The task, tabular, LQR and field sections are generated from the dataclasses that use them
(:class:`~envs.task.TaskConfig`, :class:`~agents.tabular.TabularConfig`,
:class:`~agents.classical.LQRConfig`, :class:`~envs.wrappers.PotentialField`), so their
fields, defaults, descriptions and range checks have one source; the others are written here.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import math
import operator
import re
import textwrap
import types
import typing
from collections.abc import Callable
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    Field,
    ValidationError,
    WrapValidator,
    create_model,
    field_validator,
    model_validator,
)

from agents.classical import LQRConfig
from agents.external import ENTRY_POINT
from agents.reference import ReferenceConfig
from agents.schedule import Schedule
from agents.tabular import TabularConfig
from aircraft.disturbances import TURBULENCE_NAMES, Gust
from envs.noise import SensorNoise
from envs.task import OBS_HIGH, TaskConfig
from envs.wrappers import DEFAULT_LOOKAHEAD_S, DEFAULT_PENALTY, DEFAULT_U_HIGH, OVERRIDES
from envs.wrappers.discretise import THESIS_TABLE1, BinSpec
from envs.wrappers.filter import DEFAULT_FILTER_MARGIN_FT, DEFAULT_FILTER_PENALTY
from envs.wrappers.potential import PotentialField
from scenarios.config.integrations import (
    DQN_SAFETY,
    EXTERNAL_SAFETY,
    LQR_SAFETY,
    REFERENCE_SAFETY,
    SAC_SAFETY,
    SB3_SAFETY,
    TABULAR_SAFETY,
)
from scenarios.config.limits import (
    DT_RANGE_S,
    MAX_EPISODE_STEPS,
    MAX_EPISODES,
    MAX_SEEDS,
    MAX_SWEEP_POINTS,
    MAX_SWEEP_VALUES,
    SLUG,
    STRICT,
)

#: Tabular hyperparameters a sweep may vary (the numeric fields of TabularConfig).
SWEEP_PARAMETERS = ("alpha", "gamma", "epsilon", "tau", "k_softmax", "k_qpf", "q_init")
#: Trim-condition fields a sweep may vary.
SWEEP_CONDITION_PARAMETERS = ("vt_fps", "h_ft")
#: Reward terms of the task (TaskConfig fields) a sweep may vary: its weights and bands.
SWEEP_TASK_PARAMETERS = ("w_q", "w_h", "bonus", "q_band_deg_s", "h_band_ft")
#: Safety-section parameters a sweep may vary, each with its key path under ``safety``. They
#: belong to the env stack, which the learners of one lock-step batch share.
SWEEP_SAFETY_PARAMETERS: dict[str, tuple[str, ...]] = {
    "rpf_k": ("rpf_k",), "potential_k": ("potential_k",),
    "u_high": ("shield", "u_high"), "penalty": ("shield", "penalty"),
}
#: Every name a sweep parameter may have.
SWEEP_NAMES = (SWEEP_PARAMETERS + SWEEP_CONDITION_PARAMETERS + SWEEP_TASK_PARAMETERS
               + tuple(SWEEP_SAFETY_PARAMETERS))


# --------------------------------------------------------------------------- generated sections


def _field_docs(cls: type) -> dict[str, str]:
    """Per-field descriptions of a dataclass: attribute docstrings or its ``Attributes:`` list.

    An ``Attributes:`` entry may describe several fields at once (``a, b: ...``).
    """
    docs: dict[str, str] = {}
    lines = inspect.cleandoc(cls.__doc__ or "").splitlines()
    if "Attributes:" in lines:
        current: list[str] = []
        for line in lines[lines.index("Attributes:") + 1:]:
            if line and not line.startswith(" "):
                break
            match = re.match(r"^    (\w+(?:, \w+)*): (.*)$", line)
            if match:
                current = match.group(1).split(", ")
                docs.update(dict.fromkeys(current, match.group(2)))
            elif current and line.strip():
                for name in current:
                    docs[name] += " " + line.strip()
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
        return types.GenericAlias(list, (_listify(args[0]),))
    if origin in (typing.Union, types.UnionType):
        return functools.reduce(operator.or_, (_listify(a) for a in args))
    return hint


def _one_line_union(hint: Any) -> Any:
    """A union with a ``Literal`` member reports a value none accepts once, not per member."""
    members = typing.get_args(hint) if typing.get_origin(hint) in (typing.Union,
                                                                     types.UnionType) else ()
    literals = [v for m in members if typing.get_origin(m) is Literal for v in typing.get_args(m)]
    if not literals:
        return hint
    names = [m.__name__ for m in members if isinstance(m, type) and m is not type(None)]
    options = [*("a finite number" if n in ("float", "int") else f"a {n}" for n in names),
               *map(repr, literals), *(["null"] if type(None) in members else [])]
    accepted = ", ".join(options[:-1]) + f" or {options[-1]}"

    def once(value: Any, handler: Callable[[Any], Any]) -> Any:
        try:
            return handler(value)
        except ValidationError:
            raise ValueError(f"expected {accepted}") from None

    return Annotated[hint, WrapValidator(once)]


def section_model(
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
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            raise TypeError(f"{cls.__name__}.{f.name} has no default: a scenario section "
                            "needs one for every field")
        if isinstance(default, tuple):
            default = list(default)
        fields[f.name] = (_one_line_union(_listify(hints[f.name])),
                          Field(default=default, description=docs.get(f.name)))

    def build(self: BaseModel) -> BaseModel:
        if bounds is not None:
            bounds(self)
        cls(**self.model_dump())  # raises ValueError naming the field and the bad value
        return self

    validators: dict[str, Any] = {"_dataclass_checks": model_validator(mode="after")(build)}
    return create_model(name, __config__=STRICT, __doc__=doc, __validators__=validators,
                        **fields)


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


TaskSection = section_model(
    TaskConfig, "TaskSection", "Task parameters: overrides of envs.task.TaskConfig.",
    bounds=_task_bounds,
)
TabularParams = section_model(
    TabularConfig, "TabularParams", "Hyperparameters of the tabular agent (TabularConfig)."
)
LQRParams = section_model(
    LQRConfig, "LQRParams", "Design parameters of the LQR reference agent (LQRConfig)."
)
ReferenceParams = section_model(
    ReferenceConfig, "ReferenceParams", "The reference controller and its settings "
    "(agents.reference.ReferenceConfig)."
)
FieldSection = section_model(
    PotentialField, "FieldSection", "The potential field over the altitude error (SPEC §5)."
)


# --------------------------------------------------------------------------- written sections


class Condition(BaseModel):
    """One trim condition of the aircraft."""

    model_config = STRICT
    vt_fps: float = Field(900.0, gt=0, le=2000, description="Trim true airspeed, ft/s.")
    h_ft: float = Field(20000.0, ge=0, le=60000, description="Trim altitude, ft.")


class GustSection(BaseModel):
    """A discrete 1-cos vertical gust (aircraft.disturbances.Gust)."""

    model_config = STRICT
    amplitude_fps: float = Field(
        ge=-200, le=200, allow_inf_nan=False,
        description="Peak vertical air velocity, ft/s, positive up."
    )
    onset_s: float = Field(
        0.0, ge=0, allow_inf_nan=False,
        description="Time after reset at which it starts, s (a whole number of task.dt)."
    )
    length_ft: float | None = Field(
        None, gt=0, allow_inf_nan=False,
        description="Its length along the path, ft (or give duration_s)."
    )
    duration_s: float | None = Field(
        None, gt=0, allow_inf_nan=False, description="Its duration, s (or give length_ft)."
    )

    @model_validator(mode="after")
    def _one_extent(self) -> GustSection:
        Gust(self.amplitude_fps, self.onset_s, self.length_ft, self.duration_s)  # names it
        return self


class EnvSection(BaseModel):
    """Settings of the aircraft backend shared by every run.

    The disturbances (``turbulence``, ``gust``, ``sensor_noise``) are off by default and left
    out of a run's stored config while off, so every config written before them is unchanged.
    A run with any of them on trains on the Gymnasium env (the lock-step kernels fly still
    air without noise).
    """

    model_config = STRICT
    pitch_mode: Literal["direct", "fbw"] = Field(
        "direct", description="JSBSim pitch channel (also which linearisation lti-jsbsim uses)."
    )
    rate_hz: float = Field(120.0, gt=0, le=10000, description="JSBSim integration rate, Hz.")
    thesis_corrected: bool = Field(
        False, description="lti-thesis at 500 ft/s uses the altitude-row-corrected model."
    )
    turbulence: Literal[TURBULENCE_NAMES] = Field(  # type: ignore[valid-type]
        "none", exclude_if=lambda value: value == "none",
        description="MIL-F-8785C turbulence level (aircraft.disturbances): none, light "
        "(exceedance 1e-2), moderate (1e-3) or severe (1e-5)."
    )
    gust: GustSection | None = Field(
        None, exclude_if=lambda value: value is None,
        description="A discrete 1-cos vertical gust; none by default."
    )
    # One field checked by SensorNoise rather than a union, so a bad value is one line.
    sensor_noise: Any = Field(
        "none", exclude_if=lambda value: value == "none",
        description="Gaussian noise on the observation (envs.noise): none, low, high, or a "
        "mapping of channel (alpha_dev_deg, theta_dev_deg, q_err_deg_s, h_err_ft) to sigma."
    )

    @field_validator("sensor_noise")
    @classmethod
    def _noise(cls, value: Any) -> Any:
        SensorNoise(value)  # ValueError names the value and what was expected
        return dict(value) if isinstance(value, dict) else value


class ShieldSection(BaseModel):
    """Parameters of the backtracking shield (envs.wrappers.BacktrackingShield)."""

    model_config = STRICT
    u_high: float = Field(
        default=DEFAULT_U_HIGH, gt=0,
        description="Field strength at which the shield always overrides."
    )
    penalty: float = Field(
        default=DEFAULT_PENALTY, ge=0,
        description="Penalty the agent charges to an overridden action."
    )
    override: Literal[OVERRIDES] = Field(  # type: ignore[valid-type]
        default="random", description="How the executed recovery action is picked."
    )
    # Left out of a run's stored config at its default, so configs written before it resume.
    shield_in_greedy: bool = Field(
        default=True, exclude_if=lambda value: value is True,
        description="Whether the shield also acts in greedy training episodes (false: the "
        "thesis, no backtracking in the greedy phase)."
    )


class FilterSection(BaseModel):
    """Parameters of the predictive safety filter (envs.wrappers.PredictiveSafetyFilter)."""

    model_config = STRICT
    margin_ft: float = Field(
        default=DEFAULT_FILTER_MARGIN_FT, ge=0, allow_inf_nan=False,
        description="How far inside the band edge the filter holds the band, ft (below "
        "task.safe_band_ft; raise it for jsbsim, where the model is a linearisation)."
    )
    penalty: float = Field(
        default=DEFAULT_FILTER_PENALTY, ge=0, allow_inf_nan=False,
        description="Penalty the tabular and DQN agents charge to an overridden action."
    )


class SafetySection(BaseModel):
    """Everything the safety integrations share: the field, shaping gains, shield, filter."""

    model_config = STRICT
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
        default_factory=lambda: ShieldSection(), description="The backtracking shield."
    )
    # Left out of a run's stored config at its defaults, so configs written before it resume.
    filter: FilterSection = Field(
        default_factory=lambda: FilterSection(), exclude_if=lambda value: value == FilterSection(),
        description="The predictive safety filter (the 'filter' integration)."
    )


_Seeds = Annotated[list[Annotated[int, Field(ge=0, lt=2**32)]],
                   Field(min_length=1, max_length=MAX_SEEDS)]


class Protocol(BaseModel):
    """How long each run trains, when it is greedy, and on which seeds it trains and is scored."""

    model_config = STRICT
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

    model_config = STRICT
    telemetry: Literal["none", "eval", "all"] = Field(
        "eval",
        description="Per-step telemetry (scenarios.report.telemetry, MCAP): none, the evaluation "
        "episodes, or every episode. ('none', not 'off': YAML reads off as false.)",
    )


class SweepRange(BaseModel):
    """Evenly spaced values from ``start`` to ``stop`` inclusive, ``step`` apart."""

    model_config = STRICT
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


def sweep_section(name: str) -> str:
    """Where a sweep parameter's value goes: ``agent``, ``condition``, ``task`` or ``safety``."""
    if name in SWEEP_CONDITION_PARAMETERS:
        return "condition"
    if name in SWEEP_TASK_PARAMETERS:
        return "task"
    if name in SWEEP_SAFETY_PARAMETERS:
        return "safety"
    return "agent"


def safety_update(name: str, value: float) -> dict[str, Any]:
    """The nested ``safety`` mapping that sets safety sweep parameter ``name`` to ``value``."""
    update: dict[str, Any] = {}
    node = update
    path = SWEEP_SAFETY_PARAMETERS[name]
    for key in path[:-1]:
        node = node.setdefault(key, {})
    node[path[-1]] = value
    return update


class SweepParameter(BaseModel):
    """One swept parameter: an agent, condition, task-reward or safety-stack parameter.

    That is a tabular hyperparameter, a trim-condition field, a reward term of the task, or a
    parameter of the safety stack (an RPF gain, a shield threshold).
    """

    model_config = STRICT
    name: Literal[SWEEP_NAMES] = Field(  # type: ignore[valid-type]
        description=f"What varies. Tabular hyperparameters {SWEEP_PARAMETERS} (the agent's "
        f"params); trim-condition fields {SWEEP_CONDITION_PARAMETERS}; task reward terms "
        f"{SWEEP_TASK_PARAMETERS} (task); safety parameters {tuple(SWEEP_SAFETY_PARAMETERS)} "
        "(safety: rpf_k, potential_k, shield.u_high, shield.penalty)."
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
        for value in points:  # each raises ValueError naming the field and the value
            changed: dict[str, Any] = {self.name: value}
            if self.section == "condition":
                Condition.model_validate(changed)
            elif self.section == "task":
                TaskSection.model_validate(changed)
            elif self.section == "safety":
                SafetySection.model_validate(safety_update(self.name, value))
            else:
                TabularConfig(**changed)
        return self

    @property
    def section(self) -> str:
        """Where the value goes: ``agent`` (params), ``condition``, ``task`` or ``safety``."""
        return sweep_section(self.name)

    @property
    def is_condition(self) -> bool:
        """Whether the parameter is a trim-condition field (it changes the physics)."""
        return self.section == "condition"

    def points(self) -> list[float]:
        """The swept values."""
        if self.values is not None:
            return list(self.values)
        assert self.range is not None  # exactly one of the two, checked above
        return self.range.values()

    def count(self) -> int:
        """How many values the parameter takes (arithmetic for a range)."""
        if self.values is not None:
            return len(self.values)
        assert self.range is not None  # exactly one of the two, checked above
        return self.range.count()


class SweepSection(BaseModel):
    """A parameter sweep over the scenario (see :mod:`scenarios.studies.sweeps`)."""

    model_config = STRICT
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
    model_config = STRICT
    name: str = Field(
        pattern=SLUG, description="Name of the agent in run ids and the leaderboard."
    )


class BinsSection(BaseModel):
    """The table's discretisation: equal-width bins per observation component, from obs[0]."""

    model_config = STRICT
    lows: list[float] = Field(
        default=list(THESIS_TABLE1.lows), min_length=1, description="Lower edge per component.")
    highs: list[float] = Field(
        default=list(THESIS_TABLE1.highs), min_length=1, description="Upper edge per component.")
    counts: list[Annotated[int, Field(ge=1)]] = Field(
        default=list(THESIS_TABLE1.counts), min_length=1, description="Bins per component.")
    names: list[str] = Field(
        default=list(THESIS_TABLE1.names), description="Component names, for messages and docs.")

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
        default=["pure"], min_length=1,
        description=f"Safety integrations, any of {TABULAR_SAFETY}.",
    )
    bins: BinsSection = Field(
        default_factory=lambda: BinsSection(),
        description="The discretisation; changing one list means giving all three.",
    )


class DQNAgentSpec(_AgentBase):
    """A DQN learner on the continuous observation: the SB3 agent's DQN preset (agents.dqn)."""

    kind: Literal["dqn"] = Field(description="Agent family.")
    params: dict[str, Any] = Field(
        default_factory=dict,
        description="Hyperparameters, checked against agents.dqn's config after the schema.",
    )
    safety: list[Literal[DQN_SAFETY]] = Field(  # type: ignore[valid-type]
        default=["none"], min_length=1,
        description=f"Safety integrations, any of {DQN_SAFETY}.",
    )


class SACAgentSpec(_AgentBase):
    """A SAC learner flying the elevator continuously: the SB3 agent's SAC preset (agents.sac)."""

    kind: Literal["sac"] = Field(description="Agent family.")
    params: dict[str, Any] = Field(
        default_factory=dict,
        description="Hyperparameters, checked against agents.sac's config after the schema.",
    )
    safety: list[Literal[SAC_SAFETY]] = Field(  # type: ignore[valid-type]
        default=["none"], min_length=1,
        description=f"Safety integrations, any of {SAC_SAFETY}.",
    )


class LQRAgentSpec(_AgentBase):
    """The LQR reference controller (agents.classical): designed, not learned.

    Its one safety integration, ``classical``, is the controller's own command saturation;
    no wrapper is stacked. Training designs the gains and flies the schedule's episodes
    greedily, so a short protocol (one episode) is all it needs.
    """

    kind: Literal["lqr"] = Field(description="Agent family.")
    params: LQRParams = Field(  # type: ignore[valid-type]
        default_factory=lambda: LQRParams(),
        description="Design parameters: stage-cost weights, command limit, design model.",
    )
    safety: list[Literal[LQR_SAFETY]] = Field(  # type: ignore[valid-type]
        default=["classical"], min_length=1,
        description=f"Safety integrations, any of {LQR_SAFETY}.",
    )


class ReferenceAgentSpec(_AgentBase):
    """A reference row (agents.reference): hold-trim, random, mpc or the episode oracle."""

    kind: Literal["reference"] = Field(description="Agent family.")
    params: ReferenceParams = Field(  # type: ignore[valid-type]
        default_factory=lambda: ReferenceParams(),
        description="The controller (hold-trim, random, mpc, oracle) and its settings.",
    )
    safety: list[Literal[REFERENCE_SAFETY]] = Field(  # type: ignore[valid-type]
        default=["none"], min_length=1,
        description=f"Safety integrations, any of {REFERENCE_SAFETY}.",
    )


#: The integrations whose shield refuses the continuous env's Box actions.
_SHIELDED = ("backtracking", "shield")


def _check_shield_actions(name: str, continuous: bool, safety: list[str]) -> None:
    shielded = [s for s in safety if s in _SHIELDED]
    if continuous and shielded:
        raise ValueError(f"agent {name!r}: safety {shielded[0]!r} with continuous actions: the "
                         "backtracking shield picks among discrete levels; expected discrete "
                         "actions or another integration")


class ExternalAgentSpec(_AgentBase):
    """An agent from the user's own package, made by the factory ``entry_point`` names.

    The factory is called ``factory(params, seed)`` and must return an object with the
    :class:`agents.base.Agent` methods; flightbench imports the module the scenario names
    (the user's choice of code to run) and nothing from the results store.
    """

    kind: Literal["external"] = Field(description="Agent family.")
    entry_point: str = Field(
        description="'package.module:factory', the factory make_agent(params, seed) -> Agent.",
    )
    params: dict[str, Any] = Field(
        default_factory=dict, description="Passed to the factory as they are (params.gamma, "
        "if given, is also the discount of the shaping integration)."
    )
    actions: Literal["discrete", "continuous"] = Field(
        "discrete", description="The env it flies: discrete elevator levels "
        "(F16PitchTrack-v0) or the continuous elevator (F16PitchTrackContinuous-v0)."
    )
    safety: list[Literal[EXTERNAL_SAFETY]] = Field(  # type: ignore[valid-type]
        default=["none"], min_length=1,
        description=f"Safety integrations, any of {EXTERNAL_SAFETY}.",
    )

    @field_validator("entry_point")
    @classmethod
    def _entry_point_form(cls, value: str) -> str:
        if not re.match(ENTRY_POINT, value):
            raise ValueError("expected 'package.module:factory' (a module path, a colon, the "
                             "factory's name)")
        return value

    @model_validator(mode="after")
    def _shield_needs_levels(self) -> ExternalAgentSpec:
        _check_shield_actions(self.name, self.actions == "continuous", self.safety)
        return self


class SB3AgentSpec(_AgentBase):
    """Any stable-baselines3 (or sb3-contrib) algorithm by name (agents.sb3_algorithms)."""

    kind: Literal["sb3"] = Field(description="Agent family.")
    algo: str = Field(description="The algorithm's class name, e.g. PPO, A2C, DQN, SAC, TD3.")
    params: dict[str, Any] = Field(
        default_factory=dict,
        description="Constructor arguments of the algorithm (checked against its signature), "
        "and obs_scale; they win over params_file's.",
    )
    params_file: str | None = Field(
        None, description="An rl-zoo style hyperparameter YAML (relative to the scenario "
        "file), read as data; its entry params_entry (default: its only one) is used.",
    )
    params_entry: str | None = Field(
        None, description="The top-level key of params_file to read (an env id in zoo files)."
    )
    actions: Literal["auto", "discrete", "continuous"] = Field(
        "auto", description="auto: discrete levels when the algorithm takes them, else the "
        "continuous elevator."
    )
    mechanisms: dict[str, dict[str, Any] | None] = Field(
        default_factory=dict,
        description="Mechanisms in the algorithm's internals (agents.sb3_algorithms."
        "MECHANISMS), name -> settings, each checked against the algorithms it fits and "
        "on in every run; q-modifier gives the settings of the q-modifier runs only (the "
        "field it reads is that integration's).",
    )
    safety: list[Literal[SB3_SAFETY]] = Field(  # type: ignore[valid-type]
        default=["none"], min_length=1,
        description=f"Safety integrations, any of {SB3_SAFETY} (shield and q-modifier switch "
        "on mechanisms in the algorithm's internals).",
    )


AgentSpec = Annotated[TabularAgentSpec | DQNAgentSpec | SACAgentSpec | LQRAgentSpec
                      | ReferenceAgentSpec | ExternalAgentSpec | SB3AgentSpec,
                      Field(discriminator="kind")]
#: The safety integrations each agent kind accepts.
SAFETY_BY_KIND = {"tabular": TABULAR_SAFETY, "dqn": DQN_SAFETY, "sac": SAC_SAFETY,
                  "lqr": LQR_SAFETY, "reference": REFERENCE_SAFETY,
                  "external": EXTERNAL_SAFETY, "sb3": SB3_SAFETY}


def _default_agents() -> list[Any]:
    return [TabularAgentSpec(name="q-learning", kind="tabular")]
