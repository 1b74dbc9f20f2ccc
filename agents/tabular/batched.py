"""Numba kernels of the lock-step tabular learners.

Seeds and sensitivity sweeps (SPEC §6) run many small tabular learners; stepping them one
Python call at a time is dominated by interpreter overhead. The kernel here runs whole
episodes of one learner in compiled code. It owns only the agent's half of a step (choose an
action, learn) and reuses the per-step maths of :mod:`agents.tabular.updates`; the env's half
(observe, fly the LTI step, score, publish the field, shape, shield, discretise) is inlined
from :mod:`envs.fused` and :func:`aircraft.lti.lti_step`, the functions the Gymnasium envs
and wrappers call, so each formula exists once. The agent's pieces (greedy choice with
numpy's tie-break stream, softmax sampling, the TD step, the shield-aware action) serve the
finite-MDP kernel of :mod:`agents.tabular.mdp_lockstep` too.

Parameters travel as :class:`~typing.NamedTuple` packs, which numba passes to compiled code
as plain structs: :class:`LearnerParams` (built by :mod:`agents.tabular.lockstep_base`),
the stack's :class:`~envs.wrappers.stack.StackParams`, field and bins
(:meth:`envs.wrappers.stack.WrapperStack.packed`), the physics of
:meth:`envs.vector.BatchedLTIVectorEnv.packed_physics`.

Randomness comes from numpy ``Generator`` objects passed in; numba draws the same streams
as numpy, so a learner is reproducible from its seed and equals the Gymnasium path.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

from agents.tabular import updates
from aircraft.lti import lti_step
from aircraft.state import N_STATES
from envs import fused
from envs.vector import PackedPhysics
from envs.wrappers.stack import StackParams

__all__ = [
    "N_STATS", "STATS", "LearnerParams", "Lookahead", "choose_action", "choose_softmax",
    "finish_step", "learn_step", "needs_field_after", "put_row", "run_learner_episodes",
    "sample_softmax", "shaped_reward", "shield_alarmed", "shield_on",
]

# Inlined at numba's level: a compiled call that passes arrays pays for reference counting on
# each of them, which costs more than the arithmetic of a step.
_inline = numba.njit(cache=True, inline="always")
_qpf_adjust = _inline(updates.qpf_adjust)
_subtract = _inline(updates.subtract)

# Codes of the packed parameters (see agents.tabular.lockstep_base).
POLICY_EPSILON_GREEDY, POLICY_GREEDY, POLICY_BACKTRACKING, POLICY_SOFTMAX1, POLICY_SOFTMAX2 = (
    0, 1, 2, 3, 4,
)
QPF_OFF, QPF_CURRENT, QPF_NEXT = 0, 1, 2


class LearnerParams(NamedTuple):
    """One learner's :class:`~agents.tabular.TabularConfig` as codes and numbers."""

    alpha: float
    gamma: float
    tau: float
    k_softmax: float
    k_qpf: float
    rule: int
    """:data:`agents.tabular.updates.RULES` code."""
    policy: int
    """``POLICY_*`` code (the index in :data:`agents.tabular.POLICIES`)."""
    qpf: int
    """``QPF_*`` code."""
    penalty_target: int
    """0: the proposed action, 1: the previous state-action pair."""
    learn_in_greedy: bool


class Lookahead(NamedTuple):
    """The altitude row of the look-ahead model the softmax policies read (AltitudePredictor)."""

    a_row: np.ndarray
    b_h: float


# --------------------------------------------------------------------------- agent steps

@_inline
def _row_max(q: np.ndarray, s: int) -> float:
    # q[s].max() is a generic out-of-line reduction, ~35 ns on 11 entries; this loop ~5 ns.
    # Rows are read as q[s, i] rather than through a q[s] view, which would be reference
    # counted (an atomic operation) on every use.
    best = q[s, 0]
    for i in range(1, q.shape[1]):
        if q[s, i] > best:
            best = q[s, i]
    return best


