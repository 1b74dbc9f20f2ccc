"""``flightbench robustness``: every stored policy and reference row flown in turbulence.

For every complete trained run of a results store (the learners and the reference rows of
``flightbench baseline`` alike: each run's agent read back from its agent file by its class's
``load``, as ``flightbench evaluate`` does, never unpickled), the command flies the run's own
evaluation protocol (:func:`scenarios.run.episodes.evaluate`: the eval seeds, the mechanism
on and off) once per turbulence level (:data:`aircraft.disturbances.TURBULENCE_NAMES`), the
level set in the run's resolved config as ``env.turbulence`` and nothing else changed. The
turbulence is seeded from the episode's seed, never from the agent, so every policy meets
the same air at the same seed and level.

Outputs, under ``--out`` (default ``reports/robustness`` beside the store):

``runs/<run_id>.json``
    one record per run, written atomically after each level: for each level the resolved
    config flown, the provenance (git commit, package versions), the aggregates per
    mechanism mode and the episode rows (without their wall time, so that flying the same
    store again writes the same numbers). A level already in the record, flown on the same
    eval seeds from the same stored run (its ``summary.json`` checksum), is not flown again:
    an interrupted study resumes.
``robustness.json`` / ``robustness.csv``
    one row per run x level x mechanism mode (:data:`CSV_FIELDS`); the out-of-band rate is
    the leaderboard's (:func:`scenarios.report.leaderboard.model.out_of_band_rate`).
``robustness.md``
    one table per leaderboard table (backend x condition x protocol x preset x JSBSim rate,
    the reference rows joining each of their backend x condition x rate): per agent x
    safety integration and mechanism mode, the mean over the runs (seeds) with the 95 %
    bootstrap interval of q RMSE and out-of-band rate at each level
    (:func:`robustness_markdown`).
``robustness-<agent>-<backend>-<condition>[-<episodes>ep][-<preset>][-<rate>hz].png``
    one degradation figure per agent and table (:func:`figure_stem`,
    :func:`scenarios.report.plots.plot_robustness`); ``flightbench plot --what robustness``
    redraws them from ``robustness.json``.

``flightbench leaderboard`` reads ``robustness.json`` (``--robustness FILE``, or
``robustness/robustness.json`` beside the store) into ``leaderboard-robustness.md`` beside
``leaderboard.md``: the leaderboard's rows in rank order with their per-level columns
(:func:`leaderboard_markdown`), blank where a row has no record.

Agent files the current code refuses (an older format) are skipped with a warning naming the
run; nothing is written for them.
"""

from __future__ import annotations

import argparse
import csv
import fnmatch
import io
import multiprocessing
import zipfile
from collections import defaultdict
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from rich.console import Console

from agents.base import atomic_write
from aircraft.disturbances import TURBULENCE_NAMES
from scenarios.config.names import condition_slug
from scenarios.config.presets import DEFAULT_PRESET
from scenarios.errors import UserError
from scenarios.report.leaderboard.model import (
    REFERENCE_KINDS,
    LeaderboardTable,
    TableKey,
    condition_of,
    out_of_band_rate,
    row_key,
    table_order,
    table_title,
)
from scenarios.results import store
from scenarios.results.stats import Cell, bootstrap_ci
from scenarios.results.store import default_report_dir

__all__ = [
    "CSV_FIELDS", "RECORD_FORMAT", "SUMMARY_CSV", "SUMMARY_JSON", "default_out",
    "figure_stem", "fly_run", "read_summary", "register", "robustness_markdown",
    "robustness_study", "robustness_tables", "row_table", "summary_rows",
]

