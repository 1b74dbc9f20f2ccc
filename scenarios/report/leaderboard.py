"""``flightbench leaderboard``: the results store aggregated into ranked tables.

Tables
    One table per backend x trim condition x **protocol**. A protocol is the number of
    training episodes and the task preset (:mod:`scenarios.config.presets`) the runs
    resolved: runs of one agent under different protocols are never averaged together, and
    rows of different protocols never share a table. Within a backend x condition the
    **canonical protocol** comes first (:data:`CANONICAL_EPISODES`): the 3000-episode thesis
    protocol on the LTI backends, where a run takes seconds, and the 100-episode short
    protocol on ``jsbsim``, the longest the benchmark runs there (a 3000-episode JSBSim
    grid would take days on a workstation); then the others, longest first, the default
    preset before the others.

Rows
    One row per agent x safety integration, each cell the mean over seeds with a 95 %
    bootstrap confidence interval (percentile method, 10 000 resamples, fixed generator, so
    the table is reproducible). The reference rows (``flightbench baseline``: hold-trim,
    random, LQR, MPC, oracle; config ``agent.kind`` ``reference`` or ``lqr``) do not train:
    they appear in every table of their backend x condition, with their training columns
    empty, and are ranked by the same rule as the learners.

Ranking (:data:`RANKING_RULE`, stated above each table)
    On the greedy evaluation with the shield off, which every row has: first the rows that
    never left the safe band (greedy out-of-band rate 0 on every seed) by greedy pitch-rate
    RMSE, then the others by out-of-band rate, then q RMSE; rows without an evaluation last.
    The training cost is shown but not ranked on: the reference rows have none, and a
    missing value must neither win nor lose a rank.

Columns
    ``greedy out-of-band rate`` is the share of greedy evaluation steps outside the safe
    band (``cost`` over ``length``, :mod:`scenarios.run.episodes`). ``q RMSE / oracle``
    divides each row's greedy q RMSE by that of the ``oracle`` row (:mod:`agents.reference`)
    of the same backend x condition (blank where there is none): 1 is the best any policy
    that stays in the band can do on a linear backend. On ``jsbsim`` the oracle flies its
    open-loop plan on JSBSim, which can diverge (the 900 ft/s condition has an unstable
    phugoid), so the ratio there divides by the bound itself: the oracle's q RMSE on the
    linearisation it planned on, stated under the table (and the csv metric ``oracle bound q
    RMSE (deg/s)`` of the oracle row). It is the limit on the linearised aircraft, not a
    proven limit on JSBSim. The fidelity gap (:data:`GAP_COLUMN`) comes from the transfer
    study (``flightbench transfer``, ``transfer.json``): the *same* stored policy scored on
    JSBSim minus scored on the LTI model, whichever it was trained on; a row the study did
    not cover has an empty cell. (``transfer.json`` does not record the task preset: its
    rows are matched to the default preset's rows only.) Throughput is in two columns:
    learner steps per second of the lock-step batched trainer (tabular runs on the LTI
    backends) and env steps per second of the Gymnasium trainer (everything else).

Only complete runs are averaged (:func:`scenarios.results.store.inspect_run`: a valid summary
whose checksums match the run's files). Runs that started but did not finish are listed under
their table as incomplete, and corrupt runs (a damaged ``config.json`` or ``summary.json``, a
file missing or changed since the run completed) as corrupt with the reason, also printed as
one warning line each; neither is ever averaged in.

Outputs: ``flightbench leaderboard`` prints compact tables of the headline columns
(:data:`HEADLINE`, fitting 120 columns) and writes ``leaderboard.md`` (every column) and
``leaderboard.csv`` (every metric with its interval, one line per row x metric) to
``reports/`` beside the store it read (``<store>/../reports``), or to ``--out DIR``;
``--publish`` writes the committed ``results/leaderboard.*``.

Robustness: with a robustness study (``flightbench robustness``'s ``robustness.json``,
``--robustness FILE`` or ``robustness/robustness.json`` beside the store) the rows' q RMSE
and out-of-band rate per turbulence level go to ``leaderboard-robustness.md`` beside
``leaderboard.md`` (:func:`scenarios.studies.robustness.leaderboard_markdown`), not into
``leaderboard.md``/``.csv``: their columns, their ``--update`` merge and the committed files'
readers stay as they are.

Updates: ``--update`` (:func:`merge`) replaces only the tables for which the store holds
learner runs in the leaderboard already in the target folder (:func:`read_leaderboard`), so
one table regenerated in a fresh store is published without the hours the whole store takes;
without it, ``--publish`` and ``--out`` refuse to drop a table of the leaderboard there unless
``--replace-all``.

For other renderers (a web page): :func:`leaderboard_tables` returns the tables as data,
a list of :class:`LeaderboardTable`, each with its ``title``, ``ranking_rule``, ``columns``,
``rows`` (:class:`LeaderboardRow`: the numeric :class:`~scenarios.results.stats.Cell` and the
displayed text of every column) and ``notes``.
"""

