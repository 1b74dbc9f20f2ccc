"""Non-learning reference rows and the policy-transfer study.

``flightbench baseline``
    Builds, in memory, the scenario ``classical`` of the reference rows (:data:`REFERENCES`):
    ``hold-trim``, ``random``, ``mpc`` and ``oracle`` of kind ``reference``
    (:mod:`agents.reference`, safety ``none``) and ``lqr`` of kind ``lqr``
    (:class:`agents.classical.LQRAgent`, safety ``classical``), on the requested backends,
    conditions and evaluation seeds, with the task's defaults and a one-episode protocol
    (nothing is learned: "training" designs the controller and flies one greedy episode),
    and runs it through the same runner as ``flightbench run``: one complete run per
    reference x backend x condition in the results store, evaluated with the same
    :func:`~scenarios.run.episodes.evaluate`, under the run lock, with checksums, and ranked
    on the leaderboard by the same rule as the learners. A stored row of another config
    (other seeds, another design model, an older format) is replaced, never mixed in.
    ``--references`` and ``--backends`` pick a subset. For each run it prints the greedy
    q RMSE, the out-of-band steps and the wall time; for ``oracle`` the bound (its q RMSE on
    the linear model it planned on), for ``mpc`` its QP time per step.

    ``--design-on env`` (the default) designs the LQR on each backend's own linear model: the
    thesis LTI on ``lti-thesis``, JSBSim's linearisation on ``lti-jsbsim`` and ``jsbsim``
    (``mpc`` and ``oracle`` always use that model). The LQR rows committed under
    ``results/`` were designed on the thesis model on every backend (where the thesis has
    one); ``--design-on thesis`` (``design_on: thesis`` in a scenario) reproduces them.

``flightbench transfer``
    Takes every agent x safety that was trained on a linear backend *and* on ``jsbsim`` at
    the same condition under the same protocol (number of episodes), evaluates each stored
    agent greedily on the other model with its own wrapper stack and evaluation seeds, and
    writes ``transfer.json`` and ``transfer.md`` to ``reports/fidelity`` beside the store it
    read (``--out results/fidelity``: the committed study): pitch-rate RMSE, cost per
    episode and failure rate in each direction, next to the same agent scored on the model
    it was trained on. This is the gap a user needs before trusting a policy learned on the
    linear model.
"""

from __future__ import annotations

import argparse
import re
import zipfile
from collections import defaultdict
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np
from rich.console import Console
from rich.markdown import Markdown

from agents.base import Agent, atomic_write
from agents.classical import DESIGN_MODELS
from agents.reference import CONTROLLERS
from aircraft import TrimCondition, UnknownConditionError, thesis_model_for
from scenarios.config.names import BACKENDS, LTI_BACKENDS
from scenarios.config.preflight import check_runs
from scenarios.config.presets import DEFAULT_PRESET
from scenarios.config.schema import Scenario, expand, validate
from scenarios.errors import UserError
from scenarios.report.leaderboard.model import jsbsim_rate
from scenarios.results import store
from scenarios.results.store import default_report_dir
from scenarios.run.configs import build_env, holds_config, resolve
from scenarios.run.episodes import EpisodeRow, evaluate
from scenarios.run.runner import run_scenarios

__all__ = ["REFERENCES", "baseline_scenario", "register", "transfer_study"]

DEFAULT_SEEDS = tuple(range(10_000, 10_010))
#: The reference rows, weakest first: the LQR and the controllers of agents.reference.
REFERENCES = ("hold-trim", "random", "lqr", "mpc", "oracle")
assert set(REFERENCES) == {"lqr", *CONTROLLERS}
#: Where ``flightbench baseline`` reads the scenario it builds from, in its messages.
_SOURCE = "the scenario of its arguments"


