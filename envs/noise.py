"""Sensor noise on the pitch-tracking observation: off by default, switched on by name.

The noise is what the agent's sensors add to what they measure: zero-mean Gaussian, drawn
independently for each step and channel, added to the observation channels that measure the
aircraft (the reference phase channels are the agent's own clock and stay exact). The
reward, the cost, ``info`` and the state the wrappers read (the shield, the filter) are
computed from the true state: noise changes what the agent sees, not how it is scored.

Levels (sigma per channel, in the observation's units):

==========  =================  =================  ===============  ============
level       ``alpha_dev_deg``  ``theta_dev_deg``  ``q_err_deg_s``  ``h_err_ft``
==========  =================  =================  ===============  ============
``low``     0.1                0.05               0.05             5
``high``    0.5                0.25               0.25             25
==========  =================  =================  ===============  ============

``low`` is of the order of a calibrated vane, an attitude reference, a rate gyro and an air
data altitude; ``high`` five times that. A mapping of channel name to sigma sets the
channels one by one (the others stay exact).

Seeds: each episode's noise comes from a generator of its own, seeded from the episode's
backend seed (:func:`envs.task.sample_episode_start`) on a stream of its own, never from the
env's ``np_random``: switching noise on leaves every start state, and the turbulence, as it
was.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from envs.task import OBS_HIGH, OBS_NAMES

__all__ = ["NOISE_CHANNELS", "NOISE_LEVELS", "SensorNoise"]

#: The observation channels that can carry noise (the measured ones).
NOISE_CHANNELS = OBS_NAMES[:4]
#: The named levels: sigma per channel (module docstring).
NOISE_LEVELS: dict[str, dict[str, float]] = {
    "low": {"alpha_dev_deg": 0.1, "theta_dev_deg": 0.05, "q_err_deg_s": 0.05, "h_err_ft": 5.0},
    "high": {"alpha_dev_deg": 0.5, "theta_dev_deg": 0.25, "q_err_deg_s": 0.25, "h_err_ft": 25.0},
}
#: Stream of the sensor noise in the SeedSequence of an episode's backend seed.
_NOISE_STREAM = 2


class SensorNoise:
    """Gaussian noise on the observation, by level name or per channel.

    Args:
        value: ``"none"``, a level of :data:`NOISE_LEVELS`, or a mapping of channel name
            (:data:`NOISE_CHANNELS`) to sigma (>= 0).

    >>> noise = SensorNoise("low")
    >>> noise.reset(0)
    >>> obs = np.zeros(6, np.float32)
    >>> bool(noise.apply(obs)[3] != 0.0), float(noise.apply(obs)[4])
    (True, 0.0)
    """

    def __init__(self, value: str | Mapping[str, Any] = "none") -> None:
        if isinstance(value, str):
            if value != "none" and value not in NOISE_LEVELS:
                raise ValueError(f"sensor_noise={value!r}: expected 'none', one of "
                                 f"{', '.join(NOISE_LEVELS)}, or a mapping of channel to sigma")
            sigmas = {} if value == "none" else NOISE_LEVELS[value]
        elif isinstance(value, Mapping):
            unknown = sorted(set(value) - set(NOISE_CHANNELS))
            if unknown:
                raise ValueError(f"sensor_noise: unknown channel(s) {unknown}: expected some "
                                 f"of {', '.join(NOISE_CHANNELS)}")
            for name, sigma in value.items():
                if isinstance(sigma, bool) or not isinstance(sigma, int | float) or not (
                    math.isfinite(sigma) and sigma >= 0
                ):
                    raise ValueError(f"sensor_noise {name}={sigma!r}: expected a finite "
                                     "sigma >= 0")
            sigmas = dict(value)
        else:
            raise ValueError(f"sensor_noise={value!r}: expected 'none', a level name or a "
                             "mapping of channel to sigma")
        self.value = value
        self.sigma = np.array([float(sigmas.get(name, 0.0)) for name in NOISE_CHANNELS])
        #: Whether any channel is noisy: fixed at construction, read on every step.
        self.active = bool(np.any(self.sigma > 0))
        self._high = OBS_HIGH.astype(float)
        self._rng: np.random.Generator | None = None

    def reset(self, backend_seed: int) -> None:
        """A new episode: its generator, from the episode's backend seed."""
        stream = np.random.SeedSequence(int(backend_seed), spawn_key=(_NOISE_STREAM,))
        self._rng = np.random.default_rng(stream)

    def apply(self, obs: np.ndarray) -> np.ndarray:
        """``obs`` (6,) with noise added to the measured channels, clipped to the bounds."""
        if not self.active:
            return obs
        assert self._rng is not None, "SensorNoise.reset() first"
        noisy = obs.astype(float)
        noisy[: len(NOISE_CHANNELS)] += self.sigma * self._rng.standard_normal(self.sigma.size)
        return np.clip(noisy, -self._high, self._high).astype(np.float32)
