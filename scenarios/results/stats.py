"""The statistics every report shares: means over seeds with bootstrap intervals, rolling means."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["Cell", "bootstrap_ci", "rolling_mean"]


@dataclass(frozen=True)
class Cell:
    """A mean over seeds with its 95 % bootstrap interval (``None`` where undefined)."""

    mean: float | None
    low: float | None = None
    high: float | None = None
    n: int = 0

    def format(self, digits: int = 3) -> str:
        """``mean [low, high]`` with ``digits`` significant digits, ``—`` for no data."""
        if self.mean is None:
            return "—"
        text = f"{self.mean:.{digits}g}"
        if self.low is not None and self.high is not None and self.n > 1:
            text += f" [{self.low:.{digits}g}, {self.high:.{digits}g}]"
        return text


def bootstrap_ci(values: Sequence[float | None]) -> Cell:
    """Mean and 95 % percentile-bootstrap interval of the finite ``values``.

    10 000 resamples from a fixed generator, so a report is the same each time it is built.

    >>> bootstrap_ci([1.0, 1.0, 1.0]).format()
    '1 [1, 1]'
    >>> bootstrap_ci([]).mean is None
    True
    """
    data = np.array([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if data.size == 0:
        return Cell(None)
    mean = float(data.mean())
    if data.size == 1 or np.ptp(data) == 0.0:
        return Cell(mean, mean, mean, int(data.size))
    import scipy.stats  # here, not at import: it costs 0.65 s at every command's start

    result = scipy.stats.bootstrap(
        (data,), np.mean, confidence_level=0.95, n_resamples=10_000, method="percentile",
        random_state=np.random.default_rng(0),
    )
    interval = result.confidence_interval
    return Cell(mean, float(interval.low), float(interval.high), int(data.size))


def rolling_mean(values: Sequence[float] | np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over up to ``window`` entries along the last axis (shorter at the start).

    >>> rolling_mean([1.0, 3.0, 5.0], window=2).tolist()
    [1.0, 2.0, 4.0]
    """
    data = np.asarray(values, dtype=float)
    cum = np.concatenate([np.zeros(data.shape[:-1] + (1,)), np.cumsum(data, axis=-1)], axis=-1)
    idx = np.arange(1, data.shape[-1] + 1)
    lo = np.maximum(idx - window, 0)
    return (cum[..., idx] - cum[..., lo]) / (idx - lo)