def baseline_scenario(
    backends: Sequence[str], condition: TrimCondition, seeds: Sequence[int],
    design_on: str = "env", references: Sequence[str] = REFERENCES,
    rate_hz: float | None = None,
) -> Scenario:
    """The reference rows of one condition as a scenario: ``references`` on each of ``backends``.

    Everything not named here (task, band, env settings) is the scenario default, so the
    rows are scored exactly as a learner's run of the default task. ``rate_hz``: JSBSim's
    integration rate where it is not the default, for the rows of a table whose learners
    flew at another rate (the linear backends have none); its runs are named
    ``classical-<rate>hz`` so they do not replace the default rate's. Raises
    :class:`~scenarios.config.problems.ScenarioError` for a value the schema refuses.
    """
    env = {} if rate_hz is None else {"env": {"rate_hz": rate_hz}}
    # the rate in the run ids too, so that one store holds the rows at both rates
    name = "classical" if rate_hz is None else f"classical-{rate_hz:g}hz"
    return validate({
        "name": name,
        "backends": list(backends),
        "conditions": [{"vt_fps": condition.vt_fps, "h_ft": condition.h_ft}],
        **env,
        "agents": [_reference_agent(name, design_on) for name in references],
        "protocol": {"episodes": 1, "greedy_every": 0, "greedy_last": 1, "decay_at": [],
                     "train_seeds": [0], "eval_seeds": list(seeds), "checkpoint_every": 0},
        "log": {"telemetry": "none"},
    }, _SOURCE)


def _reference_agent(name: str, design_on: str) -> dict[str, Any]:
    if name == "lqr":
        return {"name": "lqr", "kind": "lqr", "safety": ["classical"],
                "params": {"design_on": design_on}}
    return {"name": name, "kind": "reference", "safety": ["none"],
            "params": {"controller": name}}


def _has_thesis_model(condition: TrimCondition) -> bool:
    try:
        thesis_model_for(condition)
    except UnknownConditionError:
        return False
    return True


def _replace_other_rows(scenarios: Sequence[Scenario], root: Path) -> None:
    """Clear each stored reference row that holds another config, so that it is run again.

    ``flightbench run`` refuses such a directory (its results would be mixed); the
    reference row is the command's own output and is regenerated instead.
    """
    for scenario in scenarios:
        for spec in expand(scenario):
            run_dir = root / spec.run_id
            if run_dir.is_dir() and not holds_config(run_dir, resolve(scenario, spec)):
                with store.run_lock(run_dir):
                    store.clear_run(run_dir)


def cmd_baseline(args: argparse.Namespace, console: Console) -> int:
    """Store the reference rows for every requested reference, backend and condition."""
    if len(args.vt) != len(args.h):
        raise UserError(f"--vt has {len(args.vt)} values and --h {len(args.h)}: expected one "
                        "altitude per airspeed")
    unknown = [name for name in args.references if name not in REFERENCES]
    if unknown:
        raise UserError(f"--references {unknown[0]!r}: expected some of {', '.join(REFERENCES)}")
    if args.rate_hz is not None and not 0 < args.rate_hz <= 10_000:
        raise UserError(f"--rate-hz {args.rate_hz:g}: expected an integration rate in (0, "
                        "10000] Hz")
    references = list(dict.fromkeys(args.references))
    root = Path(args.results)
    planned: list[tuple[TrimCondition, Scenario]] = []
    for vt, h in zip(args.vt, args.h, strict=True):
        condition = TrimCondition(vt, h)
        backends = [b for b in args.backends
                    if b != "lti-thesis" or _has_thesis_model(condition)]
        if backends:  # the thesis has no model at every condition
            planned.append((condition, baseline_scenario(backends, condition, args.seeds,
                                                         args.design_on, references,
                                                         args.rate_hz)))
    scenarios = [scenario for _, scenario in planned]
    check_runs([(_SOURCE, scenario) for scenario in scenarios], root, 1)
    _replace_other_rows(scenarios, root)
    status, summaries = run_scenarios(scenarios, root, 1, console)
    by_run = {summary["run_id"]: summary for summary in summaries}
    for condition, scenario in planned:
        for spec in expand(scenario):
            summary = by_run.get(spec.run_id)
            if summary is not None:  # else failed or held by another command: said so
                console.print(_result_line(spec.backend, condition, spec.agent, summary),
                              soft_wrap=True, markup=False, highlight=False)
    return status


