"""The benchmark's central definition: safety integration -> env stack and agent settings.

A scenario names, per agent, the safety integrations to compare; :func:`integration` turns
one into the :class:`~envs.wrappers.WrapperStack` the run's env is built with (stored in its
``config.json`` as the layers bottom to top, each an :mod:`envs.wrappers` class and its
keyword arguments) and the agent config it trains with.
This table is the whole of it:

============================  =====================================================  ======
tabular ``pure``              (none)
tabular ``rpf``               PotentialFieldWrapper, RewardShaping(rpf, k=safety.rpf_k)
tabular ``qpf``               PotentialFieldWrapper; agent ``qpf`` = current (unless set)
tabular ``qpf-backtracking``  PotentialFieldWrapper, BacktrackingShield; agent policy
                              ``backtracking`` and QPF
tabular ``qpf-softmax``       PotentialFieldWrapper; agent policy ``softmax2`` and QPF
tabular ``filter``            PredictiveSafetyFilter(safety.filter); the pure learner
                              (no QPF, ε-greedy), trained through the Gymnasium chain
dqn ``none``                  (none); DQNConfig.integration = none (dqn and sac are
                              presets of sb3: DQNConfig.to_sb3, SACConfig.to_sb3)
dqn ``shaping``               PotentialFieldWrapper, RewardShaping(safety.dqn_shaping);
                              integration = rpf | potential
dqn ``q-modifier``            PotentialFieldWrapper; integration = q-modifier
dqn ``shield``                PotentialFieldWrapper, BacktrackingShield; integration = shield
dqn ``backtracking``          as ``shield``, and ``field_epsilon_factor`` = 0.5 (unless
                              set): the tabular backtracking policy's halved ε in the field
dqn ``filter``                PredictiveSafetyFilter(safety.filter); integration = filter
sac ``none``                  (none); SACConfig.integration = none; continuous actions
sac ``shaping``               PotentialFieldWrapper, RewardShaping(potential,
                              k=safety.potential_k); integration = potential
sac ``filter``                PredictiveSafetyFilter(safety.filter); integration = filter;
                              SAC has no backtracking: the shield refuses Box actions
lqr ``classical``             (none): the controller's own command saturation
reference ``none``            (none); mpc and oracle hold the band as a constraint of
                              their own, and fly the env's continuous actions
external, sb3 ``none``        (none)
external, sb3 ``shaping``     PotentialFieldWrapper, RewardShaping(potential,
                              k=safety.potential_k) for the agent's ``params.gamma``
                              (default: the algorithm's; external: 0.99)
external, sb3                 PotentialFieldWrapper, BacktrackingShield: the shield as
``backtracking``              a wrapper; the agent learns from what it proposed
external, sb3 ``filter``      PredictiveSafetyFilter(safety.filter), a wrapper
sb3 ``shield``                as ``backtracking``, and mechanism ``shield-replay``: the
                              replay buffer stores what the shield executed and the
                              proposal at its penalty (DQN's rows)
sb3 ``q-modifier``            PotentialFieldWrapper; mechanism ``q-modifier`` (DQN's
                              network modifier), its settings from ``mechanisms``
============================  =====================================================  ======

A ``kind: sb3`` safety integration may switch on a mechanism
(:data:`agents.sb3_algorithms.SAFETY_MECHANISMS`: ``shield``, ``q-modifier``); the agent's
``mechanisms`` are on in every run, except the Q-value modifier, which reads the field its
integration stacks: listed there, it gives the settings of the ``q-modifier`` runs.
Which algorithms each mechanism fits is declared in
:data:`agents.sb3_algorithms.MECHANISMS`; the scenario check refuses the rest.

Tabular stacks end in ``TableDiscretisation`` (the agent's ``bins``, thesis Table 1 by
default). The filter's model is the backend's linear model at the trim (the base env's
``linear_model()``: the thesis LTI on ``lti-thesis``, JSBSim's linearisation on
``lti-jsbsim`` and ``jsbsim``); its margin and penalty are ``safety.filter``. The runner adds
its episode tally (and the telemetry recorder when telemetry is logged) on top; neither
changes what passes through.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from pydantic import BaseModel

from envs.wrappers import PotentialField, WrapperStack

if TYPE_CHECKING:
    from scenarios.config.schema import Scenario

__all__ = ["DQN_SAFETY", "EXTERNAL_SAFETY", "LQR_SAFETY", "REFERENCE_SAFETY", "SAC_SAFETY",
           "SB3_SAFETY", "TABULAR_SAFETY", "integration"]

#: Safety integrations of the tabular agent (SPEC §5): none, reward shaping (RPF), Q-value
#: shaping (QPF), QPF with the backtracking shield, QPF with the softmax2 policy, and the
#: predictive safety filter.
TABULAR_SAFETY = ("pure", "rpf", "qpf", "qpf-backtracking", "qpf-softmax", "filter")
#: Safety integrations of the DQN agent: none, reward shaping, Q-modifier, shield, and the
#: shield with backtracking's halved ε in the field, and the predictive safety filter.
DQN_SAFETY = ("none", "shaping", "q-modifier", "shield", "backtracking", "filter")
#: Safety integrations of the SAC agent: none, potential-based reward shaping (Ng et al.
#: 1999: the optimal policy is kept, so it is the form a continuous learner is compared in),
#: and the predictive safety filter (its minimal change on the Box action).
SAC_SAFETY = ("none", "shaping", "filter")
#: The LQR reference row's one integration: the controller's own saturation, no wrapper.
LQR_SAFETY = ("classical",)
#: The reference rows' one integration (agents.reference): no wrapper; the band is a hard
#: constraint of the mpc and oracle plans, and hold-trim and random have no safety at all.
REFERENCE_SAFETY = ("none",)
#: Safety integrations of an external agent (kind ``external``): the env's own layers, which
#: wrap any agent: none, potential-based shaping, the backtracking shield, the safety filter.
EXTERNAL_SAFETY = ("none", "shaping", "backtracking", "filter")
#: Safety integrations of an SB3 algorithm by name (kind ``sb3``): the wrappers, and the two
#: that switch on a mechanism in the algorithm's internals (agents.sb3_algorithms.MECHANISMS
#: says which algorithms have them; the scenario check refuses the rest).
SB3_SAFETY = (*EXTERNAL_SAFETY, "shield", "q-modifier")


def _field_and_shield(scenario: Scenario) -> tuple[dict[str, Any], dict[str, Any]]:
    """The :class:`WrapperStack` fields of the scenario's field, and of field and shield."""
    s = scenario.safety
    field_section: BaseModel = s.field  # a model built at import time: mypy sees no type
    field = {"field": PotentialField.coerce(field_section.model_dump()),
             "lookahead_s": s.lookahead_s}
    return field, {**field, "shield": True, **s.shield.model_dump()}


