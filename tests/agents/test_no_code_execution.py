"""Stored agents and checkpoints cannot carry code: planted payloads are refused, never run.

Each poisoned-file test plants a payload whose unpickling would create a marker file, loads
the file through one of the project's entry points, checks that the file is refused with an
error naming it and that the marker is absent, and then, as a control, unpickles the same
bytes the unsafe way and checks that the marker appears: the test would fail if the project
ran the payload. A static scan of the package source backs this up for every load path.
"""

from __future__ import annotations

import ast
import dataclasses
import io
import json
import os
import pathlib
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
import yaml
from stable_baselines3.common.save_util import load_from_zip_file, save_to_zip_file

from agents import DQNConfig, SACConfig, SB3AlgorithmAgent, Schedule, TabularAgent, TabularConfig
from agents.base import StoredFileError
from envs import F16PitchTrackEnv

REPO = Path(__file__).resolve().parents[2]
PACKAGES = ("aircraft", "envs", "agents", "scenarios")
QUICK = DQNConfig(learning_starts=5, batch_size=8, buffer_size=200, net_arch=(8,))
QUICK_SAC = SACConfig(learning_starts=5, batch_size=8, buffer_size=200, net_arch=(8,))


class Payload:
    """Unpickling this creates ``marker``: the stand-in for an attacker's code."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return pathlib.Path.touch, (pathlib.Path(self.marker),)


@pytest.fixture
def marker(tmp_path: Path) -> Path:
    return tmp_path / "payload-ran"


# ----------------------------------------------------------------------------- payloads


def plant_sb3_zip(path: Path, marker: Path) -> Path:
    """An SB3-style zip: its ``data`` JSON holds a ``:serialized:`` (cloudpickle) entry."""
    save_to_zip_file(path, data={"policy_class": Payload(marker), "n_envs": 1},
                     params={"policy": {"w": th.zeros(2)}})
    data = json.loads(zip_member(path, "data"))
    assert ":serialized:" in data["policy_class"]
    return path


def run_sb3_zip(path_or_bytes: Path | bytes) -> None:
    """Control: what SB3's loader does to such a zip (cloudpickle on every entry)."""
    source = io.BytesIO(path_or_bytes) if isinstance(path_or_bytes, bytes) else path_or_bytes
    load_from_zip_file(source, device="cpu")


def torch_payload(marker: Path) -> np.ndarray:
    """A torch file holding a pickled object, as the bytes of an ``.npz`` member."""
    buffer = io.BytesIO()
    th.save({"weight": th.zeros(2), "extra": Payload(marker)}, buffer)
    return np.frombuffer(buffer.getvalue(), dtype=np.uint8)


def run_torch_payload(blob: np.ndarray) -> None:
    """Control: torch's unrestricted loader on those bytes."""
    th.load(io.BytesIO(blob.tobytes()), weights_only=False)


def object_array(marker: Path) -> np.ndarray:
    """An object array: ``np.save`` pickles it into the ``.npy`` member."""
    return np.array([Payload(marker)], dtype=object)


def run_npz_member(path: Path, name: str) -> None:
    """Control: NumPy's loader with pickles allowed."""
    with np.load(path, allow_pickle=True) as npz:
        npz[name]


