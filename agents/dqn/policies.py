"""The Q-value modifier as an SB3 policy: DQN's counterpart of the thesis's QPF (SPEC §5).

The observation SB3 sees is ``[x, U]``: the scaled env observation ``x`` followed by
``U = info["apf_per_action"]``, the field after each of the ``A`` actions (see
:mod:`agents.dqn.observation`). The modified Q-network computes::

    Q~(s, a) = Q_theta(x, a) - k_q * U_a

``Q_theta`` is an ordinary MLP over ``x`` only: it never sees ``U``, so the modifier is the
one place the field enters. ``forward`` returns ``Q~``. SB3 therefore uses ``Q~`` wherever it
asks the network for values: greedy actions (the exploiting branch of ε-greedy during
training, and deterministic evaluation) and the target network's ``max_a' Q~_target(s', a')``
in the TD target. The online network is regressed with its modifier switched off
(:meth:`ModifiedQNetwork.modifier_off`, used by :class:`agents.dqn.algorithm.ModifiedTraining`)::

    Q_theta(s, a)  <-  r + gamma (1 - done) max_a' [Q_theta_target(s', a') - k_q U_a'(s')]

Regressing ``Q~`` itself would let ``Q_theta`` learn ``+k_q U_a`` back, and ``Q~`` would
converge to the unmodified Q-function: the modifier would wash out. Regressing ``Q_theta``
makes it the value of acting under ``Q~``, so the preference for low-field actions stays.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import PyTorchObs
from stable_baselines3.dqn.policies import DQNPolicy, QNetwork

__all__ = ["LeadingSlice", "ModifiedDQNPolicy", "ModifiedQNetwork"]


class LeadingSlice(BaseFeaturesExtractor):
    """Features = the first ``n_features`` observation entries, so ``Q_theta`` skips ``U``."""

    def __init__(self, observation_space: spaces.Box, n_features: int) -> None:
        """Keep entries ``[0, n_features)`` of a flat observation."""
        if not 0 < n_features <= observation_space.shape[0]:
            raise ValueError(
                f"n_features={n_features!r} must be in [1, {observation_space.shape[0]}]"
            )
        super().__init__(observation_space, features_dim=n_features)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        """The leading entries."""
        return observations[:, : self.features_dim]


class ModifiedQNetwork(QNetwork):
    """SB3's Q-network minus ``k_q`` times the field read from the observation's tail."""

    def __init__(self, *args: Any, k_q: float = 0.0, **kwargs: Any) -> None:
        """As :class:`~stable_baselines3.dqn.policies.QNetwork`, plus the gain ``k_q``."""
        super().__init__(*args, **kwargs)
        self.k_q = float(k_q)
        self.modifier_active = True

    def raw(self, obs: PyTorchObs) -> th.Tensor:
        """``Q_theta``: the MLP's values without the modifier, ``(B, A)``."""
        return super().forward(obs)

    def forward(self, obs: PyTorchObs) -> th.Tensor:
        """``Q~ = Q_theta - k_q U``, with ``U`` the last ``A`` observation entries."""
        if not isinstance(obs, th.Tensor):
            raise TypeError("ModifiedQNetwork reads U from a flat observation tensor, not a dict")
        q = self.raw(obs)
        if not self.modifier_active:
            return q
        n_actions = int(self.action_space.n)
        return q - self.k_q * obs[:, -n_actions:].to(q.dtype)

    @contextlib.contextmanager
    def modifier_off(self) -> Iterator[None]:
        """Within the block ``forward`` returns ``Q_theta`` (the regressed quantity)."""
        self.modifier_active = False
        try:
            yield
        finally:
            self.modifier_active = True

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {**super()._get_constructor_parameters(), "k_q": self.k_q}


class ModifiedDQNPolicy(DQNPolicy):
    """:class:`~stable_baselines3.dqn.policies.DQNPolicy` whose two networks are modified.

    Args:
        observation_space: the state followed by a ``U`` tail of one entry per action; the
            network input is everything before the tail.
        action_space: the actions; their number is the length of the tail.
        k_q: the modifier gain.
        *args, **kwargs: as for ``DQNPolicy`` (``features_extractor_*`` is set here).
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Discrete,
        *args: Any,
        k_q: float = 0.0,
        **kwargs: Any,
    ) -> None:
        """Build both networks with the slice extractor and the gain ``k_q``."""
        n_actions = int(action_space.n)
        n_features = observation_space.shape[0] - n_actions
        if n_features < 1:
            raise ValueError(
                f"observation of length {observation_space.shape[0]} cannot hold a state and "
                f"the field of {n_actions} actions"
            )
        self.k_q = float(k_q)
        kwargs["features_extractor_class"] = LeadingSlice
        kwargs["features_extractor_kwargs"] = {"n_features": n_features}
        super().__init__(observation_space, action_space, *args, **kwargs)

    def make_q_net(self) -> ModifiedQNetwork:
        """A fresh modified network (online or target), with its own extractor."""
        net_args = self._update_features_extractor(self.net_args, features_extractor=None)
        return ModifiedQNetwork(**net_args, k_q=self.k_q).to(self.device)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.pop("features_extractor_class", None)
        data.pop("features_extractor_kwargs", None)
        return {**data, "k_q": self.k_q}