#: What loading a stored agent the current code cannot read raises.
_LOAD_ERRORS = (OSError, EOFError, ValueError, KeyError, zipfile.BadZipFile)
#: The format tag of a per-run record.
RECORD_FORMAT = "flightbench.robustness-run/1"
SUMMARY_JSON = "robustness.json"
SUMMARY_CSV = "robustness.csv"
SUMMARY_MD = "robustness.md"
RECORDS = "runs"
#: The columns of ``robustness.csv``, one line per run x level x mechanism mode.
CSV_FIELDS = ("run_id", "backend", "vt_fps", "h_ft", "condition", "agent", "kind", "safety",
              "reference", "train_episodes", "preset", "train_seed", "level", "mechanism",
              "episodes", "steps",
              "q_rmse_deg_s", "h_rmse_ft", "out_of_band_steps", "out_of_band_rate",
              "failure_rate", "interventions", "seeds", "git_commit", "rate_hz")
#: Fields a summary written before them may lack: read as their default (``None``, the
#: default JSBSim rate).
_LATER_FIELDS = ("rate_hz",)


def default_out(root: str | Path) -> Path:
    """Where the study of a store goes unless ``--out``: ``<store>/../reports/robustness``."""
    return default_report_dir(root) / "robustness"


def _condition(grid: Mapping[str, Any]) -> str:
    return f"vt{float(grid['vt_fps']):g}-h{float(grid['h_ft']):g}"


def _flown_config(config: Mapping[str, Any], level: str) -> dict[str, Any]:
    """The run's resolved config with ``level`` as its turbulence, nothing else changed."""
    return {**config, "env": {**config["env"], "turbulence": level}}


