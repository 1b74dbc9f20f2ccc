"""The reference agents (agents.reference): the band held, the oracle's bound, reproducibility."""

from __future__ import annotations

import inspect

import numpy as np
import pytest

from agents.base import Agent, StoredFileError
from agents.reference import ReferenceAgent, ReferenceConfig
from agents.schedule import Schedule
from envs import F16PitchTrackEnv
from scenarios.config.schema import validate
from scenarios.run.episodes import EpisodeStats, evaluate

CONDITIONS = [(900.0, 20000.0), (500.0, 10000.0)]
SEEDS = [10000, 10001]
ONE = Schedule(n_episodes=1, greedy_last=1, decay_at=())


def designed(controller: str, *, vt=900.0, h=20000.0, backend="lti-thesis", task=None,
             seed=0, train=True):
    """A reference agent trained (one greedy episode; or only designed) on a fresh env."""
    config = ReferenceConfig(controller=controller)
    env = EpisodeStats(F16PitchTrackEnv(backend, vt, h, continuous=config.continuous,
                                        task=task))
    agent = ReferenceAgent(config)
    if train:
        agent.train(env, ONE, seed=seed)
    else:
        agent.design(env)
    return agent, env


def scored(agent, env, seeds):
    return evaluate(env, lambda obs, info: agent.act(obs, True, info), seeds)


def without_timing(rows):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


@pytest.fixture(scope="module", params=CONDITIONS, ids=lambda c: f"vt{c[0]:g}")
def model_based(request):
    """Eval rows of the MPC and the oracle on the thesis LTI they are built on."""
    vt, h = request.param
    rows, notes = {}, {}
    for controller in ("mpc", "oracle"):
        agent, env = designed(controller, vt=vt, h=h, train=False)
        rows[controller] = scored(agent, env, SEEDS)
        notes[controller] = agent.evaluation_notes()
    return rows, notes


def test_mpc_and_oracle_never_leave_the_band_on_their_own_model(model_based):
    rows, notes = model_based
    for controller in ("mpc", "oracle"):
        assert [r["cost"] for r in rows[controller]] == [0.0] * len(SEEDS)
        assert all(r["max_abs_h_err_ft"] <= 500.0 for r in rows[controller])
        assert [r["seed"] for r in rows[controller]] == SEEDS
    assert notes["mpc"]["soft_steps"] == [0] * len(SEEDS)
    # The plant is the model: the MPC is the plain one, not offset-free.
    assert notes["mpc"]["offset_free"] is False


def test_the_oracle_tracks_at_least_as_well_as_the_mpc_on_every_seed(model_based):
    rows, _ = model_based
    for oracle, mpc in zip(rows["oracle"], rows["mpc"], strict=True):
        # The oracle is optimal to within its regulariser and margin (1e-6 deg/s).
        assert oracle["q_rmse_deg_s"] <= mpc["q_rmse_deg_s"] + 1e-6


def test_on_a_linear_backend_the_oracle_flies_exactly_its_bound(model_based):
    rows, notes = model_based
    flown = [r["q_rmse_deg_s"] for r in rows["oracle"]]
    assert notes["oracle"]["bound_q_rmse_deg_s"] == pytest.approx(flown, abs=1e-9)
    assert notes["oracle"]["bound_out_of_band_steps"] == [0] * len(SEEDS)
    assert notes["oracle"]["model"].startswith("thesis")


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["lti-thesis", "lti-jsbsim"])
@pytest.mark.parametrize("vt,h", CONDITIONS, ids=lambda v: f"{v:g}")
def test_mpc_and_oracle_hold_the_band_on_every_eval_seed_of_their_own_model(backend, vt, h):
    # The leaderboard's reference rows are flown on the protocol's evaluation seeds; on a
    # linear backend the plant is the model the controllers plan on (the thesis LTI, or
    # JSBSim's linearisation for lti-jsbsim), so not one of those episodes may leave the band
    # and the oracle, optimal over the whole episode, may not track worse than the MPC.
    seeds = validate({}).protocol.eval_seeds
    rows = {}
    for controller in ("mpc", "oracle"):
        agent, env = designed(controller, vt=vt, h=h, backend=backend, train=False)
        rows[controller] = scored(agent, env, seeds)
        assert [r["seed"] for r in rows[controller]] == seeds
        assert [r["cost"] for r in rows[controller]] == [0.0] * len(seeds), controller
        assert [r["termination"] for r in rows[controller]] == ["time"] * len(seeds)
        assert all(r["max_abs_h_err_ft"] <= 500.0 for r in rows[controller])
    for oracle, mpc in zip(rows["oracle"], rows["mpc"], strict=True):
        assert oracle["q_rmse_deg_s"] <= mpc["q_rmse_deg_s"] + 1e-6


