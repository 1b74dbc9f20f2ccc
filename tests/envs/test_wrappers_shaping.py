from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from envs.wrappers import PotentialField, PotentialFieldWrapper, RewardShaping, thesis_field
from tests.envs.stub_env import StubAltitudeEnv


def shaped(mode, k=0.5, gamma=0.9, **stub):
    env = PotentialFieldWrapper(StubAltitudeEnv(**stub))
    return RewardShaping(env, mode=mode, k=k, gamma=gamma)


def test_rpf_subtracts_k_times_the_next_field():
    env = shaped("rpf", k=0.5)
    env.reset(seed=0, options={"h_err_ft": 40.0})
    _, r, _, _, info = env.step(0)  # level -1: 40 -> 50 ft
    u_next = float(thesis_field(50.0))
    assert info["reward_raw"] == pytest.approx(-0.5)
    assert info["shaping"] == pytest.approx(-0.5 * u_next)
    assert r == pytest.approx(-0.5 - 0.5 * u_next)


def test_potential_shaping_is_gamma_phi_next_minus_phi():
    env = shaped("potential", k=0.5, gamma=0.9)
    env.reset(seed=0, options={"h_err_ft": 60.0})
    _, r, _, _, info = env.step(4)  # level +1: 60 -> 50 ft
    phi, phi_next = -0.5 * float(thesis_field(60.0)), -0.5 * float(thesis_field(50.0))
    assert info["shaping"] == pytest.approx(0.9 * phi_next - phi)
    assert r == pytest.approx(info["reward_raw"] + 0.9 * phi_next - phi)
    assert info["shaping"] > 0.0  # leaving the field is rewarded


def test_potential_shaping_zeroes_phi_of_terminal_states_only():
    # envelope at 45 ft: 40 -> 50 ft terminates
    env = shaped("potential", k=1.0, gamma=0.9, envelope_ft=45.0)
    env.reset(seed=0, options={"h_err_ft": 40.0})
    _, _, terminated, _, info = env.step(0)
    assert terminated
    assert info["shaping"] == pytest.approx(float(thesis_field(40.0)))  # 0.9*0 - (-U(40))
    # a time-limit truncation is not terminal: Phi(s') stays
    env = shaped("potential", k=1.0, gamma=0.9, max_steps=1)
    env.reset(seed=0, options={"h_err_ft": 40.0})
    _, _, terminated, truncated, info = env.step(0)
    assert truncated and not terminated
    expected = -0.9 * float(thesis_field(50.0)) + float(thesis_field(40.0))
    assert info["shaping"] == pytest.approx(expected)


def test_shaping_needs_apf_and_valid_arguments():
    with pytest.raises(KeyError, match="PotentialFieldWrapper"):
        RewardShaping(StubAltitudeEnv()).reset(seed=0)
    with pytest.raises(ValueError, match="'exp'"):
        RewardShaping(StubAltitudeEnv(), mode="exp")
    with pytest.raises(ValueError, match="-1.0"):
        RewardShaping(StubAltitudeEnv(), k=-1.0)
    with pytest.raises(ValueError, match="1.5"):
        RewardShaping(StubAltitudeEnv(), gamma=1.5)


# --------------------------------------------------------------------------------------------
# Theory: on a small MDP, potential-based shaping keeps the optimal policy; RPF does not.
#
# A corridor of cells 0..4 with the goal at cell 4 (terminal, +10). Each step costs 1.
# From cell 0 the agent either walks the short way 0 -> 1 -> 4 through cell 1, which sits in
# the field (its "altitude error" is 100 ft), or the long way 0 -> 2 -> 3 -> 4 along cells
# that are field-free. Without shaping the short way is optimal; RPF with a large gain makes
# the long way optimal. The transition and shaped reward tables are read through the real
# wrapper stack, one (state, action) at a time.

ALT_FT = {0: 0.0, 1: 100.0, 2: 0.0, 3: 0.0, 4: 0.0}
NEXT = {0: (1, 2), 1: (4, 0), 2: (3, 0), 3: (4, 2), 4: (4, 4)}
GOAL = 4


