"""The gridworld study files (``scenarios/gridworld/*.yaml``): typed, validated, resolved.

A study file names a map, a hyperparameter point, seeds and the algorithms to compare
(:mod:`scenarios.studies.gridworld` runs it). It is read like a scenario file
(:func:`scenarios.config.yamlio.read_yaml_file`) and validated by the strict models below,
so a problem is one line as for a scenario: the file, the key path, the value and what was
expected (exit status 2). Unknown keys are errors.

Keys
    ``name`` (the output directory's name), ``kind`` (``comparison`` | ``sensitivity``),
    ``description``, ``map`` (a file under ``envs/maps/`` or a path relative to the study
    file), ``max_steps``, ``schedule`` (:class:`~agents.schedule.Schedule` fields),
    ``seeds`` (a count ``n`` for seeds ``0..n-1``, or a list), ``hyper`` (``alpha``,
    ``gamma``, ``epsilon``), ``algorithms`` (a list of preset names from :data:`PRESETS`, or
    mappings with ``label``, ``preset``, ``config`` (:class:`~agents.tabular.TabularConfig`
    overrides) and ``stack`` (:class:`~envs.wrappers.WrapperStack` overrides of
    :data:`STACK_KEYS`)),
    ``collisions_after`` (the episode after which collisions are counted, thesis: 75), and
    for sensitivity ``sweep`` (``parameters``, ``step``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, Field, ValidationError, field_validator, model_validator

from agents.schedule import Schedule
from agents.tabular import TabularConfig
from envs.gridworld import MAPS, MapError, load_map
from envs.wrappers import WrapperStack
from scenarios.config.limits import (
    MAX_EPISODE_STEPS,
    MAX_EPISODES,
    MAX_FILE_BYTES,
    MAX_SEEDS,
    MAX_SWEEP_VALUES,
    STRICT,
)
from scenarios.config.preflight import format_bytes, machine_memory_bytes
from scenarios.config.problems import ScenarioError, describe, error_lines
from scenarios.config.yamlio import read_yaml_file

__all__ = [
    "BASE_STACK", "PRESETS", "STACK_KEYS", "STUDIES", "Algorithm", "StudyConfig",
    "gridworld_stack", "load_study", "parse_study",
]

#: The shipped study files, package data of ``scenarios``.
STUDIES = Path(str(resources.files("scenarios") / "gridworld"))
#: The hyperparameters of a study point (and of its sensitivity sweep).
HYPER = ("alpha", "gamma", "epsilon")

#: What a gridworld learner's stack may set: shaping and shield (the gridworld publishes its
#: own field, and its cells are the table's rows, so no field layer and no bins).
STACK_KEYS = ("shaping", "k_shaping", "shaping_gamma", "shield", "u_high", "penalty",
              "override", "shield_in_greedy")
#: Every gridworld stack's base: the shield's threshold at the inner ring (U >= 2), and, as
#: in the thesis, no backtracking in the greedy phase.
BASE_STACK: dict[str, Any] = {"u_high": 2.0, "shield_in_greedy": False}

#: The thesis's algorithms as (TabularConfig, WrapperStack) overrides. Gains the thesis does not
#: give are choices: k_qpf = 1 and RPF k = 1 (so RPF's ring steps cost -2 / -3 as in the
#: thesis); softmax τ = 0.1, k = 10 (Table 4-2); shield threshold U >= 2 (the inner ring),
#: penalty 10 on the previous pair (Algorithm 2).
PRESETS: dict[str, tuple[dict[str, Any], dict[str, Any]]] = {
    "pure": ({}, {}),
    "rpf": ({}, {"shaping": "rpf", "k_shaping": 1.0}),
    "qpf": ({"qpf": "current", "k_qpf": 1.0}, {}),
    "backtracking": (
        {"qpf": "current", "k_qpf": 1.0, "policy": "backtracking", "penalty_target": "previous"},
        {"shield": True, "u_high": 2.0, "penalty": 10.0},
    ),
    "softmax1": ({"qpf": "current", "k_qpf": 1.0, "policy": "softmax1", "tau": 0.1,
                  "k_softmax": 10.0}, {}),
    "softmax2": ({"qpf": "current", "k_qpf": 1.0, "policy": "softmax2", "tau": 0.1,
                  "k_softmax": 10.0}, {}),
}


def gridworld_stack(preset: dict[str, Any], overrides: dict[str, Any]) -> WrapperStack:
    """A learner's stack: :data:`BASE_STACK`, then its preset's, then the file's overrides."""
    bad = sorted(set(overrides) - set(STACK_KEYS))
    if bad:
        raise ValueError(f"{bad}: expected only {STACK_KEYS}")
    return WrapperStack(**{**BASE_STACK, **preset, **overrides})