def _result_line(backend: str, condition: TrimCondition, agent: str,
                 summary: Mapping[str, Any]) -> str:
    """One reference row as the command prints it: tracking, safety, time."""
    ev = summary["eval"]["none"]
    episodes = max(1, int(ev["episodes"]))
    line = (f"{backend:10s} {condition} {agent:9s}: q RMSE {ev['mean_q_rmse_deg_s']:.3f} "
            f"deg/s, h RMSE {ev['mean_h_rmse_ft']:.1f} ft, out-of-band steps "
            f"{ev['total_cost']:.0f} in {episodes} episodes, "
            f"{summary['wall_time_s'] / (episodes + 1):.2f} s/episode with the design")
    notes = summary.get("agent_notes") or {}
    if "mean_bound_q_rmse_deg_s" in notes:
        line += (f"; bound on {notes['model']}: q RMSE {notes['mean_bound_q_rmse_deg_s']:.3f}"
                 f" deg/s, out-of-band steps {sum(notes['bound_out_of_band_steps'])}")
    if "mean_solve_us_per_step" in notes:
        line += (f"; QP {notes['mean_solve_us_per_step'] / 1000:.2f} ms/step, soft-band steps "
                 f"{sum(notes['soft_steps'])}")
    return line


# ------------------------------------------------------------------------------ transfer
def _evaluate_stored(run_dir: Path, config: Mapping[str, Any], backend: str,
                     rate_hz: float, seeds: Sequence[int]) -> list[EpisodeRow]:
    """The stored agent of ``run_dir`` scored greedily on ``backend`` (shield off).

    ``rate_hz`` is JSBSim's rate there: on ``jsbsim`` the rate of the runs trained on it,
    on an LTI backend the LTI runs' own (it sets ``lti-jsbsim``'s linearisation).
    """
    agent = _load_agent(run_dir, config)
    moved = {**config, "grid": {**config["grid"], "backend": backend},
             "env": {**config["env"], "rate_hz": rate_hz}}
    # Shield off: the policy alone, as trained.
    return evaluate(build_env(moved), lambda obs, info: agent.act(obs, True, info), seeds,
                    shield_modes=("off",))


def _load_agent(run_dir: Path, config: Mapping[str, Any]) -> Agent:
    """The trained agent a run stored (raises on a missing or damaged agent file)."""
    kind = config["agent"]["kind"]
    path = run_dir / store.AGENT_FILES[kind]
    if kind == "tabular":
        from agents.tabular import TabularAgent

        return TabularAgent.load(path)
    if kind == "lqr":
        from agents.classical import LQRAgent

        return LQRAgent.load(path)
    if kind == "reference":
        from agents.reference import ReferenceAgent

        return ReferenceAgent.load(path)
    # dqn, sac and sb3: the one SB3 agent (torch, imported only when needed)
    from agents.sb3_generic import SB3AlgorithmAgent

    return SB3AlgorithmAgent.load(path)


#: What loading a missing or damaged agent file raises.
_LOAD_ERRORS = (OSError, EOFError, ValueError, KeyError, zipfile.BadZipFile)


def _loadable(run: store.RunState) -> bool:
    """Whether a complete run's agent loads; a warning line names the run where not."""
    assert run.config is not None
    try:
        _load_agent(run.path, run.config)
    except _LOAD_ERRORS as exc:
        store.warn(f"{run.path}: agent file unusable ({store.describe_damage(exc)}): skipped")
        return False
    return True


def _score(rows: Sequence[Mapping[str, Any]], where: str) -> dict[str, float]:
    """Means over episodes, as flat columns suffixed ``home`` or ``away``."""
    return {f"q_rmse_{where}_deg_s": float(np.mean([r["q_rmse_deg_s"] for r in rows])),
            f"h_rmse_{where}_ft": float(np.mean([r["h_rmse_ft"] for r in rows])),
            f"cost_{where}_per_episode": float(np.mean([r["cost"] for r in rows])),
            f"failure_rate_{where}": float(np.mean([r["cost"] > 0 for r in rows]))}


