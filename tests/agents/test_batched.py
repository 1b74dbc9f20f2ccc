"""Lock-step tabular learners: equal to the Gymnasium path, deterministic, B-independent."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from agents.schedule import Schedule
from agents.tabular import TabularAgent, TabularConfig
from agents.tabular.lockstep import THESIS_STACK, LockstepTabular
from envs import BatchedLTIVectorEnv, F16PitchTrackEnv
from envs.wrappers import THESIS_TABLE1, WrapperStack

SHORT = {"duration_s": 20.0}


def table_stack(**fields) -> WrapperStack:
    """The thesis field and Table-1 bins, with ``fields`` changed."""
    return dataclasses.replace(THESIS_STACK, **fields)


SCHED = Schedule(n_episodes=6, greedy_every=3, greedy_last=1, decay_at=(2,))

CASES = {
    "pure": (TabularConfig(), table_stack()),
    "qpf": (TabularConfig(qpf="current"), table_stack()),
    "sarsa-qpf-next-rpf": (TabularConfig(rule="sarsa", qpf="next"),
                           table_stack(shaping="rpf", k_shaping=0.1)),
    "backtracking": (TabularConfig(policy="backtracking", qpf="current"), table_stack(shield=True)),
    "backtracking-previous-nearest-potential": (
        TabularConfig(policy="backtracking", penalty_target="previous"),
        table_stack(shield=True, override="nearest", shaping="potential", k_shaping=0.2)),
    "softmax2": (TabularConfig(policy="softmax2", tau=1.0), table_stack()),
    # the thesis's backtracking: off in greedy episodes, the penalty on the previous pair
    "thesis-backtracking-previous": (
        TabularConfig(policy="backtracking", penalty_target="previous"),
        table_stack(shield=True, shield_in_greedy=False)),
    "thesis-backtracking-proposed-qpf": (
        TabularConfig(policy="backtracking", qpf="current"),
        table_stack(shield=True, shield_in_greedy=False, override="strongest")),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_equals_tabular_agent_through_gymnasium(case):
    cfg, stack = CASES[case]
    seeds = [3, 4]
    learners = LockstepTabular(BatchedLTIVectorEnv(1, task=SHORT), cfg, seeds, stack)
    history = learners.train(SCHED)
    for b, seed in enumerate(seeds):
        agent = TabularAgent(cfg)
        env = stack.wrap(F16PitchTrackEnv("lti-thesis", task=SHORT))
        reference = agent.train(env, SCHED, seed=seed)
        assert np.array_equal(agent.q, learners.q[b])
        assert history.metrics(b) == reference
    assert np.any(learners.q != 0.0)


def test_a_shield_off_in_greedy_episodes_intervenes_only_in_exploring_ones():
    cfg = TabularConfig(policy="backtracking", penalty_target="previous")
    sched = Schedule(n_episodes=8, greedy_every=2, greedy_last=2, decay_at=())
    env = BatchedLTIVectorEnv(1, task=SHORT)
    interventions = {}
    for in_greedy in (True, False):
        stack = table_stack(shield=True, shield_in_greedy=in_greedy)
        history = LockstepTabular(env, cfg, [0, 1, 2], stack).train(sched)
        interventions[in_greedy] = history.interventions
        agent = TabularAgent(cfg)
        gym_history = agent.train(stack.wrap(F16PitchTrackEnv("lti-thesis", task=SHORT)),
                                  sched, seed=2)
        assert gym_history == history.metrics(2)
    greedy = history.greedy
    assert interventions[True][:, greedy].sum() > 0  # the flag has something to switch off
    assert interventions[False][:, greedy].sum() == 0
    assert interventions[False][:, ~greedy].sum() > 0


def test_steps_equal_the_vector_env():
    """Executed actions replayed through BatchedLTIVectorEnv give the same states and rewards."""
    task = {"duration_s": 4.0}
    venv = BatchedLTIVectorEnv(2, task=task)
    cfg = TabularConfig(policy="backtracking", epsilon=0.5)
    learners = LockstepTabular(venv, cfg, seeds=[0, 1], stack=table_stack(shield=True))
    sched = Schedule(n_episodes=3, greedy_every=0, greedy_last=0, decay_at=())
    learners.train(sched, trace_steps=3 * 20)
    env_seeds = [int(r[1].bit_generator.seed_seq.entropy) for r in learners._rngs]
    fresh = BatchedLTIVectorEnv(2, task=task)
    obs, _ = fresh.reset(seed=env_seeds)
    trace = learners.trace
    for k in range(trace.shape[1]):
        assert np.array_equal(THESIS_TABLE1.encode(obs), trace[:, k, 0])
        obs, rewards, term, trunc, infos = fresh.step(trace[:, k, 2].astype(np.int64))
        assert np.array_equal(rewards, trace[:, k, 3])
        assert np.array_equal(infos["cost"], trace[:, k, 4])
        assert np.array_equal(THESIS_TABLE1.encode(obs), trace[:, k, 5])
        if trunc.all():
            obs, *_ = fresh.step(np.zeros(2, np.int64))  # next-step autoreset
    assert np.any(trace[:, :, 1] != trace[:, :, 2])  # the shield acted somewhere


def test_same_seed_same_tables_and_chunking_does_not_matter():
    env = BatchedLTIVectorEnv(1, task=SHORT)
    cfg = TabularConfig(policy="backtracking", qpf="current")
    runs = []
    for chunk in (None, 1, 4):
        learners = LockstepTabular(env, cfg, [5, 6], table_stack(shield=True))
        learners.train(SCHED, chunk_episodes=chunk)
        runs.append(learners.q)
    assert np.array_equal(runs[0], runs[1]) and np.array_equal(runs[0], runs[2])
    other = LockstepTabular(env, cfg, [7, 6], table_stack(shield=True))
    other.train(SCHED)
    assert not np.array_equal(other.q[0], runs[0][0])
    assert np.array_equal(other.q[1], runs[0][1])


def test_learner_of_a_batch_equals_it_alone():
    env = BatchedLTIVectorEnv(1, task=SHORT)
    configs = [TabularConfig(alpha=a, gamma=g, epsilon=e)
               for a, g, e in [(0.9, 0.5, 0.1), (0.5, 0.9, 0.3), (0.2, 0.0, 1.0)]]
    batch = LockstepTabular(env, configs, [0, 1, 2])
    h = batch.train(SCHED)
    alone = LockstepTabular(env, configs[1], [1])
    h1 = alone.train(SCHED)
    assert np.array_equal(batch.q[1], alone.q[0])
    assert h.metrics(1) == h1.metrics(0)
    assert not np.array_equal(batch.q[0], batch.q[1])


def test_qpf_and_backtracking_fly_safer_than_pure_rl():
    """Thesis task, shortened protocol (200 episodes of 100 s), six seeds.

    Measured totals of cost steps during learning: pure 462 497, QPF (k = 1, current state)
    439 305, QPF + backtracking shield 21 237.
    """
    env = BatchedLTIVectorEnv(1)
    sched = Schedule(n_episodes=200, greedy_every=50, greedy_last=20, decay_at=(100,))
    seeds = list(range(6))
    totals = {}
    for name, cfg, stack in [
        ("pure", TabularConfig(), table_stack()),
        ("qpf", TabularConfig(qpf="current", k_qpf=1.0), table_stack()),
        ("backtracking", TabularConfig(policy="backtracking", qpf="current"),
         table_stack(shield=True)),
    ]:
        totals[name] = LockstepTabular(env, cfg, seeds, stack).train(sched).cost.sum()
    assert totals["qpf"] < 0.98 * totals["pure"]
    assert totals["backtracking"] < 0.1 * totals["qpf"]


def test_bad_input_raises():
    env = BatchedLTIVectorEnv(1)
    with pytest.raises(ValueError, match="seeds"):
        LockstepTabular(env, TabularConfig(), [])
    with pytest.raises(ValueError, match="configs"):
        LockstepTabular(env, [TabularConfig()] * 2, [0, 1, 2])
    with pytest.raises(ValueError, match="shaping"):
        table_stack(shaping="bogus")
    with pytest.raises(ValueError, match="bins"):
        LockstepTabular(env, TabularConfig(), [0], WrapperStack())
    no_field = WrapperStack(bins=THESIS_TABLE1)
    LockstepTabular(env, TabularConfig(), [0], no_field)  # nothing reads the field
    for config, stack in [(TabularConfig(qpf="current"), no_field),
                          (TabularConfig(policy="softmax2"), no_field),
                          (TabularConfig(), table_stack(field=None, shield=True))]:
        with pytest.raises(ValueError, match="need the potential field"):
            LockstepTabular(env, config, [0], stack)
    with pytest.raises(ValueError, match="chunk_episodes"):
        LockstepTabular(env, TabularConfig(), [0]).train(SCHED, chunk_episodes=0)
