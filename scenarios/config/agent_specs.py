"""The agent entries of a scenario, one strict model per agent kind.

Each kind names its safety integrations (:mod:`scenarios.config.integrations`) and its
parameters: the tabular, LQR and reference ones generated from their dataclasses
(:mod:`scenarios.config.generated`), the learners' and external agents' checked against
their own configs after the schema. :data:`AgentSpec` is the union a scenario's ``agents``
list holds, told apart by ``kind``.
"""

from __future__ import annotations

import re
from typing import Annotated, Any, Literal

from pydantic import BaseModel, Field, field_validator, model_validator

from agents.external import ENTRY_POINT
from envs.task import OBS_HIGH
from envs.wrappers.discretise import THESIS_TABLE1, BinSpec
from scenarios.config.generated import LQRParams, ReferenceParams, TabularParams
from scenarios.config.integrations import (
    DQN_SAFETY,
    EXTERNAL_SAFETY,
    LQR_SAFETY,
    REFERENCE_SAFETY,
    SAC_SAFETY,
    SB3_SAFETY,
    TABULAR_SAFETY,
)
from scenarios.config.limits import SLUG, STRICT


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


def default_agents() -> list[Any]:
    """The agents of a scenario that names none: one tabular Q-learner."""
    return [TabularAgentSpec(name="q-learning", kind="tabular")]