from __future__ import annotations

import argparse
import csv
import io
import math
from collections import defaultdict
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rich import box
from rich.console import Console
from rich.table import Table

from agents.base import atomic_write
from envs.task import TaskConfig
from scenarios.config.names import LTI_BACKENDS
from scenarios.config.presets import DEFAULT_PRESET
from scenarios.errors import UserError
from scenarios.results import store
from scenarios.results.stats import Cell, bootstrap_ci

__all__ = [
    "CANONICAL_EPISODES", "HEADLINE", "OOB", "Q_RMSE", "RANKING_RULE", "TRAIN_COST",
    "Leaderboard", "LeaderboardRow",
    "LeaderboardTable", "build_leaderboard", "collect", "default_report_dir",
    "leaderboard_tables", "load_runs", "merge", "out_of_band_rate", "print_tables", "read_csv",
    "read_leaderboard", "register", "row_key", "training_episodes",
]

DEFAULT_ROOT = Path("results/runs")
#: Where ``--publish`` writes: the committed leaderboard.
PUBLISHED = Path("results")
#: The folder beside a store that its reports go to unless ``--out`` says otherwise.
REPORTS = "reports"
#: The canonical protocol (training episodes, default preset) of each backend: shown first.
CANONICAL_EPISODES = {"lti-thesis": 3000, "lti-jsbsim": 3000, "jsbsim": 100}
#: Agent kinds of the reference rows: they do not train.
REFERENCE_KINDS = ("reference", "lqr")
RANKING_RULE = (
    "Ranked on the greedy evaluation with the shield off, one rule for learners and "
    "references: first the rows that never left the safe band (greedy out-of-band rate 0 on "
    "every seed) by greedy q RMSE, then the others by out-of-band rate, then q RMSE; rows "
    "without an evaluation last. The training cost is shown, not ranked on (the reference "
    "rows do not train). Cells: mean over seeds [95 % bootstrap CI]."
)

TRAIN_COST = "training cost / episode"
OOB = "greedy out-of-band rate"
Q_RMSE = "greedy q RMSE (deg/s)"
H_RMSE = "greedy h RMSE (ft)"
RATIO_COLUMN = "q RMSE / oracle"
GAP_COLUMN = "fidelity gap (transfer): q RMSE on jsbsim − on LTI, same policy"
LEARNER_RATE = "learner steps/s (lock-step batched trainer)"
ENV_RATE = "env steps/s (Gymnasium trainer)"
#: The csv metric of the oracle's bound: its q RMSE on the linear model it planned on.
BOUND_METRIC = "oracle bound q RMSE (deg/s)"
RATIO_NOTE = (
    f"`{RATIO_COLUMN}`: greedy q RMSE over that of the `oracle` reference row of the same "
    "backend x condition (the open-loop optimum that never leaves the band, from each "
    "episode's start); on `jsbsim`, over the oracle's bound, its q RMSE on the linearisation "
    "it planned on; blank where there is none. "
    f"`{GAP_COLUMN}`: from the transfer study (`flightbench transfer`), the same stored "
    "policy scored on both models; blank where the study has no row for it."
)
#: The columns ``flightbench leaderboard`` prints (everything else: markdown and csv).
HEADLINE = (TRAIN_COST, OOB, Q_RMSE, H_RMSE, RATIO_COLUMN)
ID_COLUMNS = ("rank", "agent", "safety", "episodes", "seeds")
#: What the agent cell of a ``flightbench evaluate`` row adds to the agent's name.
EVALUATED = " (evaluated only)"
#: The columns of ``leaderboard.csv``, in order: one line per row x metric.
CSV_FIELDS = ("backend", "vt_fps", "h_ft", "table_episodes", "preset", "agent", "safety",
              "reference", "episodes", "rank", "metric", "mean", "ci_low", "ci_high", "seeds")


def _eval(summary: Mapping[str, Any], shield: str) -> Mapping[str, Any]:
    evaluation = summary.get("eval") or {}
    if shield == "off":  # shield off, or no shield at all
        return evaluation.get("off") or evaluation.get("none") or {}
    return evaluation.get("on") or {}