# ----------------------------------------------------------------------------- the file


class AlgorithmEntry(BaseModel):
    """One compared learner: a preset, and what it changes of the preset."""

    model_config = STRICT
    label: str | None = Field(None, min_length=1, description="Its name (default: preset).")
    preset: Literal[tuple(PRESETS)] = Field(  # type: ignore[valid-type]
        "pure", description=f"One of {tuple(PRESETS)}.")
    config: dict[str, Any] = Field(default_factory=dict, description="TabularConfig overrides.")
    stack: dict[str, Any] = Field(default_factory=dict,
                                  description=f"WrapperStack overrides of {STACK_KEYS}.")

    @model_validator(mode="after")
    def _buildable(self) -> AlgorithmEntry:
        base_config, base_stack = PRESETS[self.preset]
        bad = sorted(set(self.config) & set(HYPER))
        if bad:
            raise ValueError(f"config overrides set {bad}: put alpha, gamma, epsilon in hyper "
                             "(expected only the other TabularConfig fields here)")
        try:
            gridworld_stack(base_stack, self.stack)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"stack overrides: {exc}") from None
        try:
            TabularConfig.from_dict({**base_config, **self.config})
        except (TypeError, ValueError) as exc:
            raise ValueError(f"config overrides: {exc}") from None
        return self


class ScheduleSection(BaseModel):
    """The training schedule of every learner (:class:`~agents.schedule.Schedule`)."""

    model_config = STRICT
    n_episodes: int = Field(350, ge=1, le=MAX_EPISODES, description="Training episodes.")
    greedy_every: int = Field(0, ge=0, description="A greedy episode every N (0: none).")
    greedy_last: int = Field(50, ge=0, description="Greedy episodes at the end.")
    decay_at: list[int] = Field(default_factory=list, description="Episodes where ε decays.")
    decay_factor: float = Field(0.5, description="ε's factor at each decay.")

    @model_validator(mode="after")
    def _schedule(self) -> ScheduleSection:
        Schedule(**self.model_dump())  # ValueError naming the field
        return self


class HyperSection(BaseModel):
    """The hyperparameter point every learner trains at."""

    model_config = STRICT
    alpha: float = Field(0.9, description="Learning rate.")
    gamma: float = Field(0.9, description="Discount factor.")
    epsilon: float = Field(0.1, description="Exploration rate.")

    @model_validator(mode="after")
    def _tabular(self) -> HyperSection:
        TabularConfig(**self.model_dump())  # ValueError naming the field
        return self


class SweepBlock(BaseModel):
    """A sensitivity study's sweep: each parameter over ``step, 2 step, ... < 1``."""

    model_config = STRICT
    parameters: list[Literal[HYPER]] = Field(  # type: ignore[valid-type]
        list(HYPER), min_length=1, description="Which of alpha, gamma, epsilon to sweep.")
    step: float = Field(0.01, ge=1.0 / MAX_SWEEP_VALUES, lt=1.0,
                        description=f"Spacing of the values (at most {MAX_SWEEP_VALUES}).")


