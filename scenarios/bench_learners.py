"""Throughput of the tabular learners: the lock-step kernel against the Gymnasium loop.

Both loops run the same learner (thesis Q-learning, ε = 0.1, Table-1 bins, the APF wrapper)
on ``lti-thesis`` at 900 ft/s and 20 000 ft; a learner-step is one env step of one learner,
learning included. Rates are medians over repeats, timed back to back so that machine load
hits both sides alike.
"""

from __future__ import annotations

import statistics
import time

from agents.schedule import Schedule
from agents.tabular import TabularAgent, TabularConfig
from agents.tabular.lockstep import EnvStack, LockstepTabular
from envs import BatchedLTIVectorEnv, F16PitchTrackEnv
from scenarios.bench import BenchResult

__all__ = ["run_learner_benchmarks"]


def _timed(fn) -> tuple[float, int]:
    start = time.perf_counter()
    steps = fn()
    return time.perf_counter() - start, steps


def run_learner_benchmarks(
    batch_sizes: tuple[int, ...] = (256, 1024),
    episodes_per_repeat: int = 4,
    gym_episodes: int = 2,
    repeats: int = 5,
    stack: EnvStack | None = None,
    config: TabularConfig | None = None,
) -> list[BenchResult]:
    """Learner-steps/s of the lock-step learners per batch size and of the Gymnasium loop.

    The last row extrapolates the wall time of a whole thesis run (3000 episodes of 500
    steps) for 256 learners from the measured B = 256 rate (its ``rate`` is in seconds).

    Args:
        batch_sizes: numbers of learners ``B`` to time.
        episodes_per_repeat: episodes per learner and repeat of the lock-step loop.
        gym_episodes: episodes per repeat of the Gymnasium loop.
        repeats: repeats per figure (medians are reported).
        stack: the env-side integrations, the same on both sides (default: the field only).
        config: the learner (default: the thesis Q-learner).
    """
    stack = EnvStack() if stack is None else stack
    config = TabularConfig() if config is None else config
    if not batch_sizes or min(batch_sizes) < 1 or repeats < 1:
        raise ValueError(f"batch_sizes={batch_sizes!r}, repeats={repeats!r}: expected sizes "
                         ">= 1 and repeats >= 1")
    env = BatchedLTIVectorEnv(1)
    sched = Schedule(n_episodes=episodes_per_repeat, greedy_every=0, greedy_last=0,
                     decay_at=())
    gym_sched = Schedule(n_episodes=gym_episodes, greedy_every=0, greedy_last=0, decay_at=())
    gym_env = stack.wrap(F16PitchTrackEnv("lti-thesis"))
    learners = {b: LockstepTabular(env, config, range(b), stack) for b in batch_sizes}
    for b in batch_sizes:  # compile and touch every table once before timing
        learners[b].train(Schedule(n_episodes=1, greedy_every=0, greedy_last=0, decay_at=()))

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
    gym_name = "TabularAgent on F16PitchTrackEnv lti-thesis via Gymnasium, one env step at a time"
    results = [BenchResult(gym_name, gym_rate, "learner-steps/s")]
    for b in batch_sizes:
        rate = statistics.median(rates[f"B={b}"])
        results.append(BenchResult(f"LockstepTabular lti-thesis, B={b}", rate,
                                   "learner-steps/s", ratio=rate / gym_rate,
                                   reference=gym_name))
    reference_b = 256 if 256 in batch_sizes else batch_sizes[0]
    rate = statistics.median(rates[f"B={reference_b}"])
    results.append(BenchResult(
        f"whole thesis run, 3000 x 500 steps x {reference_b} learners (extrapolated)",
        3000 * 500 * reference_b / rate, "s",
    ))
    return results