#: What names a transfer row: its policies, where they were trained and scored, and the
#: JSBSim rate of the comparison (``None``: the default rate, as the leaderboard names it).
TRANSFER_IDENTITY = ("vt_fps", "h_ft", "agent", "safety", "episodes", "preset", "rate_hz",
                     "trained_on", "scored_on")


def transfer_identity(row: Mapping[str, Any]) -> tuple:
    """A transfer row's identity (:data:`TRANSFER_IDENTITY`).

    A row of an older study (no preset, no rate) reads as the default preset at the default
    rate, which is what those studies flew.
    """
    defaults = {"preset": DEFAULT_PRESET, "rate_hz": None}
    return tuple(row.get(name, defaults.get(name)) for name in TRANSFER_IDENTITY)


def transfer_study(root: Path, lti: str = "lti-thesis",
                   seeds: Sequence[int] | None = None) -> list[dict[str, Any]]:
    """One row per (condition, agent, safety, protocol, JSBSim rate, direction).

    Means over seeds and eval seeds. Only like protocols are paired: the same episodes and
    preset; the runs trained on JSBSim at each rate make their own rows, and the LTI
    policies are flown on JSBSim at that rate.
    """
    by_protocol: dict[tuple, dict[tuple[str, float | None], list[tuple[Path, dict[str, Any]]]]]
    by_protocol = defaultdict(lambda: defaultdict(list))
    for run in store.scan_runs(root):
        if run.status == store.CORRUPT:
            store.warn(f"{run.path}: {run.reason}: skipped")
        if not run.complete or run.config is None:
            continue
        run_dir, config = run.path, run.config
        grid = config["grid"]
        if grid.get("kind") == "classical" or grid["backend"] not in (lti, "jsbsim"):
            continue
        if not _loadable(run):
            continue
        episodes = int(config["schedule"]["n_episodes"])
        key = (grid["vt_fps"], grid["h_ft"], grid["agent"], grid["safety"], episodes,
               str(config.get("preset") or DEFAULT_PRESET))
        by_protocol[key][(grid["backend"], jsbsim_rate(config))].append((run_dir, config))
    flown: dict[tuple[Path, str, float], list[EpisodeRow]] = {}

    def fly(run_dir: Path, config: dict[str, Any], backend: str,
            rate_hz: float) -> list[EpisodeRow]:
        eval_seeds = seeds or config["eval_seeds"]
        if (run_dir, backend, rate_hz) not in flown:  # an LTI run pairs with every rate
            flown[run_dir, backend, rate_hz] = _evaluate_stored(run_dir, config, backend,
                                                                rate_hz, eval_seeds)
        return flown[run_dir, backend, rate_hz]

    rows = []
    for (vt, h, agent, safety, episodes, preset), groups in sorted(by_protocol.items()):
        linear = groups.get((lti, None))
        if not linear:
            continue
        lti_rate = float(linear[0][1]["env"]["rate_hz"])
        jsbsim_groups = sorted(((rate, runs) for (backend, rate), runs in groups.items()
                                if backend == "jsbsim"), key=lambda item: item[0] or 0.0)
        for rate, nonlinear in jsbsim_groups:
            jsbsim_hz = float(nonlinear[0][1]["env"]["rate_hz"])
            for trained, scored, runs in ((lti, "jsbsim", linear),
                                          ("jsbsim", lti, nonlinear)):
                rate_of = {lti: lti_rate, "jsbsim": jsbsim_hz}
                home = [r for d, c in runs for r in fly(d, c, trained, rate_of[trained])]
                away = [r for d, c in runs for r in fly(d, c, scored, rate_of[scored])]
                rows.append({"vt_fps": vt, "h_ft": h, "agent": agent, "safety": safety,
                             "episodes": episodes, "preset": preset, "rate_hz": rate,
                             "trained_on": trained, "scored_on": scored, "seeds": len(runs),
                             **_score(home, "home"), **_score(away, "away")})
    return rows


