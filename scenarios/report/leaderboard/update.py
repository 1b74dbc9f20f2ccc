"""An update of a published leaderboard: read it back, check it, merge the store's tables in.

``--update`` (:func:`merge`) replaces only the tables for which the store holds learner
runs; every other table of the leaderboard already in the target folder
(:func:`read_leaderboard`: its csv, checked against its md) is kept as it was. Without it,
:func:`check_drops` refuses to drop a published table unless ``--replace-all``.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

from scenarios.errors import UserError
from scenarios.report.leaderboard.csvfile import CsvRow, read_csv
from scenarios.report.leaderboard.model import (
    EVALUATED,
    Q_RMSE,
    RANKING_RULE,
    RATIO_COLUMN,
    TABLE_COLUMNS,
    UNPLACED,
    Leaderboard,
    LeaderboardRow,
    LeaderboardTable,
    TableKey,
    condition_of,
    derived_text,
    is_canonical,
    table_key,
    table_order,
    table_title,
)
from scenarios.results import store


def _md_sections(text: str) -> dict[str, list[str]]:
    """``leaderboard.md``'s sections: heading -> the lines under it, blank ones dropped."""
    sections: dict[str, list[str]] = {}
    lines: list[str] | None = None
    for line in text.splitlines():
        if line.startswith("## "):
            lines = sections.setdefault(line[3:], [])
        elif lines is not None and line:
            lines.append(line)
    return sections


def _cells(line: str) -> list[str]:
    return line.removeprefix("| ").removesuffix(" |").split(" | ")


def _kept_table(key: TableKey, rows: Sequence[CsvRow], section: list[str] | None,
                md: Path) -> LeaderboardTable:
    """A table of an earlier leaderboard, kept as it was.

    Its numbers come from the csv, checked against its ``leaderboard.md`` section, whose
    notes (the oracle's bound, the runs not averaged) and text the csv does not hold (an
    evaluated-only agent, the gap's LTI backend) it takes over.
    """
    title = table_title(key)
    where = f"{md}: table {title!r}"
    if section is None or len(section) < 3:
        raise UserError(f"{where} is missing: leaderboard.md and .csv are not one leaderboard; "
                        "publish the whole store (--replace-all)")
    rule, header, _separator, *body = section
    lines = [_cells(x) for x in body if x.startswith("| ")]
    if (rule != RANKING_RULE or tuple(_cells(header)) != TABLE_COLUMNS
            or len(lines) != len(rows) or any(len(x) != len(TABLE_COLUMNS) for x in lines)):
        raise UserError(f"{where}: its ranking rule, columns or row count differ from this "
                        "version's or from leaderboard.csv: publish the whole store "
                        "(--replace-all)")
    ranked = []
    for row, text in zip(rows, (dict(zip(TABLE_COLUMNS, x, strict=True)) for x in lines),
                         strict=True):
        derived = derived_text(row.rank, row.safety, row.episodes, row.cells)
        wrong = [c for c, value in derived.items() if text.get(c) != value]
        if text.get("agent") not in (row.agent, row.agent + EVALUATED):
            wrong.insert(0, "agent")
        if wrong:
            raise UserError(f"{where}: rank {row.rank} {wrong[0]} is "
                            f"{text.get(wrong[0])!r}, leaderboard.csv says "
                            f"{derived.get(wrong[0], row.agent)!r}: publish the whole store "
                            "(--replace-all)")
        ranked.append(LeaderboardRow(row.rank, row.agent, row.safety, row.reference,
                                     row.episodes, row.cells[RATIO_COLUMN].n, row.cells, text))
    backend, vt, h, episodes, preset, rate = key
    return LeaderboardTable(backend, vt, h, episodes, preset,
                            is_canonical(backend, (episodes, preset), rate), title,
                            RANKING_RULE, TABLE_COLUMNS, tuple(ranked),
                            tuple(x for x in body if not x.startswith("| ")), rate)