@_inline
def _td_step(q: np.ndarray, s: int, a: int, r: float, s_next: int, a_next: int,
             terminated: bool, alpha: float, gamma: float, rule: int) -> None:
    """updates.td_update with the same arithmetic, but the row maximum taken by a loop."""
    if terminated:
        bootstrap = 0.0
    elif rule == updates.SARSA:
        bootstrap = q[s_next, a_next]
    else:
        bootstrap = _row_max(q, s_next)
    delta = r + gamma * bootstrap - q[s, a]
    q[s, a] += alpha * delta


@_inline
def learn_step(q: np.ndarray, learner: LearnerParams, s: int, a: int, executed: int, r: float,
               s_next: int, a_next: int, terminated: bool, u_cur: float, u_next: float,
               intervened: bool, penalty: float, prev_s: int, prev_a: int) -> None:
    """TabularAgent's learning after one step.

    TD on the executed action, then QPF, then the shield's penalty on the proposed action
    (``penalty_target`` 0) or on the previous state-action pair (1).
    """
    _td_step(q, s, executed, r, s_next, a_next, terminated, learner.alpha, learner.gamma,
             learner.rule)
    if learner.qpf == QPF_CURRENT:
        _qpf_adjust(q, s, executed, learner.k_qpf, u_cur)
    elif learner.qpf == QPF_NEXT:
        _qpf_adjust(q, s, executed, learner.k_qpf, u_next)
    if intervened:
        if learner.penalty_target == 0:
            _subtract(q, s, a, penalty)
        elif prev_s >= 0:
            _subtract(q, prev_s, prev_a, penalty)


@_inline
def _greedy_rng(q: np.ndarray, s: int, rng: np.random.Generator) -> int:
    # policies.greedy_action on row s: first maximum if unique, else rng.choice of the maxima,
    # which is one rng.integers(0, n_ties) draw (the same stream under numba as under numpy).
    # Both scans are written without data-dependent branches: ties are common (unvisited
    # actions share q_init), so a branch on "is this entry a maximum" mispredicts.
    best = _row_max(q, s)
    n_ties = 0
    first = 0
    for i in range(q.shape[1] - 1, -1, -1):
        is_max = q[s, i] == best
        n_ties += is_max
        first = i if is_max else first
    if n_ties == 1:
        return first
    pick = fused.bounded(rng, n_ties)
    seen = 0
    chosen = first
    for i in range(q.shape[1]):
        is_max = q[s, i] == best
        chosen = i if (is_max and seen == pick) else chosen
        seen += is_max
    return chosen


@_inline
def sample_softmax(q: np.ndarray, s: int, u_after: np.ndarray, softmax1: bool, tau: float,
                   k_soft: float, rng: np.random.Generator, scratch: np.ndarray) -> int:
    """policies.softmax_probabilities + Generator.choice on row ``s``.

    ``u_after`` is the field after each action; it may be ``scratch`` itself, since entry
    ``i`` is read before it is overwritten.
    """
    n = q.shape[1]
    top = -np.inf
    for i in range(n):
        u_a = u_after[i] if k_soft > 0.0 else 0.0
        if softmax1:
            scratch[i] = (q[s, i] - k_soft * u_a) / tau
        else:
            scratch[i] = q[s, i] / tau - k_soft * u_a
        top = max(top, scratch[i])
    total = 0.0
    for i in range(n):
        scratch[i] = np.exp(scratch[i] - top)
        total += scratch[i]
    # Generator.choice(n, p=p): cumulative sum normalised by its last entry, one uniform,
    # searchsorted(side="right").
    acc = 0.0
    for i in range(n):
        acc += scratch[i] / total
        scratch[i] = acc
    u = rng.random()
    for i in range(n):
        if u < scratch[i] / scratch[n - 1]:
            return i
    return n - 1


@_inline
def choose_action(q: np.ndarray, s: int, greedy: bool, eps: float, learner: LearnerParams,
                  u_here: float, rng: np.random.Generator) -> int:
    """TabularAgent._select in state ``s`` for the greedy and ε policies; -1 for softmax.

    ``u_here`` is the field in ``s`` (the backtracking policy halves ε where it is present).
    A softmax policy needs the field after each action, which the caller knows how to get:
    it then calls :func:`choose_softmax`.
    """
    policy = learner.policy
    if greedy or policy == POLICY_GREEDY:
        return _greedy_rng(q, s, rng)
    if policy == POLICY_EPSILON_GREEDY or policy == POLICY_BACKTRACKING:
        if policy == POLICY_BACKTRACKING and u_here > 0.0:
            eps *= 0.5
        if rng.random() < eps:
            return fused.bounded(rng, q.shape[1])
        return _greedy_rng(q, s, rng)
    return -1


