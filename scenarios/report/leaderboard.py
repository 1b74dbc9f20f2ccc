"""``flightbench leaderboard``: the results store aggregated into ranked tables.

One table per backend x trim condition, one row per agent x safety integration, each cell
the mean over seeds with a 95 % bootstrap confidence interval (percentile method, 10 000
resamples, fixed generator, so the table is reproducible). Rows are ranked **safety first**
(training cost per episode, lower is better), **then tracking** (greedy pitch-rate RMSE with
the shield off, lower is better).

Only complete runs are averaged (:func:`scenarios.results.store.inspect_run`: a valid summary whose
checksums match the run's files). Runs that started but did not finish are listed under
their table as incomplete, and corrupt runs (a damaged ``config.json`` or ``summary.json``,
a file missing or changed since the run completed) as corrupt with the reason, also printed
as one warning line each; neither is ever averaged in.

A row is an agent x safety integration trained for one number of episodes: runs of the same
agent under different protocols are never averaged together. The fidelity-gap column compares
the same agent x safety x protocol at the same condition across a linear and the nonlinear
backend: ``jsbsim`` minus the LTI backend, in greedy pitch-rate RMSE
(deg/s). It is what a policy's tracking loses, or gains, when the linear model is replaced by
JSBSim.

The reference rows (``flightbench baseline``: hold-trim, random, LQR, MPC, oracle) are rows
like any other, ranked by the same rule. The column ``q RMSE / oracle`` divides each row's
greedy q RMSE by that of the ``oracle`` row (:mod:`agents.reference`) of the same backend x
condition (blank where the table has no oracle row): 1 is the best any policy that stays in
the band can do on a linear backend. On ``jsbsim`` the oracle flies its open-loop plan on
JSBSim, which can diverge (the 900 ft/s condition has an unstable phugoid), so the ratio
there divides by the bound itself: the oracle's q RMSE on the linearisation it planned on,
stated under the table (and the csv metric ``oracle bound q RMSE (deg/s)`` of the oracle
row). It is the limit on the linearised aircraft, not a proven limit on JSBSim.
"""

from __future__ import annotations

import argparse
import csv
import io
import math
from collections import defaultdict
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.markdown import Markdown

from agents.base import atomic_write
from scenarios.config.names import LTI_BACKENDS
from scenarios.errors import UserError
from scenarios.results import store
from scenarios.results.stats import Cell, bootstrap_ci

__all__ = [
    "build_leaderboard", "load_runs", "register", "training_episodes",
]

DEFAULT_ROOT = Path("results/runs")
DEFAULT_OUT = Path("results")
RANKING_RULE = (
    "Ranked safety first (training cost per episode, lower is better), then tracking "
    "(greedy pitch-rate RMSE with the shield off, lower is better). Cells: mean over seeds "
    "[95 % bootstrap CI]."
)


def _eval(summary: Mapping[str, Any], shield: str) -> Mapping[str, Any]:
    evaluation = summary.get("eval") or {}
    if shield == "off":  # shield off, or no shield at all
        return evaluation.get("off") or evaluation.get("none") or {}
    return evaluation.get("on") or {}


def _steps_per_second(summary: Mapping[str, Any]) -> float | None:
    steps = (summary.get("train") or {}).get("steps")
    wall = summary.get("train_wall_time_s")
    return steps / wall if steps and wall else None


