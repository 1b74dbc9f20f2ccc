"""Hyperparameters of the SAC agent: SB3's SAC arguments, the action scaling, the integration.

This module imports neither torch nor stable-baselines3, so scenario files can be validated
without them.

>>> SACConfig(integration="potential").to_dict()["normalise_actions"]
True
>>> SACConfig.from_dict({"taus": 0.1})
Traceback (most recent call last):
...
ValueError: unknown SAC config keys ['taus']; expected some of [...]
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from agents.base import config_from_dict
from agents.dqn.config import F16_OBS_SCALE
from agents.params import (
    check_choice,
    check_int,
    check_real,
    int_tuple,
    is_real,
    plain_config,
    scale_tuple,
)

if TYPE_CHECKING:
    from agents.sb3_algorithms import SB3AlgorithmConfig

__all__ = ["INTEGRATIONS", "SACConfig"]

#: The safety integrations. ``rpf`` and ``potential`` are realised by the reward-shaping
#: wrapper the runner stacks on the env (the agent checks that it publishes
#: ``info["shaping"]``); ``none`` is plain SAC; ``filter`` needs the predictive safety
#: filter in the env (``info["filter"]``, whose executed elevator the replay buffer stores).
INTEGRATIONS = ("none", "rpf", "potential", "filter")


@dataclass(frozen=True)
class SACConfig:
    """The ``kind: sac`` preset of the SB3 agent; SB3 names where SB3 has the knob.

    :meth:`to_sb3` is the :class:`~agents.sb3_algorithms.SB3AlgorithmConfig` it stands for,
    which :class:`agents.sb3_generic.SB3AlgorithmAgent` trains.

    Attributes:
        learning_rate: Adam step size of actor, critics and entropy coefficient, > 0.
        buffer_size: replay buffer capacity in transitions, >= 1.
        learning_starts: env steps of uniformly random actions before learning starts, >= 0.
        batch_size: minibatch size of each gradient step, >= 1.
        tau: Polyak coefficient of the target critics' soft update, in (0, 1].
        gamma: discount in [0, 1].
        train_freq: one gradient round every ``train_freq`` env steps, >= 1.
        gradient_steps: gradient steps per round, >= 1.
        target_update_interval: gradient steps between target-critic updates, >= 1.
        ent_coef: the entropy coefficient α: ``"auto"`` (learnt, SB3's default, starting at
            1) or a fixed number > 0.
        target_entropy: the entropy the learnt α aims at: ``"auto"`` (minus the action
            dimension) or a number.
        net_arch: hidden layer widths of the actor and of each critic.
        obs_scale: per-entry divisors applied to the observation before the networks see it
            (as DQN's, :data:`~agents.dqn.config.F16_OBS_SCALE` by default); ``None``
            leaves it unscaled.
        normalise_actions: the agent acts in ``[-1, 1]`` and a fixed affine map
            (Gymnasium's ``RescaleAction``) turns that into the env's ``Box`` bounds (F-16:
            elevator degrees about trim in ``[-max_elevator_deg, max_elevator_deg]``). On
            (the default) SB3's ``check_env`` finds a symmetric, normalised action space,
            and the stored policy speaks the same unit on every task. Off, SB3 sees the
            env's bounds and rescales internally (its tanh-squashed policy is the same;
            only the space the agent reports and stores differs).
        integration: one of :data:`INTEGRATIONS`.
        torch_threads: ``torch.set_num_threads`` while training and acting (process-wide),
            >= 1. One thread keeps runs reproducible and leaves cores to parallel seeds.
    """

    learning_rate: float = 1e-3
    buffer_size: int = 50_000
    learning_starts: int = 1000
    batch_size: int = 128
    tau: float = 0.01
    gamma: float = 0.95
    train_freq: int = 1
    gradient_steps: int = 1
    target_update_interval: int = 1
    ent_coef: str | float = "auto"
    target_entropy: str | float = "auto"
    net_arch: tuple[int, ...] = (64, 64)
    obs_scale: tuple[float, ...] | None = F16_OBS_SCALE
    normalise_actions: bool = True
    integration: str = "none"
    torch_threads: int = 1

    def __post_init__(self) -> None:
        object.__setattr__(self, "net_arch", int_tuple("net_arch", self.net_arch))
        if self.obs_scale is not None:
            object.__setattr__(self, "obs_scale", scale_tuple(self.obs_scale))
        check_real("learning_rate", self.learning_rate, 0.0, math.inf, low_open=True)
        for name in ("buffer_size", "batch_size", "train_freq", "gradient_steps",
                     "target_update_interval", "torch_threads"):
            check_int(name, getattr(self, name), 1)
        check_int("learning_starts", self.learning_starts, 0)
        check_real("tau", self.tau, 0.0, 1.0, low_open=True)
        check_real("gamma", self.gamma, 0.0, 1.0)
        if self.ent_coef != "auto":
            if not is_real(self.ent_coef):
                raise ValueError(f"ent_coef must be 'auto' or a number > 0, got "
                                 f"{self.ent_coef!r}")
            check_real("ent_coef", self.ent_coef, 0.0, math.inf, low_open=True)
        if self.target_entropy != "auto" and not (
                is_real(self.target_entropy) and math.isfinite(float(self.target_entropy))):
            raise ValueError(f"target_entropy must be 'auto' or a finite number, got "
                             f"{self.target_entropy!r}")
        if not isinstance(self.normalise_actions, bool):
            raise ValueError(f"normalise_actions must be true or false, got "
                             f"{self.normalise_actions!r}")
        check_choice("integration", self.integration, INTEGRATIONS)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> SACConfig:
        """Build from a mapping (a scenario file section); unknown keys are errors."""
        return config_from_dict(cls, values, "SAC")

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able values (tuples as lists), for saving next to results."""
        return plain_config(self)

    def to_sb3(self) -> SB3AlgorithmConfig:
        """The ``kind: sb3`` config this preset is: SB3's SAC replaying the executed action.

        Whatever the integration, an action a layer of the env executed instead of the
        proposal is what the replay buffer stores (``executed-replay``).
        """
        from agents.sb3_algorithms import SB3AlgorithmConfig

        out = self.to_dict()
        params = {name: out[name] for name in _SB3_ARGUMENTS}
        params["policy_kwargs"] = {"net_arch": out["net_arch"]}
        return SB3AlgorithmConfig("SAC", params, {"executed-replay": {}}, self.integration)


#: The fields of :class:`SACConfig` that are SB3 SAC's arguments (or the SB3 agent's own)
#: by the same name.
_SB3_ARGUMENTS = ("learning_rate", "buffer_size", "learning_starts", "batch_size", "tau",
                  "gamma", "train_freq", "gradient_steps", "target_update_interval", "ent_coef",
                  "target_entropy", "obs_scale", "normalise_actions", "torch_threads")