def members(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as npz:
        return {name: npz[name] for name in npz.files}


def zip_member(path: Path, name: str) -> bytes:
    import zipfile

    with zipfile.ZipFile(path) as z:
        return z.read(name)


def replace_member(path: Path, name: str, value: np.ndarray) -> None:
    """Rewrite a clean ``.npz`` written by the project with one member planted."""
    arrays = members(path)
    arrays[name] = value
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


def control(marker: Path, detonate) -> None:
    """The payload is live: unpickled the unsafe way, it does create the marker."""
    assert not marker.exists(), "the project ran the payload"
    detonate()
    assert marker.exists(), "the planted payload is inert: the test would prove nothing"
    marker.unlink()


# ----------------------------------------------------------------------------- helpers


def f16(duration_s: float = 1.0) -> F16PitchTrackEnv:
    return F16PitchTrackEnv(backend="lti-thesis", task={"duration_s": duration_s})


def schedule(n: int) -> Schedule:
    return Schedule(n_episodes=n, greedy_every=0, greedy_last=1, decay_at=())


class Interrupt(Exception):
    pass


def interrupted(train, path: Path, stop_at: int = 1) -> None:
    """Run ``train(callback, checkpoint_path)`` until the episode ``stop_at``: a checkpoint
    of an unfinished run is left at ``path``."""

    def stop(m):
        if m.episode == stop_at:
            raise Interrupt

    with pytest.raises(Interrupt):
        train(stop, path)
    assert path.exists()


@pytest.fixture(scope="module")
def clean_dqn_files(tmp_path_factory) -> dict[str, bytes]:
    """A DQN agent file and a checkpoint of an unfinished run, as the project writes them."""
    folder = tmp_path_factory.mktemp("clean")
    agent = SB3AlgorithmAgent(QUICK)
    agent.train(f16(), schedule(2), seed=0)
    agent.save(folder / "agent.zip")
    interrupted(lambda cb, p: SB3AlgorithmAgent(QUICK).train(f16(), schedule(3), seed=0,
                                                             callback=cb, checkpoint_path=p,
                                                             checkpoint_every=1),
                folder / "checkpoint.npz")
    return {name: (folder / name).read_bytes() for name in ("agent.zip", "checkpoint.npz")}


def assert_refused(exc_info, path: Path) -> None:
    assert str(path) in str(exc_info.value)
    assert "\n" not in str(exc_info.value)


# ----------------------------------------------------------------------------- DQN agents


def test_clean_files_still_load(clean_dqn_files, tmp_path):
    # The reference for the planted variants below: untouched, both files work.
    path = tmp_path / "agent.zip"
    path.write_bytes(clean_dqn_files["agent.zip"])
    obs = np.zeros(6)
    assert SB3AlgorithmAgent.load(path).act(obs) in range(11)
    ckpt = tmp_path / "checkpoint.npz"
    ckpt.write_bytes(clean_dqn_files["checkpoint.npz"])
    assert len(SB3AlgorithmAgent(QUICK).train(f16(), schedule(3), seed=0,
                                              checkpoint_path=ckpt)) == 3


@pytest.mark.parametrize("old", ["flightbench.dqn/2", "flightbench.sac/1", "flightbench.sb3/1"])
def test_files_of_the_agents_before_the_presets_are_refused(clean_dqn_files, tmp_path, old):
    # DQN and SAC had agent files of their own, and kind sb3 an earlier one; the one SB3
    # agent reads its own format only, and says which it found.
    path = tmp_path / "agent.zip"
    path.write_bytes(clean_dqn_files["agent.zip"])
    meta = json.loads(str(members(path)["meta"]))
    replace_member(path, "meta", np.array(json.dumps({**meta, "format": old})))
    with pytest.raises(StoredFileError, match=f"has format '{old}'") as exc_info:
        SB3AlgorithmAgent.load(path)
    assert_refused(exc_info, path)
    ckpt = tmp_path / "checkpoint.npz"
    ckpt.write_bytes(clean_dqn_files["checkpoint.npz"])
    meta = json.loads(str(members(ckpt)["meta"]))
    checkpoint_format = old.replace("/", "-checkpoint/")
    replace_member(ckpt, "meta", np.array(json.dumps({**meta, "format": checkpoint_format})))
    with pytest.raises(StoredFileError, match="format") as exc_info:
        SB3AlgorithmAgent(QUICK).train(f16(), schedule(3), seed=0, checkpoint_path=ckpt)
    assert_refused(exc_info, ckpt)


def test_dqn_load_refuses_an_sb3_zip_with_a_serialized_entry(tmp_path, marker):
    path = plant_sb3_zip(tmp_path / "agent.zip", marker)
    with pytest.raises(StoredFileError, match="lacks the members") as exc_info:
        SB3AlgorithmAgent.load(path)
    assert_refused(exc_info, path)
    control(marker, lambda: run_sb3_zip(path))


@pytest.mark.parametrize("member", SB3AlgorithmAgent.STATE_DICTS)
def test_dqn_load_refuses_a_torch_member_holding_an_object(clean_dqn_files, tmp_path, marker,
                                                           member):
    path = tmp_path / "agent.zip"
    path.write_bytes(clean_dqn_files["agent.zip"])
    blob = torch_payload(marker)
    replace_member(path, member, blob)
    with pytest.raises(StoredFileError, match=f"'{member}' is not a plain tensor") as exc_info:
        SB3AlgorithmAgent.load(path)
    assert_refused(exc_info, path)
    control(marker, lambda: run_torch_payload(blob))


@pytest.mark.parametrize("member", ["meta", "observation_low"])
def test_dqn_load_refuses_an_object_array_member(clean_dqn_files, tmp_path, marker, member):
    path = tmp_path / "agent.zip"
    path.write_bytes(clean_dqn_files["agent.zip"])
    replace_member(path, member, object_array(marker))
    with pytest.raises(StoredFileError, match="Object arrays cannot be loaded") as exc_info:
        SB3AlgorithmAgent.load(path)
    assert_refused(exc_info, path)
    control(marker, lambda: run_npz_member(path, member))


# ----------------------------------------------------------------------------- DQN resume


def test_dqn_resume_refuses_the_old_checkpoint_holding_an_sb3_zip(tmp_path, marker):
    # The checkpoint format SB3's own save gave: the model as a zip member, read by SB3's load.
    zipped = plant_sb3_zip(tmp_path / "model.zip", marker).read_bytes()
    meta = {"format": "flightbench.dqn-checkpoint/1", "config": QUICK.to_dict(),
            "schedule": dataclasses.asdict(schedule(3)), "seed": 0, "next_episode": 0,
            "history": []}
    path = tmp_path / "checkpoint.npz"
    np.savez(path, meta=np.array(json.dumps(meta)),
             model=np.frombuffer(zipped, dtype=np.uint8))
    with pytest.raises(StoredFileError, match="format") as exc_info:
        SB3AlgorithmAgent(QUICK).train(f16(), schedule(3), seed=0, checkpoint_path=path)
    assert_refused(exc_info, path)
    control(marker, lambda: run_sb3_zip(zipped))


@pytest.mark.parametrize("member", SB3AlgorithmAgent.STATE_DICTS)
def test_dqn_resume_refuses_a_torch_member_holding_an_object(clean_dqn_files, tmp_path, marker,
                                                             member):
    path = tmp_path / "checkpoint.npz"
    path.write_bytes(clean_dqn_files["checkpoint.npz"])
    blob = torch_payload(marker)
    replace_member(path, member, blob)
    with pytest.raises(StoredFileError, match="not a plain tensor") as exc_info:
        SB3AlgorithmAgent(QUICK).train(f16(), schedule(3), seed=0, checkpoint_path=path)
    assert_refused(exc_info, path)
    control(marker, lambda: run_torch_payload(blob))


@pytest.mark.parametrize("member", ["meta", "buffer_rewards", "torch_rng"])
def test_dqn_resume_refuses_an_object_array_member(clean_dqn_files, tmp_path, marker, member):
    path = tmp_path / "checkpoint.npz"
    path.write_bytes(clean_dqn_files["checkpoint.npz"])
    replace_member(path, member, object_array(marker))
    with pytest.raises(StoredFileError, match="Object arrays") as exc_info:
        SB3AlgorithmAgent(QUICK).train(f16(), schedule(3), seed=0, checkpoint_path=path)
    assert_refused(exc_info, path)
    control(marker, lambda: run_npz_member(path, member))


def test_dqn_resume_refuses_malformed_members_naming_the_file(clean_dqn_files, tmp_path):
    # No payload here: what a damaged or foreign file gives instead of a KeyError or a cast.
    path = tmp_path / "checkpoint.npz"
    for member, value, message in [
        ("buffer_rewards", np.zeros((3, 1), dtype=np.float64), "buffer_rewards"),
        ("torch_rng", np.zeros(4, dtype=np.float32), "torch_rng"),
        ("torch_state", np.frombuffer(b"not torch", dtype=np.uint8), "not a plain tensor"),
    ]:
        path.write_bytes(clean_dqn_files["checkpoint.npz"])
        replace_member(path, member, value)
        with pytest.raises(StoredFileError, match=message) as exc_info:
            SB3AlgorithmAgent(QUICK).train(f16(), schedule(3), seed=0, checkpoint_path=path)
        assert_refused(exc_info, path)
    path.write_bytes(clean_dqn_files["checkpoint.npz"])
    meta = json.loads(str(members(path)["meta"]))
    meta["env_rngs"] = {key: {**state, "bit_generator": "seed"}
                        for key, state in meta["env_rngs"].items()}
    replace_member(path, "meta", np.array(json.dumps(meta)))
    with pytest.raises(StoredFileError, match="not one of NumPy's bit generators"):
        SB3AlgorithmAgent(QUICK).train(f16(), schedule(3), seed=0, checkpoint_path=path)
    path.write_bytes(b"PK but not a zip")
    with pytest.raises(StoredFileError, match="not an .npz"):
        SB3AlgorithmAgent(QUICK).train(f16(), schedule(3), seed=0, checkpoint_path=path)


# ----------------------------------------------------------------------------- SAC


def f16_continuous(duration_s: float = 1.0) -> F16PitchTrackEnv:
    return F16PitchTrackEnv(backend="lti-thesis", task={"duration_s": duration_s},
                            continuous=True)


def train_sac(callback=None, path=None) -> SB3AlgorithmAgent:
    agent = SB3AlgorithmAgent(QUICK_SAC)
    agent.train(f16_continuous(), schedule(3), seed=0, callback=callback, checkpoint_path=path,
                checkpoint_every=1)
    return agent


@pytest.fixture(scope="module")
def clean_sac_files(tmp_path_factory) -> dict[str, bytes]:
    """A SAC agent file and a checkpoint of an unfinished run, as the project writes them."""
    folder = tmp_path_factory.mktemp("clean-sac")
    train_sac().save(folder / "agent.npz")
    interrupted(lambda cb, p: train_sac(cb, p), folder / "checkpoint.npz")
    return {name: (folder / name).read_bytes() for name in ("agent.npz", "checkpoint.npz")}


def test_clean_sac_files_still_load(clean_sac_files, tmp_path):
    path = tmp_path / "agent.npz"
    path.write_bytes(clean_sac_files["agent.npz"])
    assert SB3AlgorithmAgent.load(path).act(np.zeros(6)).shape == (1,)
    ckpt = tmp_path / "checkpoint.npz"
    ckpt.write_bytes(clean_sac_files["checkpoint.npz"])
    assert len(SB3AlgorithmAgent(QUICK_SAC).train(f16_continuous(), schedule(3), seed=0,
                                         checkpoint_path=ckpt)) == 3


def test_sac_load_refuses_an_sb3_zip_with_a_serialized_entry(tmp_path, marker):
    path = plant_sb3_zip(tmp_path / "agent.npz", marker)
    with pytest.raises(StoredFileError, match="lacks the members") as exc_info:
        SB3AlgorithmAgent.load(path)
    assert_refused(exc_info, path)
    control(marker, lambda: run_sb3_zip(path))


@pytest.mark.parametrize("member", SB3AlgorithmAgent.STATE_DICTS)
def test_sac_load_refuses_a_torch_member_holding_an_object(clean_sac_files, tmp_path, marker,
                                                           member):
    path = tmp_path / "agent.npz"
    path.write_bytes(clean_sac_files["agent.npz"])
    blob = torch_payload(marker)
    replace_member(path, member, blob)
    with pytest.raises(StoredFileError, match=f"'{member}' is not a plain tensor") as exc_info:
        SB3AlgorithmAgent.load(path)
    assert_refused(exc_info, path)
    control(marker, lambda: run_torch_payload(blob))


@pytest.mark.parametrize("member", ["meta", "observation_low", "env_action_high"])
def test_sac_load_refuses_an_object_array_member(clean_sac_files, tmp_path, marker, member):
    path = tmp_path / "agent.npz"
    path.write_bytes(clean_sac_files["agent.npz"])
    replace_member(path, member, object_array(marker))
    with pytest.raises(StoredFileError, match="Object arrays cannot be loaded") as exc_info:
        SB3AlgorithmAgent.load(path)
    assert_refused(exc_info, path)
    control(marker, lambda: run_npz_member(path, member))


@pytest.mark.parametrize("member", SB3AlgorithmAgent.STATE_DICTS)
def test_sac_resume_refuses_a_torch_member_holding_an_object(clean_sac_files, tmp_path, marker,
                                                             member):
    path = tmp_path / "checkpoint.npz"
    path.write_bytes(clean_sac_files["checkpoint.npz"])
    blob = torch_payload(marker)
    replace_member(path, member, blob)
    with pytest.raises(StoredFileError, match="not a plain tensor") as exc_info:
        SB3AlgorithmAgent(QUICK_SAC).train(f16_continuous(), schedule(3), seed=0,
                                           checkpoint_path=path)
    assert_refused(exc_info, path)
    control(marker, lambda: run_torch_payload(blob))


@pytest.mark.parametrize("member", ["meta", "buffer_actions", "torch_rng"])
def test_sac_resume_refuses_an_object_array_member(clean_sac_files, tmp_path, marker, member):
    path = tmp_path / "checkpoint.npz"
    path.write_bytes(clean_sac_files["checkpoint.npz"])
    replace_member(path, member, object_array(marker))
    with pytest.raises(StoredFileError, match="Object arrays") as exc_info:
        SB3AlgorithmAgent(QUICK_SAC).train(f16_continuous(), schedule(3), seed=0,
                                           checkpoint_path=path)
    assert_refused(exc_info, path)
    control(marker, lambda: run_npz_member(path, member))


def test_sac_resume_refuses_an_sb3_zip_as_checkpoint(tmp_path, marker):
    path = plant_sb3_zip(tmp_path / "checkpoint.npz", marker)
    with pytest.raises(StoredFileError) as exc_info:
        SB3AlgorithmAgent(QUICK_SAC).train(f16_continuous(), schedule(3), seed=0,
                                           checkpoint_path=path)
    assert_refused(exc_info, path)
    control(marker, lambda: run_sb3_zip(path))


# ----------------------------------------------------------------------------- tabular


def cliff() -> gym.Env:
    return gym.make("CliffWalking-v1", max_episode_steps=30)


def test_tabular_load_refuses_an_object_array_table(tmp_path, marker):
    path = tmp_path / "agent.npz"
    np.savez(path, q=object_array(marker), meta=np.array(json.dumps(
        {"format": "flightbench.tabular/1", "config": TabularConfig().to_dict(),
         "obs_start": 0, "act_start": 0})))
    with pytest.raises(StoredFileError, match="Object arrays") as exc_info:
        TabularAgent.load(path)
    assert_refused(exc_info, path)
    control(marker, lambda: run_npz_member(path, "q"))


@pytest.mark.parametrize("member", ["q", "meta"])
def test_tabular_resume_refuses_an_object_array_member(tmp_path, marker, member):
    path = tmp_path / "checkpoint.npz"
    interrupted(lambda cb, p: TabularAgent().train(cliff(), schedule(3), seed=0, callback=cb,
                                                   checkpoint_path=p, checkpoint_every=1), path)
    replace_member(path, member, object_array(marker))
    with pytest.raises(StoredFileError, match="Object arrays") as exc_info:
        TabularAgent().train(cliff(), schedule(3), seed=0, checkpoint_path=path)
    assert_refused(exc_info, path)
    control(marker, lambda: run_npz_member(path, member))


# ----------------------------------------------------------------------------- the CLI


def cli(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "scenarios.cli", *args], capture_output=True,
                          text=True, cwd=cwd, env=env, check=False, timeout=300)