#: Column header -> value of one run's summary (``None`` where it does not apply).
COLUMNS: dict[str, Callable[[Mapping[str, Any]], float | None]] = {
    "training cost / episode": lambda s: s["train"].get("mean_cost"),
    "failure rate": lambda s: s["train"].get("failure_rate"),
    "max abs h_err (ft)": lambda s: s["train"].get("max_abs_h_err_ft"),
    "greedy q RMSE (deg/s)": lambda s: _eval(s, "off").get("mean_q_rmse_deg_s"),
    "greedy q RMSE, shield on": lambda s: _eval(s, "on").get("mean_q_rmse_deg_s"),
    "greedy h RMSE (ft)": lambda s: _eval(s, "off").get("mean_h_rmse_ft"),
    "greedy h RMSE, shield on": lambda s: _eval(s, "on").get("mean_h_rmse_ft"),
    "greedy return": lambda s: _eval(s, "off").get("mean_return_raw"),
    "interventions / episode": lambda s: s["train"].get("interventions_per_episode"),
    "wall time (s)": lambda s: s.get("wall_time_s"),
    "env steps/s": _steps_per_second,
}
RANK_KEYS = ("training cost / episode", "greedy q RMSE (deg/s)")
GAP_COLUMN = "fidelity gap, q RMSE (jsbsim − LTI)"
RATIO_COLUMN = "q RMSE / oracle"
RATIO_NOTE = (
    f"`{RATIO_COLUMN}`: greedy q RMSE over that of the `oracle` reference row of the same "
    "table (the open-loop optimum that never leaves the band, from each episode's start); "
    "on `jsbsim`, over the oracle's bound, its q RMSE on the linearisation it planned on; "
    "blank where the table has none."
)
#: The csv metric of the oracle's bound: its q RMSE on the linear model it planned on.
BOUND_METRIC = "oracle bound q RMSE (deg/s)"
_Q = "greedy q RMSE (deg/s)"


@dataclass
class _Group:
    backend: str
    vt_fps: float
    h_ft: float
    agent: str
    safety: str
    episodes: int
    summaries: list[Mapping[str, Any]]

    @property
    def table_key(self) -> tuple[str, float, float]:
        return (self.backend, self.vt_fps, self.h_ft)

    @property
    def row_key(self) -> tuple[str, str, int]:
        return (self.agent, self.safety, self.episodes)


def load_runs(root: str | Path) -> tuple[list[dict[str, Any]], list[store.RunState]]:
    """The summaries of the complete runs under ``root``, and the state of every other run."""
    runs = _scan(root)
    return ([r.summary for r in runs if r.summary is not None],
            [r for r in runs if not r.complete])


def _scan(root: str | Path) -> list[store.RunState]:
    base = Path(root)
    if not base.is_dir():
        raise UserError(f"results store {str(base)!r} does not exist: run `flightbench run` "
                        "first, or pass --results DIR")
    return store.scan_runs(base)


def training_episodes(record: Mapping[str, Any]) -> int:
    """Training episodes of a summary or a config (0 for a non-learning or evaluated-only row)."""
    config = record.get("config", record)
    if config.get("evaluated_only"):  # flightbench evaluate: scored, not trained here
        return 0
    return int((config.get("schedule") or {}).get("n_episodes", 0))


def _grid(record: Mapping[str, Any]) -> tuple[str, float, float, str, str, int]:
    grid = record["grid"]
    return (grid["backend"], float(grid["vt_fps"]), float(grid["h_ft"]), grid["agent"],
            grid["safety"], training_episodes(record))


def _groups(summaries: Iterable[Mapping[str, Any]]) -> list[_Group]:
    by_key: dict[tuple[str, float, float, str, str, int], list[Mapping[str, Any]]] = (
        defaultdict(list))
    for summary in summaries:
        by_key[_grid(summary)].append(summary)
    return [_Group(*key, runs) for key, runs in sorted(by_key.items())]


def _cells(group: _Group) -> dict[str, Cell]:
    return {name: bootstrap_ci([value(s) for s in group.summaries])
            for name, value in COLUMNS.items()}


def _rank_value(cells: Mapping[str, Cell]) -> tuple[float, ...]:
    return tuple(math.inf if (mean := cells[k].mean) is None else mean for k in RANK_KEYS)


def _gap(group: _Group, cells_by_group: Mapping[tuple, Mapping[str, Cell]]) -> str:
    """Greedy q-RMSE of jsbsim minus that of the LTI backend, for the same agent x safety."""
    q = "greedy q RMSE (deg/s)"

    def mean_on(backend: str) -> float | None:
        cells = cells_by_group.get((backend, group.vt_fps, group.h_ft, *group.row_key))
        return None if cells is None else cells[q].mean

    own = mean_on(group.backend)
    if own is None:
        return "—"
    if group.backend == "jsbsim":
        parts = [f"{own - lti:+.3g} vs {name}" for name in LTI_BACKENDS
                 if (lti := mean_on(name)) is not None]
    else:
        jsb = mean_on("jsbsim")
        parts = [] if jsb is None else [f"{jsb - own:+.3g}"]
    return "; ".join(parts) or "—"


def _key(group: _Group) -> tuple:
    return (*group.table_key, *group.row_key)


