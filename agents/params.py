"""Range checks of the agents' config dataclasses, with one wording for every agent.

No torch import: scenario files are validated with these before any agent is built.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from typing import Any

__all__ = ["check_choice", "check_int", "check_real", "int_tuple", "is_int", "is_real",
           "plain_config",
           "scale_tuple"]


def int_tuple(name: str, values: Any) -> tuple[int, ...]:
    """``values`` as a tuple of integers >= 1 (YAML gives lists), or a ``ValueError``."""
    try:
        items = tuple(values)
    except TypeError:
        raise ValueError(f"{name} must be a sequence of integers >= 1, got {values!r}") from None
    if any(not is_int(v) or v < 1 for v in items):
        raise ValueError(f"{name} must be a sequence of integers >= 1, got {values!r}")
    return tuple(int(v) for v in items)


def scale_tuple(values: Any) -> tuple[float, ...]:
    """``values`` as a non-empty tuple of finite divisors > 0, or a ``ValueError``."""
    try:
        items = tuple(values)
    except TypeError:
        items = ()
    if not items or any(not is_real(v) or not 0.0 < v < math.inf for v in items):
        raise ValueError(
            f"obs_scale must be None or a non-empty sequence of finite numbers > 0, got {values!r}"
        )
    return tuple(float(v) for v in items)


def check_real(
    name: str, value: Any, low: float, high: float, *, low_open: bool = False
) -> None:
    """A real in ``[low, high]`` (``(low, ...`` if ``low_open``), else a ``ValueError``."""
    ok = is_real(value) and (low < value if low_open else low <= value) and value <= high
    if not ok or (high == math.inf and value == math.inf):
        bracket = "(" if low_open else "["
        raise ValueError(f"{name} must be in {bracket}{low}, {high}), got {value!r}"
                         if high == math.inf else
                         f"{name} must be in {bracket}{low}, {high}], got {value!r}")


def check_int(name: str, value: Any, low: int) -> None:
    """An integer (never a bool) >= ``low``, or a ``ValueError`` naming ``name``."""
    if not is_int(value) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")


def check_choice(name: str, value: Any, choices: tuple[str, ...]) -> None:
    """One of ``choices``, or a ``ValueError`` listing them."""
    if value not in choices:
        raise ValueError(f"{name} must be one of {choices}, got {value!r}")


def is_real(value: object) -> bool:
    """A real number that is not a bool."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def is_int(value: object) -> bool:
    """An integer that is not a bool."""
    # bool is an int subclass; True as a batch size is a bug, not 1.
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def plain_config(config: Any) -> dict[str, Any]:
    """A config dataclass as plain JSON-able values, its tuples as lists.

    What a run stores beside its results: read back by the config's ``from_dict``, it gives
    the same config (the tuple fields accept lists).
    """
    return {name: list(value) if isinstance(value, tuple) else value
            for name, value in dataclasses.asdict(config).items()}
