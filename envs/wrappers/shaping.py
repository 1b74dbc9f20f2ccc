"""Reward shaping with the potential field: the thesis RPF, and potential-based shaping.

Both read ``U`` from ``info["apf"]``, so this wrapper goes above
:class:`~envs.wrappers.potential.PotentialFieldWrapper`.

``rpf`` (thesis eq. 14)
    ``r' = r - k U(s')``. It changes what is optimal: a return-maximiser now trades task
    reward against time spent in the field.
``potential`` (Ng, Harada and Russell, 1999)
    ``r' = r + gamma Phi(s') - Phi(s)`` with ``Phi = -k U``. For a learner with discount
    ``gamma`` it leaves the optimal policy unchanged. ``Phi`` of a terminal state is 0; a
    time-limit truncation is not terminal, so ``Phi(s')`` is kept there.

Both forms of the field are bounded (the thesis form by ``k_U / rho0^2``, Khatib's by its
ceiling ``u_max``, held on and beyond the band edge), so the shaping term is finite too:
with ``U_max = PotentialField.maximum`` it lies in ``[-k U_max, 0]`` under ``rpf`` and in
``[-gamma k U_max, k U_max]`` under ``potential``.
"""

from __future__ import annotations

import math
from typing import Any, Literal

import gymnasium as gym
from gymnasium.core import ActType, ObsType

from envs import fused

__all__ = ["RewardShaping", "ShapingMode", "read_apf"]

ShapingMode = Literal["rpf", "potential"]


def read_apf(info: dict[str, Any], who: str) -> float:
    """``info["apf"]``, or a clear error naming the wrapper that needs it."""
    try:
        return float(info["apf"])
    except KeyError:
        raise KeyError(
            f"{who} needs info['apf']: wrap the env in PotentialFieldWrapper first "
            f"(info keys: {sorted(info)})"
        ) from None


class RewardShaping(
    gym.Wrapper[ObsType, ActType, ObsType, ActType], gym.utils.RecordConstructorArgs
):
    """Shape the reward with the field published in ``info["apf"]``.

    Adds ``info["reward_raw"]`` (the wrapped env's reward) and ``info["shaping"]`` (what was
    added to it) at every step.

    Example:
        >>> import gymnasium as gym
        >>> import envs  # registers flightbench/*
        >>> from envs.wrappers import PotentialFieldWrapper
        >>> env = gym.make("flightbench/F16PitchTrack-v0")
        >>> env = RewardShaping(PotentialFieldWrapper(env), mode="rpf", k=0.1)
        >>> _ = env.reset(seed=0)
        >>> _, r, _, _, info = env.step(5)
        >>> r == info["reward_raw"] + info["shaping"] and info["shaping"] <= 0.0
        True
    """

    def __init__(
        self,
        env: gym.Env[ObsType, ActType],
        mode: ShapingMode = "rpf",
        k: float = 1.0,
        gamma: float = 0.99,
    ):
        """Wrap ``env``.

        Args:
            env: an env whose ``info`` carries ``"apf"`` at reset and every step.
            mode: ``"rpf"`` or ``"potential"``.
            k: shaping gain, >= 0 (``k_RPF`` for ``rpf``, the scale of ``Phi = -k U``).
            gamma: discount used by ``potential``; it must equal the learner's discount for
                the optimal policy to be preserved. In [0, 1].
        """
        if mode not in ("rpf", "potential"):
            raise ValueError(f"mode={mode!r}: expected 'rpf' or 'potential'")
        k, gamma = float(k), float(gamma)
        if not (math.isfinite(k) and k >= 0):
            raise ValueError(f"k={k!r}: expected a finite value >= 0")
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma={gamma!r}: expected a value in [0, 1]")
        gym.utils.RecordConstructorArgs.__init__(self, mode=mode, k=k, gamma=gamma)
        gym.Wrapper.__init__(self, env)
        self.mode = mode
        self.k = k
        self.gamma = gamma
        self._mode_code = fused.SHAPING_RPF if mode == "rpf" else fused.SHAPING_POTENTIAL
        self._u_prev: float | None = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[ObsType, dict[str, Any]]:
        """Reset and remember ``U`` of the initial state (for ``potential``)."""
        obs, info = self.env.reset(seed=seed, options=options)
        self._u_prev = read_apf(info, type(self).__name__)
        return obs, info

    def step(self, action: ActType) -> tuple[ObsType, float, bool, bool, dict[str, Any]]:
        """Step and shape the reward."""
        if self._u_prev is None:
            raise gym.error.ResetNeeded("RewardShaping: call reset() before step()")
        obs, reward, terminated, truncated, info = self.env.step(action)
        u = read_apf(info, type(self).__name__)
        shaping = fused.shaping_term(self._mode_code, self.k, self.gamma, u, self._u_prev,
                                     bool(terminated))
        self._u_prev = u
        raw = float(reward)
        info["reward_raw"] = raw
        info["shaping"] = shaping
        return obs, raw + shaping, terminated, truncated, info