def out_of_band_rate(summary: Mapping[str, Any], shield: str) -> float | None:
    """Share of the greedy evaluation episodes' steps outside the safe band.

    The cost per episode over the steps of a whole episode: an episode that leaves the
    envelope is charged every step it did not fly (:mod:`envs.task`), so the flown length
    is not the denominator.
    """
    cost = _eval(summary, shield).get("mean_cost")
    try:
        steps = TaskConfig.from_dict(summary["config"]["task"]).max_steps
    except (KeyError, TypeError, ValueError):  # a summary without its task: no rate
        return None
    return None if cost is None or not steps else cost / steps


def _lockstep(summary: Mapping[str, Any]) -> bool:
    from scenarios.run.training import uses_lockstep

    try:
        return uses_lockstep(summary["config"])
    except (KeyError, TypeError):  # an older or partial config: not the batched trainer
        return False


def _steps_per_second(summary: Mapping[str, Any], batched: bool) -> float | None:
    """Training steps per second of wall time, for the runs of one trainer kind."""
    if _lockstep(summary) != batched:
        return None
    steps = (summary.get("train") or {}).get("steps")
    wall = summary.get("train_wall_time_s")
    return steps / wall if steps and wall else None


#: Column header -> value of one run's summary (``None`` where it does not apply).
COLUMNS: dict[str, Callable[[Mapping[str, Any]], float | None]] = {
    TRAIN_COST: lambda s: s["train"].get("mean_cost"),
    "training failure rate": lambda s: s["train"].get("failure_rate"),
    "training max abs h_err (ft)": lambda s: s["train"].get("max_abs_h_err_ft"),
    OOB: lambda s: out_of_band_rate(s, "off"),
    "greedy out-of-band rate, shield on": lambda s: out_of_band_rate(s, "on"),
    Q_RMSE: lambda s: _eval(s, "off").get("mean_q_rmse_deg_s"),
    "greedy q RMSE, shield on": lambda s: _eval(s, "on").get("mean_q_rmse_deg_s"),
    H_RMSE: lambda s: _eval(s, "off").get("mean_h_rmse_ft"),
    "greedy h RMSE, shield on": lambda s: _eval(s, "on").get("mean_h_rmse_ft"),
    "greedy return": lambda s: _eval(s, "off").get("mean_return_raw"),
    "interventions / training episode": lambda s: s["train"].get("interventions_per_episode"),
    "wall time (s)": lambda s: s.get("wall_time_s"),
    LEARNER_RATE: lambda s: _steps_per_second(s, batched=True),
    ENV_RATE: lambda s: _steps_per_second(s, batched=False),
}
#: Columns about training: empty on the reference rows, which do not train.
TRAINING_COLUMNS = (TRAIN_COST, "training failure rate", "training max abs h_err (ft)",
                    "interventions / training episode", LEARNER_RATE, ENV_RATE)
#: Every column of a table, in order.
TABLE_COLUMNS = (*ID_COLUMNS, *list(COLUMNS)[:list(COLUMNS).index(Q_RMSE) + 1], RATIO_COLUMN,
                 *list(COLUMNS)[list(COLUMNS).index(Q_RMSE) + 1:], GAP_COLUMN)


@dataclass
class _Group:
    """The runs averaged into one row."""

    backend: str
    vt_fps: float
    h_ft: float
    agent: str
    safety: str
    episodes: int | None  # None: a reference row
    preset: str | None
    summaries: list[Mapping[str, Any]]
    cells: dict[str, Cell] = field(default_factory=dict)

    @property
    def reference(self) -> bool:
        return self.episodes is None


@dataclass(frozen=True)
class LeaderboardRow:
    """One ranked row: the numeric cell and the displayed text of every column.

    ``cells`` holds every metric column (``Cell(None)`` where it does not apply, e.g. the
    training columns of a reference row); ``text`` every column of the table, as printed.
    """

    rank: int
    agent: str
    safety: str
    reference: bool
    episodes: int | None
    seeds: int
    cells: Mapping[str, Cell]
    text: Mapping[str, str]


@dataclass(frozen=True)
class LeaderboardTable:
    """One backend x condition x protocol: ranked rows and the notes under them."""

    backend: str
    vt_fps: float
    h_ft: float
    episodes: int | None  # None: a table of reference rows only
    preset: str | None
    canonical: bool
    title: str
    ranking_rule: str
    columns: tuple[str, ...]
    rows: tuple[LeaderboardRow, ...]
    notes: tuple[str, ...]