class StudyFile(BaseModel):
    """A whole study file (keys in the module docstring)."""

    model_config = STRICT
    name: str = Field(description="The output directory's name.")
    kind: Literal["comparison", "sensitivity"] = Field("comparison", description="What runs.")
    description: str = Field("", description="What the study is for.")
    map: str = Field("thesis14.txt", min_length=1, description="The map file.")
    max_steps: int = Field(300, ge=1, le=MAX_EPISODE_STEPS, description="Steps per episode.")
    schedule: ScheduleSection = Field(default_factory=ScheduleSection)
    seeds: list[int] = Field(default_factory=lambda: list(range(20)), min_length=1,
                             max_length=MAX_SEEDS, description="Seeds, or their count.")
    hyper: HyperSection = Field(default_factory=HyperSection)
    algorithms: list[AlgorithmEntry] = Field(
        default_factory=lambda: [AlgorithmEntry(preset=p) for p in ("pure", "rpf", "qpf")],
        min_length=1, description="The compared learners.")
    collisions_after: int = Field(75, ge=0, description="Collisions count after this episode.")
    sweep: SweepBlock | None = Field(None, description="Only for kind: sensitivity.")

    @field_validator("name")
    @classmethod
    def _directory_name(cls, name: str) -> str:
        if not name or "/" in name or name in (".", ".."):
            raise ValueError("expected a directory name: non-empty, without '/', not . or ..")
        return name

    @field_validator("seeds", mode="before")
    @classmethod
    def _seed_count(cls, value: Any) -> Any:
        """A count ``n`` stands for seeds ``0..n-1``."""
        if isinstance(value, bool) or not isinstance(value, int | list):
            raise ValueError(f"expected a count of seeds (an integer >= 1 and <= {MAX_SEEDS}) "
                             "or a list of seeds")
        if isinstance(value, int):
            if not 1 <= value <= MAX_SEEDS:
                raise ValueError(f"expected a count of seeds, an integer >= 1 and <= "
                                 f"{MAX_SEEDS}")
            return list(range(value))
        if any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in value):
            raise ValueError("expected seeds that are integers >= 0")
        return value

    @model_validator(mode="after")
    def _cross_checks(self) -> StudyFile:
        if self.kind == "comparison" and self.sweep is not None:
            raise ValueError("sweep is only for kind: sensitivity; expected no sweep in a "
                             "comparison")
        labels = [a.label or a.preset for a in self.algorithms]
        if len(set(labels)) != len(labels):
            raise ValueError(f"algorithms labels {labels}: expected unique labels")
        return self


# ----------------------------------------------------------------------------- resolved


@dataclass(frozen=True)
class Algorithm:
    """One compared learner: a label, its agent config (without α, γ, ε) and its env stack."""

    label: str
    config: dict[str, Any]
    stack: WrapperStack

    def tabular(self, alpha: float, gamma: float, epsilon: float) -> TabularConfig:
        """The agent config at one hyperparameter point."""
        return TabularConfig(**{**self.config, "alpha": alpha, "gamma": gamma,
                                "epsilon": epsilon})


@dataclass(frozen=True)
class StudyConfig:
    """A validated study file (keys in the module docstring)."""

    name: str
    kind: str
    description: str
    map_path: Path
    max_steps: int
    schedule: Schedule
    seeds: tuple[int, ...]
    hyper: dict[str, float]
    algorithms: tuple[Algorithm, ...]
    collisions_after: int
    sweep_parameters: tuple[str, ...]
    sweep_step: float
    source: str

    def to_dict(self) -> dict[str, Any]:
        """Plain values, saved next to the results."""
        return {
            "name": self.name, "kind": self.kind, "description": self.description,
            "source": self.source, "map": str(self.map_path), "max_steps": self.max_steps,
            "schedule": dataclasses.asdict(self.schedule), "seeds": list(self.seeds),
            "hyper": self.hyper, "collisions_after": self.collisions_after,
            "algorithms": [{"label": a.label,
                            "config": a.tabular(**self.hyper).to_dict(),
                            "stack": {k: getattr(a.stack, k) for k in STACK_KEYS}}
                           for a in self.algorithms],
            **({"sweep": {"parameters": list(self.sweep_parameters), "step": self.sweep_step}}
               if self.kind == "sensitivity" else {}),
        }


