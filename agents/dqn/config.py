"""Hyperparameters of the DQN agent: SB3's DQN arguments plus the safety integration.

This module imports neither torch nor stable-baselines3, so scenario files can be validated
without them.

>>> DQNConfig(integration="q-modifier", k_q=0.5).to_dict()["integration"]
'q-modifier'
>>> DQNConfig.from_dict({"gama": 0.9})
Traceback (most recent call last):
...
ValueError: unknown DQN config keys ['gama']; expected some of [...]
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from agents.base import config_from_dict
from agents.params import check_choice as _check_choice
from agents.params import check_int as _check_int
from agents.params import check_real as _check_real
from agents.params import int_tuple as _int_tuple
from agents.params import plain_config
from agents.params import scale_tuple as _scale_tuple

if TYPE_CHECKING:
    from agents.sb3_algorithms import SB3AlgorithmConfig

__all__ = ["EXPLORATION_SCHEDULES", "F16_OBS_SCALE", "INTEGRATIONS", "DQNConfig"]

#: The safety integrations. ``rpf`` and ``potential`` are realised by the reward-shaping
#: wrapper the runner stacks on the env (the agent only records them); ``q-modifier`` and
#: ``shield`` need the agent's support (see :mod:`agents.dqn.policies` and
#: :mod:`agents.dqn.algorithm`); ``filter`` (the predictive safety filter in the env) is
#: replayed as the shield is.
INTEGRATIONS = ("none", "rpf", "potential", "q-modifier", "shield", "filter")

#: How ε falls over a schedule's episodes: ``linear`` is SB3's schedule (from
#: ``exploration_initial_eps`` to ``exploration_final_eps`` over the first
#: ``exploration_fraction`` of the episodes), ``thesis`` the schedule's own step decays
#: (:meth:`agents.schedule.Schedule.epsilon` from ``exploration_initial_eps``).
EXPLORATION_SCHEDULES = ("linear", "thesis")

#: Divisors of the F-16 observation ``[alpha_dev_deg, theta_dev_deg, q_err_deg_s, h_err_ft,
#: sin_phase, cos_phase]`` (:mod:`envs.task`): the half-ranges of thesis Table 1 (4 deg,
#: 4 deg, 2 deg/s, 500 ft) and 1 for the phase, so that flight inside the table's ranges
#: maps into [-1, 1]. Unscaled, ``h_err`` in hundreds of feet would swamp the angles in the
#: first layer and DQN would barely learn.
F16_OBS_SCALE = (4.0, 4.0, 2.0, 500.0, 1.0, 1.0)


@dataclass(frozen=True)
class DQNConfig:
    """The ``kind: dqn`` preset of the SB3 agent; SB3 names where SB3 has the knob.

    :meth:`to_sb3` is the :class:`~agents.sb3_algorithms.SB3AlgorithmConfig` it stands for,
    which :class:`agents.sb3_generic.SB3AlgorithmAgent` trains.

    Attributes:
        learning_rate: Adam step size, > 0.
        buffer_size: replay buffer capacity in transitions, >= 1.
        learning_starts: env steps of uniformly random actions before learning starts, >= 0.
        batch_size: minibatch size of each gradient step, >= 1.
        gamma: discount in [0, 1].
        train_freq: one gradient round every ``train_freq`` env steps, >= 1.
        gradient_steps: gradient steps per round, >= 1.
        target_update_interval: env steps between hard target-network updates, >= 1.
        exploration_schedule: one of :data:`EXPLORATION_SCHEDULES`.
        exploration_fraction: share of the run over which ``linear`` ε decays, in (0, 1].
        exploration_initial_eps: ε at the start, in [0, 1].
        exploration_final_eps: ε at the end of the ``linear`` decay, in [0, 1].
        max_grad_norm: gradient-norm clip, > 0.
        net_arch: hidden layer widths of the Q-network MLP.
        obs_scale: per-entry divisors applied to the observation before the network sees it
            (fixed, deterministic and stored with the model); ``None`` leaves it unscaled.
            The default is :data:`F16_OBS_SCALE`; its length must match the env's
            observation.
        integration: one of :data:`INTEGRATIONS`.
        k_q: gain of the Q-value modifier ``Q~ = Q - k_q U_a`` (``q-modifier`` only), >= 0.
        apf_cap: ``U_a`` values above it (Khatib's field is infinite at the band edge) are
            clipped to it in the modifier, so TD targets stay finite; > 0.
        torch_threads: ``torch.set_num_threads`` while training and acting (process-wide),
            >= 1. One thread keeps runs reproducible and leaves cores to parallel seeds.
        field_epsilon_factor: ε is multiplied by this in states where the potential field is
            present (``info["apf"] > 0``, published by ``PotentialFieldWrapper``), in [0, 1].
            0.5 with the ``shield`` integration is the tabular ``backtracking`` policy's
            halved exploration; 1 (the default) leaves ε alone.
    """

    learning_rate: float = 1e-3
    buffer_size: int = 50_000
    learning_starts: int = 1000
    batch_size: int = 64
    gamma: float = 0.95
    train_freq: int = 4
    gradient_steps: int = 1
    target_update_interval: int = 500
    exploration_schedule: str = "linear"
    exploration_fraction: float = 0.3
    exploration_initial_eps: float = 1.0
    exploration_final_eps: float = 0.05
    max_grad_norm: float = 10.0
    net_arch: tuple[int, ...] = (64, 64)
    obs_scale: tuple[float, ...] | None = F16_OBS_SCALE
    integration: str = "none"
    k_q: float = 1.0
    apf_cap: float = 1.0e4
    torch_threads: int = 1
    field_epsilon_factor: float = 1.0

    def __post_init__(self) -> None:
        # YAML gives lists; store tuples so the dataclass stays hashable and comparable.
        object.__setattr__(self, "net_arch", _int_tuple("net_arch", self.net_arch))
        if self.obs_scale is not None:
            object.__setattr__(self, "obs_scale", _scale_tuple(self.obs_scale))
        for name in ("learning_rate", "max_grad_norm", "apf_cap"):
            _check_real(name, getattr(self, name), 0.0, math.inf, low_open=True)
        for name in ("buffer_size", "batch_size", "train_freq", "gradient_steps",
                     "target_update_interval", "torch_threads"):
            _check_int(name, getattr(self, name), 1)
        _check_int("learning_starts", self.learning_starts, 0)
        _check_real("gamma", self.gamma, 0.0, 1.0)
        _check_real("exploration_fraction", self.exploration_fraction, 0.0, 1.0, low_open=True)
        _check_real("exploration_initial_eps", self.exploration_initial_eps, 0.0, 1.0)
        _check_real("exploration_final_eps", self.exploration_final_eps, 0.0, 1.0)
        _check_real("k_q", self.k_q, 0.0, math.inf)
        _check_real("field_epsilon_factor", self.field_epsilon_factor, 0.0, 1.0)
        _check_choice("integration", self.integration, INTEGRATIONS)
        _check_choice("exploration_schedule", self.exploration_schedule, EXPLORATION_SCHEDULES)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> DQNConfig:
        """Build from a mapping (a scenario file section); unknown keys are errors."""
        return config_from_dict(cls, values, "DQN")

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able values (tuples as lists), for saving next to results."""
        return plain_config(self)

    def to_sb3(self) -> SB3AlgorithmConfig:
        """The ``kind: sb3`` config this preset is: SB3's DQN with the benchmark's mechanisms.

        ε is held per episode (``episode-epsilon``), what a shield or filter executed is
        replayed (``shield-replay``, whatever the integration: without a record the row is
        SB3's own), ε is scaled in the field where ``field_epsilon_factor`` asks, and the
        ``q-modifier`` integration is the Q-value modifier.
        """
        from agents.sb3_algorithms import SB3AlgorithmConfig

        mechanisms: dict[str, dict[str, Any]] = {
            "episode-epsilon": {"schedule": self.exploration_schedule}, "shield-replay": {}}
        if self.field_epsilon_factor != 1.0:
            mechanisms["field-epsilon"] = {"factor": self.field_epsilon_factor}
        if self.integration == "q-modifier":
            mechanisms["q-modifier"] = {"k_q": self.k_q, "apf_cap": self.apf_cap}
        out = self.to_dict()
        params = {name: out[name] for name in _SB3_ARGUMENTS}
        params["policy_kwargs"] = {"net_arch": out["net_arch"]}
        return SB3AlgorithmConfig("DQN", params, mechanisms, self.integration)


#: The fields of :class:`DQNConfig` that are SB3 DQN's arguments (or the SB3 agent's own)
#: by the same name.
_SB3_ARGUMENTS = ("learning_rate", "buffer_size", "learning_starts", "batch_size", "gamma",
                  "train_freq", "gradient_steps", "target_update_interval",
                  "exploration_fraction", "exploration_initial_eps", "exploration_final_eps",
                  "max_grad_norm", "obs_scale", "torch_threads")