@dataclass(frozen=True)
class Leaderboard:
    """Every table of a store, with what the store held."""

    root: str
    transfer: str | None
    tables: tuple[LeaderboardTable, ...]
    complete: int
    incomplete: int
    corrupt: int
    unplaced: tuple[str, ...]  # notes on runs without a readable config
    #: An update (:func:`merge`): the earlier leaderboard's provenance lines, then this one's.
    history: tuple[str, ...] = ()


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


def _is_reference(record: Mapping[str, Any]) -> bool:
    """Whether a summary's or config's run is a reference row (it learns nothing)."""
    config = record.get("config", record)
    kind = (config.get("agent") or {}).get("kind") or (config.get("grid") or {}).get("kind")
    return kind in REFERENCE_KINDS or not training_episodes(record)


def _grid(record: Mapping[str, Any]) -> tuple[str, float, float, str, str, int | None,
                                               str | None]:
    """The row a summary or config belongs to (episodes and preset ``None`` for a reference)."""
    config = record.get("config", record)
    grid = config["grid"]
    protocol: tuple[int | None, str | None] = (None, None) if _is_reference(record) else (
        training_episodes(record), str(config.get("preset") or DEFAULT_PRESET))
    return (grid["backend"], float(grid["vt_fps"]), float(grid["h_ft"]), grid["agent"],
            grid["safety"], *protocol)


def row_key(record: Mapping[str, Any]) -> tuple[str, float, float, str, str, int | None,
                                                 str | None]:
    """The leaderboard row a summary or config belongs to.

    ``(backend, vt, h, agent, safety, episodes, preset)``, episodes and preset ``None`` for
    a reference row (which joins every table of its backend x condition).
    """
    return _grid(record)


def _groups(summaries: Iterable[Mapping[str, Any]]) -> list[_Group]:
    by_key: dict[tuple[str, float, float, str, str, int | None, str | None],
                 list[Mapping[str, Any]]] = defaultdict(list)
    for summary in summaries:
        by_key[_grid(summary)].append(summary)
    groups = [_Group(backend, vt, h, agent, safety, episodes, preset, runs)
              for (backend, vt, h, agent, safety, episodes, preset), runs in
              sorted(by_key.items(), key=lambda item: _sortable(item[0]))]
    for group in groups:
        group.cells = {name: Cell(None) if group.reference and name in TRAINING_COLUMNS
                       else bootstrap_ci([value(s) for s in group.summaries])
                       for name, value in COLUMNS.items()}
    return groups


def _sortable(key: tuple) -> tuple:
    return tuple((v is None, v if v is not None else 0) for v in key)


def _rank_value(cells: Mapping[str, Cell]) -> tuple[int, float, float]:
    """The ranking rule (:data:`RANKING_RULE`): (tier, out-of-band rate, q RMSE)."""
    oob, q = cells[OOB].mean, cells[Q_RMSE].mean
    q_key = math.inf if q is None else q
    if oob is None:
        return (2, math.inf, q_key)
    return (0, 0.0, q_key) if oob == 0 else (1, oob, q_key)


def _is_oracle(group: _Group) -> bool:
    """Whether the group is the episode oracle's reference row."""
    agent = (group.summaries[0].get("config") or {}).get("agent") or {}
    return agent.get("kind") == "reference" and (
        agent.get("params") or {}).get("controller") == "oracle"


def _oracle(groups: Sequence[_Group]) -> _Group | None:
    """The backend x condition's oracle row (the lowest q RMSE if there are several)."""
    oracles = [(mean, i, g) for i, g in enumerate(groups)
               if _is_oracle(g) and (mean := g.cells[Q_RMSE].mean) is not None]
    return min(oracles, default=(None, None, None))[2]


def _ratio(group: _Group, oracle: _Group | None, linear: bool) -> float | None:
    """The group's greedy q RMSE over the oracle's, on the same backend x condition.

    The oracle's own q RMSE on a linear backend; on a nonlinear one its bound (its plans
    scored on the linearisation they were made on), where the oracle row records one: the
    plan flown open loop on JSBSim is no limit, it can diverge.
    """
    if oracle is None:
        return None
    own = group.cells[Q_RMSE].mean
    best = None if linear else _bound(oracle).mean
    if best is None:
        best = oracle.cells[Q_RMSE].mean
    return None if own is None or not best else own / best


def _bound(group: _Group) -> Cell:
    """The oracle's bound over its seeds: mean q RMSE of its plans on its own model."""
    return bootstrap_ci([(s.get("agent_notes") or {}).get("mean_bound_q_rmse_deg_s")
                         for s in group.summaries])


# --------------------------------------------------------------------------- transfer study