def flat(text: str) -> str:
    """Text without whitespace: the console may wrap a long path."""
    return "".join(text.split())


def tiny_scenario(name: str, kind: str, backends: list[str], episodes: int = 3) -> dict:
    params = ({"learning_starts": 5, "batch_size": 8, "buffer_size": 100, "net_arch": [8]}
              if kind == "dqn" else {})
    return {
        "name": name, "backends": backends, "task": {"duration_s": 1.0},
        "agents": [{"name": "a", "kind": kind, "params": params,
                    "safety": ["none" if kind == "dqn" else "pure"]}],
        "protocol": {"episodes": episodes, "greedy_every": 0, "greedy_last": 1, "decay_at": [],
                     "train_seeds": [0], "eval_seeds": [5], "checkpoint_every": 1},
        "log": {"telemetry": "none"},
    }


@pytest.mark.parametrize("kind", ["dqn", "tabular"])
def test_cli_transfer_refuses_a_planted_agent_file(tmp_path, marker, kind):
    # A store of complete runs on both models, whose agent files were swapped for payloads.
    from scenarios.config.schema import expand, validate
    from scenarios.results import store
    from scenarios.run.configs import resolve

    scenario = validate(tiny_scenario("planted", kind, ["lti-thesis", "jsbsim"]))
    root = tmp_path / "runs"
    planted = []
    for spec in expand(scenario):
        config = resolve(scenario, spec)
        run = root / config["run_id"]
        run.mkdir(parents=True)
        store.write_json(run / store.CONFIG, config)
        store.write_json(run / store.SUMMARY, {"status": "complete"})
        agent_file = run / store.AGENT_FILES[kind]
        if kind == "dqn":
            plant_sb3_zip(agent_file, marker)
        else:
            np.savez(agent_file, q=object_array(marker), meta=np.array("{}"))
        planted.append(agent_file)
    out = tmp_path / "report"
    proc = cli("transfer", "--results", str(root), "--out", str(out), cwd=tmp_path)
    # Each planted run is skipped with a warning naming it; with none left, nothing to do.
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr
    *warnings, last = proc.stderr.strip().splitlines()
    assert len(warnings) == len(planted)
    for path in planted:
        assert sum(str(path.parent) in w and "skipped" in w for w in warnings) == 1
    assert "nothing to transfer" in last
    assert not out.exists()  # nothing written
    if kind == "dqn":
        control(marker, lambda: run_sb3_zip(planted[0]))
    else:
        control(marker, lambda: run_npz_member(planted[0], "q"))


