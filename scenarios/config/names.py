"""Names the whole of ``scenarios`` shares, each defined once.

The backends come from :mod:`aircraft` (every model) and :mod:`envs.vector` (the LTI ones,
which the batched env and the lock-step kernels fly); a trim condition's label is
:attr:`aircraft.TrimCondition.slug` (``vt900-h20000``), used in run ids and file names.
"""

from __future__ import annotations

from aircraft import BACKENDS, TrimCondition
from envs.vector import LTI_BACKENDS

__all__ = [
    "AGENT_KINDS",
    "BACKENDS",
    "EXECUTORS",
    "JSBSIM_BACKENDS",
    "LOCKSTEP_BACKENDS",
    "LTI_BACKENDS",
    "NOMINAL",
    "THESIS_CONDITIONS",
    "condition_slug",
]

#: Agent families of a scenario's ``agents[].kind`` (the reference rows are ``reference``).
AGENT_KINDS = ("tabular", "dqn", "sac", "lqr", "reference", "external", "sb3")
#: Executors of :mod:`scenarios.run.executors`: the local process pool and Ray.
EXECUTORS = ("local", "ray")
#: Backends that need a JSBSim trim before a run (the nonlinear model and its linearisation).
JSBSIM_BACKENDS = ("jsbsim", "lti-jsbsim")
#: Backends whose tabular runs train on the fused lock-step kernel instead of the env stack.
LOCKSTEP_BACKENDS = LTI_BACKENDS
#: The two conditions the thesis published models for: nominal and validation.
THESIS_CONDITIONS = (TrimCondition(900.0, 20000.0), TrimCondition(500.0, 10000.0))
#: The thesis's nominal condition.
NOMINAL = THESIS_CONDITIONS[0]


def condition_slug(vt_fps: float, h_ft: float) -> str:
    """A trim condition's label in run ids and file names.

    >>> condition_slug(900.0, 20000.0)
    'vt900-h20000'
    """
    return TrimCondition(vt_fps, h_ft).slug