def _modes(config: Mapping[str, Any], rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Per mechanism mode, the store's aggregates of ``rows`` and the out-of-band rate."""
    band = float(config["task"]["safe_band_ft"])
    by_mode: dict[str, list[Mapping[str, Any]]] = defaultdict(list)
    for r in rows:
        by_mode[r["shield"]].append(r)
    aggregates = {mode: store.aggregate(rs, band) for mode, rs in by_mode.items()}
    summary = {"eval": aggregates, "config": config}
    return {mode: {**agg, "out_of_band_rate": out_of_band_rate(summary,
                                                               "on" if mode == "on" else "off")}
            for mode, agg in aggregates.items()}


def fly_run(run_dir: str, levels: Sequence[str], record_path: str,
            seeds: Sequence[int] | None) -> tuple[str, list[str] | None]:
    """Fly the stored agent of ``run_dir`` at each of ``levels`` not yet in its record.

    Returns the run id and the levels flown now (``None``: the agent file does not load,
    e.g. a format this version refuses; a warning names it and no record is written). The
    record is rewritten (atomically) after each level, so an interrupted study loses at most
    the level in flight. Runs in a worker process: everything heavy (torch for an SB3 agent,
    JSBSim) is imported here.
    """
    from scenarios.results.provenance import collect
    from scenarios.run.configs import build_env, load_agent
    from scenarios.run.episodes import evaluate

    run = store.inspect_run(run_dir)
    assert run.summary is not None and run.config is not None  # checked before the pool
    config = run.summary["config"]
    eval_seeds = [int(s) for s in (seeds if seeds is not None else config["eval_seeds"])]
    source = {"run_dir": str(run_dir),
              "summary_sha256": store.sha256_of(Path(run_dir) / store.SUMMARY)}
    record = _existing_record(Path(record_path), source, eval_seeds)
    if record is None:
        grid = config["grid"]
        record = {"format": RECORD_FORMAT, "run_id": config["run_id"], "source": source,
                  "backend": grid["backend"], "vt_fps": grid["vt_fps"], "h_ft": grid["h_ft"],
                  "condition": _condition(grid), "agent": grid["agent"],
                  "kind": config["agent"]["kind"], "safety": grid["safety"],
                  "reference": config["agent"]["kind"] in REFERENCE_KINDS,
                  "train_seed": grid["seed"], "eval_seeds": eval_seeds, "levels": {}}
    todo = [level for level in levels if level not in record["levels"]]
    if not todo:
        return config["run_id"], []
    agent_file = run.summary["files"]["agent"]
    try:
        agent = load_agent(config, Path(run_dir) / agent_file)
    except _LOAD_ERRORS as exc:  # the run is reported, the others are flown
        store.warn(f"{run_dir}: agent file unusable ({store.describe_damage(exc)}): skipped")
        return config["run_id"], None
    provenance = collect()
    for level in todo:
        flown = _flown_config(config, level)
        env = build_env(flown)
        rows = evaluate(env, lambda obs, info: agent.act(obs, True, info), eval_seeds)
        env.close()
        kept = [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]
        record["levels"][level] = {"config": flown, "provenance": provenance,
                                   "modes": _modes(flown, kept), "episodes": kept}
        record["levels"] = {name: record["levels"][name] for name in TURBULENCE_NAMES
                            if name in record["levels"]}
        store.write_json(record_path, record)
    return config["run_id"], todo


def _existing_record(path: Path, source: Mapping[str, Any],
                     seeds: Sequence[int]) -> dict[str, Any] | None:
    """The stored record of a run if it was flown from this run on these seeds, else None."""
    try:
        record = store.read_json(path)
    except (OSError, ValueError):
        return None
    if (not isinstance(record, dict) or record.get("format") != RECORD_FORMAT
            or record.get("source", {}).get("summary_sha256") != source["summary_sha256"]
            or record.get("eval_seeds") != list(seeds)
            or not isinstance(record.get("levels"), dict)):
        return None
    return record


def summary_rows(records: Sequence[Mapping[str, Any]],
                 levels: Sequence[str]) -> list[dict[str, Any]]:
    """One row per record x level (of ``levels``) x mechanism mode (:data:`CSV_FIELDS`)."""
    rows = []
    for rec in sorted(records, key=lambda r: r["run_id"]):
        for level in levels:
            flown = rec["levels"].get(level)
            if flown is None:
                continue
            *_, episodes, preset, rate = row_key(flown["config"])  # None, None: a reference
            for mode, agg in flown["modes"].items():
                rows.append({
                    "run_id": rec["run_id"], "backend": rec["backend"],
                    "vt_fps": rec["vt_fps"], "h_ft": rec["h_ft"],
                    "condition": rec["condition"], "agent": rec["agent"],
                    "kind": rec["kind"], "safety": rec["safety"],
                    "reference": rec["reference"], "train_episodes": episodes,
                    "preset": preset,
                    "train_seed": rec["train_seed"],
                    "level": level, "mechanism": mode, "episodes": agg["episodes"],
                    "steps": agg["steps"], "q_rmse_deg_s": agg["mean_q_rmse_deg_s"],
                    "h_rmse_ft": agg["mean_h_rmse_ft"],
                    "out_of_band_steps": agg["total_cost"],
                    "out_of_band_rate": agg["out_of_band_rate"],
                    "failure_rate": agg["failure_rate"],
                    "interventions": agg["interventions"],
                    "seeds": " ".join(str(s) for s in rec["eval_seeds"]),
                    "git_commit": flown["provenance"].get("git_commit"),
                    "rate_hz": rate,
                })
    return rows


def _csv_text(rows: Sequence[Mapping[str, Any]]) -> str:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=CSV_FIELDS, lineterminator="\n")
    writer.writeheader()
    for r in rows:
        writer.writerow({k: "" if r[k] is None else r[k] for k in CSV_FIELDS})
    return buffer.getvalue()


def read_summary(path: str | Path) -> tuple[list[str], list[dict[str, Any]]]:
    """The levels and rows of a ``robustness.json``; a malformed file is a user error."""
    try:
        data = store.read_json(path)
        levels, rows = list(data["levels"]), list(data["rows"])
        for row in rows:
            missing = [k for k in CSV_FIELDS if k not in row and k not in _LATER_FIELDS]
            if missing:
                raise KeyError(missing[0])
            for name in _LATER_FIELDS:
                row.setdefault(name, None)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise UserError(f"{path}: unreadable robustness study ({type(exc).__name__}: {exc}); "
                        "expected the robustness.json that `flightbench robustness` "
                        "writes") from None
    return levels, rows


