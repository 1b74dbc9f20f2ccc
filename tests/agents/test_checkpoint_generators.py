"""Checkpoints carry the env stack's generators through the layers' rng_state contract."""

import json
import os
import stat

import numpy as np
import pytest

from agents.base import restore_generators
from agents.schedule import Schedule
from agents.storage import StoredFileError, atomic_write, current_umask
from agents.tabular import TabularAgent
from envs import F16PitchTrackEnv
from envs.wrappers import BacktrackingShield, PotentialFieldWrapper, TableDiscretisation

SCHEDULE = Schedule(n_episodes=6, greedy_every=3, greedy_last=1, decay_at=())


def shielded_stack():
    """The random override draws from the shield's own generator on every intervention."""
    base = F16PitchTrackEnv("lti-thesis", task={"duration_s": 20.0})
    return TableDiscretisation(BacktrackingShield(PotentialFieldWrapper(base), u_high=1.0))


class Interrupted(Exception):
    pass


def stop_at(episode):
    def callback(metrics):
        if metrics.episode == episode:
            raise Interrupted
    return callback


def interrupted_checkpoint(path):
    with pytest.raises(Interrupted):
        TabularAgent().train(shielded_stack(), SCHEDULE, seed=3, checkpoint_path=path,
                             checkpoint_every=1, callback=stop_at(3))


def test_resumed_shielded_run_is_bit_identical(tmp_path):
    full_agent = TabularAgent()
    full = full_agent.train(shielded_stack(), SCHEDULE, seed=3)
    assert sum(m.interventions for m in full) > 0  # the shield's generator was used
    path = tmp_path / "ckpt.npz"
    interrupted_checkpoint(path)
    resumed_agent = TabularAgent()
    resumed = resumed_agent.train(shielded_stack(), SCHEDULE, seed=3, checkpoint_path=path)
    assert resumed == full
    np.testing.assert_array_equal(resumed_agent.q, full_agent.q)


def test_checkpoints_naming_generators_by_attribute_still_resume(tmp_path):
    """Files written before the contract keyed generators by attribute (``._rng``)."""
    full = TabularAgent().train(shielded_stack(), SCHEDULE, seed=3)
    path = tmp_path / "ckpt.npz"
    interrupted_checkpoint(path)
    with np.load(path, allow_pickle=False) as npz:
        arrays = {name: npz[name] for name in npz.files}
    meta = json.loads(str(arrays["meta"]))
    assert sorted(key.rsplit(".", 1)[1] for key in meta["env_rngs"]) == ["np_random", "rng"]
    meta["env_rngs"] = {key.replace(".rng", "._rng").replace(".np_random", "._np_random"): value
                        for key, value in meta["env_rngs"].items()}
    np.savez(path, **{**arrays, "meta": np.array(json.dumps(meta))})
    assert TabularAgent().train(shielded_stack(), SCHEDULE, seed=3, checkpoint_path=path) == full


def test_generators_of_another_stack_are_refused_naming_the_file(tmp_path):
    env = shielded_stack()
    env.reset(seed=0)
    state = np.random.default_rng(0).bit_generator.state
    with pytest.raises(StoredFileError, match="ckpt.npz.*no such layer"):
        restore_generators(env, {"1:RewardShaping.rng": state}, tmp_path / "ckpt.npz")
    with pytest.raises(StoredFileError, match="expected a mapping"):
        restore_generators(env, [state], tmp_path / "ckpt.npz")


def test_storage_reads_the_umask_without_changing_it(tmp_path, monkeypatch):
    def refuse(mask):
        raise AssertionError("os.umask was called")

    old = os.umask(0o027)
    try:
        if os.path.exists("/proc/self/status"):
            monkeypatch.setattr(os, "umask", refuse)
        assert current_umask() == 0o027
        target = atomic_write(tmp_path / "out.bin", lambda fh: fh.write(b"x"))
        assert stat.S_IMODE(target.stat().st_mode) == 0o640
    finally:
        monkeypatch.undo()
        os.umask(old)


def test_importing_the_agents_sets_no_umask():
    """The import alone must not touch the process's umask (it used to set 0 for a moment)."""
    import subprocess
    import sys

    code = ("import os\nos.umask = lambda m: (_ for _ in ()).throw(AssertionError('umask'))\n"
            "import agents.base, agents.storage, agents.classical\n")
    subprocess.run([sys.executable, "-c", code], check=True, env={**os.environ})
