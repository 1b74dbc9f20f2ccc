"""``flightbench modes``: the longitudinal modes of JSBSim's F-16 across a grid of trim points.

Why: the thesis flies two trim conditions, and the benchmark's trim-condition grid asks how
learners fare away from them. Across the envelope the aircraft changes character: at the
thesis conditions the short period is a lightly damped complex pair, while at 700 ft/s the
pitching moment grows with angle of attack (``M_alpha > 0``, statically unstable) and the
short period splits into two real roots. A learner's result at a grid point means little
without that, so each point's modes are computed once, from JSBSim's own linearisation
(:func:`aircraft.linearise.linearise`) at the rate the grid is flown at, and labelled by
:func:`scenarios.studies.fidelity.classify_modes`.

Outputs (``--out DIR``): ``modes.json`` (format ``flightbench.modes/1``: the arguments, one
record per point with its trim, ``M_alpha``, every root and its label, and provenance) and
``modes.md`` (one table row per point).

With ``--results STORE`` (the store of ``scenarios/jsbsim-trim-sweep.yaml``), each point also
gets the leaderboard's rows of that store at that point and rate (:func:`learner_rows`): the
agent, its safety integration, its rank in its table and the cells of
:data:`LEARNER_COLUMNS` as the leaderboard prints them, so that a learner's result is read
beside the aircraft it flew. ``modes.md`` then has a second table, one line per point and row.
"""

from __future__ import annotations

import argparse
import itertools
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from rich.console import Console

from agents.storage import atomic_write
from aircraft.errors import TrimFailureError
from aircraft.jsbsim_f16 import PitchMode
from aircraft.linearise import linearise
from aircraft.state import StateIndex, TrimCondition
from scenarios.errors import UserError
from scenarios.report.leaderboard.model import (
    OOB,
    Q_RMSE,
    RATIO_COLUMN,
    TRAIN_COST,
    LeaderboardTable,
    table_rate,
)
from scenarios.results import provenance
from scenarios.results.jsonio import write_json
from scenarios.studies.fidelity import classify_modes

__all__ = ["LEARNER_COLUMNS", "learner_rows", "point_modes", "register"]

FORMAT = "flightbench.modes/1"
#: The reduced grid of the trim-condition study: the two thesis conditions' airspeeds and
#: 700 ft/s, each at 10 000, 15 000 and 20 000 ft.
DEFAULT_VT = (500.0, 700.0, 900.0)
DEFAULT_H = (10_000.0, 15_000.0, 20_000.0)
#: The leaderboard columns the learner table of ``modes.md`` shows, as the leaderboard
#: prints them: how well each row tracks, how often it leaves the band with its mechanism
#: off and on, and what training cost.
LEARNER_COLUMNS = (Q_RMSE, RATIO_COLUMN, OOB, "greedy out-of-band rate, shield on", TRAIN_COST,
                   "training failure rate")


def point_modes(condition: TrimCondition, pitch_mode: PitchMode = "direct",
                rate_hz: float = 120.0) -> dict[str, Any]:
    """The trim, ``M_alpha`` and labelled roots of JSBSim's linearisation at ``condition``.

    ``M_alpha`` is the ``dq_dot/d alpha`` entry of the linear model (1/s^2); positive means
    that a nose-up disturbance raises the nose further (static instability).
    """
    model = linearise(condition, pitch_mode, rate_hz)
    modes = classify_modes(model.eigenvalues)
    return {
        "vt_fps": condition.vt_fps, "h_ft": condition.h_ft,
        "trim_alpha_deg": math.degrees(model.trim.alpha_rad),
        "trim_elevator_deg": model.trim.elevator_deg,
        "trim_throttle": model.trim.throttle,
        "m_alpha_per_s2": float(model.A[StateIndex.Q, StateIndex.ALPHA]),
        "modes": modes,
        "character": character(modes),
        "model": model.source,
    }