@_inline
def choose_softmax(q: np.ndarray, s: int, learner: LearnerParams, u_after: np.ndarray,
                   rng: np.random.Generator, scratch: np.ndarray) -> int:
    """TabularAgent._select in state ``s`` for the softmax policies (see :func:`choose_action`)."""
    return sample_softmax(q, s, u_after, learner.policy == POLICY_SOFTMAX1, learner.tau,
                          learner.k_softmax, rng, scratch)


@_inline
def needs_field_after(learner: LearnerParams, greedy: bool) -> bool:
    """Whether choosing an action reads the field after each action (the softmax policies)."""
    return not greedy and learner.policy >= POLICY_SOFTMAX1


@_inline
def finish_step(q: np.ndarray, learner: LearnerParams, learn: bool, greedy: bool, eps: float,
                s: int, a: int, executed: int, r: float, s_next: int, terminated: bool,
                truncated: bool, u_cur: float, u_next: float, u_after: np.ndarray, u_row: int,
                intervened: bool, penalty: float, prev_s: int, prev_a: int,
                rng: np.random.Generator, scratch: np.ndarray) -> int:
    """TabularAgent's end of a step: the next action and the learning, in the agent's order.

    SARSA bootstraps on the next action, so it is chosen before the update (also on a
    truncation, where it is never executed); Q-learning chooses from the updated row.
    ``u_after[u_row]`` is the field after each action from ``s_next``, read only where
    :func:`needs_field_after`. Returns the next action, ``-1`` when the episode is over.
    """
    a_next = -1
    if learner.rule == updates.SARSA and not terminated:
        a_next = choose_action(q, s_next, greedy, eps, learner, u_next, rng)
        if a_next < 0:
            a_next = choose_softmax(q, s_next, learner, u_after[u_row], rng, scratch)
    if learn:
        learn_step(q, learner, s, a, executed, r, s_next, a_next, terminated, u_cur, u_next,
                   intervened, penalty, prev_s, prev_a)
    if terminated or truncated:
        return -1
    if a_next < 0:
        a_next = choose_action(q, s_next, greedy, eps, learner, u_next, rng)
        if a_next < 0:
            a_next = choose_softmax(q, s_next, learner, u_after[u_row], rng, scratch)
    return a_next


@_inline
def put_row(out: np.ndarray, values: tuple[float, ...]) -> None:
    """Write ``values`` into the row ``out`` (a step of the trace, an episode's statistics)."""
    for i in range(len(values)):
        out[i] = values[i]


# --------------------------------------------------------------------------- env-side steps

@_inline
def shield_on(stack: StackParams, greedy: bool) -> bool:
    """Whether the shield may act in an episode (off in greedy ones unless asked)."""
    return stack.shield and (stack.shield_in_greedy or not greedy)


@_inline
def shield_alarmed(u_cur: float, u_prev: float, has_prev_u: bool, stack: StackParams) -> bool:
    """BacktrackingShield.reason() is not None."""
    return fused.shield_alarm(u_cur, u_prev, has_prev_u, stack.u_high) != fused.REASON_NONE


@_inline
def shaped_reward(r: float, stack: StackParams, u_next: float, u_prev: float,
                  terminated: bool) -> float:
    """RewardShaping.step's reward: the raw reward plus :func:`envs.fused.shaping_term`."""
    if stack.shaping == fused.SHAPING_OFF:
        return r
    return r + fused.shaping_term(stack.shaping, stack.k_shaping, stack.shaping_gamma, u_next,
                                  u_prev, terminated)