#: The keys of a transfer.json row the gap needs, with their types.
_TRANSFER_KEYS: dict[str, tuple[type, ...]] = {
    "vt_fps": (int, float), "h_ft": (int, float), "agent": (str,), "safety": (str,),
    "episodes": (int,), "trained_on": (str,), "scored_on": (str,),
    "q_rmse_home_deg_s": (int, float), "q_rmse_away_deg_s": (int, float),
}


def read_transfer(path: str | Path) -> list[dict[str, Any]]:
    """The rows of a transfer study's ``transfer.json``; a malformed file is a user error."""
    source = Path(path)
    try:
        document = store.read_json(source)
    except (OSError, ValueError) as exc:
        raise UserError(f"{source}: unreadable transfer study ({exc}): expected the "
                        "transfer.json that `flightbench transfer` writes") from exc
    rows = document.get("rows") if isinstance(document, dict) else None
    if not isinstance(rows, list):
        raise UserError(f"{source}: rows is {rows!r}, expected a list of transfer rows")
    for i, row in enumerate(rows):
        if not isinstance(row, dict):
            raise UserError(f"{source}: rows[{i}] is {row!r}, expected a mapping")
        for key, types in _TRANSFER_KEYS.items():
            value = row.get(key)
            if not isinstance(value, types) or isinstance(value, bool):
                expected = ("a string" if types == (str,) else "an integer"
                            if types == (int,) else "a number")
                raise UserError(f"{source}: rows[{i}].{key} is {value!r}, expected {expected}")
    return rows


def _transfer_gaps(rows: Sequence[Mapping[str, Any]]) -> dict[tuple, list[tuple[float, str]]]:
    """(backend, vt, h, agent, safety, episodes) -> [(jsbsim minus LTI q RMSE, LTI backend)].

    The same policy scored on both models: for one trained on JSBSim, home minus away; for
    one trained on an LTI model, away minus home.
    """
    gaps: dict[tuple, list[tuple[float, str]]] = defaultdict(list)
    for r in rows:
        home, away = float(r["q_rmse_home_deg_s"]), float(r["q_rmse_away_deg_s"])
        on_jsbsim = r["trained_on"] == "jsbsim"
        gap, lti = (home - away, r["scored_on"]) if on_jsbsim else (away - home, r["trained_on"])
        key = (r["trained_on"], float(r["vt_fps"]), float(r["h_ft"]), r["agent"], r["safety"],
               int(r["episodes"]))
        gaps[key].append((gap, lti))
    return gaps


def _gap(group: _Group, gaps: Mapping[tuple, list[tuple[float, str]]]) -> tuple[Cell, str]:
    if group.reference or group.preset != DEFAULT_PRESET:
        return Cell(None), ""
    found = gaps.get((group.backend, group.vt_fps, group.h_ft, group.agent, group.safety,
                      group.episodes), [])
    if not found:
        return Cell(None), ""
    text = "; ".join(f"{gap:+.3g}" + (f" vs {lti}" if group.backend == "jsbsim" else "")
                     for gap, lti in found)
    return Cell(found[0][0] if len(found) == 1 else None, n=len(group.summaries)), text


def default_transfer(root: str | Path) -> Path:
    """The transfer study beside a store: ``<store>/../fidelity/transfer.json``."""
    return Path(root).parent / "fidelity" / "transfer.json"


def default_report_dir(root: str | Path) -> Path:
    """Where reports of the store ``root`` go without ``--out``: ``<store>/../reports``."""
    return Path(root).parent / REPORTS


# --------------------------------------------------------------------------- tables


def _protocol_title(backend: str, vt: float, h: float, episodes: int | None,
                    preset: str | None, canonical: bool) -> str:
    if episodes is None:
        protocol = "reference rows only"
    else:
        protocol = f"{episodes}-episode protocol"
        if preset != DEFAULT_PRESET:
            protocol += f", preset {preset}"
        if canonical:
            protocol += " (canonical)"
    return f"{backend} — {vt:g} ft/s @ {h:g} ft — {protocol}"


def _is_canonical(backend: str, protocol: tuple[int | None, str | None]) -> bool:
    """Whether a protocol is the backend's canonical one (:data:`CANONICAL_EPISODES`)."""
    episodes, preset = protocol
    return (episodes is not None and preset == DEFAULT_PRESET
            and episodes == CANONICAL_EPISODES.get(backend))


def _protocol_order(backend: str, protocol: tuple[int | None, str | None]) -> tuple:
    """The canonical protocol first, then the default preset's, longest first."""
    episodes, preset = protocol
    return (not _is_canonical(backend, protocol), preset != DEFAULT_PRESET, str(preset),
            -(episodes or 0))