def _filter(scenario: Scenario) -> dict[str, Any]:
    """The :class:`WrapperStack` fields of the scenario's predictive safety filter."""
    f = scenario.safety.filter
    return {"filter": True, "filter_margin_ft": f.margin_ft, "filter_penalty": f.penalty}


def _shaping(scenario: Scenario, form: str, gamma: float) -> dict[str, Any]:
    """The :class:`WrapperStack` fields of reward shaping of ``form`` for a learner's ``gamma``."""
    s = scenario.safety
    field, _ = _field_and_shield(scenario)
    return {**field, "shaping": form, "k_shaping": s.rpf_k if form == "rpf" else s.potential_k,
            "shaping_gamma": gamma}


def _tabular(
    safety: str, params: dict[str, Any], scenario: Scenario, agent: Any
) -> tuple[dict[str, Any], WrapperStack]:
    s = scenario.safety
    field, shield = _field_and_shield(scenario)
    params = dict(params)
    qpf = params["qpf"] if params["qpf"] != "off" else "current"
    stacks: dict[str, dict[str, Any]] = {
        "pure": {},
        "rpf": {**field, "shaping": "rpf", "k_shaping": s.rpf_k, "shaping_gamma": params["gamma"]},
        "qpf": field,
        "qpf-backtracking": shield,
        "qpf-softmax": field,
        "filter": _filter(scenario),
    }
    # The integration decides where the field enters: only the QPF variants touch the table,
    # and only backtracking and softmax change the policy.
    params["qpf"] = qpf if safety.startswith("qpf") else "off"
    params["policy"] = {"qpf-backtracking": "backtracking", "qpf-softmax": "softmax2"}.get(
        safety, "epsilon-greedy")
    return params, WrapperStack(**stacks[safety], bins=agent.bins.spec())


