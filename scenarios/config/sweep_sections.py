"""The ``sweep`` section of a scenario: which parameters vary, over which values.

The names a sweep may vary and where each value goes (:func:`sweep_section`,
:func:`safety_update`), and the models that check every swept value against the section
it lands in (:class:`SweepParameter`) and bound the number of points (:class:`SweepSection`)
before any run is expanded (:mod:`scenarios.studies.sweeps` runs them).
"""

from __future__ import annotations

import math
from typing import Any, Literal

from pydantic import BaseModel, Field, model_validator

from agents.tabular import TabularConfig
from scenarios.config.generated import TaskSection
from scenarios.config.limits import MAX_SWEEP_POINTS, MAX_SWEEP_VALUES, STRICT
from scenarios.config.sections import Condition, SafetySection, Seeds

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
    seeds: Seeds | None = Field(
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