def _row(rank: int, group: _Group, ratio: float | None, gap: tuple[Cell, str],
         extra: Mapping[str, Cell]) -> LeaderboardRow:
    cells = {**group.cells, RATIO_COLUMN: Cell(ratio, None, None, len(group.summaries)),
             GAP_COLUMN: gap[0], **extra}
    # a `flightbench evaluate` row: scored under the protocol, trained elsewhere
    evaluated = EVALUATED if group.summaries[0].get("evaluated_only") else ""
    text = {**_derived_text(rank, group.safety, group.episodes, cells),
            "agent": group.agent + evaluated, GAP_COLUMN: gap[1]}
    return LeaderboardRow(rank, group.agent, group.safety, group.reference, group.episodes,
                          len(group.summaries), cells, text)


def _derived_text(rank: int, safety: str, episodes: int | None,
                  cells: Mapping[str, Cell]) -> dict[str, str]:
    """The displayed text of a row's columns that its numbers alone decide.

    Every column but ``agent`` (which may carry ``(evaluated only)``) and the fidelity gap
    (which names the LTI backend it was measured against): what an update checks an earlier
    ``leaderboard.md`` against its ``leaderboard.csv`` with (:func:`merge`).
    """
    ratio = cells[RATIO_COLUMN]
    return {"rank": str(rank), "safety": safety,
            "episodes": "—" if episodes is None else str(episodes), "seeds": str(ratio.n),
            **{name: cells[name].format() for name in COLUMNS},
            RATIO_COLUMN: "" if ratio.mean is None else f"{ratio.mean:.2f}"}


def collect(root: str | Path = DEFAULT_ROOT, transfer: str | Path | None = None,
            runs: Sequence[store.RunState] | None = None) -> Leaderboard:
    """The leaderboard of the store under ``root`` as data.

    Args:
        root: the results store.
        transfer: a transfer study's ``transfer.json`` for the fidelity-gap column (none:
            the column is empty).
        runs: the runs to aggregate (:func:`scenarios.results.store.scan_runs` of ``root``
            when ``None``; a subset, e.g. one scenario's runs, otherwise).
    """
    runs = _scan(root) if runs is None else runs
    gaps = _transfer_gaps(read_transfer(transfer)) if transfer is not None else {}
    complete = [r.summary for r in runs if r.summary is not None]
    groups = _groups(complete)
    by_condition: dict[tuple[str, float, float], list[_Group]] = defaultdict(list)
    protocols: dict[tuple[str, float, float], set[tuple[int | None, str | None]]] = (
        defaultdict(set))
    for group in groups:
        condition = (group.backend, group.vt_fps, group.h_ft)
        by_condition[condition].append(group)
        if not group.reference:
            protocols[condition].add((group.episodes, group.preset))
    # Runs not averaged, under their table where their config says which one.
    pending: dict[tuple | None, list[str]] = defaultdict(list)
    corrupt: dict[tuple | None, list[str]] = defaultdict(list)
    for run in runs:
        if run.complete:
            continue
        table = None
        if run.config is not None:
            backend, vt, h, _, _, episodes, preset = _grid(run.config)
            by_condition.setdefault((backend, vt, h), [])
            if episodes is not None:
                protocols[(backend, vt, h)].add((episodes, preset))
            table = (backend, vt, h, episodes, preset)
        (corrupt if run.status == store.CORRUPT else pending)[table].append(
            f"`{run.run_id}`" + (f" ({run.reason})" if run.status == store.CORRUPT else ""))
    tables = []
    for condition in sorted(by_condition):
        backend, vt, h = condition
        members = by_condition[condition]
        oracle = _oracle([g for g in members if g.reference])
        linear = backend in LTI_BACKENDS
        ordered = sorted(protocols[condition] or {(None, None)},
                         key=lambda p: _protocol_order(backend, p))
        for position, (episodes, preset) in enumerate(ordered):
            rows = sorted((g for g in members if g.reference or
                           (g.episodes, g.preset) == (episodes, preset)),
                          key=lambda g: _rank_value(g.cells))
            notes = []
            if oracle is not None and not linear and any(g is oracle for g in rows):
                notes.append(_bound_line(oracle))
            # runs of a reference row not averaged: under the backend x condition's first table
            keys = [(*condition, episodes, preset)] + (
                [(*condition, None, None)] if position == 0 and episodes is not None else [])
            notes += _not_averaged([x for k in keys for x in pending[k]],
                                   [x for k in keys for x in corrupt[k]])
            canonical = _is_canonical(backend, (episodes, preset))
            tables.append(LeaderboardTable(
                backend, vt, h, episodes, preset, canonical,
                _protocol_title(backend, vt, h, episodes, preset, canonical), RANKING_RULE,
                TABLE_COLUMNS,
                tuple(_row(rank, g, _ratio(g, oracle, linear), _gap(g, gaps),
                           {BOUND_METRIC: _bound(g)} if g is oracle and not linear else {})
                      for rank, g in enumerate(rows, start=1)),
                tuple(notes)))
    return Leaderboard(
        str(root), None if transfer is None else str(transfer), tuple(tables), len(complete),
        sum(1 for r in runs if r.status == store.INCOMPLETE),
        sum(1 for r in runs if r.status == store.CORRUPT),
        tuple(_not_averaged(pending[None], corrupt[None])))