# --------------------------------------------------------------------------- fused episodes
#
# The kernel below runs whole episodes of one learner on the pitch-tracking task: discretise,
# act, shield, fly the LTI step, score, publish the field, shape, learn. It does, operation
# for operation and random draw for random draw, what TabularAgent does on
# TableDiscretisation(BacktrackingShield(RewardShaping(PotentialFieldWrapper(F16PitchTrackEnv))))
# so that a learner gives the same Q-table either way (agents.tabular.lockstep packs the
# parameters and documents the one exception, the softmax policies). The driver calls it once
# per learner per chunk of episodes: a learner's table (1.8 MB at 20 000 x 11 float64) then
# stays in the core's cache for a whole episode, which is what makes the two scattered table
# accesses per step cheap; stepping all B learners one step at a time would miss on both.

#: Per-episode statistics written by :func:`run_learner_episodes`, in column order.
STATS = (
    "return", "length", "cost", "interventions", "terminated",
    "sum_abs_q_err", "sum_abs_h_err", "max_abs_h_err",
    "return_raw", "sum_sq_q_err", "sum_sq_h_err",
)
N_STATS = len(STATS)


@_inline
def _observe(x: np.ndarray, step: int, q_ref: np.ndarray, sin_phase: np.ndarray,
             cos_phase: np.ndarray, task: fused.TaskParams, bins: fused.BinTables,
             obs: np.ndarray) -> tuple[float, float, int]:
    """F16PitchTrackEnv's observation at step index ``step``, discretised: errors and state."""
    q_err, h_err = fused.observe(x, q_ref[step], sin_phase[step], cos_phase[step], task, obs)
    return q_err, h_err, fused.encode(obs, bins)


@_inline
def _predicted_fields(x: np.ndarray, a_row: np.ndarray, b_h: float, h_off: float,
                      levels: np.ndarray, field: fused.FieldParams, k_soft: float,
                      out: np.ndarray) -> None:
    """PotentialFieldWrapper's ``apf_per_action``: U after holding each level (look-ahead)."""
    fused.predict_h_err(x, a_row, b_h, h_off, levels, out)
    for i in range(out.shape[0]):
        out[i] = fused.field(out[i], field) if k_soft > 0.0 else 0.0


@_inline
def _act(q: np.ndarray, s: int, greedy: bool, eps: float, learner: LearnerParams, u_here: float,
         x: np.ndarray, a_row: np.ndarray, b_h: float, h_off: float, levels: np.ndarray,
         field: fused.FieldParams, rng: np.random.Generator, scratch: np.ndarray) -> int:
    """TabularAgent._select on the stack, the per-action field predicted where needed."""
    a = choose_action(q, s, greedy, eps, learner, u_here, rng)
    if a >= 0:
        return a
    _predicted_fields(x, a_row, b_h, h_off, levels, field, learner.k_softmax, scratch)
    return choose_softmax(q, s, learner, scratch, rng, scratch)


