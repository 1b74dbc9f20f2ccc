"""The one reader of a published ``leaderboard.csv``: strict, every field typed and checked.

An update merges into the file it reads, and ``flightbench site`` shows it: both must refuse
a file they could not write back line for line, with a :class:`~scenarios.errors.UserError`
naming the file, the line and the field.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from scenarios.errors import UserError
from scenarios.report.leaderboard.model import (
    BOUND_METRIC,
    COLUMNS,
    CSV_FIELDS,
    EARLIER_CSV_FIELDS,
    GAP_COLUMN,
    RATIO_COLUMN,
    TableKey,
)
from scenarios.results.stats import Cell

_NOT_A_LEADERBOARD = ("not a leaderboard csv as `flightbench leaderboard` writes it "
                      f"(columns {', '.join(CSV_FIELDS)})")


@dataclass(frozen=True)
class CsvRow:
    """One row of a table as ``leaderboard.csv`` holds it: its cells and what names it."""

    rank: int
    agent: str
    safety: str
    reference: bool
    episodes: int | None
    cells: dict[str, Cell]
    line: int  # the csv line of its first metric, for error messages


def _parse(text: str, kind: type[int] | type[float], empty: bool) -> int | float | None:
    """A csv field as ``kind`` (``None`` for an empty one where ``empty``); ``ValueError``."""
    if text == "" and empty:
        return None
    value = kind(text)
    if not math.isfinite(value) or (kind is int and value < 0):
        raise ValueError(text)
    return value


def _csv_line(fields: Mapping[str, str | None]) -> tuple[TableKey, tuple, str, Cell]:
    """One csv line as data: (table key, row identity, metric, cell).

    Raises ``ValueError`` naming the field that is not what ``flightbench leaderboard`` writes.
    """
    def get(name: str) -> str:
        value = fields.get(name)
        if not isinstance(value, str):
            raise ValueError(f"{name} is missing")
        return value

    def number(name: str, kind: type[int] | type[float], empty: bool = False) -> Any:
        try:
            return _parse(get(name), kind, empty)
        except ValueError:
            expected = "an integer" if kind is int else "a number"
            raise ValueError(f"{name}={get(name)!r}: expected {expected}"
                             + (" or nothing" if empty else "")) from None

    def text(name: str, empty: bool = False) -> str | None:
        value = get(name)
        if value == "" and not empty:
            raise ValueError(f"{name} is empty")
        return value or None

    if None in fields:  # csv.DictReader's key for the fields past the header's
        raise ValueError("more fields than the header")
    reference = get("reference")
    if reference not in ("True", "False"):
        raise ValueError(f"reference={reference!r}: expected True or False")
    table = (str(text("backend")), number("vt_fps", float), number("h_ft", float),
             number("table_episodes", int, empty=True), text("preset", empty=True))
    # a file written before the rate named tables has no such column: the default rate
    key: TableKey = (*table, number("table_rate_hz", float, empty=True)
                     if "table_rate_hz" in fields else None)
    if (key[3] is None) != (key[4] is None):
        raise ValueError("table_episodes and preset: expected both or neither")
    row = (number("rank", int), text("agent"), text("safety"), reference == "True",
           number("episodes", int, empty=True))
    cell = Cell(number("mean", float, True), number("ci_low", float, True),
                number("ci_high", float, True), number("seeds", int))
    return key, row, str(text("metric")), cell


def read_csv(path: str | Path) -> dict[TableKey, list[CsvRow]]:
    """A published ``leaderboard.csv`` read back as data: table key -> ranked rows.

    Every field is parsed to its type and every row checked for the metrics a table row has
    (:data:`TABLE_COLUMNS`, the oracle's bound on ``jsbsim``): an update must not merge a
    file it cannot write back line for line. Anything else is a :class:`UserError` naming
    the file and the line.
    """
    source = Path(path)
    try:
        with source.open(encoding="utf-8", newline="") as fh:
            reader = csv.DictReader(fh)
            header = tuple(reader.fieldnames or ())
            if header not in (CSV_FIELDS, EARLIER_CSV_FIELDS):
                raise UserError(f"{source}: line 1: header {', '.join(header) or '(none)'}: "
                                f"{_NOT_A_LEADERBOARD}")
            lines = [(reader.line_num, fields) for fields in reader]
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise UserError(f"{source}: unreadable ({exc}): {_NOT_A_LEADERBOARD}") from exc
    tables: dict[TableKey, dict[int, CsvRow]] = {}
    required = {*COLUMNS, RATIO_COLUMN, GAP_COLUMN}
    for number, fields in lines:
        try:
            key, (rank, agent, safety, reference, episodes), metric, cell = _csv_line(fields)
            rows = tables.setdefault(key, {})
            row = rows.setdefault(rank, CsvRow(rank, agent, safety, reference, episodes, {},
                                               number))
            if (row.agent, row.safety, row.reference, row.episodes) != (
                    agent, safety, reference, episodes):
                raise ValueError(f"rank {rank} is {row.agent}/{row.safety} on line {row.line}"
                                 f" and {agent}/{safety} here")
            if metric in row.cells or metric not in required | {BOUND_METRIC}:
                raise ValueError(f"metric {metric!r} repeated or unknown")
            if episodes != (None if reference else key[3]):
                raise ValueError(f"episodes={episodes!r} in a table of {key[3]!r} episodes")
            row.cells[metric] = cell
        except ValueError as exc:
            raise UserError(f"{source}: line {number}: {exc}: {_NOT_A_LEADERBOARD}") from None
    for rows in tables.values():
        for row in rows.values():
            if not required <= set(row.cells):
                raise UserError(f"{source}: line {row.line}: {row.agent}/{row.safety} lacks "
                                f"{', '.join(sorted(required - set(row.cells)))}: "
                                f"{_NOT_A_LEADERBOARD}")
        if sorted(rows) != list(range(1, len(rows) + 1)):
            first = next(iter(rows.values()))
            raise UserError(f"{source}: line {first.line}: ranks {sorted(rows)}, expected 1 to "
                            f"{len(rows)}: {_NOT_A_LEADERBOARD}")
    return {key: sorted(rows.values(), key=lambda r: r.rank) for key, rows in tables.items()}
