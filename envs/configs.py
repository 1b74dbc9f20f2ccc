"""Config dataclasses built strictly from a mapping: an unknown key is an error, never ignored.

The task (:class:`envs.task.TaskConfig`) and every agent config (through
:func:`agents.base.config_from_dict`) read their scenario section this way, so a misspelt key
is reported instead of silently falling back to a default.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, TypeVar

__all__ = ["config_from_dict"]

#: A dataclass type read by :func:`config_from_dict`.
T = TypeVar("T")


def config_from_dict(cls: type[T], values: Mapping[str, Any], what: str) -> T:
    """The dataclass ``cls`` built from ``values``; a key that is not a field is an error.

    Args:
        cls: the config dataclass.
        values: field values by name (the others keep their defaults).
        what: what the config is, for the message (``"task"``, ``"tabular"``, ...).

    >>> from envs.task import TaskConfig
    >>> config_from_dict(TaskConfig, {"w_g": 1.0}, "task")
    Traceback (most recent call last):
    ...
    ValueError: unknown task config keys ['w_g']; expected some of [...]
    """
    known = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f"unknown {what} config keys {unknown}; expected some of "
                         f"{sorted(known)}")
    return cls(**values)