@numba.njit(cache=True)
def run_learner_episodes(
    q: np.ndarray,
    learner: LearnerParams,
    stack: StackParams,
    physics: PackedPhysics,
    bins: fused.BinTables,
    field: fused.FieldParams,
    look: Lookahead,
    agent_rng: np.random.Generator,
    env_rng: np.random.Generator,
    shield_rng: np.random.Generator,
    eps: np.ndarray,
    greedy: np.ndarray,
    stats: np.ndarray,
    trace: np.ndarray,
) -> None:
    """Run ``len(eps)`` whole episodes of one learner, updating its table ``q`` in place.

    Args:
        q: the learner's table ``(S, A)`` float64.
        learner: the learner's parameters.
        stack: the env-side integrations (shaping, shield).
        physics: the aircraft and the task (:meth:`BatchedLTIVectorEnv.packed_physics`).
        bins: the table discretisation.
        field: the potential field.
        look: the look-ahead model of the softmax policies.
        agent_rng: the agent's generator (as TabularAgent's own).
        env_rng: the generator of the episode starts (as the env's ``np_random``).
        shield_rng: the generator of the shield's random overrides.
        eps: ε per episode (0 where greedy).
        greedy: greedy flag per episode.
        stats: output ``(len(eps), N_STATS)``, columns :data:`STATS`.
        trace: output ``(T, 6)`` of ``[s, proposed, executed, reward, cost, s_next]`` per step
            for the first ``T`` steps (``T = 0``: none).
    """
    levels = physics.levels
    a_row, b_h = look
    task = physics.task
    h_off = task.h_ref_offset
    q_ref, sin_phase, cos_phase = physics.q_ref, physics.sin_phase, physics.cos_phase
    ad, bd = physics.ad, physics.bd
    n_actions = q.shape[1]
    x = np.empty(N_STATES)
    nxt = np.empty(N_STATES)
    obs = np.empty(6)
    scratch = np.empty(n_actions)
    # the predicted field after each action, as the one row finish_step reads
    scratch_rows = scratch.reshape((1, n_actions))
    candidates = np.empty(n_actions, np.int64)
    t_row = 0
    for e in range(eps.shape[0]):
        is_greedy = greedy[e]
        ep_eps = eps[e]
        learn = learner.learn_in_greedy or not is_greedy
        shielded = shield_on(stack, is_greedy)
        fused.draw_start(env_rng, physics.init_widths, x)
        step = 0
        q_err, h_err, s = _observe(x, 0, q_ref, sin_phase, cos_phase, task, bins, obs)
        u_cur = fused.field(h_err, field)
        u_prev = 0.0
        has_prev_u = False
        u_shape_prev = u_cur
        a = _act(q, s, is_greedy, ep_eps, learner, u_cur, x, a_row, b_h, h_off, levels,
                 field, agent_rng, scratch)
        prev_s, prev_a = -1, -1
        ret = 0.0
        cost_sum = 0.0
        n_int = 0
        sum_q = 0.0
        sum_h = 0.0
        max_h = 0.0
        ret_raw = 0.0
        sum_q2 = 0.0
        sum_h2 = 0.0
        terminated = False
        while True:
            # shield: decide on the state before the step
            executed = a
            if shielded and shield_alarmed(u_cur, u_prev, has_prev_u, stack):
                n_c = fused.recovery_candidates_toward(a, h_err, levels, candidates)
                executed = fused.pick_recovery(a, candidates, n_c, levels, stack.override,
                                               shield_rng)
            intervened = executed != a
            # fly, observe, score
            lti_step(x, ad, bd, levels[executed], nxt)
            for i in range(N_STATES):
                x[i] = nxt[i]
            step += 1
            q_err, h_err, s_next = _observe(x, step, q_ref, sin_phase, cos_phase, task, bins,
                                         obs)
            h_abs = abs(h_err)
            # leaving the envelope terminates, charged for the steps left (envs.task)
            r, c, terminated = fused.score(x, q_err, h_err, physics.max_steps - step, task)
            ret_raw += r
            truncated = step >= physics.max_steps and not terminated
            u_next = fused.field(h_err, field)
            r = shaped_reward(r, stack, u_next, u_shape_prev, terminated)
            u_shape_prev = u_next
            # episode statistics
            ret += r
            cost_sum += c
            n_int += 1 if intervened else 0
            sum_q += abs(q_err)
            sum_h += h_abs
            sum_q2 += q_err * q_err
            sum_h2 += h_err * h_err
            max_h = max(max_h, h_abs)
            if t_row < trace.shape[0]:
                put_row(trace[t_row], (float(s), float(a), float(executed), r, c, float(s_next)))
                t_row += 1
            # choose the next action, learn
            if needs_field_after(learner, is_greedy):
                _predicted_fields(x, a_row, b_h, h_off, levels, field, learner.k_softmax,
                                  scratch)
            a_next = finish_step(q, learner, learn, is_greedy, ep_eps, s, a, executed, r, s_next,
                                 terminated, truncated, u_cur, u_next, scratch_rows, 0,
                                 intervened, stack.penalty, prev_s, prev_a, agent_rng, scratch)
            if a_next < 0:
                break
            prev_s, prev_a = s, executed
            u_prev, has_prev_u = u_cur, True
            s, a, u_cur = s_next, a_next, u_next
        put_row(stats[e], (ret, float(step), cost_sum, float(n_int),
                           1.0 if terminated else 0.0, sum_q, sum_h, max_h, ret_raw, sum_q2,
                           sum_h2))
