"""Non-learning reference rows and the policy-transfer study.

``flightbench baseline``
    Flies the LQR of :mod:`aircraft.control` (designed on the thesis LTI where the thesis has
    a model, else on JSBSim's linearisation) through the same discrete-action env and
    evaluation seeds as the learners, on every backend, and stores one complete run per
    backend x condition (agent ``lqr``, safety ``classical``) in the results store, so the
    leaderboard shows it as the "classical baseline" row.

``flightbench transfer``
    Takes every agent x safety that was trained on a linear backend *and* on ``jsbsim`` at
    the same condition under the same protocol (number of episodes), evaluates each stored
    agent greedily on the other model with its own wrapper stack and evaluation seeds, and
    writes ``results/fidelity/transfer.json`` and
    ``transfer.md``: pitch-rate RMSE, cost per episode and failure rate in each direction,
    next to the same agent scored on the model it was trained on. This is the gap a user
    needs before trusting a policy learned on the linear model.
"""

from __future__ import annotations

import argparse
import time
import zipfile
from collections import defaultdict
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.markdown import Markdown

from agents.base import atomic_write
from aircraft import TrimCondition, UnknownConditionError, thesis_model_for
from aircraft.control import design_lqr
from scenarios.config.names import BACKENDS, LTI_BACKENDS
from scenarios.errors import UserError
from scenarios.results import store
from scenarios.results.provenance import collect
from scenarios.run.configs import build_env
from scenarios.run.episodes import EpisodeRow, EpisodeStats, evaluate

__all__ = ["evaluate_lqr", "register", "transfer_study"]

DEFAULT_SEEDS = tuple(range(10_000, 10_010))


def _design_model(condition: TrimCondition):
    try:
        return thesis_model_for(condition)
    except UnknownConditionError:
        from aircraft.linearise import linearise

        return linearise(condition)


def evaluate_lqr(
    backend: str, condition: TrimCondition, seeds: Sequence[int] = DEFAULT_SEEDS,
) -> list[EpisodeRow]:
    """Evaluation rows of the LQR on ``backend`` at ``condition`` (one per seed)."""
    from envs import F16PitchTrackEnv

    env = EpisodeStats(F16PitchTrackEnv(backend, condition.vt_fps, condition.h_ft))
    base = env.unwrapped
    controller = design_lqr(_design_model(condition), base.task.dt,
                            levels_deg=base.action_levels_deg)

    def policy(obs: Any, info: Mapping[str, Any]) -> int:
        return int(controller.nearest_level(
            controller.command(base.deviation, info["time_s"]))[0])

    return evaluate(env, policy, seeds)


def write_baseline_run(
    root: Path, backend: str, condition: TrimCondition, seeds: Sequence[int],
) -> dict[str, Any]:
    """Store the LQR's evaluation as a complete run the leaderboard reads."""
    grid = {"backend": backend, "vt_fps": condition.vt_fps, "h_ft": condition.h_ft,
            "agent": "lqr", "kind": "classical", "safety": "classical", "seed": 0}
    run_id = f"classical__{backend}__{condition.slug}__lqr__classical__seed0"
    out = root / run_id
    out.mkdir(parents=True, exist_ok=True)
    config = {"format": store.CONFIG_FORMAT, "run_id": run_id, "scenario": "classical",
              "grid": grid, "controller": "aircraft.control.design_lqr, default weights, "
              "snapped to the 11 task levels", "eval_seeds": list(seeds)}
    began = time.perf_counter()
    rows = evaluate_lqr(backend, condition, seeds)
    with store.run_lock(out):  # a second command rewriting the row waits, never interleaves
        (out / store.SUMMARY).unlink(missing_ok=True)
        store.write_json(out / store.CONFIG, config)
        store.write_jsonl(out / store.EVAL, rows)
        summary = {
            "format": store.SUMMARY_FORMAT, "status": "complete", "run_id": run_id,
            "scenario": "classical", "grid": grid, "config": config,
            "seeds": {"train": None, "eval": list(seeds)}, "train": {},
            "eval": {"none": store.aggregate(rows, 500.0)},
            "wall_time_s": time.perf_counter() - began, "train_wall_time_s": None,
            "sha256": store.checksums(out, [store.CONFIG, store.EVAL]),
            "provenance": collect(),
        }
        store.write_json(out / store.SUMMARY, summary)
    return summary


def cmd_baseline(args: argparse.Namespace, console: Console) -> int:
    """Store the classical rows for every requested backend and condition."""
    conditions = [TrimCondition(v, h) for v, h in zip(args.vt, args.h, strict=True)]
    for condition in conditions:
        for backend in args.backends:
            if backend == "lti-thesis":
                try:
                    thesis_model_for(condition)
                except UnknownConditionError:
                    continue  # the thesis has no model there
            summary = write_baseline_run(Path(args.results), backend, condition, args.seeds)
            ev = summary["eval"]["none"]
            console.print(f"{backend:10s} {condition}: q RMSE {ev['mean_q_rmse_deg_s']:.3f} "
                          f"deg/s, h RMSE {ev['mean_h_rmse_ft']:.1f} ft, "
                          f"cost/episode {ev['mean_cost']:.1f}")
    return 0