def _is_oracle(group: _Group) -> bool:
    """Whether the group is the episode oracle's reference row."""
    agent = (group.summaries[0].get("config") or {}).get("agent") or {}
    return agent.get("kind") == "reference" and (
        agent.get("params") or {}).get("controller") == "oracle"


def _oracle(groups: Sequence[_Group],
            cells_by_group: Mapping[tuple, Mapping[str, Cell]]) -> _Group | None:
    """The table's oracle row (the lowest greedy q RMSE if several protocols left one each)."""
    oracles = [(mean, i, g) for i, g in enumerate(groups)
               if _is_oracle(g) and (mean := cells_by_group[_key(g)][_Q].mean) is not None]
    return min(oracles, default=(None, None, None))[2]


def _ratio(group: _Group, oracle: _Group | None,
           cells_by_group: Mapping[tuple, Mapping[str, Cell]], linear: bool) -> float | None:
    """The group's greedy q RMSE over the oracle's, on the same backend x condition.

    The oracle's own q RMSE on a linear backend; on a nonlinear one its bound (its plans
    scored on the linearisation they were made on), where the oracle row records one: the
    plan flown open loop on JSBSim is no limit, it can diverge.
    """
    if oracle is None:
        return None
    own = cells_by_group[_key(group)][_Q].mean
    best = None if linear else _bound(oracle).mean
    if best is None:
        best = cells_by_group[_key(oracle)][_Q].mean
    return None if own is None or not best else own / best


def _bound(group: _Group) -> Cell:
    """The oracle's bound over its seeds: mean q RMSE of its plans on its own model."""
    return bootstrap_ci([(s.get("agent_notes") or {}).get("mean_bound_q_rmse_deg_s")
                         for s in group.summaries])


