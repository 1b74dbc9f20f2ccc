"""The JSON and JSON Lines every flightbench output is written in: atomic and normalised.

Normalised: NaN and infinities become ``null`` (JSON has neither), tuples lists, numpy
scalars Python numbers and mapping keys strings, so a document compares equal to what reads
back (:func:`normalise`). Each file goes to a temporary beside its target and replaces it
in one ``os.replace`` (:func:`agents.base.atomic_write`): a reader sees the old file or the
new, never a truncated one.

>>> normalise({"a": (1.0, float("nan")), 2: np.float64(0.5)})
{'a': [1.0, None], '2': 0.5}
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agents.base import atomic_write

__all__ = ["clean", "normalise", "read_json", "read_jsonl", "write_json", "write_jsonl"]


def clean(value: Any) -> Any:
    """``value`` with NaN and infinities as ``None``, tuples as lists, numpy scalars unwrapped."""
    if isinstance(value, np.generic):
        return clean(value.item())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {str(k): clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [clean(v) for v in value]
    return value


def normalise(data: Any) -> Any:
    """``data`` as it reads back from JSON (tuples as lists, NaN as null), for comparisons."""
    return json.loads(json.dumps(clean(data)))


def write_json(path: str | os.PathLike[str], data: Mapping[str, Any], indent: int = 2) -> Path:
    """Write one JSON document atomically (``indent`` spaces, a final newline)."""
    text = json.dumps(clean(data), indent=indent) + "\n"
    return atomic_write(path, lambda fh: fh.write(text.encode()))


def write_jsonl(path: str | os.PathLike[str], rows: Sequence[Mapping[str, Any]]) -> Path:
    """Write rows as JSON Lines atomically (the whole file at once)."""
    text = "".join(json.dumps(clean(row), allow_nan=False) + "\n" for row in rows)
    return atomic_write(path, lambda fh: fh.write(text.encode()))


def read_json(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read one JSON document."""
    return json.loads(Path(path).read_text())


def read_jsonl(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Read JSON Lines; a missing file is no rows."""
    p = Path(path)
    if not p.exists():
        return []
    return [json.loads(line) for line in p.read_text().splitlines() if line.strip()]
