"""Throughput of the tabular learners: the lock-step kernel against the Gymnasium loop.

Both loops run the same learner (thesis Q-learning, ε = 0.1, Table-1 bins, the APF wrapper)
on ``lti-thesis`` at 900 ft/s and 20 000 ft; a learner-step is one env step of one learner,
learning included. Two kinds of figure come out:

- **early learning**: a few episodes per call from nearly empty tables, for the lock-step
  learners and for the Gymnasium loop, timed back to back so that machine load hits both
  sides alike. This is the like-for-like ratio, and the kernel's slowest regime: most
  table rows are still cold in cache and ties among unvisited actions need a random draw.
- **whole thesis protocol**: ``B`` learners trained through the full schedule (3000
  episodes, greedy every 50th and over the last 300, ε halved at 500 and 1000) in one call,
  as ``flightbench run`` and the sweeps do. Its wall time is what a sweep costs.

Rates are medians over repeats.
"""

from __future__ import annotations

import statistics
import time

from agents.schedule import Schedule
from agents.tabular import TabularAgent, TabularConfig
from agents.tabular.lockstep import THESIS_STACK, LockstepTabular
from envs import BatchedLTIVectorEnv, F16PitchTrackEnv
from envs.wrappers import WrapperStack
from scenarios.bench.timing import BenchResult

__all__ = ["run_learner_benchmarks"]

GYM_NAME = "TabularAgent on F16PitchTrackEnv lti-thesis via Gymnasium, one env step at a time"


def _timed(fn) -> tuple[float, int]:
    start = time.perf_counter()
    steps = fn()
    return time.perf_counter() - start, steps


def _no_greedy(n_episodes: int) -> Schedule:
    return Schedule(n_episodes=n_episodes, greedy_every=0, greedy_last=0, decay_at=())


def run_learner_benchmarks(
    batch_sizes: tuple[int, ...] = (256, 1024),
    episodes_per_repeat: int = 4,
    gym_episodes: int = 2,
    repeats: int = 5,
    protocol_learners: int = 256,
    protocol_repeats: int = 1,
    protocol: Schedule | None = None,
    stack: WrapperStack = THESIS_STACK,
    config: TabularConfig | None = None,
) -> list[BenchResult]:
    """Learner-steps/s of the lock-step learners and of the Gymnasium loop.

    Args:
        batch_sizes: numbers of learners ``B`` timed in early learning.
        episodes_per_repeat: episodes per learner and repeat of the early-learning loop.
        gym_episodes: episodes per repeat of the Gymnasium loop.
        repeats: repeats of the early-learning figures (medians are reported).
        protocol_learners: ``B`` of the whole-protocol run.
        protocol_repeats: whole-protocol runs (0 skips them; each is a fresh batch).
        protocol: the whole-protocol schedule (default: the thesis's).
        stack: the env-side integrations, the same on both sides (default: the field and
            Table-1 bins only).
        config: the learner (default: the thesis Q-learner).

    Returns:
        The Gymnasium row, one early-learning row per batch size (ratio against the
        Gymnasium row), then, if run, the whole-protocol rate and its wall time (``rate``
        in seconds).
    """
    config = TabularConfig() if config is None else config
    protocol = Schedule() if protocol is None else protocol
    if not batch_sizes or min(batch_sizes) < 1 or repeats < 1:
        raise ValueError(f"batch_sizes={batch_sizes!r}, repeats={repeats!r}: expected sizes "
                         ">= 1 and repeats >= 1")
    if protocol_learners < 1 or protocol_repeats < 0:
        raise ValueError(f"protocol_learners={protocol_learners!r}, protocol_repeats="
                         f"{protocol_repeats!r}: expected >= 1 learners and >= 0 repeats")
    env = BatchedLTIVectorEnv(1)
    sched, gym_sched = _no_greedy(episodes_per_repeat), _no_greedy(gym_episodes)
    gym_env = stack.wrap(F16PitchTrackEnv("lti-thesis"))
    learners = {b: LockstepTabular(env, config, range(b), stack) for b in batch_sizes}
    for b in batch_sizes:  # compile and touch every table once before timing
        learners[b].train(_no_greedy(1))

    def gym_loop() -> int:
        history = TabularAgent(config).train(gym_env, gym_sched, seed=0)
        return sum(m.length for m in history)

    rates: dict[str, list[float]] = {"gym": []}
    for _ in range(repeats):
        seconds, steps = _timed(gym_loop)
        rates["gym"].append(steps / seconds)
        for b in batch_sizes:
            seconds, steps = _timed(lambda b=b: int(learners[b].train(sched).length.sum()))
            rates.setdefault(f"B={b}", []).append(steps / seconds)
    gym_rate = statistics.median(rates["gym"])
    results = [BenchResult(f"{GYM_NAME} (early learning)", gym_rate, "learner-steps/s")]
    for b in batch_sizes:
        rate = statistics.median(rates[f"B={b}"])
        results.append(BenchResult(
            f"LockstepTabular lti-thesis, B={b} (early learning, {episodes_per_repeat} "
            "episodes a call)", rate, "learner-steps/s", ratio=rate / gym_rate,
            reference=results[0].name))
    if protocol_repeats:
        del learners
        walls, protocol_rates = [], []
        for _ in range(protocol_repeats):
            batch = LockstepTabular(env, config, range(protocol_learners), stack)
            seconds, steps = _timed(lambda batch=batch: int(batch.train(protocol).length.sum()))
            walls.append(seconds)
            protocol_rates.append(steps / seconds)
            del batch
        what = (f"{protocol.n_episodes}-episode thesis protocol x {protocol_learners} learners, "
                "one call")
        results.append(BenchResult(f"LockstepTabular lti-thesis, {what}",
                                   statistics.median(protocol_rates), "learner-steps/s"))
        results.append(BenchResult(f"wall time of the {what}", statistics.median(walls), "s"))
    return results
