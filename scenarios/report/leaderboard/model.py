"""The leaderboard as data: its columns, what one run's summary gives each, its rows and tables.

Everything the other leaderboard modules share: the column names and the ranking rule (as
printed above each table), the metric each column takes from a run's ``summary.json``
(:data:`COLUMNS`), which row and table a run belongs to (:func:`row_key`), how a table is
titled and ordered (:func:`table_title`, :func:`table_order`), the displayed text its
numbers decide (:func:`derived_text`), and the frozen :class:`LeaderboardRow`,
:class:`LeaderboardTable` and :class:`Leaderboard` the aggregation builds, the renderers
write and an update reads back. Kept apart so that the aggregation
(:mod:`~scenarios.report.leaderboard.aggregate`), the renderers
(:mod:`~scenarios.report.leaderboard.render`) and the reader of a published leaderboard
(:mod:`~scenarios.report.leaderboard.csvfile`, :mod:`~scenarios.report.leaderboard.update`)
agree on one definition of each.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from envs.task import TaskConfig
from scenarios.config.presets import DEFAULT_PRESET
from scenarios.results.stats import Cell

#: JSBSim's default integration rate. A jsbsim run at another rate is a protocol of its own:
#: its rows, and the reference rows flown at its rate, never share a table with 120 Hz ones.
DEFAULT_RATE_HZ = 120.0
#: The canonical protocol of each backend, shown first: the thesis's 3000 training episodes
#: under the default preset, on ``jsbsim`` integrating at 60 Hz (the rate the fidelity report
#: finds within about a foot of altitude of 120 Hz over 100 s, at half the cost).
CANONICAL_EPISODES = {"lti-thesis": 3000, "lti-jsbsim": 3000, "jsbsim": 3000}
#: The JSBSim rate of each backend's canonical table, as :func:`table_rate` names it
#: (``None``: the default rate, or none on the linear backends).
CANONICAL_RATE_HZ: dict[str, float | None] = {"jsbsim": 60.0}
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
              "reference", "episodes", "rank", "metric", "mean", "ci_low", "ci_high", "seeds",
              "table_rate_hz")
#: The columns of a ``leaderboard.csv`` written before the JSBSim rate named its tables: read
#: as tables at the default rate.
EARLIER_CSV_FIELDS = CSV_FIELDS[:-1]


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
    rate_hz: float | None = None  # JSBSim's rate where not DEFAULT_RATE_HZ (jsbsim_rate)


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


def jsbsim_rate(record: Mapping[str, Any]) -> float | None:
    """A jsbsim run's integration rate where it is not :data:`DEFAULT_RATE_HZ`, else ``None``.

    ``None`` too on the linear backends, which have no integration rate.
    """
    config = record.get("config", record)
    if (config.get("grid") or {}).get("backend") != "jsbsim":
        return None
    return table_rate((config.get("env") or {}).get("rate_hz"))


def table_rate(rate_hz: float | None) -> float | None:
    """A JSBSim rate as tables name it: ``None`` for :data:`DEFAULT_RATE_HZ` (or no rate)."""
    return None if rate_hz is None or float(rate_hz) == DEFAULT_RATE_HZ else float(rate_hz)


RowKey = tuple[str, float, float, str, str, int | None, str | None, float | None]


def row_key(record: Mapping[str, Any]) -> RowKey:
    """The leaderboard row a summary or config belongs to.

    ``(backend, vt, h, agent, safety, episodes, preset, rate_hz)``: episodes and preset
    ``None`` for a reference row (which joins every table of its backend x condition at its
    rate), ``rate_hz`` as :func:`jsbsim_rate` gives it.
    """
    config = record.get("config", record)
    grid = config["grid"]
    protocol: tuple[int | None, str | None] = (None, None) if _is_reference(record) else (
        training_episodes(record), str(config.get("preset") or DEFAULT_PRESET))
    return (grid["backend"], float(grid["vt_fps"]), float(grid["h_ft"]), grid["agent"],
            grid["safety"], *protocol, jsbsim_rate(record))


def protocol_title(backend: str, vt: float, h: float, episodes: int | None,
                   preset: str | None, canonical: bool, rate_hz: float | None = None) -> str:
    """A table's title: backend, condition and protocol (episodes, preset, JSBSim's rate)."""
    if episodes is None:
        protocol = "reference rows only"
    else:
        protocol = f"{episodes}-episode protocol"
        if preset != DEFAULT_PRESET:
            protocol += f", preset {preset}"
    if rate_hz is not None:
        protocol += f", JSBSim at {rate_hz:g} Hz"
    if canonical:
        protocol += " (canonical)"
    return f"{backend} — {vt:g} ft/s @ {h:g} ft — {protocol}"


def is_canonical(backend: str, protocol: tuple[int | None, str | None],
                 rate_hz: float | None = None) -> bool:
    """Whether a protocol is the backend's canonical one.

    Its episodes (:data:`CANONICAL_EPISODES`) under the default preset, at the backend's
    canonical JSBSim rate (:data:`CANONICAL_RATE_HZ`).
    """
    episodes, preset = protocol
    return (episodes is not None and preset == DEFAULT_PRESET
            and rate_hz == CANONICAL_RATE_HZ.get(backend)
            and episodes == CANONICAL_EPISODES.get(backend))


def protocol_order(backend: str, protocol: tuple[int | None, str | None],
                   rate_hz: float | None = None) -> tuple:
    """The canonical protocol first, then the default rate's and preset's, longest first."""
    episodes, preset = protocol
    return (not is_canonical(backend, protocol, rate_hz), rate_hz is not None, rate_hz or 0.0,
            preset != DEFAULT_PRESET, str(preset), -(episodes or 0))


def derived_text(rank: int, safety: str, episodes: int | None,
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


#: (backend, vt_fps, h_ft, table_episodes, preset, table_rate_hz): what names a table, in
#: the csv as in :class:`LeaderboardTable`.
TableKey = tuple[str, float, float, int | None, str | None, float | None]


def table_key(table: LeaderboardTable) -> TableKey:
    """The key that names ``table`` in ``leaderboard.csv``."""
    return (table.backend, table.vt_fps, table.h_ft, table.episodes, table.preset,
            table.rate_hz)


def condition_of(key: TableKey) -> tuple[str, float, float, float | None]:
    """The backend x condition x JSBSim rate of a table: what its reference rows share."""
    return (key[0], key[1], key[2], key[5])


def table_title(key: TableKey) -> str:
    """The title of the table ``key`` names, as :func:`protocol_title` gives it."""
    backend, vt, h, episodes, preset, rate = key
    return protocol_title(backend, vt, h, episodes, preset,
                          is_canonical(backend, (episodes, preset), rate), rate)


def table_order(key: TableKey) -> tuple:
    """A table's place in a leaderboard: the order :func:`collect` gives it."""
    backend, vt, h, episodes, preset, rate = key
    return (backend, vt, h, protocol_order(backend, (episodes, preset), rate))


#: The markdown section of the runs without a readable config: not a table.
UNPLACED = "Runs without a readable config"
