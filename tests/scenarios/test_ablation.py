"""The model ablation of ``flightbench fidelity`` (section 7)."""

import numpy as np
import pytest

from agents.schedule import Schedule
from agents.tabular import TabularConfig
from agents.tabular.lockstep import THESIS_STACK, LockstepTabular
from aircraft import StateIndex, TrimCondition, thesis_model_for
from aircraft.linearise import linearise
from envs import BatchedLTIVectorEnv, F16PitchTrackEnv
from envs.task import TaskConfig
from scenarios.cli import main
from scenarios.studies.ablation import VARIANTS, model_variants, run_ablation

VALIDATION = TrimCondition(500.0, 10000.0)
SHORT = Schedule(n_episodes=12, greedy_every=0, greedy_last=4, decay_at=())
TASK = TaskConfig(duration_s=20.0)


@pytest.fixture(scope="module")
def variants():
    return model_variants(thesis_model_for(VALIDATION), linearise(VALIDATION))


def test_each_variant_takes_exactly_its_group_from_jsbsim(variants):
    thesis, jsbsim = variants["published"], variants["jsbsim"]
    assert list(variants) == list(VARIANTS)
    swapped = {"h row": StateIndex.H, "alpha row": StateIndex.ALPHA, "q row": StateIndex.Q}
    for name, row in swapped.items():
        model = variants[name]
        np.testing.assert_array_equal(model.A[row], jsbsim.A[row])
        others = [i for i in range(5) if i != row]
        np.testing.assert_array_equal(model.A[others], thesis.A[others])
        np.testing.assert_array_equal(model.B, thesis.B)
    np.testing.assert_array_equal(variants["B"].A, thesis.A)
    np.testing.assert_array_equal(variants["B"].B, jsbsim.B)
    every = variants["all four"]
    np.testing.assert_array_equal(every.B, jsbsim.B)
    for row in swapped.values():
        np.testing.assert_array_equal(every.A[row], jsbsim.A[row])
    # the airspeed row stays the thesis's: "all four" is not JSBSim's model
    np.testing.assert_array_equal(every.A[StateIndex.VT], thesis.A[StateIndex.VT])


def test_the_published_variant_learns_exactly_what_the_backend_does(variants):
    rows = run_ablation(VALIDATION, {"published": variants["published"]}, TASK,
                        TabularConfig(), THESIS_STACK, SHORT, [0, 1])
    env = BatchedLTIVectorEnv(1, backend="lti-thesis", vt_fps=500.0, h_ft=10000.0, task=TASK)
    history = LockstepTabular(env, TabularConfig(), seeds=[0, 1]).train(SHORT)
    per_seed = history.q_rmse[:, -4:].mean(axis=1)
    assert rows[0].q_rmse == pytest.approx(float(per_seed.mean()), rel=0, abs=0)
    assert rows[0].q_rmse_range == (float(per_seed.min()), float(per_seed.max()))


def test_a_swapped_model_changes_what_is_learnt(variants):
    rows = run_ablation(VALIDATION, {k: variants[k] for k in ("published", "B")}, TASK,
                        TabularConfig(), THESIS_STACK, SHORT, [0])
    assert rows[0].q_rmse != rows[1].q_rmse


def test_an_env_refuses_a_model_of_another_condition_or_backend(variants):
    with pytest.raises(ValueError, match="trimmed at"):
        F16PitchTrackEnv(backend="lti-thesis", model=variants["B"])  # default 900 ft/s
    with pytest.raises(ValueError, match="expected an LTIModel"):
        F16PitchTrackEnv(backend="jsbsim", vt_fps=500.0, h_ft=10000.0, model=variants["B"])


def test_the_report_has_the_ablation_section(tmp_path, capsys):
    scenario = tmp_path / "tiny.yaml"
    scenario.write_text(
        "name: tiny\nbackends: [lti-thesis]\nconditions: [{vt_fps: 500.0, h_ft: 10000.0}]\n"
        "task: {duration_s: 20.0}\n"
        "agents: [{name: q, kind: tabular, safety: [pure]}]\n"
        "protocol: {episodes: 8, greedy_every: 0, greedy_last: 2, decay_at: [],"
        " train_seeds: [0, 1], eval_seeds: [5]}\n")
    out = tmp_path / "out"
    args = ["fidelity", "--vt", "500", "--h", "10000", "--out", str(out), "--duration", "10",
            "--rates", "120", "--repeats", "1", "--ablation-scenario", str(scenario)]
    assert main(args) == 0
    text = (out / "vt500-h10000" / "report.md").read_text()
    assert "## 7. Which difference a learner feels" in text
    for variant in VARIANTS:
        assert f"| {variant} |" in text
    assert f"--ablation-scenario {scenario}" in text