@pytest.mark.parametrize("plant", ["torch-object-in-policy", "old-format-sb3-zip"])
def test_cli_run_refuses_a_planted_checkpoint_of_an_unfinished_run(tmp_path, marker, plant):
    from scenarios.config.schema import expand, validate
    from scenarios.results import store
    from scenarios.run.configs import resolve
    from scenarios.run.runner import execute_run

    raw = tiny_scenario("unfinished", "dqn", ["lti-thesis"], episodes=4)
    scenario = validate(raw)
    config = resolve(scenario, next(iter(expand(scenario))))
    root = tmp_path / "runs"
    run = root / config["run_id"]

    def stop(row):
        if row["episode"] == 2:
            raise Interrupt

    with pytest.raises(Interrupt):
        execute_run(config, run, {}, on_episode=stop)
    checkpoint = run / store.CHECKPOINT
    assert checkpoint.exists() and not (run / store.SUMMARY).exists()
    if plant == "torch-object-in-policy":
        blob = torch_payload(marker)
        replace_member(checkpoint, "torch_state", blob)
        detonate = lambda: run_torch_payload(blob)  # noqa: E731
    else:
        zipped = plant_sb3_zip(tmp_path / "model.zip", marker).read_bytes()
        meta = json.loads(str(members(checkpoint)["meta"]))
        meta["format"] = "flightbench.dqn-checkpoint/1"
        np.savez(checkpoint, meta=np.array(json.dumps(meta)),
                 model=np.frombuffer(zipped, dtype=np.uint8))
        detonate = lambda: run_sb3_zip(zipped)  # noqa: E731
    scenario_file = tmp_path / "unfinished.yaml"
    scenario_file.write_text(yaml.safe_dump(raw))
    proc = cli("run", str(scenario_file), "--results", str(root), "--workers", "1",
               cwd=tmp_path)
    # The refused checkpoint is named in one warning and the run is trained again from the
    # start, so the command still ends with a whole run.
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stdout + proc.stderr
    assert flat(str(checkpoint)) in flat(proc.stdout + proc.stderr)
    assert flat("training it again from episode 0") in flat(proc.stdout + proc.stderr)
    summary = store.read_json(run / store.SUMMARY)
    assert summary["status"] == "complete" and summary["resumed_from_episode"] == 0
    control(marker, detonate)


