"""Table discretisation of the flight observation for tabular learners (thesis Table 1).

The first four observation components, ``[alpha_dev_deg, theta_dev_deg, q_err_deg_s,
h_err_ft]``, are cut into equal-width bins and combined into one ``Discrete`` index:

- bin ``i`` of a range ``[low, high]`` cut into ``n`` covers ``[e_i, e_(i+1))`` with the
  edges ``e = linspace(low, high, n + 1)`` (width ``(high - low) / n``): a value on an
  interior edge goes to the upper bin, and the last bin also holds ``high``;
- values below ``low`` fall in bin 0 and values above ``high`` in bin ``n - 1`` (clipping
  to the edge bin, as the thesis does);
- the index is row-major over the components in the order above, alpha slowest and h_err
  fastest: ``((i_alpha * n_theta + i_theta) * n_q + i_q) * n_h + i_h``.

With the thesis bins that is 10 * 10 * 10 * 20 = 20 000 states.

>>> import numpy as np
>>> THESIS_TABLE1.n_states
20000
>>> THESIS_TABLE1.encode(np.array([[-4.0, -4.0, -2.0, -500.0], [9.0, 9.0, 9.0, 9e9]])).tolist()
[0, 19999]
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from functools import cached_property
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.core import ActType

from envs import fused

__all__ = ["THESIS_TABLE1", "BinSpec", "TableDiscretisation"]


@dataclass(frozen=True)
class BinSpec:
    """Equal-width bins per observation component; component ``j`` is observation index ``j``.

    Attributes:
        lows: lower edge of each component's range.
        highs: upper edge of each component's range (> the lower edge).
        counts: number of bins per component (>= 1).
        names: component names, for messages and docs.
    """

    lows: tuple[float, ...]
    highs: tuple[float, ...]
    counts: tuple[int, ...]
    names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        lows = tuple(float(v) for v in self.lows)
        highs = tuple(float(v) for v in self.highs)
        counts = tuple(int(v) for v in self.counts)
        names = tuple(self.names) or tuple(f"obs[{j}]" for j in range(len(counts)))
        if not counts or not len(lows) == len(highs) == len(counts) == len(names):
            raise ValueError(
                f"bins with {len(lows)} lows, {len(highs)} highs, {len(counts)} counts and "
                f"{len(names)} names: expected one of each per component, at least one"
            )
        for name, lo, hi, n in zip(names, lows, highs, counts, strict=True):
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f"range of {name} [{lo!r}, {hi!r}]: expected finite low < high")
            if n < 1:
                raise ValueError(f"bins of {name} {n!r}: expected at least 1")
        for attr, value in (("lows", lows), ("highs", highs), ("counts", counts), ("names", names)):
            object.__setattr__(self, attr, value)

    def edges(self, j: int) -> np.ndarray:
        """The ``counts[j] + 1`` bin edges of component ``j``: ``linspace(low, high, n + 1)``."""
        return np.linspace(self.lows[j], self.highs[j], self.counts[j] + 1)

    @cached_property
    def tables(self) -> fused.BinTables:
        """The spec as :func:`envs.fused.encode` reads it.

        Only the interior edges are searched, which clips out-of-range values to the edge
        bins.
        """
        d = len(self.counts)
        inner = np.full((d, max(self.counts)), np.inf)
        for j in range(d):
            inner[j, : self.counts[j] - 1] = self.edges(j)[1:-1]
        lows = np.array(self.lows)
        counts = np.array(self.counts, dtype=np.int64)
        inv_widths = counts / (np.array(self.highs) - lows)
        strides = np.cumprod(np.r_[counts[1:], 1][::-1])[::-1].copy()
        return fused.BinTables(inner, lows, inv_widths, counts, strides)

    @classmethod
    def coerce(cls, bins: BinSpec | Mapping[str, Sequence[Any]]) -> BinSpec:
        """Accept a spec or its dict (as recorded in ``env.spec``)."""
        if isinstance(bins, cls):
            return bins
        if isinstance(bins, Mapping):
            return cls(**{k: tuple(v) for k, v in bins.items()})
        raise ValueError(f"bins={bins!r}: expected a BinSpec or a mapping of its fields")

    @property
    def n_states(self) -> int:
        """Number of table states, the product of the counts."""
        return math.prod(self.counts)

    def encode(self, obs: np.ndarray) -> np.ndarray:
        """Table index of each observation.

        Args:
            obs: observations of shape ``(..., m)`` with ``m >= len(counts)``; components
                beyond the spec are ignored.

        Returns:
            ``int64`` indices of shape ``obs.shape[:-1]``.
        """
        x = np.asarray(obs, dtype=float)
        d = len(self.counts)
        if x.ndim < 1 or x.shape[-1] < d:
            raise ValueError(f"observation of shape {x.shape}: expected (..., >= {d})")
        x = x[..., :d]
        if not np.isfinite(x).all():
            raise ValueError(f"observation {x!r}: expected finite values to discretise")
        out = np.empty(x.shape[:-1], dtype=np.int64)
        fused.encode_rows(np.ascontiguousarray(x).reshape(-1, d), out.reshape(-1), *self.tables)
        return out


#: The thesis Table 1 bins, with the reading of SPEC §4.
THESIS_TABLE1 = BinSpec(
    lows=(-4.0, -4.0, -2.0, -500.0),
    highs=(4.0, 4.0, 2.0, 500.0),
    counts=(10, 10, 10, 20),
    names=("alpha_dev_deg", "theta_dev_deg", "q_err_deg_s", "h_err_ft"),
)


class TableDiscretisation(
    gym.ObservationWrapper[np.int64, ActType, np.ndarray], gym.utils.RecordConstructorArgs
):
    """Replace a ``Box`` observation by its table index under ``bins``.

    Example:
        >>> import gymnasium as gym
        >>> import envs  # registers flightbench/*
        >>> env = TableDiscretisation(gym.make("flightbench/F16PitchTrack-v0"))
        >>> env.observation_space
        Discrete(20000)
        >>> obs, _ = env.reset(seed=0)
        >>> env.observation_space.contains(obs)
        True
    """

    def __init__(
        self,
        env: gym.Env[np.ndarray, ActType],
        bins: BinSpec | Mapping[str, Sequence[Any]] = THESIS_TABLE1,
    ):
        """Wrap ``env``.

        Args:
            env: an env with a 1-D ``Box`` observation whose leading components match
                ``bins`` (for the F-16 task: alpha, theta, q_err, h_err).
            bins: the bin spec, or its dict.
        """
        bins = BinSpec.coerce(bins)
        space = env.observation_space
        if not (isinstance(space, gym.spaces.Box) and len(space.shape) == 1):
            raise ValueError(f"observation_space={space!r}: expected a 1-D Box")
        if space.shape[0] < len(bins.counts):
            raise ValueError(
                f"observation_space of shape {space.shape}: the bins need at least "
                f"{len(bins.counts)} components"
            )
        gym.utils.RecordConstructorArgs.__init__(self, bins=asdict(bins))
        gym.ObservationWrapper.__init__(self, env)
        self.bins = bins
        self.observation_space = gym.spaces.Discrete(bins.n_states)

    def encode(self, obs_batch: np.ndarray) -> np.ndarray:
        """Vectorised :meth:`BinSpec.encode` over raw observations of shape ``(..., m)``."""
        return self.bins.encode(obs_batch)

    def observation(self, observation: np.ndarray) -> np.int64:
        """Table index of one raw observation."""
        return np.int64(self.bins.encode(observation))