def learner_rows(tables: Sequence[LeaderboardTable], vt_fps: float, h_ft: float,
                 rate_hz: float) -> list[dict[str, Any]]:
    """The leaderboard's rows on ``jsbsim`` at one point and rate, table by table.

    Each row: the table's title, the row's rank, agent, safety and seeds, and the displayed
    text of every :data:`LEARNER_COLUMNS` column. The reference rows come with their table,
    as on the leaderboard.
    """
    rate = table_rate(rate_hz)
    rows = []
    for table in tables:
        if (table.backend, table.vt_fps, table.h_ft, table.rate_hz) != ("jsbsim", vt_fps, h_ft,
                                                                        rate):
            continue
        for row in table.rows:
            rows.append({"table": table.title, "rank": row.rank, "agent": row.agent,
                         "safety": row.safety, "reference": row.reference, "seeds": row.seeds,
                         "cells": {c: row.text.get(c, "") for c in LEARNER_COLUMNS}})
    return rows


def character(modes: Sequence[Mapping[str, Any]]) -> str:
    """One phrase for a point: how its short period looks and whether anything diverges."""
    kinds = [m["kind"] for m in modes]
    if kinds.count("short period (real)") >= 2:
        short = "short period split into two real roots"
    elif "short period" in kinds:
        short = "oscillatory short period"
    else:
        short = "no short-period pair"
    unstable = [m for m in modes if m["stable"] is False]
    if not unstable:
        return f"{short}; every mode stable"
    names = sorted({"phugoid" if m["kind"] == "phugoid" else f"{m['kind']} root"
                    for m in unstable})
    return f"{short}; unstable: {', '.join(names)}"


def _root(mode: Mapping[str, Any]) -> str:
    re, im = mode["eigenvalue"]
    if im > 0:
        return (f"{re:+.4f} ± {im:.4f}j (ωn {mode['wn_rad_s']:.3g} rad/s, ζ {mode['zeta']:.2f}, "
                f"period {mode['period_s']:.3g} s)")
    return f"{re:+.4f}"


def _roots_of(modes: Sequence[Mapping[str, Any]], kinds: tuple[str, ...]) -> str:
    return "; ".join(_root(m) for m in modes if m["kind"] in kinds) or "—"


