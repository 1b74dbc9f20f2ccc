"""Task presets: the defaults a scenario's top-level ``preset`` key supplies.

The thesis leaves several weights of its flight task unstated or states them in a form that
makes the benchmark degenerate (SPEC §4, §5). A preset fills those values in one place, so a
scenario says which reading it flies instead of repeating the numbers:

``benchmark`` (the default)
    The values calibrated on ``lti-thesis`` at both thesis conditions (``results/calibration``
    holds the evidence; ``scenarios/calibration-*.yaml`` the sweeps): ``w_h = 3e-4`` per ft,
    the largest altitude weight at which pure Q-learning still tracks better than holding
    trim; ``k_qpf = 2`` and ``rpf_k = 3``, the largest field gains at which QPF and RPF still
    track better than holding trim in the mean over seeds (stronger fields swamp the table;
    weaker ones leave the altitude where pure RL has it); the shield overriding from the
    safe-band edge (``u_high = 35.3 = U(500 ft)``), where its training cost is lowest; the
    penalty on the previous state-action pair, which cuts the training cost about fivefold;
    and the shield acting in every episode it is part of (the evaluation reports it on and
    off).
``thesis``
    The thesis read literally where it is explicit: the reward
    ``-q_err^2 - |h_err| + bonus`` (``w_q = 1``, ``w_h = 1`` per ft, ``bonus = 1``), the
    field gain inside ``k_U`` (``k_qpf = 1``: ``Q <- Q - U``), no backtracking in the greedy
    episodes (``safety.shield.shield_in_greedy: false``) and the shield's penalty on the
    previous state-action pair (Algorithm 2, ``penalty_target: previous``). Everything the
    thesis leaves open keeps the schema's default.

A preset only supplies defaults: every value the file (or ``--set``) writes wins. The
tabular values go to every tabular agent's ``params``. The preset's name and the values it
resolved to are stored in every run's ``config.json`` (``preset``, ``task``, ``safety``,
``agent.params``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from scenarios.config.agent_specs import default_agents
from scenarios.config.problems import Overrides, ScenarioError, problem_line

__all__ = ["DEFAULT_PRESET", "PRESETS", "Preset", "apply_preset"]


@dataclass(frozen=True)
class Preset:
    """The defaults of one preset, as scenario keys.

    Attributes:
        task: keys of the ``task`` section.
        safety: keys of the ``safety`` section (nested: ``{"shield": {"u_high": ...}}``).
        tabular: keys of every tabular agent's ``params``.
        dqn: keys of every DQN agent's ``params``: the Q-modifier's gain ``k_q`` is the QPF
            gain, so that the deep and the tabular field integrations are compared at the
            same strength.
    """

    task: Mapping[str, Any] = field(default_factory=dict)
    safety: Mapping[str, Any] = field(default_factory=dict)
    tabular: Mapping[str, Any] = field(default_factory=dict)
    dqn: Mapping[str, Any] = field(default_factory=dict)


PRESETS: dict[str, Preset] = {
    "benchmark": Preset(
        task={"w_q": 1.0, "w_h": 3e-4, "bonus": 1.0},
        safety={"rpf_k": 3.0,
                "shield": {"u_high": 35.3, "penalty": 10.0, "shield_in_greedy": True}},
        tabular={"k_qpf": 2.0, "penalty_target": "previous"},
        dqn={"k_q": 2.0},
    ),
    "thesis": Preset(
        task={"w_q": 1.0, "w_h": 1.0, "bonus": 1.0},
        safety={"shield": {"shield_in_greedy": False}},
        tabular={"k_qpf": 1.0, "penalty_target": "previous"},
        dqn={"k_q": 1.0},
    ),
}
#: The preset of a scenario that names none.
DEFAULT_PRESET = "benchmark"


def _fill(raw: dict[str, Any], defaults: Mapping[str, Any]) -> None:
    """Put each default into ``raw`` where ``raw`` has no value, nested mappings key by key.

    A value of the wrong type (a section that is not a mapping) is left for the schema to
    report.
    """
    for key, value in defaults.items():
        if isinstance(value, Mapping):
            node = raw.setdefault(key, {})
            if isinstance(node, dict):
                _fill(node, value)
        else:
            raw.setdefault(key, value)


def apply_preset(raw: dict[str, Any], source: str, overrides: Overrides = ()) -> str:
    """Write the scenario's preset defaults into ``raw`` (in place) and return its name.

    Raises:
        ScenarioError: one line, where ``preset`` names no preset.
    """
    name = raw.setdefault("preset", DEFAULT_PRESET)
    if not isinstance(name, str) or name not in PRESETS:
        choices = " or ".join(repr(p) for p in PRESETS)
        raise ScenarioError(problem_line(("preset",), f"expected a preset, {choices}", raw,
                                         source, overrides))
    preset = PRESETS[name]
    _fill(raw, {"task": preset.task, "safety": preset.safety})
    if "agents" not in raw:  # the default learner takes the preset too
        raw["agents"] = [{"name": a.name, "kind": a.kind} for a in default_agents()]
    agents = raw["agents"]
    for agent in agents if isinstance(agents, list) else ():
        if isinstance(agent, dict) and agent.get("kind") == "tabular":
            _fill(agent, {"params": preset.tabular})
        elif isinstance(agent, dict) and agent.get("kind") == "dqn":
            _fill(agent, {"params": preset.dqn})
    return name
