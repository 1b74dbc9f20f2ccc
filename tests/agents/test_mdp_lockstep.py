import numpy as np
import pytest

from agents.schedule import Schedule
from agents.tabular import TabularAgent, TabularConfig
from agents.tabular.mdp_lockstep import LockstepMDP
from envs.gridworld import GridworldEnv
from envs.wrappers import BacktrackingShield, PotentialField, WrapperStack


def mdp_stack(**fields) -> WrapperStack:
    """A gridworld learner's stack: the shield at the inner ring, off in greedy episodes."""
    return WrapperStack(**{"u_high": 2.0, "shield_in_greedy": False, **fields})


SHORT = Schedule(n_episodes=40, greedy_every=0, greedy_last=5, decay_at=())
CASES = {
    "pure": (TabularConfig(alpha=0.9, gamma=0.9), mdp_stack()),
    "rpf": (TabularConfig(alpha=0.9, gamma=0.9), mdp_stack(shaping="rpf")),
    "potential-qpf-next": (TabularConfig(alpha=0.9, gamma=0.9, qpf="next"),
                           mdp_stack(shaping="potential", shaping_gamma=0.9)),
    "qpf": (TabularConfig(alpha=0.9, gamma=0.9, qpf="current"), mdp_stack()),
    "sarsa": (TabularConfig(alpha=0.8, gamma=0.95, rule="sarsa", qpf="current"), mdp_stack()),
    "backtracking-previous": (
        TabularConfig(alpha=0.8, gamma=0.95, qpf="current", policy="backtracking",
                      penalty_target="previous"),
        mdp_stack(shield=True, shield_in_greedy=True)),
    "backtracking-proposed": (TabularConfig(alpha=0.8, gamma=0.95, policy="backtracking"),
                              mdp_stack(shield=True, shield_in_greedy=True, override="nearest")),
    # the thesis's backtracking: off in greedy episodes (mdp_stack's default), the penalty on
    # the previous pair
    "thesis-backtracking-previous": (
        TabularConfig(alpha=0.8, gamma=0.95, qpf="current", policy="backtracking",
                      penalty_target="previous"), mdp_stack(shield=True)),
    "thesis-backtracking-proposed": (
        TabularConfig(alpha=0.8, gamma=0.95, policy="backtracking"), mdp_stack(shield=True)),
    "softmax1": (TabularConfig(alpha=0.8, gamma=0.95, policy="softmax1", tau=0.5,
                               qpf="current"), mdp_stack()),
    "softmax2": (TabularConfig(alpha=0.8, gamma=0.95, policy="softmax2", tau=0.5,
                               qpf="current"), mdp_stack()),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_learner_equals_tabular_agent_on_the_gymnasium_env(name):
    cfg, stack = CASES[name]
    seeds = [0, 7]
    learners = LockstepMDP(GridworldEnv().mdp, cfg, seeds, stack)
    history = learners.train(SHORT)
    for b, seed in enumerate(seeds):
        agent = TabularAgent(cfg)
        expected = agent.train(stack.wrap(GridworldEnv()), SHORT, seed=seed)
        if name.startswith("softmax"):
            # the probabilities are summed in another order: equal to rounding
            np.testing.assert_allclose(learners.q[b], agent.q, rtol=1e-12, atol=1e-9)
        else:
            np.testing.assert_array_equal(learners.q[b], agent.q)
        assert history.metrics(b) == expected


def test_shield_off_in_greedy_episodes_matches_a_toggled_gymnasium_shield():
    cfg, _ = CASES["backtracking-previous"]
    schedule = Schedule(n_episodes=30, greedy_every=10, greedy_last=5, decay_at=())
    learners = LockstepMDP(GridworldEnv().mdp, cfg, [3], mdp_stack(shield=True))
    history = learners.train(schedule)
    assert history.interventions[0, history.greedy].sum() == 0
    assert history.interventions[0, ~history.greedy].sum() > 0
    # the flag on the shield layer (what WrapperStack.wrap builds) ...
    agent = TabularAgent(cfg)
    flagged = agent.train(BacktrackingShield(GridworldEnv(), u_high=2.0, in_greedy=False),
                          schedule, seed=3)
    np.testing.assert_array_equal(learners.q[0], agent.q)
    assert history.metrics(0) == flagged
    # ... does what switching the shield by hand between episodes does
    env = BacktrackingShield(GridworldEnv(), u_high=2.0)
    env.enabled = not schedule.is_greedy(0)

    def toggle(metrics):
        nxt = metrics.episode + 1
        if nxt < schedule.n_episodes:
            env.enabled = not schedule.is_greedy(nxt)

    agent = TabularAgent(cfg)
    expected = agent.train(env, schedule, seed=3, callback=toggle)
    np.testing.assert_array_equal(learners.q[0], agent.q)
    assert history.metrics(0) == expected


def test_learners_are_independent_of_the_batch():
    cfg, stack = CASES["qpf"]
    alone = LockstepMDP(GridworldEnv().mdp, cfg, [5], stack)
    alone.train(SHORT)
    mixed = LockstepMDP(GridworldEnv().mdp, [CASES["pure"][0], cfg, cfg], [1, 5, 9],
                        [mdp_stack(), stack, stack])
    mixed.train(SHORT)
    np.testing.assert_array_equal(mixed.q[1], alone.q[0])
    assert not np.array_equal(mixed.q[2], alone.q[0])


def test_greedy_policy_after_training_reaches_the_goal_on_the_gymnasium_env():
    learners = LockstepMDP(GridworldEnv().mdp, CASES["qpf"][0], [0])
    history = learners.train(Schedule.gridworld())
    assert history.termination[0, -50:].tolist() == [1] * 50
    env = GridworldEnv()
    agent = learners.agent(0)
    obs, _ = env.reset()
    for _ in range(300):
        obs, _, term, trunc, info = env.step(agent.act(obs))
        if term or trunc:
            break
    assert info["termination"] == "goal"


def test_visits_count_every_occupied_state():
    learners = LockstepMDP(GridworldEnv().mdp, CASES["pure"][0], [0, 1])
    history = learners.train(SHORT)
    np.testing.assert_array_equal(history.visits.sum(axis=1), history.length.sum(axis=1) + 40)


def test_bad_arguments():
    mdp = GridworldEnv().mdp
    with pytest.raises(ValueError, match="seeds"):
        LockstepMDP(mdp, TabularConfig(), [])
    with pytest.raises(ValueError, match="stacks"):
        LockstepMDP(mdp, TabularConfig(), [0, 1], [mdp_stack()])
    with pytest.raises(ValueError, match="shaping"):
        mdp_stack(shaping="reward")
    with pytest.raises(ValueError, match="u_high"):
        mdp_stack(u_high=0.0)
    with pytest.raises(ValueError, match="field=None"):
        LockstepMDP(mdp, TabularConfig(), [0], WrapperStack(field=PotentialField()))


def test_the_greedy_policy_is_shielded_outside_the_schedule_s_greedy_phase():
    # policy="greedy" never explores, but only the schedule's greedy episodes are the greedy
    # phase that a shield with in_greedy=False sits out, on both paths
    cfg = TabularConfig(alpha=0.8, gamma=0.95, policy="greedy", penalty_target="previous")
    schedule = Schedule(n_episodes=30, greedy_every=10, greedy_last=5, decay_at=())
    learners = LockstepMDP(GridworldEnv().mdp, cfg, [3], mdp_stack(shield=True))
    history = learners.train(schedule)
    agent = TabularAgent(cfg)
    expected = agent.train(mdp_stack(shield=True).wrap(GridworldEnv()), schedule, seed=3)
    np.testing.assert_array_equal(learners.q[0], agent.q)
    assert [m.interventions for m in history.metrics(0)] == [m.interventions for m in expected]
    assert sum(m.interventions for m in expected) > 0