# ----------------------------------------------------------------------------- static scan


#: Modules whose import alone means unpickling somewhere.
UNPICKLERS = {"cloudpickle", "dill", "joblib", "shelve"}


def forbidden_calls(sources: dict[str, str]) -> list[str]:
    """Every call in ``sources`` (file name -> code) that can unpickle a stored file.

    Flagged: importing cloudpickle (and dill, joblib, shelve); ``pickle.load``/``loads``/
    ``Unpickler``; ``.load`` on a stable-baselines3 class, on a class of the package derived
    from one, or on a ``model``/``policy`` attribute; ``load_from_zip_file`` and
    ``set_parameters``; ``np.load`` without ``allow_pickle=False``; ``torch.load`` without
    ``weights_only=True``.
    """
    trees = {name: ast.parse(text, filename=name) for name, text in sources.items()}
    sb3 = _sb3_classes(trees.values())
    found = []
    for name, tree in trees.items():
        aliases = _module_aliases(tree)
        for node in ast.walk(tree):
            problem = _problem(node, aliases, sb3)
            if problem:
                found.append(f"{name}:{node.lineno}: {problem}")
    return found


def _sb3_classes(trees) -> set[str]:
    names: set[str] = set()
    for tree in trees:
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith(
                    "stable_baselines3"):
                names |= {a.asname or a.name for a in node.names}
    grew = True
    while grew:  # classes of the package derived from SB3's, at any depth
        grew = False
        for tree in trees:
            for node in ast.walk(tree):
                if isinstance(node, ast.ClassDef) and node.name not in names and any(
                        isinstance(b, ast.Name) and b.id in names for b in node.bases):
                    names.add(node.name)
                    grew = True
    return names