def build_leaderboard(
    root: str | Path = DEFAULT_ROOT, out_dir: str | Path | None = DEFAULT_OUT,
    runs: Sequence[store.RunState] | None = None,
) -> str:
    """Aggregate the store under ``root``; write ``leaderboard.md`` and ``.csv`` to ``out_dir``.

    ``runs``: the store's :func:`scenarios.results.store.scan_runs`, when the caller has it already.

    Returns:
        The Markdown text (also written when ``out_dir`` is not ``None``).
    """
    runs = _scan(root) if runs is None else runs
    complete = [r.summary for r in runs if r.summary is not None]
    groups = _groups(complete)
    cells_by_group = {_key(g): _cells(g) for g in groups}
    tables: dict[tuple, list[_Group]] = defaultdict(list)
    for group in groups:
        tables[group.table_key].append(group)
    # Runs not averaged, under their table where their config says which one.
    pending: dict[tuple | None, list[str]] = defaultdict(list)
    corrupt: dict[tuple | None, list[str]] = defaultdict(list)
    for run in runs:
        if run.complete:
            continue
        table = None
        if run.config is not None:
            table = _grid(run.config)[:3]
            tables.setdefault(table, [])
        if run.status == store.CORRUPT:
            corrupt[table].append(f"`{run.run_id}` ({run.reason})")
        else:
            pending[table].append(f"`{run.run_id}`")
    n_corrupt = sum(1 for r in runs if r.status == store.CORRUPT)
    n_incomplete = sum(1 for r in runs if r.status == store.INCOMPLETE)

    lines = ["# flightbench leaderboard", "",
             f"Aggregated from `{root}` by `flightbench leaderboard --results {root}`: "
             f"{len(complete)} complete runs, {n_incomplete} incomplete, {n_corrupt} corrupt.",
             "", RATIO_NOTE, ""]
    csv_rows: list[dict[str, Any]] = []
    columns = list(COLUMNS)
    columns.insert(columns.index(_Q) + 1, RATIO_COLUMN)
    headers = ["rank", "agent", "safety", "episodes", "seeds", *columns, GAP_COLUMN]
    for (backend, vt, h) in sorted(tables):
        rows = sorted(tables[(backend, vt, h)], key=lambda g: _rank_value(cells_by_group[_key(g)]))
        oracle = _oracle(rows, cells_by_group)
        lines += [f"## {backend} — {vt:g} ft/s @ {h:g} ft", "", RANKING_RULE, "",
                  "| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
        for rank, group in enumerate(rows, start=1):
            cells = cells_by_group[_key(group)]
            ratio = _ratio(group, oracle, cells_by_group, backend in LTI_BACKENDS)
            shown = {**{name: cells[name].format() for name in COLUMNS},
                     RATIO_COLUMN: "" if ratio is None else f"{ratio:.2f}"}
            evaluated = " (evaluated only)" if group.summaries[0].get("evaluated_only") else ""
            lines.append("| " + " | ".join([
                str(rank), group.agent + evaluated, group.safety, str(group.episodes or "—"),
                str(len(group.summaries)),
                *(shown[name] for name in columns), _gap(group, cells_by_group),
            ]) + " |")
            extra = {RATIO_COLUMN: Cell(ratio, None, None, len(group.summaries))}
            if group is oracle:
                extra[BOUND_METRIC] = _bound(group)
            for name, cell in {**cells, **extra}.items():
                csv_rows.append({
                    "backend": backend, "vt_fps": vt, "h_ft": h, "agent": group.agent,
                    "safety": group.safety, "episodes": group.episodes, "rank": rank,
                    "metric": name, "mean": cell.mean,
                    "ci_low": cell.low, "ci_high": cell.high, "seeds": cell.n,
                })
        if oracle is not None and backend not in LTI_BACKENDS:
            lines += ["", _bound_line(oracle, cells_by_group)]
        lines += _not_averaged(pending[(backend, vt, h)], corrupt[(backend, vt, h)])
        lines.append("")
    if pending[None] or corrupt[None]:
        lines += ["## Runs without a readable config", *_not_averaged(pending[None],
                                                                      corrupt[None]), ""]
    markdown = "\n".join(lines)
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        atomic_write(out / "leaderboard.md", lambda fh: fh.write(markdown.encode()))
        atomic_write(out / "leaderboard.csv", lambda fh: fh.write(_csv(csv_rows).encode()))
    return markdown


def _bound_line(oracle: _Group, cells_by_group: Mapping[tuple, Mapping[str, Cell]]) -> str:
    """The oracle's bound under a nonlinear backend's table, beside what its plan flew."""
    models = sorted({str((s.get("agent_notes") or {}).get("model")) for s in oracle.summaries})
    return (f"Oracle bound (its q RMSE on the linear model it planned on, "
            f"{', '.join(f'`{m}`' for m in models)}): {_bound(oracle).format()} deg/s; its "
            f"plan flown open loop on this backend: "
            f"{cells_by_group[_key(oracle)][_Q].format()} deg/s. The bound is the "
            f"`{RATIO_COLUMN}` denominator here: the limit on the linearised aircraft, not a "
            "proven one on JSBSim.")


def _not_averaged(pending: Sequence[str], corrupt: Sequence[str]) -> list[str]:
    lines = []
    if pending:
        lines += ["", "Incomplete runs (not averaged): " + ", ".join(sorted(pending))]
    if corrupt:
        lines += ["", "Corrupt runs (not averaged): " + ", ".join(sorted(corrupt))]
    return lines


def _csv(rows: Sequence[Mapping[str, Any]]) -> str:
    buffer = io.StringIO()
    fields = ["backend", "vt_fps", "h_ft", "agent", "safety", "episodes", "rank", "metric",
              "mean", "ci_low", "ci_high", "seeds"]
    writer = csv.DictWriter(buffer, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buffer.getvalue()


def cmd_leaderboard(args: argparse.Namespace, console: Console) -> int:
    """Build, write and print the leaderboard; one warning line per corrupt run."""
    runs = _scan(args.results)
    for run in runs:
        if run.status == store.CORRUPT:
            store.warn(f"{run.path}: {run.reason}: not averaged")
    markdown = build_leaderboard(args.results, args.out, runs)
    console.print(Markdown(markdown))
    if args.out is not None:
        console.print(f"written: {Path(args.out) / 'leaderboard.md'} and leaderboard.csv")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``flightbench leaderboard``."""
    parser = subparsers.add_parser("leaderboard", help="aggregate the results store into tables")
    parser.add_argument("--results", default=str(DEFAULT_ROOT), help="results store to read")
    parser.add_argument("--out", default=str(DEFAULT_OUT),
                        help="folder for leaderboard.md and leaderboard.csv")
    parser.set_defaults(handler=cmd_leaderboard)
