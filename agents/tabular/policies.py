"""Action selection over one row of a Q-table: ε-greedy, greedy and the APF softmax forms.

The two softmax forms of the thesis (eq. 4-1 "softmax1" and eqs. 18/4-2 "softmax2") differ only
in whether the temperature also scales the potential. With SPEC §5's sign (``U >= 0`` is danger,
every integration subtracts):

- softmax1: ``p(a|s) ∝ exp((Q(s, a) - k U_a) / τ)``
- softmax2: ``p(a|s) ∝ exp(Q(s, a) / τ - k U_a)``

``U_a`` is the field after action ``a`` (``info["apf_per_action"]``). A field that is the same
for every action cancels in the normalisation, so only a per-action field changes the policy.

>>> import numpy as np
>>> p = softmax_probabilities(np.array([1.0, 1.0]), tau=1.0, k=1.0, u=np.array([0.0, 1.0]),
...                           form="softmax2")
>>> bool(p[0] > p[1]), float(p.sum())
(True, 1.0)
"""

from __future__ import annotations

import numpy as np

__all__ = ["SOFTMAX_FORMS", "epsilon_greedy", "greedy_action", "softmax_probabilities"]

SOFTMAX_FORMS = ("softmax1", "softmax2")


def greedy_action(q_row: np.ndarray, rng: np.random.Generator | None = None) -> int:
    """An action of highest value; ties are broken uniformly with ``rng``, else toward the centre.

    Random tie-breaking matters while learning: a zero-initialised row would otherwise always
    pick action 0. Evaluation passes ``rng=None`` for a reproducible choice, and then a tie
    goes to the tied action nearest the middle of the action list (the lower one of two): for
    ordered actions such as elevator levels that is the one closest to trim, so a state the
    learner never visited is flown with neutral rather than full control.

    >>> greedy_action(np.zeros(11))
    5
    """
    best = np.flatnonzero(q_row == q_row.max())
    if best.size == 1:
        return int(best[0])
    if rng is None:
        return int(best[np.argmin(np.abs(best - (q_row.shape[0] - 1) / 2.0))])
    return int(rng.choice(best))


def epsilon_greedy(q_row: np.ndarray, epsilon: float, rng: np.random.Generator) -> int:
    """With probability ``epsilon`` a uniform action, otherwise a greedy one."""
    if rng.random() < epsilon:
        return int(rng.integers(q_row.shape[0]))
    return greedy_action(q_row, rng)


def softmax_probabilities(
    q_row: np.ndarray, tau: float, k: float, u: np.ndarray, form: str
) -> np.ndarray:
    """Action probabilities of the APF softmax ``form`` (see the module docstring).

    Args:
        q_row: ``Q(s, ·)``, shape ``(A,)``.
        tau: temperature, > 0.
        k: gain of the potential (the thesis's ``q``), >= 0.
        u: potential after each action, shape ``(A,)``, >= 0.
        form: ``"softmax1"`` or ``"softmax2"``.

    Returns:
        Probabilities, shape ``(A,)``, summing to 1.
    """
    if form == "softmax1":
        logits = (q_row - k * u) / tau
    elif form == "softmax2":
        logits = q_row / tau - k * u
    else:
        raise ValueError(f"form must be one of {SOFTMAX_FORMS}, got {form!r}")
    # Shifting by the max leaves the distribution unchanged and keeps exp() from overflowing.
    z = np.exp(logits - logits.max())
    return z / z.sum()