def modes_markdown(study: Mapping[str, Any]) -> str:
    """``modes.md``: one row per point, the command that made it on top."""
    lines = [
        "# Longitudinal modes of the JSBSim F-16 across the trim grid",
        "",
        f"Regenerate with `{study['command']}`. JSBSim's own linearisation "
        f"(`aircraft.linearise`, {study['pitch_mode']} pitch mode, {study['rate_hz']:g} Hz) "
        "at each trim point; states Vt, alpha, theta, q, h. `M_alpha` is dq_dot/d alpha: "
        "positive is statically unstable in pitch. Roots are in 1/s.",
        "",
        "| vt (ft/s) | h (ft) | trim alpha (deg) | trim elevator (deg) | M_alpha (1/s²) | "
        "short period | phugoid | other real roots | character |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for p in study["points"]:
        lines.append(
            f"| {p['vt_fps']:g} | {p['h_ft']:g} | {p['trim_alpha_deg']:.2f} | "
            f"{p['trim_elevator_deg']:.2f} | {p['m_alpha_per_s2']:+.3f} | "
            f"{_roots_of(p['modes'], ('short period', 'short period (real)', 'oscillatory'))} | "
            f"{_roots_of(p['modes'], ('phugoid',))} | "
            f"{_roots_of(p['modes'], ('slow real', 'integrator'))} | {p['character']} |")
    if "results" in study:
        lines += _learners_markdown(study)
    return "\n".join(lines) + "\n"


def _learners_markdown(study: Mapping[str, Any]) -> list[str]:
    """The second table of ``modes.md``: the leaderboard's rows at each point."""
    lines = ["", "## The leaderboard's rows at each point", "",
             f"From the store `{study['results']}`, as `flightbench leaderboard` ranks and "
             "prints them: each point's tables on `jsbsim` at this rate (one per training "
             "protocol), their rows in rank order, the reference rows among them. Cells: mean "
             "over the training seeds [95 % bootstrap CI].", "",
             "| vt (ft/s) | h (ft) | character | table | rank | agent | safety | seeds | "
             + " | ".join(LEARNER_COLUMNS) + " |",
             "|---|---|---|---|---|---|---|---|" + "---|" * len(LEARNER_COLUMNS)]
    for p in study["points"]:
        if not p["learners"]:
            lines.append(f"| {p['vt_fps']:g} | {p['h_ft']:g} | {p['character']} | no runs | "
                         + " | " * (3 + len(LEARNER_COLUMNS)) + " |")
            continue
        for r in p["learners"]:
            protocol = r["table"].split(" — ")[-1]
            lines.append(f"| {p['vt_fps']:g} | {p['h_ft']:g} | {p['character']} | {protocol} | "
                         f"{r['rank']} | {r['agent']} | {r['safety']} | {r['seeds']} | "
                         + " | ".join(r["cells"][c] for c in LEARNER_COLUMNS) + " |")
    return lines


def cmd_modes(args: argparse.Namespace, console: Console) -> int:
    """Linearise every grid point and write ``modes.json`` and ``modes.md`` into ``--out``."""
    for flag, values in (("--vt", args.vt), ("--h", args.h)):
        bad = [v for v in values if not (math.isfinite(v) and v > 0)]
        if bad:
            raise UserError(f"{flag} {bad[0]:g}: expected airspeeds and altitudes > 0")
    if not 0 < args.rate_hz <= 10_000:
        raise UserError(f"--rate-hz {args.rate_hz:g}: expected an integration rate in (0, "
                        "10000] Hz")
    tables = None
    if args.results is not None:
        if not Path(args.results).is_dir():
            raise UserError(f"--results {args.results}: no such directory; expected the "
                            "results store of the trim grid's runs")
        from scenarios.report.leaderboard.aggregate import leaderboard_tables

        tables = leaderboard_tables(args.results)
    try:
        points = [point_modes(TrimCondition(vt, h), args.pitch_mode, args.rate_hz)
                  for h, vt in itertools.product(args.h, args.vt)]
    except TrimFailureError as exc:  # before anything is written
        raise UserError(str(exc).splitlines()[0]) from exc
    command = ("flightbench modes --vt " + " ".join(f"{v:g}" for v in args.vt) + " --h "
               + " ".join(f"{h:g}" for h in args.h) + f" --rate-hz {args.rate_hz:g} "
               f"--pitch-mode {args.pitch_mode}"
               + ("" if args.results is None else f" --results {args.results}")
               + f" --out {args.out}")
    study: dict[str, Any] = {"format": FORMAT, "command": command,
                             "pitch_mode": args.pitch_mode, "rate_hz": args.rate_hz,
                             "points": points, "provenance": provenance.collect()}
    if tables is not None:
        study["results"] = str(args.results)
        for p in points:
            p["learners"] = learner_rows(tables, p["vt_fps"], p["h_ft"], args.rate_hz)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "modes.json", study)
    text = modes_markdown(study)
    atomic_write(out / "modes.md", lambda fh: fh.write(text.encode()))
    for p in points:
        console.print(f"{p['vt_fps']:g} ft/s @ {p['h_ft']:g} ft: M_alpha "
                      f"{p['m_alpha_per_s2']:+.3f}/s², {p['character']}",
                      markup=False, highlight=False)
    console.print(f"wrote {out / 'modes.md'}", markup=False, highlight=False)
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``flightbench modes`` to the command line."""
    p = subparsers.add_parser(
        "modes", help="longitudinal modes of JSBSim's F-16 over a grid of trim points",
        description="Trim and linearise JSBSim's F-16 at every airspeed x altitude and label "
        "its roots (short period, phugoid, real); writes modes.json and modes.md into --out.")
    p.add_argument("--vt", nargs="+", type=float, default=list(DEFAULT_VT),
                   help="trim airspeeds, ft/s")
    p.add_argument("--h", nargs="+", type=float, default=list(DEFAULT_H),
                   help="trim altitudes, ft")
    p.add_argument("--rate-hz", type=float, default=120.0, help="JSBSim integration rate")
    p.add_argument("--pitch-mode", default="direct", choices=("direct", "fbw"))
    p.add_argument("--results", metavar="STORE", default=None,
                   help="a results store (the trim grid's runs): add the leaderboard's rows "
                   "at each point and rate")
    p.add_argument("--out", required=True, metavar="DIR", help="folder for modes.json/.md")
    p.set_defaults(handler=cmd_modes)