#: A row group of the tables: (table key, agent, safety, reference, mechanism). The table
#: key is the leaderboard's (:data:`~scenarios.report.leaderboard.model.TableKey`), with
#: episodes and preset ``None`` for a reference row.
GroupKey = tuple[TableKey, str, str, bool, str]


def row_table(row: Mapping[str, Any]) -> TableKey:
    """The leaderboard table a summary row belongs to.

    A reference row's has no protocol: its backend x condition x rate. Runs of different
    protocols, presets or JSBSim rates therefore never share a cell.
    """
    return (row["backend"], float(row["vt_fps"]), float(row["h_ft"]), row["train_episodes"],
            row["preset"], row["rate_hz"])


def group_cells(rows: Sequence[Mapping[str, Any]]) -> dict[GroupKey, dict[tuple[str, str], Cell]]:
    """Per table x agent x safety x mechanism mode and level: the bootstrap cells over runs."""
    values: dict[GroupKey, dict[tuple[str, str], list[float]]] = defaultdict(
        lambda: defaultdict(list))
    for r in rows:
        key = (row_table(r), r["agent"], r["safety"], bool(r["reference"]), r["mechanism"])
        for metric in ("q_rmse_deg_s", "out_of_band_rate"):
            values[key][(r["level"], metric)].append(r[metric])
    return {key: {cell: bootstrap_ci(vs) for cell, vs in by_cell.items()}
            for key, by_cell in values.items()}


def robustness_tables(keys: Sequence[GroupKey]) -> dict[TableKey, list[GroupKey]]:
    """The tables of the study, in the leaderboard's order, each with its row groups.

    A learner table is one backend x condition x protocol x preset x rate, as on the
    leaderboard, and its backend x condition x rate's reference rows join it; reference
    rows with no learner table of their own make a table of their own.
    """
    learner_tables = {key[0] for key in keys if not key[3]}
    tables: dict[TableKey, list[GroupKey]] = defaultdict(list)
    for key in keys:
        if not key[3]:
            tables[key[0]].append(key)
            continue
        joined = [t for t in learner_tables if condition_of(t) == condition_of(key[0])]
        for table in joined or [key[0]]:
            tables[table].append(key)
    return {t: tables[t] for t in sorted(tables, key=table_order)}


def robustness_markdown(rows: Sequence[Mapping[str, Any]], levels: Sequence[str],
                        command: str) -> str:
    """The robustness tables: q RMSE and out-of-band rate per level, one per leaderboard table."""
    cells = group_cells(rows)
    lines = ["# Robustness to turbulence", "",
             f"Regenerate with `{command}`. Each cell: mean over the runs (training seeds) "
             "of the per-run mean over its eval seeds [95 % bootstrap CI]. `mechanism`: the "
             "stack's shield or safety filter on or off in evaluation (`none`: the stack has "
             "neither). Out-of-band rate: share of steps outside the safe band (the "
             "leaderboard's). One table per leaderboard table (backend, condition, training "
             "protocol, preset, JSBSim rate); the reference rows join every table of their "
             "backend, condition and rate.", ""]
    for table, keys in robustness_tables(list(cells)).items():
        lines += [f"## {table_title(table)}", "",
                  "| agent | safety | mechanism | runs | "
                  + " | ".join(f"q RMSE {lv} (deg/s)" for lv in levels) + " | "
                  + " | ".join(f"out-of-band rate {lv}" for lv in levels) + " |",
                  "|---|---|---|---|" + "---|" * (2 * len(levels))]
        for key in sorted(keys, key=lambda k: (k[3], k[1], k[2], k[4])):
            by = cells[key]
            runs = max((c.n for c in by.values()), default=0)
            q = [by.get((lv, "q_rmse_deg_s")) for lv in levels]
            oob = [by.get((lv, "out_of_band_rate")) for lv in levels]
            lines.append(f"| {key[1]} | {key[2]} | {key[4]} | {runs} | "
                         + " | ".join("—" if c is None else c.format() for c in q) + " | "
                         + " | ".join("—" if c is None else c.format() for c in oob) + " |")
        lines.append("")
        members = {key[0] for key in keys}
        lines += _band_kept([r for r in rows if row_table(r) in members], levels[-1])
    return "\n".join(lines)