def _module_aliases(tree) -> dict[str, str]:
    """Local name -> module, for numpy, torch and pickle (``import numpy as np``)."""
    aliases = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name in ("numpy", "torch", "pickle"):
                    aliases[a.asname or a.name] = a.name
        elif isinstance(node, ast.ImportFrom) and node.module in ("numpy", "torch", "pickle"):
            for a in node.names:
                aliases[a.asname or a.name] = f"{node.module}.{a.name}"
    return aliases


def _keyword_is(call: ast.Call, key: str, value: bool) -> bool:
    return any(k.arg == key and isinstance(k.value, ast.Constant) and k.value.value is value
               for k in call.keywords)


def _problem(node: ast.AST, aliases: dict[str, str], sb3: set[str]) -> str | None:
    if isinstance(node, ast.Import | ast.ImportFrom):
        modules = [a.name for a in node.names] if isinstance(node, ast.Import) else [
            node.module or ""]
        if any(m.split(".")[0] in UNPICKLERS for m in modules):
            return f"imports {modules}"
        if isinstance(node, ast.ImportFrom) and any(
                a.name in ("load_from_zip_file", "load", "loads", "Unpickler")
                and (node.module or "").split(".")[0] in ("pickle", "stable_baselines3")
                for a in node.names):
            return f"imports an unpickler from {node.module}"
        return None
    if not isinstance(node, ast.Call):
        return None
    func = node.func
    if isinstance(func, ast.Name):
        target = aliases.get(func.id, func.id)
        attr, owner = target.rpartition(".")[2], target.rpartition(".")[0]
    elif isinstance(func, ast.Attribute):
        attr = func.attr
        value = func.value
        owner = (aliases.get(value.id, value.id) if isinstance(value, ast.Name)
                 else value.attr if isinstance(value, ast.Attribute) else "")
    else:
        return None
    if attr in ("load_from_zip_file", "set_parameters"):
        return f"calls {attr}"
    if owner == "pickle" and attr in ("load", "loads", "Unpickler"):
        return f"calls pickle.{attr}"
    if attr != "load":
        return None
    if owner == "numpy":
        return None if _keyword_is(node, "allow_pickle", False) else (
            "np.load without allow_pickle=False")
    if owner == "torch":
        return None if _keyword_is(node, "weights_only", True) else (
            "torch.load without weights_only=True")
    if owner in sb3 or owner in ("model", "policy"):
        return f"calls {owner}.load (stable-baselines3 unpickles its zip)"
    return None


