"""The scenario sections written here: condition, env, safety, protocol and log.

Each a strict pydantic model. The sections generated from dataclasses are in
:mod:`scenarios.config.generated`, the agents' in :mod:`scenarios.config.agent_specs`, the
sweep's in :mod:`scenarios.config.sweep_sections`; :mod:`scenarios.config.schema` puts them
together into a scenario file.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, Field, field_validator, model_validator

from agents.schedule import Schedule
from aircraft.disturbances import TURBULENCE_NAMES, Gust
from envs.noise import SensorNoise
from envs.wrappers import DEFAULT_LOOKAHEAD_S, DEFAULT_PENALTY, DEFAULT_U_HIGH, OVERRIDES
from envs.wrappers.filter import DEFAULT_FILTER_MARGIN_FT, DEFAULT_FILTER_PENALTY
from scenarios.config.generated import FieldSection
from scenarios.config.limits import MAX_EPISODE_STEPS, MAX_EPISODES, MAX_SEEDS, STRICT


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

    The disturbances (``turbulence``, ``gust``, ``sensor_noise``) and the elevator
    ``actuator`` are off by default and left out of a run's stored config while off, so every
    config written before them is unchanged.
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

    actuator: bool = Field(
        False, exclude_if=lambda value: value is False,
        description="jsbsim flies the F-16 stabilator actuator (20.2 rad/s lag, 60 deg/s rate "
        "limit) in front of the model's own rate limit; direct pitch mode only."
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


#: A list of seeds, 1 to MAX_SEEDS of them, each a uint32 (the models holding one check
#: that they are distinct).
Seeds = Annotated[list[Annotated[int, Field(ge=0, lt=2**32)]],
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
    train_seeds: Seeds = Field(
        [0, 1, 2, 3, 4], description="Training seeds; one run per seed (at least 5 for CIs)."
    )
    eval_seeds: Seeds = Field(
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