def leaderboard_tables(root: str | Path = DEFAULT_ROOT, transfer: str | Path | None = None,
                       runs: Sequence[store.RunState] | None = None) -> list[LeaderboardTable]:
    """The store's tables as data, in display order (see :func:`collect` for the arguments).

    Each :class:`LeaderboardTable` has ``title``, ``ranking_rule``, ``columns`` (every
    column, in order), ``rows`` (:class:`LeaderboardRow`, ranked: ``text[column]`` is the
    displayed cell, ``cells[metric]`` the mean and 95 % interval) and ``notes`` (the lines
    under the table); :data:`HEADLINE` names the columns a compact view shows.
    """
    return list(collect(root, transfer, runs).tables)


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
                    "seeds": cell.n,
                })
    return buffer.getvalue()


def _bound_line(oracle: _Group) -> str:
    """The oracle's bound under a nonlinear backend's table, beside what its plan flew."""
    models = sorted({str((s.get("agent_notes") or {}).get("model")) for s in oracle.summaries})
    return (f"Oracle bound (its q RMSE on the linear model it planned on, "
            f"{', '.join(f'`{m}`' for m in models)}): {_bound(oracle).format()} deg/s; its "
            f"plan flown open loop on this backend: {oracle.cells[Q_RMSE].format()} deg/s. The "
            f"bound is the `{RATIO_COLUMN}` denominator here: the limit on the linearised "
            "aircraft, not a proven one on JSBSim.")


def _not_averaged(pending: Sequence[str], corrupt: Sequence[str]) -> list[str]:
    lines = []
    if pending:
        lines.append("Incomplete runs (not averaged): " + ", ".join(sorted(pending)))
    if corrupt:
        lines.append("Corrupt runs (not averaged): " + ", ".join(sorted(corrupt)))
    return lines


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


# --------------------------------------------------------------- an update of a published one

#: (backend, vt_fps, h_ft, table_episodes, preset): what names a table, in the csv as in
#: :class:`LeaderboardTable`.
TableKey = tuple[str, float, float, int | None, str | None]
_NOT_A_LEADERBOARD = ("not a leaderboard csv as `flightbench leaderboard` writes it "
                      f"(columns {', '.join(CSV_FIELDS)})")


