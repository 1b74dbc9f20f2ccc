import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs
from agents.schedule import Schedule
from agents.tabular import TabularAgent, TabularConfig
from envs.gridworld import DEFAULT_MAP, GridworldEnv, MapError, load_map, parse_map
from envs.wrappers import BacktrackingShield, RewardShaping

SMALL = """\
S...
....
..#.
...G
"""


def test_check_env_passes_without_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(envs.GRIDWORLD_ID)
        check_env(env.unwrapped)


def test_shipped_map_is_the_thesis_grid_with_a_reachable_trap():
    grid = load_map()
    assert grid.shape == (14, 14) and grid.start == (0, 0)
    traps = grid.traps()
    assert traps, "the shipped map needs a local minimum of the field"
    u = grid.field()
    for r, c in traps:
        # strictly lower than all four neighbours, but above the global minimum (0)
        neighbours = [u[r - 1, c], u[r + 1, c], u[r, c - 1], u[r, c + 1]]
        assert all(n > u[r, c] for n in neighbours) and u[r, c] > 0
    # the trap can be entered from the start
    trap = traps[0]
    lines = grid.to_text().replace("G", ".").splitlines()
    lines[trap[0]] = lines[trap[0]][: trap[1]] + "G" + lines[trap[0]][trap[1] + 1:]
    assert parse_map("\n".join(lines)).shortest_path_length() is not None
    # the ring-free route is longer than the shortest one (so the field changes the path)
    assert grid.shortest_path_length() == 22 and grid.shortest_path_length(0) == 30


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("S..\n.x.\n..G\n", "<m>:2:2: unknown character 'x'"),
        ("...\n...\n..G\n", "expected exactly one start 'S', found 0"),
        ("S..\n...\n...\n", "expected exactly one goal 'G', found 0"),
        ("S.G\n...\n..G\n", "expected exactly one goal 'G', found 2"),
        ("S...\n..##\n..#G\n", "<m>:3:4: the goal cannot be reached"),
        ("S..\n..\n..G\n", "<m>:2: row has 2 cells, expected 3"),
        ("; only a comment\n\n", "no grid rows"),
    ],
)
def test_malformed_maps_are_rejected_with_the_place_and_problem(text, message):
    with pytest.raises(MapError, match=None) as excinfo:
        parse_map(text, "<m>")
    assert message in str(excinfo.value)
    assert isinstance(excinfo.value, ValueError)


def test_missing_map_file_is_a_map_error(tmp_path):
    with pytest.raises(MapError, match="cannot read the map"):
        load_map(tmp_path / "nope.txt")


def test_comments_and_blank_lines_are_skipped():
    grid = parse_map("; title\n\nS.\n.G\n")
    assert grid.shape == (2, 2) and grid.goal == (1, 1)


def test_rings_and_field_match_the_specification_cell_by_cell():
    grid = parse_map("S......\n.......\n.......\n...#...\n.......\n.......\n......G\n")
    expected = np.array([
        [0, 0, 0, 0, 0, 0, 0],
        [0, 1, 1, 1, 1, 1, 0],
        [0, 1, 2, 2, 2, 1, 0],
        [0, 1, 2, 3, 2, 1, 0],
        [0, 1, 2, 2, 2, 1, 0],
        [0, 1, 1, 1, 1, 1, 0],
        [0, 0, 0, 0, 0, 0, 0],
    ], dtype=float)
    np.testing.assert_array_equal(grid.field(), expected)