def _condition(key: TableKey) -> str:
    rate = "" if key[5] is None else f" at {key[5]:g} Hz"
    return f"{key[0]}{rate} × {key[1]:g} ft/s @ {key[2]:g} ft"


def check_drops(board: Leaderboard, earlier: dict[TableKey, list[CsvRow]],
                csv_path: Path) -> None:
    """Refuse to publish ``board`` over a leaderboard that has tables the board lacks."""
    have = {table_key(t) for t in board.tables}
    conditions = {condition_of(k) for k in have}
    dropped = [k for k in earlier if k not in have
               # a table of reference rows only gives way to the store's learner tables
               and not (k[3] is None and condition_of(k) in conditions)]
    if dropped:
        raise UserError(
            f"{csv_path}: publishing {board.root} would drop {len(dropped)} of its tables ("
            + "; ".join(table_title(k) for k in sorted(dropped, key=table_order))
            + "): pass --update to replace only the store's tables, or --replace-all to "
            "publish the store alone")


def _unmarked(title: str) -> str:
    return title.removesuffix(" (canonical)")


def read_leaderboard(csv_path: str | Path, md_path: str | Path) -> Leaderboard:
    """A published leaderboard read back: every table of its csv, checked against its md.

    The numbers come from ``leaderboard.csv`` (:func:`read_csv`); each table's section of
    ``leaderboard.md`` must show them (every column the numbers decide), and gives what the
    csv does not hold: the notes under a table (the oracle's bound, the runs not averaged),
    an evaluated-only agent's cell, the gap's LTI backend, and the provenance lines at the
    top (:attr:`Leaderboard.history`). :func:`markdown` and :func:`write` of the result give
    the two files back byte for byte, but for the "(canonical)" marks of the tables, which
    this version sets (:func:`~scenarios.report.leaderboard.model.is_canonical`). A pair
    that is not one leaderboard is a :class:`UserError` naming the file.
    """
    csv_path, md_path = Path(csv_path), Path(md_path)
    earlier = read_csv(csv_path)
    try:
        text = md_path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"{md_path}: unreadable ({exc}): expected the leaderboard.md written "
                        f"with {csv_path}") from exc
    # A heading is matched without its "(canonical)" mark: which protocol is canonical is
    # this version's to say, and an earlier leaderboard read back takes its marks.
    sections = {_unmarked(title): lines for title, lines in _md_sections(text).items()}
    extra = sorted(set(sections) - {_unmarked(table_title(k)) for k in earlier} - {UNPLACED})
    if extra:
        raise UserError(f"{md_path}: table {extra[0]!r} is not in {csv_path}: the two are not "
                        "one leaderboard; publish the whole store (--replace-all)")
    tables = tuple(_kept_table(key, rows, sections.get(_unmarked(table_title(key))), md_path)
                   for key, rows in earlier.items())
    history = tuple(x for x in text.split("\n## ")[0].splitlines()
                    if x.startswith(("Aggregated from ", "Updated from ")))
    return Leaderboard(str(csv_path.parent), None, tables, 0, 0, 0,
                       tuple(sections.get(UNPLACED, ())), history)


def _warn_references_differ(replaced: Sequence[LeaderboardTable],
                            earlier: Leaderboard) -> None:
    """One warning per reference row whose q RMSE in the store differs from the earlier one.

    The kept tables of a backend x condition keep their reference rows (and the ratios to
    the oracle) while a replaced one takes the store's: where the two differ, the tables of
    one condition no longer show the same reference, which the reader should be told.
    """
    shown = {(*condition_of(table_key(t)), r.agent, r.safety): r.cells[Q_RMSE]
             for t in earlier.tables for r in t.rows if r.reference}
    seen = set()
    for table in replaced:
        for row in (r for r in table.rows if r.reference):
            key = (*condition_of(table_key(table)), row.agent, row.safety)
            before = shown.get(key)
            if key in seen or before is None or before == row.cells[Q_RMSE]:
                continue
            seen.add(key)
            store.warn(f"{_condition(table_key(table))}: the store's {row.agent}/{row.safety} "
                       f"q RMSE is {row.cells[Q_RMSE].format()}, the kept tables show "
                       f"{before.format()} (only the replaced tables show the store's)")