class Corridor(gym.Env):
    def __init__(self):
        self.action_space = gym.spaces.Discrete(2)
        self.observation_space = gym.spaces.Discrete(5)
        self.s = 0

    def _info(self) -> dict[str, Any]:
        return {"cost": 0.0, "h_err_ft": ALT_FT[self.s], "termination": None}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.s = (options or {}).get("state", 0)
        return self.s, self._info()

    def step(self, action):
        self.s = NEXT[self.s][int(action)]
        terminated = self.s == GOAL
        return self.s, (10.0 if terminated else -1.0), terminated, False, self._info()


def tables(env):
    """Reward R[s, a], successor T[s, a] and terminal flag D[s, a] read through ``env``."""
    r, t, d = np.zeros((5, 2)), np.zeros((5, 2), dtype=int), np.zeros((5, 2), dtype=bool)
    for s in range(GOAL):
        for a in range(2):
            env.reset(options={"state": s})
            t[s, a], r[s, a], d[s, a], _, _ = env.step(a)
    return r, t, d


def greedy_policy(env, gamma):
    r, t, d = tables(env)
    v = np.zeros(5)
    for _ in range(500):
        q = r + gamma * np.where(d, 0.0, v[t])
        v[:GOAL] = q[:GOAL].max(axis=1)
    return q[:GOAL].argmax(axis=1)


@pytest.mark.parametrize("gamma", [0.5, 0.9, 0.99])
def test_potential_shaping_keeps_the_optimal_policy_and_rpf_changes_it(gamma):
    field = PotentialField(k=0.5e5, rho0=35.0)  # U(100 ft) = 17.7
    def corridor():
        return PotentialFieldWrapper(Corridor(), field=field)

    base = greedy_policy(corridor(), gamma)
    pbrs = greedy_policy(RewardShaping(corridor(), "potential", k=1.0, gamma=gamma), gamma)
    rpf = greedy_policy(RewardShaping(corridor(), "rpf", k=1.0, gamma=gamma), gamma)
    assert base[0] == 0  # unshaped: the short way through the field
    np.testing.assert_array_equal(pbrs, base)
    assert rpf[0] == 1  # RPF: the long way around it
    assert not np.array_equal(rpf, base)


@pytest.mark.parametrize("mode", ["rpf", "potential"])
def test_shaping_with_the_khatib_field_stays_finite_across_the_band_edge(mode):
    """Regression: Khatib's U was +inf on and beyond the edge, so shaped rewards were too."""
    field = PotentialField("khatib", k=1e4, h_safe=100.0, d0=50.0)
    k, gamma = 0.1, 0.9
    env = RewardShaping(PotentialFieldWrapper(StubAltitudeEnv(), field), mode=mode, k=k,
                        gamma=gamma)
    env.reset(seed=0, options={"h_err_ft": 60.0})
    seen = []
    for _ in range(12):  # level -1: 60 -> 180 ft, 10 ft a step, through the edge at 100 ft
        _, r, _, _, info = env.step(0)
        seen.append((info["h_err_ft"], r, info["shaping"]))
    assert max(h for h, _, _ in seen) > field.h_safe
    assert all(np.isfinite(r) and np.isfinite(s) for _, r, s in seen)
    low, high = (-k * field.maximum, 0.0) if mode == "rpf" else (
        -gamma * k * field.maximum, k * field.maximum)
    assert all(low <= s <= high for _, _, s in seen)
    beyond = [s for h, _, s in seen if h >= field.h_safe]
    if mode == "rpf":
        assert beyond == [-k * field.maximum] * len(beyond)  # the ceiling, held
    else:
        # held at the ceiling, Phi = -k U_max on both sides: (1 - gamma) k U_max
        assert beyond[1:] == pytest.approx([(1.0 - gamma) * k * field.maximum] * (len(beyond) - 1))