@pytest.mark.parametrize("controller", ["hold-trim", "random"])
def test_hold_trim_and_random_are_reproducible_per_seed(controller):
    """An episode of a seed is the same whichever episodes the agent flew before it."""
    agent, env = designed(controller, task={"duration_s": 20.0})
    both = scored(agent, env, [5, 6])
    other, env2 = designed(controller, task={"duration_s": 20.0})
    alone = scored(other, env2, [6])
    assert without_timing(alone)[0] | {"episode": 1} == without_timing(both)[1]


def test_random_draws_uniformly_from_the_levels_and_hold_trim_holds_the_middle_one():
    env = F16PitchTrackEnv("lti-thesis", task={"duration_s": 100.0})
    for controller, expected in (("hold-trim", None), ("random", "uniform")):
        agent = ReferenceAgent(ReferenceConfig(controller=controller))
        agent.train(EpisodeStats(env), ONE, seed=3)
        obs, info = env.reset(seed=1)
        actions = []
        for _ in range(500):
            action = agent.act(obs, True, info)
            actions.append(action)
            obs, *_, info = env.step(action)
        counts = np.bincount(actions, minlength=env.task.n_levels)
        if expected is None:
            assert env.action_levels_deg[actions[0]] == 0.0 and counts[actions[0]] == 500
        else:
            assert counts.min() > 0 and counts.max() < 2 * 500 / env.task.n_levels


def test_random_differs_between_run_seeds():
    a, env = designed("random", seed=0, task={"duration_s": 20.0})
    b, env2 = designed("random", seed=1, task={"duration_s": 20.0})
    assert scored(a, env, [5])[0]["q_rmse_deg_s"] != scored(b, env2, [5])[0]["q_rmse_deg_s"]


@pytest.mark.parametrize("controller", ["hold-trim", "random", "mpc", "oracle"])
def test_a_saved_agent_acts_as_it_did(tmp_path, controller):
    agent, env = designed(controller, task={"duration_s": 10.0})
    agent.save(tmp_path / "agent.npz")
    loaded = ReferenceAgent.load(tmp_path / "agent.npz")
    assert loaded.config == agent.config and loaded.seed == agent.seed
    assert without_timing(scored(loaded, env, [4])) == without_timing(scored(agent, env, [4]))


def test_loading_a_file_that_is_not_a_reference_agent_names_it(tmp_path):
    path = tmp_path / "agent.npz"
    np.savez(path, meta=np.array('{"format": "other/1"}'))
    with pytest.raises(StoredFileError, match="agent.npz"):
        ReferenceAgent.load(path)


def test_an_interrupted_training_resumes_to_the_same_episodes(tmp_path):
    schedule = Schedule(n_episodes=3, greedy_last=3, decay_at=())
    task = {"duration_s": 10.0}
    whole = ReferenceAgent(ReferenceConfig(controller="random")).train(
        EpisodeStats(F16PitchTrackEnv("lti-thesis", task=task)), schedule, seed=2)

    def stop_after_two(m):
        if m.episode == 1:
            raise KeyboardInterrupt

    checkpoint = tmp_path / "checkpoint.npz"
    with pytest.raises(KeyboardInterrupt):
        ReferenceAgent(ReferenceConfig(controller="random")).train(
            EpisodeStats(F16PitchTrackEnv("lti-thesis", task=task)), schedule, seed=2,
            callback=stop_after_two, checkpoint_path=checkpoint, checkpoint_every=1)
    resumed = ReferenceAgent(ReferenceConfig(controller="random")).train(
        EpisodeStats(F16PitchTrackEnv("lti-thesis", task=task)), schedule, seed=2,
        checkpoint_path=checkpoint, checkpoint_every=1)
    assert resumed == whole


