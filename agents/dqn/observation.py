"""The agent's own view of the env: scaled observations, the field per action, episode tallies.

SB3 policies see only observations, so what the agent needs from ``info`` travels in the
observation. :class:`AgentView` is the innermost layer the agent adds on top of the env the
runner built (with its shaping and shield wrappers), and it is private to the agent: the
runner never sees the scaled observation.

Observation given to SB3, float32::

    [obs_0 / scale_0, ..., obs_{n-1} / scale_{n-1}]                    (every integration)
    [..., min(U_0, cap), ..., min(U_{A-1}, cap)]   appended for "q-modifier", U = apf_per_action

It also feeds an :class:`~agents.base.EpisodeTracker` with the env's own rewards (float64,
before SB3's float32 buffers) and ``info`` dicts, and hands each finished episode's metrics to
``on_episode_end``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from agents.base import EpisodeMetrics, EpisodeTracker, generator_states

__all__ = ["AgentView", "scaled_observation"]


def scaled_observation(
    obs: Any,
    scale: np.ndarray,
    info: Mapping[str, Any] | None,
    n_apf: int,
    apf_cap: float,
) -> np.ndarray:
    """The observation SB3 sees, from the env's ``obs`` (and ``info`` when ``n_apf > 0``)."""
    x = np.asarray(obs, dtype=np.float64).reshape(-1)
    if x.shape != scale.shape:
        raise ValueError(
            f"observation of shape {x.shape} does not match obs_scale of length {scale.size}"
        )
    x = x / scale
    if n_apf == 0:
        return x.astype(np.float32)
    if info is None or "apf_per_action" not in info:
        keys = None if info is None else sorted(info)
        raise ValueError(
            "the q-modifier needs info['apf_per_action'] (U after each action, shape "
            f"({n_apf},)): wrap the env in PotentialFieldWrapper; got info keys {keys}"
        )
    u = np.asarray(info["apf_per_action"], dtype=np.float64).reshape(-1)
    if u.shape != (n_apf,) or np.isnan(u).any() or (u < 0).any():
        raise ValueError(
            f"info['apf_per_action'] must be {n_apf} values U >= 0, got {info['apf_per_action']!r}"
        )
    return np.concatenate([x, np.minimum(u, apf_cap)]).astype(np.float32)


class AgentView(gym.Wrapper[np.ndarray, Any, Any, Any]):
    """Scale the observation, append ``U_a`` if asked, and tally episodes.

    Args:
        env: a 1-D ``Box`` observation env with a ``Discrete`` action space.
        scale: per-entry divisors (``None``: ones).
        n_apf: append ``info["apf_per_action"]`` of this length (0: do not).
        apf_cap: upper clip of the appended ``U_a``.
        required_reset: ``info`` keys the env must publish at reset (the integration needs
            them; a missing one raises ``ValueError``).
        required_step: ``info`` keys the env must publish at every step.
    """

    def __init__(
        self,
        env: gym.Env,
        scale: Sequence[float] | None,
        n_apf: int = 0,
        apf_cap: float = np.inf,
        required_reset: Sequence[str] = (),
        required_step: Sequence[str] = (),
    ) -> None:
        """Wrap ``env`` (see the class docstring for the arguments)."""
        super().__init__(env)
        space = env.observation_space
        if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
            raise ValueError(f"the DQN agent needs a 1-D Box observation space, got {space}")
        if not isinstance(env.action_space, gym.spaces.Discrete):
            raise ValueError(f"the DQN agent needs a Discrete action space, got {env.action_space}")
        n = space.shape[0]
        self.scale = np.ones(n) if scale is None else np.asarray(scale, dtype=np.float64)
        if self.scale.shape != (n,):
            raise ValueError(
                f"obs_scale has {self.scale.size} entries but the observation has {n}: give "
                "one divisor per entry (or obs_scale=None)"
            )
        self.n_apf, self.apf_cap = int(n_apf), float(apf_cap)
        self._required_reset, self._required_step = tuple(required_reset), tuple(required_step)
        low = np.concatenate([space.low / self.scale, np.zeros(self.n_apf)])
        high = np.concatenate([space.high / self.scale, np.full(self.n_apf, self.apf_cap)])
        self.observation_space = gym.spaces.Box(
            low.astype(np.float32), high.astype(np.float32), dtype=np.float32
        )
        #: ``(episode, greedy, epsilon)`` stamped on the next episode's metrics.
        self.label: tuple[int, bool, float] = (0, False, 0.0)
        self.on_episode_end: Callable[[EpisodeMetrics], None] | None = None
        self.last_info: dict[str, Any] = {}
        self.generators_before_reset: dict[str, Any] = {}
        self._tracker: EpisodeTracker | None = None

    def _view(self, obs: Any, info: Mapping[str, Any]) -> np.ndarray:
        return scaled_observation(obs, self.scale, info, self.n_apf, self.apf_cap)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the env; the tally of the next episode starts at its first step."""
        # The generators as this reset finds them: SB3's vector env resets right after an
        # episode ends, so a checkpoint taken between episodes must replay this reset.
        self.generators_before_reset = generator_states(self.env)
        obs, info = self.env.reset(seed=seed, options=options)
        _require(info, self._required_reset, "reset")
        self._tracker = None
        self.last_info = info
        return self._view(obs, info), info

    def step(self, action: Any) -> tuple[np.ndarray, Any, bool, bool, dict[str, Any]]:
        """Step the env and record the step; a finished episode goes to ``on_episode_end``."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        _require(info, self._required_step, "step")
        if self._tracker is None:
            # Created lazily: SB3's vector env resets right after an episode ends, before the
            # agent has stamped the label of the next one.
            self._tracker = EpisodeTracker(*self.label)
        self._tracker.record(reward, info)
        self.last_info = info
        if terminated or truncated:
            metrics = self._tracker.finish(terminated, truncated, info)
            self._tracker = None
            if self.on_episode_end is not None:
                self.on_episode_end(metrics)
        return self._view(obs, info), reward, terminated, truncated, info


def _require(info: Mapping[str, Any], keys: tuple[str, ...], where: str) -> None:
    missing = [k for k in keys if k not in info]
    if missing:
        raise ValueError(
            f"the DQN integration needs info{missing} at every {where}, but the env published "
            f"keys {sorted(info)}: stack the matching envs.wrappers wrapper"
        )
