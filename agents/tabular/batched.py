"""``B`` independent Q-tables stepping in lock-step, compiled with numba.

Seeds and sensitivity sweeps (SPEC §6) run many small tabular learners; stepping them one
Python call at a time is dominated by interpreter overhead. Here the tables live in one
``(B, S, A)`` float64 array and each kernel loops over the learners in compiled code, reusing
the exact per-step maths of :mod:`agents.tabular.updates` (compiled, not re-written).

Randomness is an input: the caller draws uniforms from a numpy ``Generator`` and passes them
in, so a batch is reproducible from a seed and the kernels stay pure.

>>> import numpy as np
>>> bt = BatchedTabular(n_learners=3, n_states=4, n_actions=2, alpha=0.5, gamma=0.9)
>>> s = np.zeros(3, np.int64)
>>> a = bt.select(s, epsilon=np.full(3, 0.1), rng=np.random.default_rng(0))
>>> bt.update(s, a, np.ones(3), s + 1, a, np.zeros(3, bool))
>>> float(bt.q[np.arange(3), s, a].sum())
1.5
"""

from __future__ import annotations

import numba
import numpy as np

from agents.tabular import updates
from agents.tabular.updates import RULES

__all__ = ["BatchedTabular"]

_td_update = numba.njit(cache=True)(updates.td_update)
_qpf_adjust = numba.njit(cache=True)(updates.qpf_adjust)


@numba.njit(cache=True)
def _greedy(q_row: np.ndarray, u: float) -> int:
    # Ties broken by the uniform u: the floor(u * n_ties)-th maximal action, like
    # policies.greedy_action but with the random number supplied.
    best = q_row.max()
    n_ties = 0
    for x in q_row:
        if x == best:
            n_ties += 1
    pick = min(int(u * n_ties), n_ties - 1)
    for i in range(q_row.shape[0]):
        if q_row[i] == best:
            if pick == 0:
                return i
            pick -= 1
    return 0


@numba.njit(cache=True)
def select_epsilon_greedy(
    q: np.ndarray, s: np.ndarray, epsilon: np.ndarray, uniforms: np.ndarray
) -> np.ndarray:
    """ε-greedy actions of every learner; ``uniforms`` has shape ``(B, 2)``."""
    n_learners, n_actions = q.shape[0], q.shape[2]
    out = np.empty(n_learners, np.int64)
    for b in range(n_learners):
        if uniforms[b, 0] < epsilon[b]:
            out[b] = min(int(uniforms[b, 1] * n_actions), n_actions - 1)
        else:
            out[b] = _greedy(q[b, s[b]], uniforms[b, 1])
    return out


@numba.njit(cache=True)
def update_many(
    q: np.ndarray,
    s: np.ndarray,
    a: np.ndarray,
    r: np.ndarray,
    s_next: np.ndarray,
    a_next: np.ndarray,
    terminated: np.ndarray,
    alpha: float,
    gamma: float,
    rule: int,
    k_qpf: float,
    u: np.ndarray,
) -> None:
    """One TD update (then QPF with ``U = u[b]`` when ``k_qpf > 0``) per learner, in place."""
    for b in range(q.shape[0]):
        _td_update(q[b], s[b], a[b], r[b], s_next[b], a_next[b], terminated[b], alpha, gamma, rule)
        if k_qpf > 0.0:
            _qpf_adjust(q[b], s[b], a[b], k_qpf, u[b])


@numba.njit(cache=True)
def step_many(
    q: np.ndarray,
    s: np.ndarray,
    a: np.ndarray,
    r: np.ndarray,
    s_next: np.ndarray,
    terminated: np.ndarray,
    alpha: float,
    gamma: float,
    k_qpf: float,
    u: np.ndarray,
    epsilon: np.ndarray,
    uniforms: np.ndarray,
) -> np.ndarray:
    """Fused Q-learning step: update every learner, then pick its next action from ``s_next``.

    Q-learning chooses from the updated row, as :class:`~agents.tabular.TabularAgent` does.
    """
    n_actions = q.shape[2]
    a_next = np.empty(q.shape[0], np.int64)
    for b in range(q.shape[0]):
        _td_update(q[b], s[b], a[b], r[b], s_next[b], 0, terminated[b], alpha, gamma, 0)
        if k_qpf > 0.0:
            _qpf_adjust(q[b], s[b], a[b], k_qpf, u[b])
        if uniforms[b, 0] < epsilon[b]:
            a_next[b] = min(int(uniforms[b, 1] * n_actions), n_actions - 1)
        else:
            a_next[b] = _greedy(q[b, s_next[b]], uniforms[b, 1])
    return a_next


class BatchedTabular:
    """``B`` tabular learners with one shared set of hyperparameters.

    Attributes:
        q: the tables, shape ``(B, S, A)``, float64, C-contiguous.
    """

    def __init__(
        self,
        n_learners: int,
        n_states: int,
        n_actions: int,
        *,
        alpha: float = 0.9,
        gamma: float = 0.5,
        rule: str = "q-learning",
        k_qpf: float = 0.0,
        q_init: float = 0.0,
    ) -> None:
        for name, value in (
            ("n_learners", n_learners),
            ("n_states", n_states),
            ("n_actions", n_actions),
        ):
            if int(value) != value or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if not 0.0 < alpha <= 1.0:
            raise ValueError(f"alpha must be in (0, 1], got {alpha!r}")
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {gamma!r}")
        if rule not in RULES:
            raise ValueError(f"rule must be one of {tuple(RULES)}, got {rule!r}")
        if not k_qpf >= 0.0:
            raise ValueError(f"k_qpf must be >= 0, got {k_qpf!r}")
        self.q = np.full((n_learners, n_states, n_actions), float(q_init))
        self.alpha, self.gamma, self.rule, self.k_qpf = alpha, gamma, RULES[rule], k_qpf

    def select(self, s: np.ndarray, epsilon: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """ε-greedy action of each learner in its state ``s[b]``."""
        uniforms = rng.random((self.q.shape[0], 2))
        return select_epsilon_greedy(self.q, _ints(s), np.asarray(epsilon, np.float64), uniforms)

    def update(
        self,
        s: np.ndarray,
        a: np.ndarray,
        r: np.ndarray,
        s_next: np.ndarray,
        a_next: np.ndarray,
        terminated: np.ndarray,
        u: np.ndarray | None = None,
    ) -> None:
        """One TD update per learner (``a_next`` is read by SARSA only; ``u`` feeds QPF)."""
        u_arr = np.zeros(self.q.shape[0]) if u is None else np.asarray(u, np.float64)
        update_many(
            self.q,
            _ints(s),
            _ints(a),
            np.asarray(r, np.float64),
            _ints(s_next),
            _ints(a_next),
            np.asarray(terminated, np.bool_),
            self.alpha,
            self.gamma,
            self.rule,
            self.k_qpf,
            u_arr,
        )


def _ints(x: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(x, dtype=np.int64)