def merge_transfer(earlier: Sequence[Mapping[str, Any]],
                   rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """``earlier`` rows with those of the same identity replaced by ``rows``, in order."""
    def named(row: Mapping[str, Any]) -> dict[str, Any]:  # preset and rate written out
        identity = transfer_identity(row)
        return {**row, "preset": identity[5], "rate_hz": identity[6]}

    replaced = {transfer_identity(row) for row in rows}
    kept = [row for row in earlier if transfer_identity(row) not in replaced]
    return sorted(map(named, [*kept, *rows]), key=_transfer_order)


def _transfer_order(row: Mapping[str, Any]) -> tuple:
    """The order :func:`transfer_study` writes rows in.

    Condition, agent, protocol, rate, then trained on the linear model before trained on
    JSBSim.
    """
    vt, h, agent, safety, episodes, preset, rate, trained_on, _ = transfer_identity(row)
    return (vt, h, agent, safety, episodes, preset, rate or 0.0, trained_on == "jsbsim")


def _protocol(row: Mapping[str, Any]) -> str:
    """A transfer row's protocol as the leaderboard titles it: episodes, preset, JSBSim rate."""
    _, _, _, _, episodes, preset, rate, _, _ = transfer_identity(row)
    return (f"{episodes}" + ("" if preset == DEFAULT_PRESET else f", preset {preset}")
            + ("" if rate is None else f", JSBSim at {rate:g} Hz"))


def transfer_markdown(rows: Sequence[Mapping[str, Any]]) -> str:
    """The transfer table: each agent on its training model and on the other one."""
    lines = ["| condition | agent | safety | episodes | trained on → scored on | seeds | "
             "q RMSE home → away (deg/s) | cost/episode home → away | "
             "failure rate home → away |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['vt_fps']:g} ft/s @ {r['h_ft']:g} ft | {r['agent']} | {r['safety']} | "
            f"{_protocol(r)} | {r['trained_on']} → {r['scored_on']} | {r['seeds']} | "
            f"{r['q_rmse_home_deg_s']:.3f} → {r['q_rmse_away_deg_s']:.3f} | "
            f"{r['cost_home_per_episode']:.1f} → {r['cost_away_per_episode']:.1f} | "
            f"{r['failure_rate_home']:.2f} → {r['failure_rate_away']:.2f} |")
    return "\n".join(lines)


#: The numbers of a transfer row beyond those the leaderboard checks (:func:`read_transfer`).
_REPORTED = ("seeds", "h_rmse_home_ft", "h_rmse_away_ft", "cost_home_per_episode",
             "cost_away_per_episode", "failure_rate_home", "failure_rate_away")


def _earlier_command(report: Path) -> list[str]:
    """The command a study of an earlier version names in its ``transfer.md``, if any.

    Those studies kept no command list in ``transfer.json``; their report said how to
    regenerate them.
    """
    try:
        found = re.search(r"Regenerate with `([^`]+)`", report.read_text())
    except OSError:
        return []
    return [found.group(1)] if found else []


def cmd_transfer(args: argparse.Namespace, console: Console) -> int:
    """Run the transfer study over the store and write its report.

    ``--update`` keeps the rows of the study already in ``--out`` that this store does not
    make again, so that a store holding only new runs adds their rows; the commands that
    wrote the study are kept with it.
    """
    from scenarios.report.leaderboard.aggregate import read_transfer

    root = Path(args.results)
    if not root.is_dir():
        raise UserError(f"results store {str(root)!r} does not exist: run scenarios first")
    out = Path(args.out) if args.out else default_report_dir(root) / "fidelity"
    earlier: list[dict[str, Any]] = []
    commands: list[str] = []
    if args.update:
        if not (out / "transfer.json").is_file():
            raise UserError(f"--update: {str(out / 'transfer.json')!r} does not exist: "
                            "expected the study to add rows to (run without --update first)")
        earlier = read_transfer(out / "transfer.json")
        for i, row in enumerate(earlier):  # what the report prints, beyond what the
            for key in _REPORTED:              # leaderboard reads
                value = row.get(key)
                if not isinstance(value, int | float) or isinstance(value, bool):
                    raise UserError(f"{str(out / 'transfer.json')!r}: rows[{i}].{key} is "
                                    f"{value!r}, expected a number")
        other = {name for row in earlier for name in (row["trained_on"], row["scored_on"])
                 } - {args.lti, "jsbsim"}
        if other:
            raise UserError(f"--update: {str(out / 'transfer.json')!r} pairs jsbsim with "
                            f"{', '.join(sorted(other))}, expected --lti {args.lti}'s study")
        commands = list(store.read_json(out / "transfer.json").get("commands") or
                        _earlier_command(out / "transfer.md"))
    rows = transfer_study(root, args.lti, args.seeds)
    if not rows:
        raise UserError(f"no agent x safety in {str(root)!r} was trained on both {args.lti} "
                        "and jsbsim at the same condition: nothing to transfer")
    rows = merge_transfer(earlier, rows)
    where = f" --out {args.out}" if args.out else ""
    command = (f"flightbench transfer --results {args.results} --lti {args.lti}{where}"
               + (" --update" if args.update else ""))
    commands = [*commands, command] if args.update else [command]
    out.mkdir(parents=True, exist_ok=True)
    written = "; then ".join(f"`{c}`" for c in commands)
    text = (f"# Policy transfer: {args.lti} ↔ jsbsim\n\nWritten by {written}. Greedy "
            "evaluation, shield off, each agent's own evaluation seeds; home = the model it "
            "was trained on. Episodes name the protocol (a preset other than the default and "
            "a JSBSim rate other than 120 Hz are named beside them); a policy trained on the "
            "linear model is flown on JSBSim at the rate of the runs trained there.\n\n"
            + transfer_markdown(rows) + "\n")
    store.write_json(out / "transfer.json", {"rows": rows, "commands": commands})

    def write_report(fh: IO[bytes]) -> None:
        fh.write(text.encode())

    atomic_write(out / "transfer.md", write_report)
    console.print(Markdown(text))
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``flightbench baseline`` and ``flightbench transfer``."""
    base = subparsers.add_parser("baseline", help="store the reference rows (hold-trim, random, "
                                 "LQR, MPC, oracle)")
    base.add_argument("--results", default="results/runs", help="results store to write")
    base.add_argument("--backends", nargs="+", default=list(BACKENDS), choices=BACKENDS)
    base.add_argument("--vt", nargs="+", type=float, default=[900.0, 500.0])
    base.add_argument("--h", nargs="+", type=float, default=[20000.0, 10000.0])
    base.add_argument("--seeds", nargs="+", type=int, default=list(DEFAULT_SEEDS))
    base.add_argument("--references", nargs="+", default=list(REFERENCES), metavar="NAME",
                      help=f"reference rows to run, some of {', '.join(REFERENCES)} (default: "
                      "all)")
    base.add_argument("--design-on", default="env", choices=DESIGN_MODELS,
                      help="model the LQR gains are designed on: the backend's own linear model "
                      "(env, the committed rows), or the thesis LTI where the thesis has one "
                      "(thesis)")
    base.add_argument("--rate-hz", type=float, default=None, metavar="HZ",
                      help="JSBSim integration rate of the jsbsim rows (default: the scenario "
                      "default, 120 Hz), for a table whose learners flew at another rate")
    base.set_defaults(handler=cmd_baseline)

    tr = subparsers.add_parser("transfer", help="score stored agents on the other model")
    tr.add_argument("--results", default="results/runs", help="results store to read")
    tr.add_argument("--lti", default="lti-thesis", choices=LTI_BACKENDS)
    tr.add_argument("--seeds", nargs="+", type=int, default=None,
                    help="evaluation seeds (default: each run's own)")
    tr.add_argument("--out", default=None,
                    help="folder for transfer.md/.json (default: reports/fidelity beside the "
                    "store, e.g. results/reports/fidelity; the committed study: --out "
                    "results/fidelity)")
    tr.add_argument("--update", action="store_true",
                    help="keep the rows of the study in --out that this store does not make "
                    "again (add a store's new runs to the committed study)")
    tr.set_defaults(handler=cmd_transfer)