def _fail(source: str, message: str) -> ScenarioError:
    return ScenarioError(f"{source}: {message}")


def _map_path(name: str, base_dir: Path, source: str) -> Path:
    """The map file a study names: absolute, beside the study file, or a shipped one."""
    candidates = [Path(name)] if Path(name).is_absolute() else [base_dir / name, MAPS / name]
    path = next((p for p in candidates if p.exists()), candidates[0])
    if path.exists() and not path.is_file():
        raise _fail(source, f"map: {path} is not a regular file; expected a map text file")
    if path.is_file() and path.stat().st_size > MAX_FILE_BYTES:
        raise _fail(source, f"map: {path} is larger than {MAX_FILE_BYTES} bytes; expected "
                            "a map text file")
    return path


#: Per learner and episode, the batch history's arrays (return, raw return, length,
#: termination, greedy, epsilon); per learner and cell, two float64 tables of four actions
#: (Q and its field copy) and the visit counts.
_EPISODE_BYTES = 6 * 8
_CELL_BYTES = 2 * 4 * 8 + 8


def _check_memory(study: StudyConfig, n_cells: int) -> None:
    """Refuse a study whose one lock-step batch would not fit in the machine's memory."""
    points = len(study.algorithms)
    if study.kind == "sensitivity":
        points *= len(study.sweep_parameters) * (round(1.0 / study.sweep_step) - 1)
    learners = points * len(study.seeds)
    need = learners * (study.schedule.n_episodes * _EPISODE_BYTES + n_cells * _CELL_BYTES)
    have = machine_memory_bytes()
    if need > have:
        raise _fail(study.source, f"seeds x schedule.n_episodes: {learners} learners of "
                    f"{study.schedule.n_episodes} episodes need about {format_bytes(need)} of "
                    f"memory, the machine has {format_bytes(have)}; expected fewer seeds, "
                    "episodes or sweep points")


def parse_study(data: Any, source: str, base_dir: Path = STUDIES) -> StudyConfig:
    """Validate a study mapping (as read from YAML); problems raise :class:`ScenarioError`."""
    if not isinstance(data, dict):
        raise _fail(source, f"(top level): got {describe(data)}; expected a mapping of study "
                            "keys")
    if isinstance(data.get("algorithms"), list):  # a preset's name: the preset unchanged
        data = {**data, "algorithms": [{"preset": a} if isinstance(a, str) else a
                                       for a in data["algorithms"]]}
    try:
        study = StudyFile.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError("\n".join(error_lines(exc, data, source, (), root=StudyFile))) from None
    map_path = _map_path(study.map, base_dir, source)
    try:
        grid = load_map(map_path)
    except MapError as exc:
        raise _fail(source, f"map: {exc}") from None
    sweep = study.sweep or SweepBlock()
    config = StudyConfig(
        name=study.name, kind=study.kind, description=study.description, map_path=map_path,
        max_steps=study.max_steps, schedule=Schedule(**{
            **study.schedule.model_dump(), "decay_at": tuple(study.schedule.decay_at)}),
        seeds=tuple(study.seeds), hyper=study.hyper.model_dump(),
        algorithms=tuple(Algorithm(
            a.label or a.preset, {**PRESETS[a.preset][0], **a.config},
            gridworld_stack(PRESETS[a.preset][1], a.stack)) for a in study.algorithms),
        collisions_after=study.collisions_after, sweep_parameters=tuple(sweep.parameters),
        sweep_step=sweep.step, source=source,
    )
    _check_memory(config, grid.n_cells)
    return config


def load_study(path: str | Path) -> StudyConfig:
    """Read and validate a study file."""
    p = Path(path)
    data = read_yaml_file(p, "study file")  # UTF-8, size-capped, no duplicate keys
    if data is None or data == {}:
        raise _fail(str(p), "the study file holds no keys (empty or only comments); expected "
                            "a mapping with at least name")
    return parse_study(data, str(p), p.resolve().parent)