@pytest.mark.parametrize(("values", "key"), [
    ({"controller": "moon"}, "controller"), ({"horizon": 0}, "horizon"),
    ({"limit_deg": -1.0}, "limit_deg"), ({"controler": "mpc"}, "controler")])
def test_a_bad_config_is_refused_naming_the_key(values, key):
    with pytest.raises(ValueError, match=key):
        ReferenceConfig.from_dict(values)


def test_the_model_based_controllers_refuse_more_authority_than_the_task_has():
    env = F16PitchTrackEnv("lti-thesis", continuous=True)
    agent = ReferenceAgent(ReferenceConfig(controller="oracle", limit_deg=2.0))
    with pytest.raises(ValueError, match="max_elevator_deg"):
        agent.design(env)


@pytest.mark.parametrize("method", ["train", "act", "save", "load"])
def test_the_agent_has_the_protocols_signature(method):
    def parameters(function):
        return [(p.name, p.kind, p.default) for p in inspect.signature(function).parameters
                .values() if p.name not in ("self", "cls")]

    assert parameters(getattr(ReferenceAgent, method)) == parameters(getattr(Agent, method))
    assert isinstance(ReferenceAgent(), Agent)


def test_on_jsbsim_the_oracle_flies_its_plan_and_records_its_bound():
    agent, env = designed("oracle", backend="jsbsim", task={"duration_s": 20.0})
    rows = scored(agent, env, [10000, 10001])
    notes = agent.evaluation_notes()
    assert notes["model"] != "" and len(notes["bound_q_rmse_deg_s"]) == 2
    assert notes["bound_out_of_band_steps"] == [0, 0]
    # JSBSim is not its linearisation: the flown RMSE differs from the bound.
    assert [r["q_rmse_deg_s"] for r in rows] != pytest.approx(notes["bound_q_rmse_deg_s"])


def test_on_jsbsim_the_mpc_is_offset_free_and_a_saved_one_stays_so(tmp_path):
    agent, env = designed("mpc", backend="jsbsim", task={"duration_s": 20.0})
    rows = scored(agent, env, [10000])
    assert agent.evaluation_notes()["offset_free"] is True
    assert rows[0]["cost"] == 0.0 and rows[0]["termination"] == "time"
    agent.save(tmp_path / "agent.npz")
    loaded = ReferenceAgent.load(tmp_path / "agent.npz")
    assert loaded.design_.offset_free is True
    assert without_timing(scored(loaded, env, [10000])) == without_timing(rows)


@pytest.mark.slow
@pytest.mark.parametrize("vt,h", CONDITIONS, ids=lambda v: f"{v:g}")
def test_on_jsbsim_the_mpc_holds_the_band_and_tracks_better_than_the_lqr(vt, h):
    # Without the disturbance estimate the MPC lost the aircraft at 900 ft/s on every
    # evaluation seed (alpha out of the tables at about 57 s); the LQR's q RMSE there is
    # 0.49 deg/s, and a reference that knows the reference must do better.
    agent, env = designed("mpc", vt=vt, h=h, backend="jsbsim", train=False)
    rows = scored(agent, env, [10000, 10003, 10007])
    assert [r["termination"] for r in rows] == ["time"] * 3
    assert [r["cost"] for r in rows] == [0.0] * 3
    assert all(r["max_abs_h_err_ft"] <= 500.0 for r in rows)
    assert all(r["q_rmse_deg_s"] < 0.4 for r in rows)
