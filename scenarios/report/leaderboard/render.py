"""The leaderboard written out: ``leaderboard.md``, ``leaderboard.csv`` and the terminal tables.

Renderers only: every number and every displayed cell comes from the
:class:`~scenarios.report.leaderboard.model.Leaderboard` the aggregation (or an update)
built. The csv is the long format (one line per row x metric,
:data:`~scenarios.report.leaderboard.model.CSV_FIELDS`) that
:func:`~scenarios.report.leaderboard.csvfile.read_csv` reads back.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from pathlib import Path

from rich import box
from rich.console import Console
from rich.table import Table

from agents.base import atomic_write
from scenarios.report.leaderboard.aggregate import DEFAULT_ROOT, collect
from scenarios.report.leaderboard.model import (
    CSV_FIELDS,
    H_RMSE,
    HEADLINE,
    OOB,
    Q_RMSE,
    RANKING_RULE,
    RATIO_COLUMN,
    RATIO_NOTE,
    TRAIN_COST,
    UNPLACED,
    Leaderboard,
    LeaderboardTable,
)
from scenarios.results import store
from scenarios.results.stats import Cell


def markdown(board: Leaderboard) -> str:
    """``leaderboard.md``: every table with every column, the ranking rule above each."""
    source = f"`flightbench leaderboard --results {board.root}`"
    if board.transfer is not None:
        source = source[:-1] + f" --transfer {board.transfer}`"
    provenance = board.history or (
        f"Aggregated from `{board.root}` by {source}: {board.complete} complete runs, "
        f"{board.incomplete} incomplete, {board.corrupt} corrupt.",)
    lines = ["# flightbench leaderboard", "", *(x for line in provenance for x in (line, "")),
             RATIO_NOTE, ""]
    for table in board.tables:
        lines += [f"## {table.title}", "", table.ranking_rule, "",
                  "| " + " | ".join(table.columns) + " |", "|" + "---|" * len(table.columns)]
        lines += ["| " + " | ".join(row.text[c] for c in table.columns) + " |"
                  for row in table.rows]
        lines += [x for note in table.notes for x in ("", note)]
        lines.append("")
    if board.unplaced:
        lines += [f"## {UNPLACED}", *board.unplaced, ""]
    return "\n".join(lines)


def _csv(board: Leaderboard) -> str:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=CSV_FIELDS, lineterminator="\n")
    writer.writeheader()
    for table in board.tables:
        for row in table.rows:
            for name, cell in row.cells.items():
                writer.writerow({
                    "backend": table.backend, "vt_fps": table.vt_fps, "h_ft": table.h_ft,
                    "table_episodes": table.episodes, "preset": table.preset,
                    "agent": row.agent, "safety": row.safety, "reference": row.reference,
                    "episodes": row.episodes, "rank": row.rank, "metric": name,
                    "mean": cell.mean, "ci_low": cell.low, "ci_high": cell.high,
                    "seeds": cell.n, "table_rate_hz": table.rate_hz,
                })
    return buffer.getvalue()


def build_leaderboard(
    root: str | Path = DEFAULT_ROOT, out_dir: str | Path | None = None,
    runs: Sequence[store.RunState] | None = None, transfer: str | Path | None = None,
) -> str:
    """Aggregate the store under ``root``; write ``leaderboard.md`` and ``.csv`` to ``out_dir``.

    ``runs``: the store's :func:`scenarios.results.store.scan_runs`, when the caller has it
    already; ``transfer``: the transfer study for the fidelity-gap column.

    Returns:
        The Markdown text (also written when ``out_dir`` is not ``None``).
    """
    board = collect(root, transfer, runs)
    text = markdown(board)
    if out_dir is not None:
        write(board, Path(out_dir), text)
    return text


def write(board: Leaderboard, out: Path, text: str | None = None) -> list[Path]:
    """Write ``leaderboard.md`` and ``leaderboard.csv`` to ``out``; returns the two paths."""
    text = markdown(board) if text is None else text
    out.mkdir(parents=True, exist_ok=True)
    body = text.encode()
    table = _csv(board).encode()
    return [atomic_write(out / "leaderboard.md", lambda fh: fh.write(body)),
            atomic_write(out / "leaderboard.csv", lambda fh: fh.write(table))]


# --------------------------------------------------------------------------- terminal

#: How the terminal's cells differ from the markdown's (the rule's last sentence).
TERMINAL_CELLS = ("Cells: mean over seeds [95 % bootstrap CI].",
                  "Cells: mean over seeds ± half the width of its 95 % bootstrap CI (the "
                  "interval itself in leaderboard.md and .csv).")
#: Terminal headers of the headline columns (the markdown has the full names).
_SHORT = {TRAIN_COST: "training cost", OOB: "out-of-band rate", Q_RMSE: "q RMSE (deg/s)",
          H_RMSE: "h RMSE (ft)", RATIO_COLUMN: "q RMSE / oracle"}
#: What the terminal's short headers mean.
TERMINAL_LEGEND = ("training cost: out-of-band steps per training episode; out-of-band rate, "
                   "q RMSE, h RMSE: greedy evaluation, shield off; q RMSE / oracle: see "
                   "leaderboard.md.")


def _compact(cell: Cell) -> str:
    """A cell for the terminal: the mean ± half the width of its 95 % interval."""
    if cell.mean is None:
        return "—"
    if cell.low is None or cell.high is None or cell.n < 2:
        return _number(cell.mean)
    return f"{_number(cell.mean)} ±{_number((cell.high - cell.low) / 2, 2)}"


def _number(x: float, digits: int = 3) -> str:
    """``digits`` significant digits, or the integer where that needs no exponent (``12300``)."""
    return f"{x:.0f}" if 10 ** digits <= abs(x) < 1e6 else f"{x:.{digits}g}"


def terminal_table(table: LeaderboardTable) -> Table:
    """A table as rich renders it in a terminal: the ranked names and :data:`HEADLINE`."""
    view = Table(title=table.title, title_justify="left", box=box.SIMPLE_HEAD,
                 pad_edge=False, padding=(0, 1))
    view.add_column("#", justify="right", no_wrap=True)
    for name in ("agent", "safety"):
        view.add_column(name, no_wrap=True,
                        min_width=max([len(r.text[name]) for r in table.rows] + [len(name)]))
    view.add_column("seeds", justify="right", no_wrap=True)
    for name in HEADLINE:
        view.add_column(_SHORT[name], justify="right", overflow="fold")
    for row in table.rows:
        view.add_row(str(row.rank), row.agent, row.safety, str(row.seeds),
                     *(row.text[RATIO_COLUMN] if name == RATIO_COLUMN
                       else _compact(row.cells[name]) for name in HEADLINE))
    return view


def print_tables(tables: Sequence[LeaderboardTable], console: Console) -> None:
    """Print the tables compactly: the ranking rule once, each table, its notes."""
    if not tables:
        console.print("no complete runs to rank")
        return
    for line in (RANKING_RULE.replace(*TERMINAL_CELLS), TERMINAL_LEGEND):
        console.print(line, markup=False, highlight=False)
    for table in tables:
        console.print()
        console.print(terminal_table(table))
        for note in table.notes:
            console.print(note, markup=False, highlight=False)