def merge(board: Leaderboard, earlier: Leaderboard) -> Leaderboard:
    """``board``'s learner tables in place of the same tables of an earlier leaderboard.

    The regeneration of one table in a fresh store: every table of ``earlier``
    (:func:`read_leaderboard`) that ``board`` has no learner rows for is kept as it was. A
    replaced table takes its reference rows from ``board``: every reference ``earlier`` has
    for its backend x condition (at any JSBSim rate) must be in the store (the oracle of the
    ratio column above all), or nothing is merged. The order is the one :func:`collect` gives
    a store with all the tables. An earlier update line whose tables this one replaces all
    again gives way to this one's.
    """
    replaced = [t for t in board.tables if any(not r.reference for r in t.rows)]
    if not replaced:
        raise UserError(f"{board.root} holds no complete learner run: no table of "
                        f"{earlier.root} to replace")
    needed: dict[tuple, set[str]] = defaultdict(set)
    for table in earlier.tables:
        needed[table_key(table)[:3]] |= {f"{r.agent}/{r.safety}" for r in table.rows
                                         if r.reference}
    lacking: dict[str, set[str]] = {}  # backend x condition -> references it lacks
    for table in replaced:
        have = {f"{r.agent}/{r.safety}" for r in table.rows if r.reference}
        if missing := needed[table_key(table)[:3]] - have:
            lacking.setdefault(_condition(table_key(table)), set()).update(missing)
    if lacking:
        raise UserError(f"{board.root} lacks the reference rows its tables need in the "
                        f"leaderboard of {earlier.root}: "
                        + "; ".join(f"{c} lacks {', '.join(sorted(m))}"
                                    for c, m in lacking.items())
                        + " (run them into the store: `flightbench baseline`)")
    _warn_references_differ(replaced, earlier)
    new = {table_key(t) for t in replaced}
    conditions = {condition_of(k) for k in new}
    kept = [t for t in earlier.tables if table_key(t) not in new
            # a table of reference rows only gives way to learner tables, as in collect
            and not (t.episodes is None and condition_of(table_key(t)) in conditions)]
    source = f"flightbench leaderboard --results {board.root}" + (
        "" if board.transfer is None else f" --transfer {board.transfer}") + " --update"
    titles = [t.title for t in replaced]
    history = (*dict.fromkeys(line for line in earlier.history if not _covered(line, titles)),
               f"Updated from `{board.root}` by `{source}`: {board.complete} complete runs, "
               f"{board.incomplete} incomplete, {board.corrupt} corrupt, in place of its "
               f"{_TABLES_OPEN}" + "; ".join(titles) + f"{_TABLES_CLOSE} every other table "
               "as it was.")
    return Leaderboard(board.root, board.transfer,
                       tuple(sorted([*kept, *replaced], key=lambda t: table_order(table_key(t)))),
                       board.complete, board.incomplete, board.corrupt, board.unplaced, history)


#: How an update's history line brackets the titles of the tables it replaced.
_TABLES_OPEN, _TABLES_CLOSE = "tables (", ");"


def _covered(line: str, titles: Sequence[str]) -> bool:
    """Whether an earlier update line replaced only tables among ``titles``.

    Its tables are shown as this update made them, so the line no longer says where any
    table comes from.
    """
    if not line.startswith("Updated from ") or _TABLES_OPEN not in line:
        return False
    inside = line.split(_TABLES_OPEN, 1)[1].split(_TABLES_CLOSE, 1)[0]
    return set(inside.split("; ")) <= set(titles)