def package_sources() -> dict[str, str]:
    return {str(p.relative_to(REPO)): p.read_text(encoding="utf-8")
            for package in PACKAGES for p in sorted((REPO / package).rglob("*.py"))}


def test_no_load_path_of_the_package_can_unpickle():
    sources = package_sources()
    assert len(sources) > 40 and "agents/sb3_generic.py" in sources
    assert forbidden_calls(sources) == []


@pytest.mark.parametrize(("code", "flagged"), [
    ("import cloudpickle", True),
    ("from cloudpickle import loads", True),
    ("import pickle\npickle.loads(b)", True),
    ("import pickle as p\np.load(f)", True),
    ("from pickle import load", True),
    ("import numpy as np\nnp.load(f)", True),
    ("import numpy as np\nnp.load(f, allow_pickle=True)", True),
    ("import numpy as np\nnp.load(f, allow_pickle=False)", False),
    ("from numpy import load\nload(f)", True),
    ("import torch as th\nth.load(f)", True),
    ("import torch as th\nth.load(f, weights_only=False)", True),
    ("import torch as th\nth.load(f, weights_only=True)", False),
    ("from stable_baselines3 import DQN\nclass F(DQN): pass\nclass G(F): pass\nG.load(p)", True),
    ("from stable_baselines3 import DQN\nDQN.load(p)", True),
    ("self.model.load(p)", True),
    ("model.policy.load(p)", True),
    ("from stable_baselines3.common.save_util import load_from_zip_file", True),
    ("model.set_parameters(p)", True),
    ("import json\njson.load(f)", False),
])
def test_the_static_scan_catches_each_forbidden_call(code: str, flagged: bool):
    assert bool(forbidden_calls({"sample.py": code})) is flagged
