"""The results store aggregated into ranked tables: the rows, the ranking, the oracle, the gap.

:func:`collect` reads a store (:func:`scenarios.results.store.scan_runs`; only complete runs
are averaged), groups the runs into rows (:func:`~scenarios.report.leaderboard.model.row_key`),
averages each column over seeds with its bootstrap interval, ranks the rows by
:data:`~scenarios.report.leaderboard.model.RANKING_RULE`, divides by the oracle's q RMSE and
joins the transfer study's fidelity gap (:func:`read_transfer`). What this module returns is
data; :mod:`~scenarios.report.leaderboard.render` writes it.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from scenarios.config.names import LTI_BACKENDS
from scenarios.config.presets import DEFAULT_PRESET
from scenarios.errors import UserError
from scenarios.report.leaderboard.model import (
    BOUND_METRIC,
    COLUMNS,
    EVALUATED,
    GAP_COLUMN,
    OOB,
    Q_RMSE,
    RANKING_RULE,
    RATIO_COLUMN,
    TABLE_COLUMNS,
    TRAINING_COLUMNS,
    Leaderboard,
    LeaderboardRow,
    LeaderboardTable,
    RowKey,
    derived_text,
    is_canonical,
    protocol_order,
    protocol_title,
    row_key,
    table_key,
    table_order,
)
from scenarios.results import store
from scenarios.results.stats import Cell, bootstrap_ci

#: The results store the leaderboard reads unless ``--results`` says otherwise.
DEFAULT_ROOT = Path("results/runs")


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
    rate_hz: float | None  # JSBSim's rate where not the default (model.jsbsim_rate)
    summaries: list[Mapping[str, Any]]
    cells: dict[str, Cell] = field(default_factory=dict)

    @property
    def condition(self) -> tuple[str, float, float, float | None]:
        """Backend x trim condition x JSBSim rate: the tables its reference rows join."""
        return (self.backend, self.vt_fps, self.h_ft, self.rate_hz)

    @property
    def reference(self) -> bool:
        return self.episodes is None


def load_runs(root: str | Path) -> tuple[list[dict[str, Any]], list[store.RunState]]:
    """The summaries of the complete runs under ``root``, and the state of every other run."""
    runs = scan_store(root)
    return ([r.summary for r in runs if r.summary is not None],
            [r for r in runs if not r.complete])


def scan_store(root: str | Path) -> list[store.RunState]:
    """Every run of the store under ``root``; a missing store is a user error."""
    base = Path(root)
    if not base.is_dir():
        raise UserError(f"results store {str(base)!r} does not exist: run `flightbench run` "
                        "first, or pass --results DIR")
    return store.scan_runs(base)


def _groups(summaries: Iterable[Mapping[str, Any]]) -> list[_Group]:
    by_key: dict[RowKey, list[Mapping[str, Any]]] = defaultdict(list)
    for summary in summaries:
        by_key[row_key(summary)].append(summary)
    groups = [_Group(backend, vt, h, agent, safety, episodes, preset, rate, runs)
              for (backend, vt, h, agent, safety, episodes, preset, rate), runs in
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
#: Keys a study of an earlier version lacks: absent, its rows flew the default preset at the
#: default JSBSim rate.
_OPTIONAL_TRANSFER_KEYS: dict[str, tuple[type, ...]] = {
    "preset": (str,), "rate_hz": (int, float, type(None)),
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
        for key, types in _OPTIONAL_TRANSFER_KEYS.items():
            value = row.get(key)
            if key in row and (not isinstance(value, types) or isinstance(value, bool)):
                expected = "a string" if types == (str,) else "a number or null"
                raise UserError(f"{source}: rows[{i}].{key} is {value!r}, expected {expected}")
    return rows


GapKey = tuple[str, float, float, str, str, int, str]


def _transfer_gaps(rows: Sequence[Mapping[str, Any]]
                   ) -> dict[GapKey, list[tuple[float, str, float | None]]]:
    """The fidelity gaps of a transfer study, by the leaderboard row they belong to.

    (trained on, vt, h, agent, safety, episodes, preset) -> [(jsbsim minus LTI q RMSE,
    LTI backend, JSBSim rate)]. The same policy scored on both models: for one trained on
    JSBSim, home minus away; for one trained on an LTI model, away minus home. The rate is
    the transfer row's (``None``: the default rate).
    """
    gaps: dict[GapKey, list[tuple[float, str, float | None]]] = defaultdict(list)
    for r in rows:
        home, away = float(r["q_rmse_home_deg_s"]), float(r["q_rmse_away_deg_s"])
        on_jsbsim = r["trained_on"] == "jsbsim"
        gap, lti = (home - away, r["scored_on"]) if on_jsbsim else (away - home, r["trained_on"])
        rate = r.get("rate_hz")
        key = (r["trained_on"], float(r["vt_fps"]), float(r["h_ft"]), r["agent"], r["safety"],
               int(r["episodes"]), str(r.get("preset") or DEFAULT_PRESET))
        gaps[key].append((gap, lti, None if rate is None else float(rate)))
    return gaps


def _gap(group: _Group, gaps: Mapping[GapKey, list[tuple[float, str, float | None]]]
         ) -> tuple[Cell, str]:
    """A row's fidelity gap: its own policies scored on the other model.

    A JSBSim row takes the transfer rows of its own rate. An LTI row takes those at the
    default JSBSim rate where there are any, else those of another rate, named.
    """
    if group.reference:
        return Cell(None), ""
    found = gaps.get((group.backend, group.vt_fps, group.h_ft, group.agent, group.safety,
                      int(group.episodes or 0), str(group.preset)), [])
    if group.backend == "jsbsim":
        found = [entry for entry in found if entry[2] == group.rate_hz]
    elif any(rate is None for _, _, rate in found):
        found = [entry for entry in found if entry[2] is None]
    if not found:
        return Cell(None), ""
    text = "; ".join(f"{gap:+.3g}" + (f" vs {lti}" if group.backend == "jsbsim" else "")
                     + ("" if rate is None or group.backend == "jsbsim"
                        else f" (JSBSim at {rate:g} Hz)")
                     for gap, lti, rate in found)
    return Cell(found[0][0] if len(found) == 1 else None, n=len(group.summaries)), text


def default_transfer(root: str | Path) -> Path:
    """The transfer study beside a store: ``<store>/../fidelity/transfer.json``."""
    return Path(root).parent / "fidelity" / "transfer.json"


def _row(rank: int, group: _Group, ratio: float | None, gap: tuple[Cell, str],
         extra: Mapping[str, Cell]) -> LeaderboardRow:
    cells = {**group.cells, RATIO_COLUMN: Cell(ratio, None, None, len(group.summaries)),
             GAP_COLUMN: gap[0], **extra}
    # a `flightbench evaluate` row: scored under the protocol, trained elsewhere
    evaluated = EVALUATED if group.summaries[0].get("evaluated_only") else ""
    text = {**derived_text(rank, group.safety, group.episodes, cells),
            "agent": group.agent + evaluated, GAP_COLUMN: gap[1]}
    return LeaderboardRow(rank, group.agent, group.safety, group.reference, group.episodes,
                          len(group.summaries), cells, text)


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
    runs = scan_store(root) if runs is None else runs
    gaps = _transfer_gaps(read_transfer(transfer)) if transfer is not None else {}
    complete = [r.summary for r in runs if r.summary is not None]
    groups = _groups(complete)
    Condition = tuple[str, float, float, float | None]  # backend, vt, h, JSBSim rate
    by_condition: dict[Condition, list[_Group]] = defaultdict(list)
    protocols: dict[Condition, set[tuple[int | None, str | None]]] = defaultdict(set)
    for group in groups:
        condition = group.condition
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
            backend, vt, h, _, _, episodes, preset, rate = row_key(run.config)
            by_condition.setdefault((backend, vt, h, rate), [])
            if episodes is not None:
                protocols[(backend, vt, h, rate)].add((episodes, preset))
            table = (backend, vt, h, episodes, preset, rate)
        (corrupt if run.status == store.CORRUPT else pending)[table].append(
            f"`{run.run_id}`" + (f" ({run.reason})" if run.status == store.CORRUPT else ""))
    tables = []
    for condition in sorted(by_condition, key=lambda c: (*c[:3], c[3] is not None, c[3] or 0)):
        backend, vt, h, rate = condition
        members = by_condition[condition]
        oracle = _oracle([g for g in members if g.reference])
        linear = backend in LTI_BACKENDS
        ordered = sorted(protocols[condition] or {(None, None)},
                         key=lambda p: protocol_order(backend, p, rate))
        for position, (episodes, preset) in enumerate(ordered):
            rows = sorted((g for g in members if g.reference or
                           (g.episodes, g.preset) == (episodes, preset)),
                          key=lambda g: _rank_value(g.cells))
            notes = []
            if oracle is not None and not linear and any(g is oracle for g in rows):
                notes.append(_bound_line(oracle))
            # runs of a reference row not averaged: under the backend x condition's first table
            keys = [(backend, vt, h, episodes, preset, rate)] + (
                [(backend, vt, h, None, None, rate)]
                if position == 0 and episodes is not None else [])
            notes += _not_averaged([x for k in keys for x in pending[k]],
                                   [x for k in keys for x in corrupt[k]])
            canonical = is_canonical(backend, (episodes, preset), rate)
            tables.append(LeaderboardTable(
                backend, vt, h, episodes, preset, canonical,
                protocol_title(backend, vt, h, episodes, preset, canonical, rate), RANKING_RULE,
                TABLE_COLUMNS,
                tuple(_row(rank, g, _ratio(g, oracle, linear), _gap(g, gaps),
                           {BOUND_METRIC: _bound(g)} if g is oracle and not linear else {})
                      for rank, g in enumerate(rows, start=1)),
                tuple(notes), rate))
    tables.sort(key=lambda t: table_order(table_key(t)))  # the canonical table first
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
