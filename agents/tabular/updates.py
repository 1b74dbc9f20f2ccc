"""The per-step maths of the tabular learners, as small pure functions over a Q array.

Every function takes the table ``q`` (shape ``(S, A)``, float64) and integer indices, mutates
``q`` in place and touches nothing else, so a batched learner can compile the same functions
with numba and call them for ``B`` tables in lock-step (see :mod:`agents.tabular.batched`).
Rules are integer codes rather than strings for the same reason.
"""

from __future__ import annotations

import numpy as np

__all__ = ["Q_LEARNING", "RULES", "SARSA", "qpf_adjust", "subtract", "td_update"]

Q_LEARNING = 0
"""Off-policy target ``r + γ max_b Q(s', b)`` (thesis eq. 3-3)."""
SARSA = 1
"""On-policy target ``r + γ Q(s', a')`` with ``a'`` the next action (thesis Algorithm 1)."""
RULES = {"q-learning": Q_LEARNING, "sarsa": SARSA}


def td_update(
    q: np.ndarray,
    s: int,
    a: int,
    r: float,
    s_next: int,
    a_next: int,
    terminated: bool,
    alpha: float,
    gamma: float,
    rule: int,
) -> float:
    """Move ``Q(s, a)`` a step ``alpha`` towards its TD target and return the TD error.

    A terminal ``s_next`` has value 0, so nothing is bootstrapped from it. A truncated episode
    (time limit) is not terminal and still bootstraps; ``a_next`` is only read by SARSA.
    """
    if terminated:
        bootstrap = 0.0
    elif rule == SARSA:
        bootstrap = q[s_next, a_next]
    else:
        bootstrap = q[s_next].max()
    delta = r + gamma * bootstrap - q[s, a]
    q[s, a] += alpha * delta
    return delta


def qpf_adjust(q: np.ndarray, s: int, a: int, k_qpf: float, u: float) -> None:
    """QPF (thesis eqs. 16 and 3-4 with SPEC §5's sign): ``Q(s, a) -= k_qpf * U``.

    Applied right after :func:`td_update`, so the field pulls the freshly updated entry down in
    proportion to the danger ``U >= 0``.
    """
    q[s, a] -= k_qpf * u


def subtract(q: np.ndarray, s: int, a: int, amount: float) -> None:
    """``Q(s, a) -= amount``: the backtracking penalty on an action the shield had to veto."""
    q[s, a] -= amount
