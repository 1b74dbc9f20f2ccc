"""The ``flightbench`` command line.

User errors (a condition that cannot be trimmed, an unknown backend, a bad number) print one
line naming the value and exit with status 2; no traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable, Container, Sequence

import numpy as np
from rich.console import Console
from rich.table import Table

from aircraft import AircraftError, TrimCondition, thesis_model_for
from aircraft.errors import UnknownConditionError
from scenarios.errors import USER_ERROR, UserError
from scenarios.results.jsonio import write_json
from scenarios.results.provenance import machine_description

__all__ = ["main"]

#: The module that adds each sub-command: it defines ``register(subparsers)``, whose parsers
#: set ``handler(args, console) -> int`` as a default. A command imports only its own module
#: (:func:`build_parser`), so that ``flightbench run bad.yaml`` answers without loading every
#: other command's libraries; a test holds this table equal to what the modules register.
COMMAND_MODULES: dict[str, str] = {
    "run": "scenarios.run.runner",
    "evaluate": "scenarios.run.evaluation",
    "replay": "scenarios.report.replay",
    "leaderboard": "scenarios.report.leaderboard.command",
    "plot": "scenarios.report.plots",
    "site": "scenarios.report.site",
    "fidelity": "scenarios.studies.fidelity_report",
    "baseline": "scenarios.studies.baselines",
    "transfer": "scenarios.studies.baselines",
    "gridworld": "scenarios.studies.gridworld",
    "sweep": "scenarios.studies.sweeps",
    "calibration": "scenarios.studies.calibration",
    "safety-check": "scenarios.studies.safety_check",
    "robustness": "scenarios.studies.robustness",
    "modes": "scenarios.studies.trim_modes",
}


def _condition(args: argparse.Namespace) -> TrimCondition:
    try:
        return TrimCondition(args.vt, args.h)
    except ValueError as exc:
        raise UserError(str(exc)) from exc


def cmd_trim(args: argparse.Namespace, console: Console) -> int:
    """Print JSBSim's trim at one condition in both pitch modes."""
    from aircraft import JSBSimF16

    condition = _condition(args)
    table = Table(title=f"JSBSim F-16 trim at {condition}")
    for column in ("pitch mode", "alpha (deg)", "theta (deg)", "elevator (deg)", "throttle"):
        table.add_column(column, justify="right")
    for mode in ("direct", "fbw"):
        row = JSBSimF16(condition, pitch_mode=mode).trim.as_row()
        table.add_row(mode, *(f"{row[k]:.4f}" for k in
                              ("alpha_deg", "theta_deg", "elevator_deg", "throttle")))
    console.print(table)
    return 0


def _matrix_table(title: str, A: np.ndarray, B: np.ndarray) -> Table:
    table = Table(title=title)
    for column in ("", "Vt", "alpha", "theta", "q", "h", "B (per deg)"):
        table.add_column(column, justify="right")
    for name, row, b in zip(("Vt", "alpha", "theta", "q", "h"), A, B, strict=True):
        table.add_row(name, *(f"{v:.4g}" for v in row), f"{b:.4g}")
    return table


def cmd_linearize(args: argparse.Namespace, console: Console) -> int:
    """Print JSBSim's longitudinal A and B beside the thesis model where one exists."""
    from aircraft.linearise import linearise

    condition = _condition(args)
    model = linearise(condition, args.pitch_mode)
    console.print(_matrix_table(f"JSBSim linearisation at {condition} ({args.pitch_mode})",
                                model.A, model.B))
    console.print("eigenvalues: " + ", ".join(f"{ev:.4g}" for ev in model.eigenvalues))
    try:
        thesis = thesis_model_for(condition)
    except UnknownConditionError:
        console.print(f"(the thesis published no model at {condition})")
        return 0
    console.print(_matrix_table(f"thesis model {thesis.source}", thesis.A, thesis.B))
    console.print("eigenvalues: " + ", ".join(f"{ev:.4g}" for ev in thesis.eigenvalues))
    for quirk in thesis.quirks:
        console.print(f"[yellow]quirk:[/yellow] {quirk}")
    return 0


