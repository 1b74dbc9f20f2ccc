"""``flightbench evaluate``: score a trained agent under the benchmark's evaluation protocol.

Two forms, one evaluation (:func:`scenarios.run.runner.evaluate_run`, the runner's own: the
eval seeds, the mechanism on and off, telemetry as the scenario logs it):

``flightbench evaluate --run RUN_DIR``
    the agent a complete run of the store trained, read back from its agent file by its
    class's ``load`` (an external agent: by its factory's agent's ``load``), under the run's
    own config.

``flightbench evaluate SCENARIO.yaml --agent NAME --checkpoint PATH``
    the agent ``NAME`` of the scenario, loaded from ``PATH`` by its own ``load`` (for an
    external agent, whatever its ``save`` wrote; for a built-in kind, its agent file),
    scored in every backend x condition x safety integration of the scenario.

Each evaluation is stored as a run ``<run_id>__evaluated`` under ``--results`` (for
``--run``: next to the run), marked ``evaluated_only``: the leaderboard shows it as its own
row, ``NAME (evaluated only)``, with no training episodes and empty training-cost columns.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from rich.console import Console

from scenarios.config.preflight import check_external_agents, check_results_root
from scenarios.config.schema import expand, load_scenario
from scenarios.errors import UserError
from scenarios.results import store
from scenarios.results.provenance import collect
from scenarios.run.configs import load_agent, resolve
from scenarios.run.runner import evaluate_run

__all__ = ["EVALUATED_SUFFIX", "evaluate_stored_run", "register"]

#: What an evaluated-only run's id adds to the id of the run it scores.
EVALUATED_SUFFIX = "__evaluated"


def _load(config: dict[str, Any], path: Path) -> Any:
    """The agent of ``config`` read from ``path``; a file it cannot read is a user error."""
    if not path.exists():
        raise UserError(f"{path}: no such file; expected the agent's saved file")
    try:
        return load_agent(config, path)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise UserError(f"{path}: cannot be loaded as agent {config['agent']['name']!r} "
                        f"({type(exc).__name__}: {' '.join(str(exc).split())})") from None


def evaluate_stored_run(run_dir: Path, root: Path | None = None) -> dict[str, Any]:
    """Evaluate the agent of the complete run ``run_dir``; the evaluated-only summary."""
    state = store.inspect_run(run_dir)
    if not state.complete or state.summary is None:
        raise UserError(f"--run {run_dir}: {state.reason or 'not a complete run'}; expected "
                        "a complete run directory of the results store")
    config = state.summary["config"]
    if config.get("evaluated_only"):
        raise UserError(f"--run {run_dir}: is an evaluated-only run; expected a trained one")
    agent_file = (state.summary.get("files") or {}).get("agent")
    if not agent_file:
        raise UserError(f"--run {run_dir}: the run stores no agent file")
    agent = _load(config, run_dir / agent_file)
    run_id = config["run_id"] + EVALUATED_SUFFIX
    out = (root if root is not None else run_dir.parent) / run_id
    return evaluate_run({**config, "run_id": run_id}, agent, out, collect(),
                        str(run_dir / agent_file))


def cmd_evaluate(args: argparse.Namespace, console: Console) -> int:
    """Evaluate a stored run's agent, or a scenario's agent from a checkpoint."""
    root = Path(args.results) if args.results is not None else None
    if root is not None:
        check_results_root(root)
    if args.run is not None:
        if args.scenario or args.agent or args.checkpoint:
            raise UserError("--run: expected no scenario, --agent or --checkpoint with it")
        summaries = [evaluate_stored_run(Path(args.run), root)]
    else:
        summaries = _evaluate_scenario(args, root or store.DEFAULT_ROOT)
    for summary in summaries:
        by_mode = ", ".join(f"{mode}: q RMSE {agg['mean_q_rmse_deg_s']:.3g} deg/s"
                            for mode, agg in summary["eval"].items()
                            if agg.get("mean_q_rmse_deg_s") is not None)
        console.print(f"evaluated {summary['run_id']} ({by_mode})", markup=False)
    return 0


def _evaluate_scenario(args: argparse.Namespace, root: Path) -> list[dict[str, Any]]:
    if not args.scenario or not args.agent or not args.checkpoint:
        raise UserError("expected --run RUN_DIR, or SCENARIO.yaml with --agent NAME and "
                        "--checkpoint PATH")
    scenario = load_scenario(args.scenario, args.set or ())
    names = [a.name for a in scenario.agents]
    if args.agent not in names:
        raise UserError(f"--agent {args.agent!r}: {args.scenario} has no such agent; expected "
                        f"one of {', '.join(names)}")
    check_external_agents(args.scenario, scenario)
    # The checkpoint is one agent: it is scored once per backend x condition x integration,
    # under the first training seed's config (the seed only names the run here).
    seed = scenario.protocol.train_seeds[0]
    specs = [s for s in expand(scenario) if s.agent == args.agent and s.seed == seed]
    checkpoint = Path(args.checkpoint)
    loaded = [(resolve(scenario, spec), spec) for spec in specs]
    agents = [_load(config, checkpoint) for config, _ in loaded]  # all read before writing
    summaries = []
    provenance = collect()
    for (config, spec), agent in zip(loaded, agents, strict=True):
        run_id = spec.run_id + EVALUATED_SUFFIX
        summaries.append(evaluate_run({**config, "run_id": run_id}, agent, root / run_id,
                                      provenance, str(checkpoint)))
    return summaries


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``flightbench evaluate``."""
    p = subparsers.add_parser(
        "evaluate", help="score a trained agent under the eval protocol (evaluated-only row)",
        description="Score an agent under the benchmark's evaluation protocol (the eval "
        "seeds, the safety mechanism on and off) and store it as an evaluated-only run, a "
        "leaderboard row without training cost. Either --run RUN_DIR (the agent a stored run "
        "trained) or SCENARIO.yaml --agent NAME --checkpoint PATH (that agent loaded from "
        "PATH by its own load, scored in each backend x condition x safety integration).",
    )
    p.add_argument("scenario", nargs="?", metavar="SCENARIO.yaml",
                   help="the scenario whose agent --agent is evaluated")
    p.add_argument("--agent", metavar="NAME", help="the scenario's agent to evaluate")
    p.add_argument("--checkpoint", metavar="PATH",
                   help="the file the agent's save wrote (read by its own load)")
    p.add_argument("--run", metavar="RUN_DIR", help="a complete run of the store to evaluate")
    p.add_argument("--set", action="append", metavar="KEY.PATH=VALUE",
                   help="override a scenario field (repeatable)")
    p.add_argument("--results", default=None,
                   help=f"results store to write to (default: {store.DEFAULT_ROOT}; with "
                   "--run: the run's own store)")
    p.set_defaults(handler=cmd_evaluate)
