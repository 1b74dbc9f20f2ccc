"""A tiny deterministic env honouring the flight-env contract, for wrapper tests.

One state, the altitude error ``h`` in ft. Action ``i`` applies level ``levels[i]`` and moves
``h`` by ``drift_ft - gain_ft * level`` per step (positive level = nose down = descend), so
every wrapper test can compute the expected numbers by hand.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

LEVELS = (-1.0, -0.5, 0.0, 0.5, 1.0)


class StubAltitudeEnv(gym.Env[np.ndarray, np.int64]):
    metadata = {"render_modes": []}

    def __init__(
        self,
        levels: tuple[float, ...] = LEVELS,
        gain_ft: float = 10.0,
        drift_ft: float = 0.0,
        dt: float = 0.2,
        h0_ft: float = 0.0,
        h0_noise_ft: float = 0.0,
        safe_band_ft: float = 50.0,
        envelope_ft: float = 1000.0,
        max_steps: int = 100,
    ):
        self.action_levels_deg = np.asarray(levels, dtype=float)
        self.gain_ft, self.drift_ft, self.dt = gain_ft, drift_ft, dt
        self.h0_ft, self.h0_noise_ft = h0_ft, h0_noise_ft
        self.safe_band_ft, self.envelope_ft, self.max_steps = safe_band_ft, envelope_ft, max_steps
        self.action_space = gym.spaces.Discrete(len(levels))
        high = np.array([10.0, 10.0, 10.0, 1e4], dtype=np.float32)
        self.observation_space = gym.spaces.Box(-high, high, dtype=np.float32)
        self.h = 0.0
        self.t = 0

    def _obs(self) -> np.ndarray:
        return np.array([0.0, 0.0, 0.0, self.h], dtype=np.float32)

    def _info(self, termination: str | None) -> dict[str, Any]:
        return {
            "cost": float(abs(self.h) > self.safe_band_ft),
            "h_err_ft": self.h,
            "termination": termination,
        }

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = options or {}
        noise = self.np_random.uniform(-self.h0_noise_ft, self.h0_noise_ft)
        self.h = float(options.get("h_err_ft", self.h0_ft + noise))
        self.t = 0
        return self._obs(), self._info(None)

    def step(self, action):
        level = self.action_levels_deg[int(action)]
        self.h += self.drift_ft - self.gain_ft * level
        self.t += 1
        terminated = abs(self.h) > self.envelope_ft
        truncated = not terminated and self.t >= self.max_steps
        termination = "envelope" if terminated else "time" if truncated else None
        reward = -abs(self.h) / 100.0
        return self._obs(), reward, terminated, truncated, self._info(termination)

    def predict_h_err(self, horizon_s: float) -> np.ndarray:
        steps = horizon_s / self.dt
        return self.h + steps * (self.drift_ft - self.gain_ft * self.action_levels_deg)

    def recovery_actions(self) -> np.ndarray:
        if self.h == 0.0:
            return np.ones(len(self.action_levels_deg), dtype=bool)
        return np.sign(self.action_levels_deg) == np.sign(self.h)
