"""Which difference between the thesis model and JSBSim's linearisation a learner feels.

The fidelity report compares the matrices element by element, but a reviewer wants to know
which of those differences change what a learner ends up doing. This study trains the same
tabular learner (the scenario's pure integration, its task, protocol and seeds) on the thesis
model with one group of its entries replaced by JSBSim's at the same condition, one group at
a time, then on all of them together and on JSBSim's linearisation itself:

``published``         the thesis model as published;
``h row``             the altitude row (kinematic ``Vt (theta - alpha)`` in JSBSim's);
``alpha row``         the angle-of-attack row (lift);
``q row``             the pitch-rate row (the pitching-moment derivatives);
``B``                 the elevator column (control power);
``all four``          every group above at once;
``jsbsim``            JSBSim's linearisation, airspeed row and couplings included.

Learners run in lock-step (:class:`~agents.tabular.lockstep.LockstepTabular`), a few seconds
per variant, so the study is part of ``flightbench fidelity``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from agents.schedule import Schedule
from agents.tabular import TabularConfig
from agents.tabular.lockstep import LockstepTabular
from aircraft import LTIModel, StateIndex, TrimCondition
from envs import BatchedLTIVectorEnv
from envs.task import TaskConfig
from envs.wrappers import WrapperStack

__all__ = ["DEFAULT_EVAL_SEEDS", "SCENARIOS", "VARIANTS", "AblationRow", "ablation_from_scenario",
           "model_variants", "run_ablation", "scenario_task_and_seeds"]

#: The groups of entries swapped, as (label, rows of A to take from JSBSim, take B).
_GROUPS: tuple[tuple[str, tuple[int, ...], bool], ...] = (
    ("h row", (StateIndex.H,), False),
    ("alpha row", (StateIndex.ALPHA,), False),
    ("q row", (StateIndex.Q,), False),
    ("B", (), True),
)
#: Every variant, in report order.
VARIANTS = ("published", *(g[0] for g in _GROUPS), "all four", "jsbsim")


@dataclass(frozen=True)
class AblationRow:
    """One variant's learner, over the seeds: means and seed ranges of the final greedy phase.

    Attributes:
        variant: one of :data:`VARIANTS`.
        q_rmse: mean over seeds of the final greedy episodes' pitch-rate RMSE, deg/s.
        q_rmse_range: lowest and highest seed's value.
        h_rmse: the same for the altitude RMSE, ft.
        cost: mean cost per final greedy episode: steps outside the safe band, with the
            steps an envelope exit ends charged as outside (:mod:`envs.task`).
        seeds: how many seeds.
    """

    variant: str
    q_rmse: float
    q_rmse_range: tuple[float, float]
    h_rmse: float
    cost: float
    seeds: int

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {"variant": self.variant, "q_rmse_deg_s": self.q_rmse,
                "q_rmse_range": list(self.q_rmse_range), "h_rmse_ft": self.h_rmse,
                "cost": self.cost, "seeds": self.seeds}


def model_variants(thesis: LTIModel, jsbsim: LTIModel) -> dict[str, LTIModel]:
    """The models of :data:`VARIANTS`, built from the two linear models."""
    def swap(label: str, rows: Sequence[int], take_b: bool) -> LTIModel:
        A, B = np.array(thesis.A, float), np.array(thesis.B, float)
        for row in rows:
            A[row] = jsbsim.A[row]
        if take_b:
            B = np.array(jsbsim.B, float)
        return thesis.with_matrices(A, B, name=f"{thesis.name} with JSBSim's {label}")

    variants = {"published": thesis}
    for label, rows, take_b in _GROUPS:
        variants[label] = swap(label, rows, take_b)
    every_row = tuple(row for _, rows, _ in _GROUPS for row in rows)
    variants["all four"] = swap("h, alpha and q rows and B", every_row, True)
    variants["jsbsim"] = jsbsim
    return variants


def run_ablation(
    condition: TrimCondition,
    models: dict[str, LTIModel],
    task: TaskConfig,
    config: TabularConfig,
    stack: WrapperStack,
    schedule: Schedule,
    seeds: Sequence[int],
) -> list[AblationRow]:
    """Train ``len(seeds)`` learners on each model; one row per model, in ``models`` order.

    The final greedy phase is the schedule's last run of greedy episodes (``greedy_last``).
    """
    if schedule.greedy_last < 1:
        raise ValueError("the ablation scores the final greedy episodes: expected a schedule "
                         f"with greedy_last >= 1, got {schedule.greedy_last!r}")
    rows = []
    final = slice(-schedule.greedy_last, None)
    for variant, model in models.items():
        env = BatchedLTIVectorEnv(1, backend="lti-thesis", vt_fps=condition.vt_fps,
                                  h_ft=condition.h_ft, task=task, model=model)
        learners = LockstepTabular(env, config, seeds=list(seeds), stack=stack)
        history = learners.train(schedule)
        per_seed_q = history.q_rmse[:, final].mean(axis=1)
        rows.append(AblationRow(
            variant, float(per_seed_q.mean()), (float(per_seed_q.min()), float(per_seed_q.max())),
            float(history.h_rmse[:, final].mean()), float(history.cost[:, final].mean()),
            len(seeds),
        ))
    return rows


#: The scenario each thesis condition's ablation takes its learner, task and protocol from.
SCENARIOS = {(900.0, 20000.0): "scenarios/thesis-nominal-tabular.yaml",
             (500.0, 10000.0): "scenarios/thesis-validation-tabular.yaml"}


def ablation_from_scenario(path: str, condition: TrimCondition, thesis: LTIModel,
                           jsbsim: LTIModel) -> dict[str, Any]:
    """The study with the pure tabular learner of the scenario at ``path``, JSON-ready.

    The scenario's first tabular agent under the ``pure`` integration, its task (preset
    resolved), its protocol and its training seeds.

    Raises:
        UserError: the scenario has no tabular agent.
    """
    from scenarios.config.integrations import integration
    from scenarios.config.schema import load_scenario
    from scenarios.errors import UserError

    scenario = load_scenario(path)
    agent = next((a for a in scenario.agents if a.kind == "tabular"), None)
    if agent is None:
        raise UserError(f"{path}: the model ablation needs a tabular agent; the scenario has "
                        f"{[a.kind for a in scenario.agents]}")
    params, stack = integration("pure", scenario, agent)
    schedule = Schedule(**scenario.schedule_kwargs())
    seeds = list(scenario.protocol.train_seeds)
    rows = run_ablation(condition, model_variants(thesis, jsbsim), scenario.task_config(),
                        TabularConfig.from_dict(params), stack, schedule, seeds)
    return {"scenario": path, "agent": agent.name, "episodes": schedule.n_episodes,
            "greedy_last": schedule.greedy_last, "seeds": seeds,
            "rows": [row.as_dict() for row in rows]}


#: Evaluation seeds where no scenario gives them (the thesis scenarios' own).
DEFAULT_EVAL_SEEDS = tuple(range(10000, 10010))


def scenario_task_and_seeds(path: str | None) -> tuple[TaskConfig, list[int]]:
    """The task (preset resolved) and evaluation seeds of a scenario; defaults without one."""
    if path is None:
        return TaskConfig(), list(DEFAULT_EVAL_SEEDS)
    from scenarios.config.schema import load_scenario

    scenario = load_scenario(path)
    return scenario.task_config(), list(scenario.protocol.eval_seeds)