def _band_kept(rows: Sequence[Mapping[str, Any]], level: str) -> list[str]:
    """Who kept the band at ``level``: runs and episodes that never left it, per mode.

    The mean out-of-band rate hides whether a few episodes or every one left the band;
    these counts say it. ``rows``: one table's.
    """
    kept: dict[tuple, list[Mapping[str, Any]]] = defaultdict(list)
    for r in rows:
        if r["level"] == level:
            kept[(bool(r["reference"]), r["agent"], r["safety"], r["mechanism"])].append(r)
    lines = [f"In `{level}` turbulence: the runs that never left the band on any eval "
             "seed, and the eval episodes that did.", "",
             "| agent | safety | mechanism | runs never out of band | episodes out of band | "
             "worst run's out-of-band rate |", "|---|---|---|---|---|---|"]
    for (_, agent, safety, mode), members in sorted(kept.items()):
        clean = sum(1 for r in members if r["out_of_band_steps"] == 0)
        left = sum(round(r["failure_rate"] * r["episodes"]) for r in members)
        episodes = sum(r["episodes"] for r in members)
        worst = max(r["out_of_band_rate"] for r in members)
        lines.append(f"| {agent} | {safety} | {mode} | {clean} of {len(members)} | "
                     f"{left} of {episodes} | {worst:.3g} |")
    return [*lines, ""]


def figure_stem(agent: str, table: TableKey) -> str:
    """The name of one agent's degradation figure in one table, without ``.png``.

    The default preset and JSBSim rate add nothing, and a reference row's figure has no
    protocol: ``robustness-lqr-jsbsim-vt500-h10000``,
    ``robustness-dqn-jsbsim-vt500-h10000-60ep-60hz``.
    """
    backend, vt, h, episodes, preset, rate = table
    stem = f"robustness-{agent}-{backend}-{condition_slug(vt, h)}"
    if episodes is not None:
        stem += f"-{episodes}ep"
    if preset not in (None, DEFAULT_PRESET):
        stem += f"-{preset}"
    if rate is not None:
        stem += f"-{rate:g}hz"
    return stem


#: The leaderboard's robustness file: beside ``leaderboard.md``, one table per leaderboard table.
LEADERBOARD_MD = "leaderboard-robustness.md"
#: The mechanism modes of the leaderboard's robustness columns: the stack as deployed, then
#: the policy alone (a stack without a mechanism is the same policy in both).
BOARD_MODES = (("on", "mechanism on"), ("off", "mechanism off"))


def default_summary(root: str | Path) -> Path:
    """The robustness study beside a store: ``<store>/../robustness/robustness.json``."""
    return Path(root).parent / "robustness" / SUMMARY_JSON


def board_columns(levels: Sequence[str]) -> list[str]:
    """The leaderboard's robustness columns, per mechanism mode and level."""
    return [f"{metric} {level}, {label}" for _, label in BOARD_MODES
            for metric in ("q RMSE (deg/s)", "out-of-band rate") for level in levels]


