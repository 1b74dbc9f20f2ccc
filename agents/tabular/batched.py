"""Numba kernels of the lock-step tabular learners.

Seeds and sensitivity sweeps (SPEC §6) run many small tabular learners; stepping them one
Python call at a time is dominated by interpreter overhead. The kernel here runs whole
episodes of one learner in compiled code, reusing the per-step maths of
:mod:`agents.tabular.updates` (compiled, not re-written), and its pieces (greedy choice with
numpy's tie-break stream, softmax sampling, bounded draws) serve the finite-MDP kernel of
:mod:`agents.tabular.mdp_lockstep` too.

Randomness comes from numpy ``Generator`` objects passed in; numba draws the same streams
as numpy, so a learner is reproducible from its seed and equals the Gymnasium path.
"""

from __future__ import annotations

import numba
import numpy as np
from numba.np.random.generator_core import next_uint32

from agents.tabular import updates

__all__ = [
    "N_STATS", "STATS", "learn_step", "run_learner_episodes", "sample_softmax",
    "shape_reward", "shield_alarm",
]

# Inlined at numba's level: a compiled call that passes arrays pays for reference counting on
# each of them, which costs more than the arithmetic of a step.
_qpf_adjust = numba.njit(cache=True, inline="always")(updates.qpf_adjust)
_subtract = numba.njit(cache=True, inline="always")(updates.subtract)


# --------------------------------------------------------------------------- fused episodes
#
# The kernel below runs whole episodes of one learner on the pitch-tracking task: discretise,
# act, fly the LTI step, score, publish the field, shield, learn. It mirrors, operation for
# operation and random draw for random draw, what TabularAgent does on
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

# Codes of the packed parameter arrays (see agents.tabular.lockstep).
POLICY_EPSILON_GREEDY, POLICY_GREEDY, POLICY_BACKTRACKING, POLICY_SOFTMAX1, POLICY_SOFTMAX2 = (
    0, 1, 2, 3, 4,
)
QPF_OFF, QPF_CURRENT, QPF_NEXT = 0, 1, 2
SHAPING_OFF, SHAPING_RPF, SHAPING_POTENTIAL = 0, 1, 2
OVERRIDE_RANDOM, OVERRIDE_STRONGEST, OVERRIDE_NEAREST = 0, 1, 2
FIELD_THESIS, FIELD_KHATIB = 0, 1

_RAD2DEG = 180.0 / np.pi


@numba.njit(cache=True, inline="always")
def _field(h_err: float, ff: np.ndarray) -> float:
    # ff = [form, k, rho0, h_safe, d0], the expressions of envs.wrappers.potential
    r = abs(h_err)
    if ff[0] == FIELD_THESIS:
        if r <= ff[2]:
            return 0.0
        return ff[1] * (1.0 / ff[2] - 1.0 / r) ** 2
    d = ff[3] - r
    if d <= 0.0:
        return np.inf
    if d > ff[4]:
        return 0.0
    return ff[1] * (1.0 / d - 1.0 / ff[4]) ** 2


@numba.njit(cache=True, inline="always")
def _bounded(rng: np.random.Generator, n: int) -> int:
    """``rng.integers(0, n)`` for ``1 < n < 2**32``: numpy's 32-bit Lemire rejection draw.

    Numba's own ``Generator.integers`` allocates an array per call (36 ns); this is the
    algorithm numpy uses for that range, on the same bit generator, so the stream is the same
    (tests compare it with numpy's).
    """
    bits = rng.bit_generator
    n_excl = np.uint64(n)
    m = np.uint64(next_uint32(bits)) * n_excl
    leftover = m & np.uint64(0xFFFFFFFF)
    if leftover < n_excl:
        threshold = np.uint64((np.uint32(0xFFFFFFFF) - np.uint32(n - 1)) % np.uint32(n))
        while leftover < threshold:
            m = np.uint64(next_uint32(bits)) * n_excl
            leftover = m & np.uint64(0xFFFFFFFF)
    return np.int64(m >> np.uint64(32))


@numba.njit(cache=True, inline="always")
def _row_max(q: np.ndarray, s: int) -> float:
    # q[s].max() is a generic out-of-line reduction, ~35 ns on 11 entries; this loop ~5 ns.
    # Rows are read as q[s, i] rather than through a q[s] view, which would be reference
    # counted (an atomic operation) on every use.
    best = q[s, 0]
    for i in range(1, q.shape[1]):
        if q[s, i] > best:
            best = q[s, i]
    return best


@numba.njit(cache=True, inline="always")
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