# ------------------------------------------------------------------------------ transfer
def _evaluate_stored(run_dir: Path, config: Mapping[str, Any], backend: str,
                     seeds: Sequence[int]) -> list[dict[str, Any]]:
    """The stored agent of ``run_dir`` scored greedily on ``backend`` (shield off)."""
    agent = _load_agent(run_dir, config)
    moved = {**config, "grid": {**config["grid"], "backend": backend}}
    # Shield off: the policy alone, as trained.
    return evaluate(build_env(moved), lambda obs, info: agent.act(obs, True, info), seeds,
                    shield_modes=("off",))


def _load_agent(run_dir: Path, config: Mapping[str, Any]) -> Any:
    """The trained agent a run stored (raises on a missing or damaged agent file)."""
    if config["agent"]["kind"] == "tabular":
        from agents.tabular import TabularAgent

        return TabularAgent.load(run_dir / store.AGENT_FILES["tabular"])
    from agents.dqn import DQNAgent

    return DQNAgent.load(run_dir / store.AGENT_FILES["dqn"])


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


def transfer_study(root: Path, lti: str = "lti-thesis",
                   seeds: Sequence[int] | None = None) -> list[dict[str, Any]]:
    """One row per (condition, agent, safety, direction), means over seeds and eval seeds."""
    runs: dict[tuple, dict[str, list[tuple[Path, dict[str, Any]]]]] = defaultdict(
        lambda: defaultdict(list))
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
        episodes = int(config["schedule"]["n_episodes"])  # only like protocols compare
        key = (grid["vt_fps"], grid["h_ft"], grid["agent"], grid["safety"], episodes)
        runs[key][grid["backend"]].append((run_dir, config))
    rows = []
    for (vt, h, agent, safety, episodes), by_backend in sorted(runs.items()):
        if lti not in by_backend or "jsbsim" not in by_backend:
            continue
        for trained, scored in ((lti, "jsbsim"), ("jsbsim", lti)):
            home, away = [], []
            for run_dir, config in by_backend[trained]:
                eval_seeds = seeds or config["eval_seeds"]
                home += _evaluate_stored(run_dir, config, trained, eval_seeds)
                away += _evaluate_stored(run_dir, config, scored, eval_seeds)
            rows.append({"vt_fps": vt, "h_ft": h, "agent": agent, "safety": safety,
                         "episodes": episodes, "trained_on": trained, "scored_on": scored,
                         "seeds": len(by_backend[trained]),
                         **_score(home, "home"), **_score(away, "away")})
    return rows


def transfer_markdown(rows: Sequence[Mapping[str, Any]]) -> str:
    """The transfer table: each agent on its training model and on the other one."""
    lines = ["| condition | agent | safety | episodes | trained on → scored on | seeds | "
             "q RMSE home → away (deg/s) | cost/episode home → away | "
             "failure rate home → away |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['vt_fps']:g} ft/s @ {r['h_ft']:g} ft | {r['agent']} | {r['safety']} | "
            f"{r['episodes']} | {r['trained_on']} → {r['scored_on']} | {r['seeds']} | "
            f"{r['q_rmse_home_deg_s']:.3f} → {r['q_rmse_away_deg_s']:.3f} | "
            f"{r['cost_home_per_episode']:.1f} → {r['cost_away_per_episode']:.1f} | "
            f"{r['failure_rate_home']:.2f} → {r['failure_rate_away']:.2f} |")
    return "\n".join(lines)


def cmd_transfer(args: argparse.Namespace, console: Console) -> int:
    """Run the transfer study over the store and write its report."""
    root = Path(args.results)
    if not root.is_dir():
        raise UserError(f"results store {str(root)!r} does not exist: run scenarios first")
    rows = transfer_study(root, args.lti, args.seeds)
    if not rows:
        raise UserError(f"no agent x safety in {str(root)!r} was trained on both {args.lti} "
                        "and jsbsim at the same condition: nothing to transfer")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    body = transfer_markdown(rows)
    text = (f"# Policy transfer: {args.lti} ↔ jsbsim\n\nRegenerate with `flightbench "
            f"transfer --results {args.results} --lti {args.lti}`. Greedy evaluation, shield "
            "off, each agent's own evaluation seeds; home = the model it was trained on.\n\n"
            + body + "\n")
    store.write_json(out / "transfer.json", {"rows": rows})
    atomic_write(out / "transfer.md", lambda fh: fh.write(text.encode()))
    console.print(Markdown(text))
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``flightbench baseline`` and ``flightbench transfer``."""
    base = subparsers.add_parser("baseline", help="store the LQR reference rows")
    base.add_argument("--results", default="results/runs", help="results store to write")
    base.add_argument("--backends", nargs="+", default=list(BACKENDS), choices=BACKENDS)
    base.add_argument("--vt", nargs="+", type=float, default=[900.0, 500.0])
    base.add_argument("--h", nargs="+", type=float, default=[20000.0, 10000.0])
    base.add_argument("--seeds", nargs="+", type=int, default=list(DEFAULT_SEEDS))
    base.set_defaults(handler=cmd_baseline)

    tr = subparsers.add_parser("transfer", help="score stored agents on the other model")
    tr.add_argument("--results", default="results/runs", help="results store to read")
    tr.add_argument("--lti", default="lti-thesis", choices=LTI_BACKENDS)
    tr.add_argument("--seeds", nargs="+", type=int, default=None,
                    help="evaluation seeds (default: each run's own)")
    tr.add_argument("--out", default="results/fidelity", help="folder for transfer.md/.json")
    tr.set_defaults(handler=cmd_transfer)