def leaderboard_markdown(tables: Sequence[LeaderboardTable], rows: Sequence[Mapping[str, Any]],
                         levels: Sequence[str], source: str) -> str:
    """The leaderboard's rows with their per-level q RMSE and out-of-band rate.

    One table per leaderboard table, its rows in rank order; each cell the mean over the
    row's runs that have robustness records [95 % bootstrap CI], blank where none has. A
    separate file rather than more columns of ``leaderboard.md``/``.csv``: the committed
    leaderboard, its ``--update`` merge and its readers stay exactly as they are.
    """
    cells: dict[tuple, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        key = (r["backend"], float(r["vt_fps"]), float(r["h_ft"]), r["agent"], r["safety"],
               r["train_episodes"], r["preset"], r["rate_hz"])
        modes = [m for m, _ in BOARD_MODES] if r["mechanism"] == "none" else [r["mechanism"]]
        for mode in modes:
            label = dict(BOARD_MODES)[mode]
            cells[key][f"q RMSE (deg/s) {r['level']}, {label}"].append(r["q_rmse_deg_s"])
            cells[key][f"out-of-band rate {r['level']}, {label}"].append(r["out_of_band_rate"])
    columns = board_columns(levels)
    lines = ["# flightbench leaderboard: robustness to turbulence", "",
             f"Per-level columns of the leaderboard's rows, from `{source}` (`flightbench "
             "robustness`): each stored policy flown on its eval seeds in each turbulence "
             "level. Cells: mean over the row's runs [95 % bootstrap CI]; blank: no "
             "robustness record for the row.", ""]
    for table in tables:
        lines += [f"## {table.title}", "",
                  "| rank | agent | safety | " + " | ".join(columns) + " |",
                  "|---|---|---|" + "---|" * len(columns)]
        for row in table.rows:
            key = (table.backend, float(table.vt_fps), float(table.h_ft), row.agent, row.safety,
                   None if row.reference else row.episodes,
                   None if row.reference else table.preset, table.rate_hz)
            got = cells.get(key, {})
            lines.append(f"| {row.rank} | {row.text.get('agent', row.agent)} | {row.safety} | "
                         + " | ".join(bootstrap_ci(got[c]).format() if c in got else ""
                                      for c in columns) + " |")
        lines.append("")
    return "\n".join(lines)


def _plan(root: Path, patterns: Sequence[str] | None) -> list[store.RunState]:
    """The complete trained runs of the store matching any of ``patterns``; checked first."""
    if not root.is_dir():
        raise UserError(f"--results {root}: no such directory; expected a results store")
    runs = []
    for run in store.scan_runs(root):
        if run.status == store.CORRUPT:
            store.warn(f"{run.path}: {run.reason}: skipped")
        if not run.complete or run.summary is None:
            continue
        if patterns and not any(fnmatch.fnmatchcase(run.run_id, p) for p in patterns):
            continue
        config = run.summary["config"]
        if config.get("evaluated_only"):
            continue  # no agent of its own: the run it scored is flown
        agent_file = (run.summary.get("files") or {}).get("agent")
        if not agent_file or not (run.path / agent_file).is_file():
            store.warn(f"{run.path}: stores no agent file: skipped")
            continue
        runs.append(run)
    if not runs:
        where = f" matching --runs {' '.join(patterns)}" if patterns else ""
        raise UserError(f"--results {root}: no complete trained run{where}; expected runs "
                        "of `flightbench run` or `flightbench baseline`")
    return runs


def _check_levels(levels: Sequence[str]) -> list[str]:
    for level in levels:
        if level not in TURBULENCE_NAMES:
            raise UserError(f"--levels {level!r}: expected some of "
                            f"{', '.join(TURBULENCE_NAMES)}")
    return [name for name in TURBULENCE_NAMES if name in levels]  # the standard's order


def robustness_study(root: Path, out: Path, levels: Sequence[str],
                     patterns: Sequence[str] | None = None,
                     eval_seeds: int | None = None, workers: int = 1,
                     console: Console | None = None) -> list[dict[str, Any]]:
    """Fly every matching run at every level into ``out``; the summary rows.

    ``eval_seeds`` keeps each run's first that many evaluation seeds (all: ``None``).
    """
    levels = _check_levels(levels)
    if eval_seeds is not None and eval_seeds < 1:
        raise UserError(f"--eval-seeds {eval_seeds}: expected a positive number of seeds")
    if workers < 1:
        raise UserError(f"--workers {workers}: expected a positive number of processes")
    from scenarios.config.preflight import check_results_root

    check_results_root(out, "--out")
    runs = _plan(root, patterns)
    records_dir = out / RECORDS
    jobs = []
    for run in runs:
        assert run.summary is not None
        seeds = run.summary["config"]["eval_seeds"]
        chosen = None if eval_seeds is None else [int(s) for s in seeds[:eval_seeds]]
        jobs.append((str(run.path), levels, str(records_dir / f"{run.run_id}.json"), chosen))
    records_dir.mkdir(parents=True, exist_ok=True)
    say = console.print if console is not None else (lambda *a, **k: None)
    flown_runs: list[str] = []

    def done(run_id: str, flown: list[str] | None) -> None:
        if flown is not None:
            flown_runs.append(run_id)
            say(f"{run_id}: {'flew ' + ', '.join(flown) if flown else 'done before'}",
                markup=False, highlight=False)

    if workers == 1:
        for job in jobs:
            done(*fly_run(*job))
    else:
        # spawn: a fresh interpreter per worker, no forked torch or JSBSim state.
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(workers, mp_context=context) as pool:
            for result in pool.map(fly_run, *zip(*jobs, strict=True)):
                done(*result)
    records = [store.read_json(records_dir / f"{run_id}.json") for run_id in flown_runs]
    return summary_rows(records, levels)


def write_summary(rows: Sequence[Mapping[str, Any]], out: Path, root: Path,
                  levels: Sequence[str], command: str) -> list[Path]:
    """``robustness.json``, ``robustness.csv`` and ``robustness.md`` into ``out``."""
    written = [store.write_json(out / SUMMARY_JSON, {
        "format": "flightbench.robustness/1", "store": str(root), "levels": list(levels),
        "command": command, "fields": list(CSV_FIELDS), "rows": list(rows)})]
    text = _csv_text(rows)
    written.append(atomic_write(out / SUMMARY_CSV, lambda fh: fh.write(text.encode())))
    md = robustness_markdown(rows, levels, command) + "\n"
    written.append(atomic_write(out / SUMMARY_MD, lambda fh: fh.write(md.encode())))
    return written


def cmd_robustness(args: argparse.Namespace, console: Console) -> int:
    """Fly the store's runs in each turbulence level; write records, summary and figures."""
    root = Path(args.results)
    out = Path(args.out) if args.out is not None else default_out(root)
    levels = _check_levels(args.levels)
    rows = robustness_study(root, out, levels, args.runs, args.eval_seeds, args.workers,
                            console)
    command = (f"flightbench robustness --results {args.results} --out {out} --levels "
               + " ".join(levels)
               + ("" if not args.runs else " --runs " + " ".join(f"'{p}'" for p in args.runs))
               + ("" if args.eval_seeds is None else f" --eval-seeds {args.eval_seeds}"))
    written = write_summary(rows, out, root, levels, command)
    from scenarios.report.plots import plot_robustness

    written += plot_robustness(rows, out, levels)
    for path in written:
        console.print(f"written: {path}", markup=False, highlight=False)
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``flightbench robustness``."""
    p = subparsers.add_parser(
        "robustness", help="fly every stored policy and reference row in each turbulence level",
        description="For every complete trained run of the store (learners and reference "
        "rows), fly its evaluation protocol (its eval seeds, the mechanism on and off) in "
        "each turbulence level. One record per run under OUT/runs (resumable), a summary "
        "robustness.json/.csv/.md and a degradation figure per agent in OUT.")
    p.add_argument("--results", default=str(store.DEFAULT_ROOT), help="results store to read")
    p.add_argument("--levels", nargs="+", default=list(TURBULENCE_NAMES), metavar="LEVEL",
                   help=f"turbulence levels to fly, some of {', '.join(TURBULENCE_NAMES)} "
                   "(default: all)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="folder for the records and the summary (default: "
                   "reports/robustness beside the store)")
    p.add_argument("--runs", nargs="+", default=None, metavar="GLOB",
                   help="fly only the runs whose id matches one of these shell patterns")
    p.add_argument("--eval-seeds", type=int, default=None, metavar="N",
                   help="fly only each run's first N evaluation seeds (default: all)")
    p.add_argument("--workers", type=int, default=1, metavar="N",
                   help="runs flown in parallel processes (default: 1)")
    p.set_defaults(handler=cmd_robustness)