@numba.njit(cache=True, inline="always")
def shield_alarm(u_cur: float, u_prev: float, has_prev_u: bool, u_high: float) -> bool:
    """BacktrackingShield's trigger: the field is high, or present and rising."""
    return u_cur >= u_high or (u_cur > 0.0 and has_prev_u and u_cur > u_prev)


@numba.njit(cache=True, inline="always")
def shape_reward(r: float, shaping: int, k_shape: float, gamma_shape: float, u_next: float,
                 u_prev: float, terminated: bool) -> float:
    """RewardShaping.step: ``r - k U(s')`` (RPF) or ``r + γ Φ(s') - Φ(s)``, ``Φ = -k U``."""
    if shaping == SHAPING_RPF:
        return r + (-k_shape * u_next)
    if shaping == SHAPING_POTENTIAL:
        phi_next = 0.0 if terminated else -k_shape * u_next
        return r + (gamma_shape * phi_next + k_shape * u_prev)
    return r


@numba.njit(cache=True, inline="always")
def learn_step(q: np.ndarray, s: int, a: int, executed: int, r: float, s_next: int,
               a_next: int, terminated: bool, alpha: float, gamma: float, rule: int,
               qpf_mode: int, k_qpf: float, u_cur: float, u_next: float, intervened: bool,
               penalty_target: int, penalty: float, prev_s: int, prev_a: int) -> None:
    """TabularAgent's learning after one step.

    TD on the executed action, then QPF, then the shield's penalty on the proposed action
    (``penalty_target`` 0) or on the previous state-action pair (1).
    """
    _td_step(q, s, executed, r, s_next, a_next, terminated, alpha, gamma, rule)
    if qpf_mode == QPF_CURRENT:
        _qpf_adjust(q, s, executed, k_qpf, u_cur)
    elif qpf_mode == QPF_NEXT:
        _qpf_adjust(q, s, executed, k_qpf, u_next)
    if intervened:
        if penalty_target == 0:
            _subtract(q, s, a, penalty)
        elif prev_s >= 0:
            _subtract(q, prev_s, prev_a, penalty)


@numba.njit(cache=True, inline="always")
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
    pick = _bounded(rng, n_ties)
    seen = 0
    chosen = first
    for i in range(q.shape[1]):
        is_max = q[s, i] == best
        chosen = i if (is_max and seen == pick) else chosen
        seen += is_max
    return chosen


@numba.njit(cache=True, inline="always")
def _select(
    q: np.ndarray, s: int, greedy: bool, eps: float, policy: int, u_here: float, x: np.ndarray,
    h_off: float, a_row: np.ndarray, b_h: float, levels: np.ndarray, ff: np.ndarray,
    tau: float, k_soft: float, rng: np.random.Generator, scratch: np.ndarray,
) -> int:
    """TabularAgent._select in state ``s``; ``scratch`` has one slot per action."""
    if greedy or policy == POLICY_GREEDY:
        return _greedy_rng(q, s, rng)
    if policy == POLICY_EPSILON_GREEDY or policy == POLICY_BACKTRACKING:
        if policy == POLICY_BACKTRACKING and u_here > 0.0:
            eps *= 0.5
        if rng.random() < eps:
            return _bounded(rng, q.shape[1])
        return _greedy_rng(q, s, rng)
    # softmax1 / softmax2 over the field predicted after holding each level (AltitudePredictor)
    n = q.shape[1]
    h_free = 0.0
    for j in range(5):
        h_free += x[j] * a_row[j]
    h_free -= h_off
    for i in range(n):
        scratch[i] = _field(h_free + b_h * levels[i], ff) if k_soft > 0.0 else 0.0
    return sample_softmax(q, s, scratch, policy == POLICY_SOFTMAX1, tau, k_soft, rng, scratch)


@numba.njit(cache=True, inline="always")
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


@numba.njit(cache=True, inline="always")
def _encode(obs: np.ndarray, inner: np.ndarray, lows: np.ndarray, inv_widths: np.ndarray,
            counts: np.ndarray, strides: np.ndarray) -> int:
    """BinSpec.encode of one observation: searchsorted(inner edges, side="right"), row-major.

    A division costs several multiplications here, so the bin is first estimated with the
    inverse width; the estimate can be one off near an edge, and the edges themselves decide.
    """
    index = 0
    for j in range(counts.shape[0]):
        n = counts[j]
        v = obs[j]
        k = int(min(max((v - lows[j]) * inv_widths[j], 0.0), n - 0.5))
        while k > 0 and v < inner[j, k - 1]:
            k -= 1
        while k < n - 1 and v >= inner[j, k]:
            k += 1
        index += k * strides[j]
    return index


