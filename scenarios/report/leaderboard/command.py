"""``flightbench leaderboard``: build, check, write and print the leaderboard of a store.

The sub-command's arguments, the order of its checks (every one before anything is
written) and where it writes (:data:`PUBLISHED`, :func:`default_report_dir`); what goes
into the files is decided by the other modules of :mod:`scenarios.report.leaderboard`.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

from rich.console import Console

from agents.base import atomic_write
from scenarios.errors import UserError
from scenarios.report.leaderboard.aggregate import (
    DEFAULT_ROOT,
    collect,
    default_transfer,
    scan_store,
)
from scenarios.report.leaderboard.csvfile import read_csv
from scenarios.report.leaderboard.render import print_tables, write
from scenarios.report.leaderboard.update import check_drops, merge, read_leaderboard
from scenarios.results import store
from scenarios.results.store import REPORTS, default_report_dir

#: Where ``--publish`` writes: the committed leaderboard.
PUBLISHED = Path("results")
def _study_beside(root: str, committed: Callable[[str | Path], Path],
                  publish: bool) -> Path | None:
    """A study the leaderboard reads without its flag: the store's own, else the committed one.

    ``committed(root)`` is where the study lies in the results folder beside the store; the
    same path under ``reports/`` beside the store (where the study command writes without
    ``--out``) comes first, unless the leaderboard is published, which reads the committed
    study only. ``None`` where neither exists.
    """
    published = committed(root)
    local = default_report_dir(root) / published.relative_to(Path(root).parent)
    for path in ([] if publish else [local]) + [published]:
        if path.exists():
            return path
    return None


def cmd_leaderboard(args: argparse.Namespace, console: Console) -> int:
    """Build, write and print the leaderboard; one warning line per corrupt run."""
    from scenarios.studies import robustness

    transfer = args.transfer or _study_beside(args.results, default_transfer, args.publish)
    robust = args.robustness or _study_beside(args.results, robustness.default_summary,
                                              args.publish)
    runs = scan_store(args.results)
    board = collect(args.results, transfer, runs)  # every check before anything is written
    levels, robust_rows = robustness.read_summary(robust) if robust is not None else ([], [])
    for state in runs:
        if state.status == store.CORRUPT:
            store.warn(f"{state.path}: {state.reason}: not averaged")
    out = PUBLISHED if args.publish else Path(args.out or default_report_dir(args.results))
    earlier = out / "leaderboard.csv"
    if args.update:
        if not earlier.is_file():
            raise UserError(f"{earlier} does not exist: nothing to update (publish the whole "
                            "store without --update)")
        board = merge(board, read_leaderboard(earlier, out / "leaderboard.md"))
    elif (args.publish or args.out) and not args.replace_all and earlier.is_file():
        check_drops(board, read_csv(earlier), earlier)
    written = write(board, out)
    print_tables(board.tables, console)
    console.print(f"written: {written[0]} (every column) and {written[1]} (every metric)",
                  markup=False, highlight=False)
    if robust is not None:
        text = robustness.leaderboard_markdown(board.tables, robust_rows, levels,
                                               str(robust)) + "\n"
        path = atomic_write(out / robustness.LEADERBOARD_MD, lambda fh: fh.write(text.encode()))
        console.print(f"written: {path} (q RMSE and out-of-band rate per turbulence level)",
                      markup=False, highlight=False)
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``flightbench leaderboard``."""
    parser = subparsers.add_parser(
        "leaderboard", help="aggregate the results store into ranked tables",
        description="Rank the store's runs, one table per backend x condition x protocol; "
        "print the headline columns and write leaderboard.md and leaderboard.csv (every "
        "column) to a reports/ folder beside the store, unless --out or --publish.")
    parser.add_argument("--results", default=str(DEFAULT_ROOT),
                        help=f"results store to read (default: {DEFAULT_ROOT})")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--out", default=None, metavar="DIR",
                       help="folder for leaderboard.md and leaderboard.csv (default: "
                            f"{REPORTS}/ beside the store, e.g. results/{REPORTS} for "
                            f"{DEFAULT_ROOT})")
    where.add_argument("--publish", action="store_true",
                       help=f"write the committed leaderboard, {PUBLISHED}/leaderboard.md "
                            "and .csv (the same as --out results)")
    merging = parser.add_mutually_exclusive_group()
    merging.add_argument("--update", action="store_true",
                         help="replace only the tables for which the store holds learner "
                              "runs in the leaderboard.csv already there, keep the others, "
                              "and rewrite leaderboard.md and .csv from the merged tables")
    merging.add_argument("--replace-all", action="store_true",
                         help="with --publish or --out: write the store's tables alone even "
                              "where that drops tables of the leaderboard already there "
                              "(refused without it)")
    parser.add_argument("--transfer", default=None, metavar="FILE",
                        help="transfer study for the fidelity-gap column (default: "
                             "reports/fidelity/transfer.json beside the store, else "
                             "fidelity/transfer.json beside it; with --publish only the "
                             "latter)")
    parser.add_argument("--robustness", default=None, metavar="FILE",
                        help="robustness study (robustness.json of `flightbench robustness`) "
                             "for the per-level columns, written to leaderboard-robustness.md "
                             "beside leaderboard.md (default: found as --transfer is, under "
                             "robustness/robustness.json)")
    parser.set_defaults(handler=cmd_leaderboard)