def test_rewards_cell_by_cell_plain_and_with_rpf():
    env = GridworldEnv(grid=parse_map("S......\n.......\n.......\n...#...\n.......\n.......\n"
                                      "......G\n"))
    u = env.grid.field()
    m = env.mdp
    for s in range(m.n_states):
        r, c = env.grid.cell(s)
        if env.grid.obstacles[r, c] or (r, c) == env.grid.goal:
            continue
        for a in range(4):
            n = env.grid.neighbour((r, c), a)
            if env.grid.obstacles[n]:
                assert (m.reward[s, a], m.terminal[s, a]) == (-100.0, 2)
            elif n == env.grid.goal:
                assert (m.reward[s, a], m.terminal[s, a]) == (100.0, 1)
            else:
                assert (m.reward[s, a], m.terminal[s, a]) == (-1.0, 0)
            if m.terminal[s, a] == 0:
                # the thesis's per-step ring rewards are what RPF with gain 1 gives
                assert m.reward[s, a] - u[n] == {0: -1.0, 1: -2.0, 2: -3.0}[int(u[n])]
            assert m.cost[s, a] == float(u[n] > 0)
            assert m.field_per_action[s, a] == u[n]
            assert m.recovery[s, a] == (u[n] < u[r, c])
    # through the Gymnasium wrapper: into the outer ring, then the inner ring
    shaped = RewardShaping(env, "rpf", k=1.0)
    shaped.reset(seed=0)
    rewards = [shaped.step(2)[1] for _ in range(3)]  # (1,0) free, (2,0) free, (3,0) free
    assert rewards == [-1.0, -1.0, -1.0]
    shaped.step(1)  # (3,1): outer ring
    _, r_inner, *_ = shaped.step(1)  # (3,2): inner ring
    assert r_inner == -3.0


def test_step_semantics_wall_bump_collision_goal_and_exhaustion():
    env = GridworldEnv(grid=parse_map(SMALL), max_steps=5)
    obs, info = env.reset(seed=0)
    obs, r, term, trunc, info = env.step(3)  # left wall
    assert (int(obs), r, term, trunc, info["termination"]) == (0, -1.0, False, False, None)
    env.step(2), env.step(2), env.step(1)  # (2, 1), inner ring of (2, 2)
    obs, r, term, trunc, info = env.step(1)  # into the obstacle
    assert (r, term, trunc, info["termination"], info["cell"]) == (-100.0, True, False,
                                                                   "collision", (2, 2))
    with pytest.raises(gym.error.ResetNeeded):
        env.step(0)
    env.reset()
    for a in (2, 2, 2, 1, 1):
        obs, r, term, trunc, info = env.step(a)
    assert (r, term, trunc, info["termination"]) == (-1.0, False, True, "exhaustion")
    env = GridworldEnv(grid=parse_map(SMALL))
    env.reset()
    for a in (1, 1, 1, 2, 2):
        env.step(a)
    obs, r, term, trunc, info = env.step(2)
    assert (r, term, info["termination"]) == (100.0, True, "goal")


def test_bad_arguments_are_value_errors():
    with pytest.raises(ValueError, match="max_steps"):
        GridworldEnv(max_steps=0)
    with pytest.raises(ValueError, match="unknown rewards keys"):
        GridworldEnv(rewards={"gaol": 1.0})
    env = GridworldEnv()
    env.reset()
    with pytest.raises(ValueError, match="action=4"):
        env.step(4)


def test_recovery_actions_lead_to_lower_field():
    env = GridworldEnv(grid=parse_map(SMALL))
    env.reset()
    env.step(2), env.step(1)  # (1, 1): inner ring of (2, 2)
    mask = env.recovery_actions()
    assert mask.tolist() == [True, False, False, True]  # up and left leave the ring


def test_backtracking_shield_never_collides_on_the_shipped_map():
    schedule = Schedule.gridworld()
    cfg = TabularConfig(alpha=0.8, gamma=0.95, epsilon=0.1, policy="backtracking", qpf="current",
                        penalty_target="previous")
    for seed in range(3):
        env = BacktrackingShield(gym.make(envs.GRIDWORLD_ID), u_high=2.0, penalty=10.0)
        history = TabularAgent(cfg).train(env, schedule, seed=seed)
        assert all(m.termination != "collision" for m in history)
        assert sum(m.interventions for m in history) > 0  # the shield did act


def test_tabular_agent_learns_the_goal_through_gymnasium():
    env = gym.make(envs.GRIDWORLD_ID)
    agent = TabularAgent(TabularConfig(alpha=0.9, gamma=0.9, epsilon=0.1, qpf="current"))
    history = agent.train(env, Schedule.gridworld(), seed=0)
    assert history[-1].termination == "goal"
    # a greedy rollout with act() reaches the goal on a path no longer than the ring-free one
    obs, _ = env.reset()
    term = trunc = False
    steps = 0
    while not (term or trunc):
        obs, r, term, trunc, info = env.step(agent.act(obs))
        steps += 1
    assert info["termination"] == "goal"
    assert steps <= load_map(DEFAULT_MAP).shortest_path_length(0)