@numba.njit(cache=True, inline="always")
def _observe(x: np.ndarray, step: int, qref: np.ndarray, sinp: np.ndarray, cosp: np.ndarray,
             h_off: float, obs_high: np.ndarray, obs: np.ndarray) -> tuple[float, float]:
    """envs.task.evaluate for one state: fills ``obs`` (float32-rounded) and returns the errors."""
    q_err = x[3] * _RAD2DEG - qref[step]
    h_err = x[4] - h_off
    obs[0] = x[1] * _RAD2DEG
    obs[1] = x[2] * _RAD2DEG
    obs[2] = q_err
    obs[3] = h_err
    obs[4] = sinp[step]
    obs[5] = cosp[step]
    for j in range(6):
        v = min(max(obs[j], -obs_high[j]), obs_high[j])
        obs[j] = np.float64(np.float32(v))
    return q_err, h_err


@numba.njit(cache=True)
def run_learner_episodes(
    q: np.ndarray,
    fp: np.ndarray,
    ip: np.ndarray,
    agent_rng: np.random.Generator,
    env_rng: np.random.Generator,
    shield_rng: np.random.Generator,
    ad: np.ndarray,
    bd: np.ndarray,
    init_widths: np.ndarray,
    levels: np.ndarray,
    qref: np.ndarray,
    sinp: np.ndarray,
    cosp: np.ndarray,
    obs_high: np.ndarray,
    inner: np.ndarray,
    lows: np.ndarray,
    inv_widths: np.ndarray,
    counts: np.ndarray,
    strides: np.ndarray,
    tf: np.ndarray,
    ff: np.ndarray,
    sf: np.ndarray,
    a_row: np.ndarray,
    b_h: float,
    eps: np.ndarray,
    greedy: np.ndarray,
    stats: np.ndarray,
    trace: np.ndarray,
) -> None:
    """Run ``len(eps)`` whole episodes of one learner, updating its table ``q`` in place.

    Args:
        q: the learner's table ``(S, A)`` float64.
        fp: ``[alpha, gamma, tau, k_softmax, k_qpf]``.
        ip: ``[rule, policy, qpf, penalty_target, learn_in_greedy]`` codes.
        agent_rng: the agent's generator (as TabularAgent's own).
        env_rng: the generator of the episode starts (as the env's ``np_random``).
        shield_rng: the generator of the shield's random overrides.
        ad: discrete LTI state matrix ``(5, 5)``.
        bd: discrete LTI input column ``(5,)``, per degree.
        init_widths: initial-noise half-widths ``(5,)``.
        levels: elevator level per action, deg.
        qref: pitch-rate reference per step index ``0..max_steps``.
        sinp: ``sin(omega t)`` per step index.
        cosp: ``cos(omega t)`` per step index.
        obs_high: observation bounds ``(6,)``.
        inner: interior bin edges, one row per component, padded with ``inf``.
        lows: lower edge per component.
        inv_widths: inverse bin width per component.
        counts: bins per component.
        strides: row-major stride of each component in the state index.
        tf: task ``[w_q, w_h, bonus, q_band, h_band, safe_band, fatal_band (inf: none),
            h_ref_offset, max_steps]``.
        ff: field ``[form, k, rho0, h_safe, d0]``.
        sf: env stack ``[shaping, k_shaping, shaping_gamma, shield, u_high, penalty,
            override]``.
        a_row: altitude row of the look-ahead model (softmax only).
        b_h: its input entry.
        eps: ε per episode (0 where greedy).
        greedy: greedy flag per episode.
        stats: output ``(len(eps), N_STATS)``, columns :data:`STATS`.
        trace: output ``(T, 6)`` of ``[s, proposed, executed, reward, cost, s_next]`` per step
            for the first ``T`` steps (``T = 0``: none).
    """
    alpha, gamma, tau, k_soft, k_qpf = fp[0], fp[1], fp[2], fp[3], fp[4]
    rule, policy, qpf_mode, target, learn_greedy = ip[0], ip[1], ip[2], ip[3], ip[4]
    w_q, w_h, bonus, q_band, h_band, safe_band, fatal_band, h_off = (
        tf[0], tf[1], tf[2], tf[3], tf[4], tf[5], tf[6], tf[7]
    )
    max_steps = int(tf[8])
    shaping, k_shape, gamma_shape = int(sf[0]), sf[1], sf[2]
    shielded, u_high, penalty, override = sf[3] != 0.0, sf[4], sf[5], int(sf[6])
    n_actions = q.shape[1]
    x = np.empty(5)
    nxt = np.empty(5)
    obs = np.empty(6)
    scratch = np.empty(n_actions)
    candidates = np.empty(n_actions, np.int64)
    t_row = 0
    for e in range(eps.shape[0]):
        is_greedy = greedy[e]
        ep_eps = eps[e]
        learn = learn_greedy != 0 or not is_greedy
        # sample_episode_start: rng.uniform(-w, w), then the backend seed draw
        for j in range(5):
            x[j] = -init_widths[j] + (init_widths[j] + init_widths[j]) * env_rng.random()
        _bounded(env_rng, 2**31)
        step = 0
        q_err, h_err = _observe(x, 0, qref, sinp, cosp, h_off, obs_high, obs)
        s = _encode(obs, inner, lows, inv_widths, counts, strides)
        u_cur = _field(h_err, ff)
        u_prev = 0.0
        has_prev_u = False
        u_shape_prev = u_cur
        a = _select(q, s, is_greedy, ep_eps, policy, u_cur, x, h_off, a_row, b_h, levels, ff,
                    tau, k_soft, agent_rng, scratch)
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
            # BacktrackingShield.step: decide on the state before the step
            executed = a
            intervened = False
            if shielded:
                if shield_alarm(u_cur, u_prev, has_prev_u, u_high) and h_err != 0.0:
                    n_c = 0
                    for i in range(n_actions):
                        if np.sign(levels[i]) == np.sign(h_err):
                            candidates[n_c] = i
                            n_c += 1
                    if n_c > 0 and np.sign(levels[a]) != np.sign(h_err):
                        intervened = True
                        if override == OVERRIDE_RANDOM:
                            executed = candidates[_bounded(shield_rng, n_c)]
                        else:
                            best = candidates[0]
                            for c in range(n_c):
                                i = candidates[c]
                                if override == OVERRIDE_STRONGEST:
                                    better = abs(levels[i]) > abs(levels[best])
                                else:
                                    better = abs(levels[i] - levels[a]) < abs(
                                        levels[best] - levels[a])
                                if better:
                                    best = i
                            executed = best
            # LTIAircraft.step, accumulated in its order
            u_deg = levels[executed]
            for i in range(5):
                acc = x[0] * ad[i, 0]
                for j in range(1, 5):
                    acc += x[j] * ad[i, j]
                acc += u_deg * bd[i]
                nxt[i] = acc
            for i in range(5):
                x[i] = nxt[i]
            step += 1
            q_err, h_err = _observe(x, step, qref, sinp, cosp, h_off, obs_high, obs)
            h_abs = abs(h_err)
            in_band = abs(q_err) < q_band and h_abs < h_band
            r = -w_q * q_err**2 - w_h * h_abs + (bonus if in_band else 0.0)
            ret_raw += r
            c = 1.0 if h_abs > safe_band else 0.0
            terminated = h_abs > fatal_band
            truncated = step >= max_steps and not terminated
            u_next = _field(h_err, ff)
            r = shape_reward(r, shaping, k_shape, gamma_shape, u_next, u_shape_prev, terminated)
            u_shape_prev = u_next
            s_next = _encode(obs, inner, lows, inv_widths, counts, strides)
            ret += r
            cost_sum += c
            n_int += 1 if intervened else 0
            sum_q += abs(q_err)
            sum_h += h_abs
            sum_q2 += q_err * q_err
            sum_h2 += h_err * h_err
            max_h = max(max_h, h_abs)
            if t_row < trace.shape[0]:
                trace[t_row, 0] = s
                trace[t_row, 1] = a
                trace[t_row, 2] = executed
                trace[t_row, 3] = r
                trace[t_row, 4] = c
                trace[t_row, 5] = s_next
                t_row += 1
            done = terminated or truncated
            a_next = -1
            if rule == updates.SARSA and not terminated:
                a_next = _select(q, s_next, is_greedy, ep_eps, policy, u_next, x, h_off, a_row,
                                 b_h, levels, ff, tau, k_soft, agent_rng, scratch)
            if learn:
                learn_step(q, s, a, executed, r, s_next, a_next, terminated, alpha, gamma, rule,
                           qpf_mode, k_qpf, u_cur, u_next, intervened, target, penalty, prev_s,
                           prev_a)
            if done:
                break
            if a_next < 0:
                a_next = _select(q, s_next, is_greedy, ep_eps, policy, u_next, x, h_off, a_row,
                                 b_h, levels, ff, tau, k_soft, agent_rng, scratch)
            prev_s, prev_a = s, executed
            u_prev, has_prev_u = u_cur, True
            s, a, u_cur = s_next, a_next, u_next
        stats[e, 0] = ret
        stats[e, 1] = step
        stats[e, 2] = cost_sum
        stats[e, 3] = n_int
        stats[e, 4] = terminated
        stats[e, 5] = sum_q
        stats[e, 6] = sum_h
        stats[e, 7] = max_h
        stats[e, 8] = ret_raw
        stats[e, 9] = sum_q2
        stats[e, 10] = sum_h2