def cmd_bench(args: argparse.Namespace, console: Console) -> int:
    """Measure throughput against raw JSBSim and print (or save) the table."""
    from scenarios.bench import timing as bench
    from scenarios.bench.learners import run_learner_benchmarks

    results = []
    if not args.learners_only:
        results += bench.run_aircraft_benchmarks(repeats=args.repeats)
    if not (args.aircraft_only or args.learners_only):
        results += bench.run_jsbsim_env_benchmarks(repeats=args.repeats)
        results += bench.run_jsbgym_benchmarks(repeats=args.repeats)
        results += bench.run_env_benchmarks(repeats=args.repeats)
        results += bench.run_safety_benchmarks(repeats=args.repeats)
    if args.learners or args.learners_only:
        results += run_learner_benchmarks(repeats=args.repeats,
                                          protocol_repeats=args.protocol_repeats,
                                          protocol_learners=args.protocol_learners)
    table = Table(title=f"flightbench bench — medians of {args.repeats} repeats")
    for column in ("what", "rate", "unit", "ratio", "against"):
        table.add_column(column)
    for r in results:
        table.add_row(r.name, f"{r.rate:,.0f}", r.unit,
                      "" if r.ratio is None else f"{r.ratio:.3f}", r.reference or "")
    console.print(table)
    console.print(f"machine: {machine_description()}")
    if args.json:
        write_json(args.json, {"machine": machine_description(), "repeats": args.repeats,
                               "results": [r.__dict__ for r in results]})
    return 0


def _count(minimum: int) -> Callable[[str], int]:
    """An argparse type: an integer >= ``minimum`` (argparse reports anything else, exit 2)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = minimum - 1
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{text!r}: expected an integer >= {minimum}")
        return value

    return parse


def _version() -> str:
    """The installed distribution's version (the source tree's when it is not installed)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("flightbench")
    except PackageNotFoundError:
        return "unknown (not installed)"


def _modules_to_register(argv: Sequence[str] | None, defined_here: Container[str]) -> list[str]:
    """The command modules :func:`build_parser` imports for ``argv``.

    The named command's module alone (none for a command in ``defined_here``), or every
    module where no known command is named (``argv`` None, ``--help``, a bare
    ``flightbench``, an unknown command, whose error lists every command).
    """
    # The top-level parser has options without values only, so its first other word is the
    # command.
    command = next((word for word in argv or () if not word.startswith("-")), None)
    if command in defined_here:
        return []
    if command in COMMAND_MODULES:
        return [COMMAND_MODULES[command]]
    return list(dict.fromkeys(COMMAND_MODULES.values()))


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The argument parser with one sub-command per job.

    Every job's, or only the one ``argv`` names (see :func:`_modules_to_register`).
    """
    parser = argparse.ArgumentParser(
        prog="flightbench",
        description="Safe-RL benchmark: F-16 pitch-rate tracking in JSBSim and LTI models.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = parser.add_subparsers(dest="command")

    def with_condition(p: argparse.ArgumentParser) -> None:
        p.add_argument("--vt", type=float, default=900.0, help="true airspeed, ft/s")
        p.add_argument("--h", type=float, default=20000.0, help="altitude, ft")

    trim = sub.add_parser("trim", help="print JSBSim's trim at a flight condition")
    with_condition(trim)
    trim.set_defaults(handler=cmd_trim)

    lin = sub.add_parser("linearize", help="print JSBSim's longitudinal A, B (and the thesis's)")
    with_condition(lin)
    lin.add_argument("--pitch-mode", choices=("direct", "fbw"), default="direct")
    lin.set_defaults(handler=cmd_linearize)

    bench = sub.add_parser("bench", help="measure throughput against raw JSBSim")
    bench.add_argument("--repeats", type=_count(1), default=7)
    bench.add_argument("--json", help="also write the results to this JSON file")
    bench.add_argument("--aircraft-only", action="store_true",
                       help="only the aircraft backends, not the Gymnasium envs")
    bench.add_argument("--learners", action="store_true",
                       help="also the batched tabular learners against the Gymnasium path")
    bench.add_argument("--learners-only", action="store_true",
                       help="only the tabular learners")
    bench.add_argument("--protocol-repeats", type=_count(0), default=3, metavar="N",
                       help="with --learners: whole 3000-episode runs of the learners to time "
                            "(about a minute each at 256; 0 skips them)")
    bench.add_argument("--protocol-learners", type=_count(1), default=256, metavar="B",
                       help="with --learners: learners of each whole-protocol run")
    bench.set_defaults(handler=cmd_bench)

    for name in _modules_to_register(argv, sub.choices):
        importlib.import_module(name).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``flightbench`` console script."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    if args.command is None:  # a bare `flightbench`: say what it can do
        parser.print_help()
        return 0
    console = Console(width=max(120, Console().width))
    try:
        return args.handler(args, console)
    except (UserError, AircraftError) as exc:
        print(f"flightbench {args.command}: error: {exc}", file=sys.stderr)
        return USER_ERROR


if __name__ == "__main__":
    sys.exit(main())