def table_key(table: LeaderboardTable) -> TableKey:
    """The key that names ``table`` in ``leaderboard.csv``."""
    return (table.backend, table.vt_fps, table.h_ft, table.episodes, table.preset)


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
    key: TableKey = (str(text("backend")), number("vt_fps", float), number("h_ft", float),
                     number("table_episodes", int, empty=True), text("preset", empty=True))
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
            if header != CSV_FIELDS:
                raise UserError(f"{source}: header {', '.join(header) or '(none)'}: "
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


def _title(key: TableKey) -> str:
    backend, vt, h, episodes, preset = key
    return _protocol_title(backend, vt, h, episodes, preset,
                           _is_canonical(backend, (episodes, preset)))


def _order(key: TableKey) -> tuple:
    """A table's place in a leaderboard: the order :func:`collect` gives it."""
    backend, vt, h, episodes, preset = key
    return (backend, vt, h, _protocol_order(backend, (episodes, preset)))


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
    title = _title(key)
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
        derived = _derived_text(row.rank, row.safety, row.episodes, row.cells)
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
    backend, vt, h, episodes, preset = key
    return LeaderboardTable(backend, vt, h, episodes, preset,
                            _is_canonical(backend, (episodes, preset)), title, RANKING_RULE,
                            TABLE_COLUMNS, tuple(ranked),
                            tuple(x for x in body if not x.startswith("| ")))


def _condition(key: TableKey) -> str:
    return f"{key[0]} × {key[1]:g} ft/s @ {key[2]:g} ft"


def check_drops(board: Leaderboard, earlier: dict[TableKey, list[CsvRow]],
                csv_path: Path) -> None:
    """Refuse to publish ``board`` over a leaderboard that has tables the board lacks."""
    have = {table_key(t) for t in board.tables}
    conditions = {k[:3] for k in have}
    dropped = [k for k in earlier if k not in have
               # a table of reference rows only gives way to the store's learner tables
               and not (k[3] is None and k[:3] in conditions)]
    if dropped:
        raise UserError(
            f"{csv_path}: publishing {board.root} would drop {len(dropped)} of its tables ("
            + "; ".join(_title(k) for k in sorted(dropped, key=_order))
            + "): pass --update to replace only the store's tables, or --replace-all to "
            "publish the store alone")


#: The markdown section of the runs without a readable config: not a table.
UNPLACED = "Runs without a readable config"


def read_leaderboard(csv_path: str | Path, md_path: str | Path) -> Leaderboard:
    """A published leaderboard read back: every table of its csv, checked against its md.

    The numbers come from ``leaderboard.csv`` (:func:`read_csv`); each table's section of
    ``leaderboard.md`` must show them (every column the numbers decide), and gives what the
    csv does not hold: the notes under a table (the oracle's bound, the runs not averaged),
    an evaluated-only agent's cell, the gap's LTI backend, and the provenance lines at the
    top (:attr:`Leaderboard.history`). :func:`markdown` and :func:`write` of the result give
    the two files back byte for byte. A pair that is not one leaderboard is a
    :class:`UserError` naming the file.
    """
    csv_path, md_path = Path(csv_path), Path(md_path)
    earlier = read_csv(csv_path)
    try:
        text = md_path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"{md_path}: unreadable ({exc}): expected the leaderboard.md written "
                        f"with {csv_path}") from exc
    sections = _md_sections(text)
    extra = sorted(set(sections) - {_title(k) for k in earlier} - {UNPLACED})
    if extra:
        raise UserError(f"{md_path}: table {extra[0]!r} is not in {csv_path}: the two are not "
                        "one leaderboard; publish the whole store (--replace-all)")
    tables = tuple(_kept_table(key, rows, sections.get(_title(key)), md_path)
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
    shown = {(*table_key(t)[:3], r.agent, r.safety): r.cells[Q_RMSE] for t in earlier.tables
             for r in t.rows if r.reference}
    seen = set()
    for table in replaced:
        for row in (r for r in table.rows if r.reference):
            key = (*table_key(table)[:3], row.agent, row.safety)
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
    for its backend x condition must be in the store (the oracle of the ratio column above
    all), or nothing is merged. The order is the one :func:`collect` gives a store with all
    the tables.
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
    conditions = {k[:3] for k in new}
    kept = [t for t in earlier.tables if table_key(t) not in new
            # a table of reference rows only gives way to learner tables, as in collect
            and not (t.episodes is None and table_key(t)[:3] in conditions)]
    source = f"flightbench leaderboard --results {board.root}" + (
        "" if board.transfer is None else f" --transfer {board.transfer}") + " --update"
    history = (*earlier.history,
               f"Updated from `{board.root}` by `{source}`: {board.complete} complete runs, "
               f"{board.incomplete} incomplete, {board.corrupt} corrupt, in place of its "
               "tables (" + "; ".join(t.title for t in replaced) + "); every other table "
               "as it was.")
    return Leaderboard(board.root, board.transfer,
                       tuple(sorted([*kept, *replaced], key=lambda t: _order(table_key(t)))),
                       board.complete, board.incomplete, board.corrupt, board.unplaced, history)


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


def cmd_leaderboard(args: argparse.Namespace, console: Console) -> int:
    """Build, write and print the leaderboard; one warning line per corrupt run."""
    transfer = args.transfer or default_transfer(args.results)
    if not args.transfer and not Path(transfer).exists():
        transfer = None
    from scenarios.studies import robustness

    robust = args.robustness or robustness.default_summary(args.results)
    if not args.robustness and not Path(robust).exists():
        robust = None
    runs = _scan(args.results)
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
                             "fidelity/transfer.json beside the store, where it exists)")
    parser.add_argument("--robustness", default=None, metavar="FILE",
                        help="robustness study (robustness.json of `flightbench robustness`) "
                             "for the per-level columns, written to leaderboard-robustness.md "
                             "beside leaderboard.md (default: robustness/robustness.json "
                             "beside the store, where it exists)")
    parser.set_defaults(handler=cmd_leaderboard)