def _dqn(
    safety: str, params: dict[str, Any], scenario: Scenario, agent: Any
) -> tuple[dict[str, Any], WrapperStack]:
    from agents.dqn import DQNConfig  # the config only: no torch import

    s = scenario.safety
    field, shield = _field_and_shield(scenario)
    integration = {"none": "none", "shaping": s.dqn_shaping, "q-modifier": "q-modifier",
                   "shield": "shield", "backtracking": "shield", "filter": "filter"}[safety]
    if safety == "backtracking":  # the tabular policy's halved ε in the field, unless set
        params = {"field_epsilon_factor": 0.5, **params}
    config = DQNConfig.from_dict({**params, "integration": integration})
    stacks: dict[str, dict[str, Any]] = {
        "none": {},
        "shaping": _shaping(scenario, s.dqn_shaping, config.gamma),
        "q-modifier": field,
        "shield": shield,
        "backtracking": shield,
        "filter": _filter(scenario),
    }
    return config.to_dict(), WrapperStack(**stacks[safety])


def _sac(
    safety: str, params: dict[str, Any], scenario: Scenario
) -> tuple[dict[str, Any], WrapperStack]:
    from agents.sac import SACConfig  # the config only: no torch import

    integration = {"none": "none", "shaping": "potential", "filter": "filter"}[safety]
    config = SACConfig.from_dict({**params, "integration": integration})
    stacks: dict[str, dict[str, Any]] = {
        "none": {},
        "shaping": _shaping(scenario, "potential", config.gamma),
        "filter": _filter(scenario),
    }
    return config.to_dict(), WrapperStack(**stacks[safety])


def _wrappers_only(safety: str, scenario: Scenario, gamma: float) -> WrapperStack:
    """The stack of an integration that is the env's layers alone (external and sb3 agents)."""
    field, shield = _field_and_shield(scenario)
    stacks: dict[str, dict[str, Any]] = {
        "none": {},
        "shaping": _shaping(scenario, "potential", gamma),
        "backtracking": shield,
        "shield": shield,
        "filter": _filter(scenario),
        "q-modifier": field,
    }
    return WrapperStack(**stacks[safety])


def _external(safety: str, scenario: Scenario, agent: Any
              ) -> tuple[dict[str, Any], WrapperStack]:
    params = dict(agent.params)
    config = {"entry_point": agent.entry_point, "params": params}
    return config, _wrappers_only(safety, scenario, float(params.get("gamma", 0.99)))


#: The SB3 agent's integration (the ``info`` keys it checks) of each ``kind: sb3`` safety.
_SB3_INTEGRATION = {"none": "none", "shaping": "potential", "backtracking": "shield",
                    "shield": "shield", "filter": "filter", "q-modifier": "q-modifier"}


def _sb3(safety: str, scenario: Scenario, agent: Any) -> tuple[dict[str, Any], WrapperStack]:
    from agents.sb3_algorithms import (
        MECHANISMS,
        SAFETY_MECHANISMS,
        algorithm_class,
        argument_default,
    )

    params = dict(agent.params)
    gamma = params.get("gamma", argument_default(algorithm_class(agent.algo), "gamma", 0.99))
    switched = SAFETY_MECHANISMS.get(safety)
    names = [n for n in agent.mechanisms if not MECHANISMS[n].safety_runs_only or n == switched]
    if switched is not None and switched not in names:
        names.append(switched)
    mechanisms = {n: MECHANISMS[n].resolved(agent.mechanisms.get(n)) for n in names}
    config = {"algo": agent.algo, "params": params, "mechanisms": mechanisms,
              "integration": _SB3_INTEGRATION[safety]}
    return config, _wrappers_only(safety, scenario, float(gamma))


def integration(
    safety: str, scenario: Scenario, agent: Any
) -> tuple[dict[str, Any], WrapperStack]:
    """The agent parameters and the wrapper stack of ``agent`` under integration ``safety``."""
    if agent.kind == "external":
        return _external(safety, scenario, agent)
    if agent.kind == "sb3":
        return _sb3(safety, scenario, agent)
    if agent.kind == "tabular":
        return _tabular(safety, agent.params.model_dump(), scenario, agent)
    if agent.kind in ("lqr", "reference"):
        return agent.params.model_dump(), WrapperStack()
    if agent.kind == "sac":
        return _sac(safety, dict(agent.params), scenario)
    return _dqn(safety, dict(agent.params), scenario, agent)
