"""Malformed inputs of every kind are refused before anything runs.

Each case is one hostile input to ``flightbench run``, ``sweep`` or ``gridworld``: the
command must exit with status 2 and print one line that names the file (or the option), the
key and what was expected, without a traceback, and leave the results directory absent.
"""

from __future__ import annotations

import copy
import math
import re
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import pytest
import yaml

import envs  # noqa: F401  (registers the envs)
from scenarios import cli
from scenarios.config.preflight import machine_memory_bytes

REPO = Path(__file__).resolve().parents[2]

RUN = {
    "name": "bad", "backends": ["lti-thesis"],
    "agents": [{"name": "q", "kind": "tabular", "safety": ["pure"]}],
    "protocol": {"episodes": 2, "greedy_every": 0, "greedy_last": 1, "decay_at": [],
                 "train_seeds": [0], "eval_seeds": [1], "checkpoint_every": 0},
    "log": {"telemetry": "none"},
}
JSBSIM = {**RUN, "backends": ["jsbsim"]}
DQN = {**RUN, "agents": [{"name": "d", "kind": "dqn", "safety": ["none"], "params": {}}]}
SWEEP = {**RUN, "sweep": {"parameters": [{"name": "alpha", "values": [0.5]}]}}
STUDY = {"name": "bad", "kind": "comparison", "max_steps": 20, "seeds": 1,
         "schedule": {"n_episodes": 2, "greedy_last": 1}, "algorithms": ["pure"]}


def variant(base: dict[str, Any], **changes: Any) -> str:
    """``base`` as YAML with ``changes`` applied; keys are paths like ``protocol__episodes``
    (``__`` between keys, a number for a list index)."""
    raw = copy.deepcopy(base)
    for path, value in changes.items():
        parts = [int(p) if p.isdigit() else p for p in path.split("__")]
        node = raw
        for part in parts[:-1]:
            node = node[part]
        node[parts[-1]] = value
    return yaml.safe_dump(raw, sort_keys=False)


@dataclass(frozen=True)
class Case:
    """One malformed input: the file's text, extra arguments, and what the line must say."""

    text: str | bytes | None
    expect: tuple[str, ...]
    args: tuple[str, ...] = ()
    command: str = "run"
    file: str | None = None  # a path used instead of writing ``text`` ({tmp} is replaced)
    extra: dict[str, Any] = field(default_factory=dict)


def nested(depth: int) -> str:
    return "x: " + "[" * depth + "]" * depth + "\n"


CASES: dict[str, Case] = {
    # ---- trim conditions the aircraft cannot fly
    "jsbsim vt 100 ft/s at 45000 ft": Case(
        variant(JSBSIM, conditions=[{"vt_fps": 100.0, "h_ft": 45000.0}]),
        ("conditions[0]", "vt_fps=100, h_ft=45000", "cannot trim")),
    "jsbsim vt 2000 ft/s at 0 ft": Case(
        variant(JSBSIM, conditions=[{"vt_fps": 2000.0, "h_ft": 0.0}]),
        ("conditions[0]", "vt_fps=2000, h_ft=0", "cannot trim")),
    "lti-jsbsim untrimmable condition": Case(
        variant(RUN, backends=["lti-jsbsim"], conditions=[{"vt_fps": 100.0, "h_ft": 45000.0}]),
        ("conditions[0]", "lti-jsbsim", "cannot trim")),
    "second condition untrimmable": Case(
        variant(JSBSIM, conditions=[{"vt_fps": 900.0, "h_ft": 20000.0},
                                    {"vt_fps": 100.0, "h_ft": 45000.0}]),
        ("conditions[1]", "vt_fps=100", "cannot trim")),
    "jsbsim untrimmable in fbw mode": Case(
        variant(JSBSIM, conditions=[{"vt_fps": 100.0, "h_ft": 45000.0}],
                env={"pitch_mode": "fbw"}),
        ("conditions[0]", "fbw pitch mode", "cannot trim")),
    # ---- non-finite values
    "rpf_k inf": Case(variant(RUN, safety={"rpf_k": math.inf}),
                      ("safety.rpf_k", "inf", "finite number")),
    "rpf_k nan": Case(variant(RUN, safety={"rpf_k": math.nan}),
                      ("safety.rpf_k", "nan", "finite number")),
    "potential_k -inf": Case(variant(RUN, safety={"potential_k": -math.inf}),
                             ("safety.potential_k", "-inf", "finite number")),
    "lookahead nan": Case(variant(RUN, safety={"lookahead_s": math.nan}),
                          ("safety.lookahead_s", "nan", "finite number")),
    "shield u_high inf": Case(variant(RUN, safety={"shield": {"u_high": math.inf}}),
                              ("safety.shield.u_high", "inf", "finite number")),
    "shield penalty inf": Case(variant(RUN, safety={"shield": {"penalty": math.inf}}),
                               ("safety.shield.penalty", "inf", "finite number")),
    "shield_in_greedy not a bool": Case(
        variant(RUN, safety={"shield": {"shield_in_greedy": "sometimes"}}),
        ("safety.shield.shield_in_greedy", "sometimes", "bool")),
    "filter margin negative": Case(variant(RUN, safety={"filter": {"margin_ft": -1.0}}),
                                   ("safety.filter.margin_ft", "-1", "greater than or equal")),
    "filter margin inf": Case(variant(RUN, safety={"filter": {"margin_ft": math.inf}}),
                              ("safety.filter.margin_ft", "inf", "finite number")),
    "filter margin at the band": Case(
        variant(RUN, task={"safe_band_ft": 100.0}, safety={"filter": {"margin_ft": 100.0}}),
        ("safety.filter.margin_ft", "100", "below task.safe_band_ft")),
    "filter penalty nan": Case(variant(RUN, safety={"filter": {"penalty": math.nan}}),
                               ("safety.filter.penalty", "nan", "finite number")),
    "filter unknown key": Case(variant(RUN, safety={"filter": {"margin": 5.0}}),
                               ("safety.filter.margin", "margin_ft")),
    "field parameter inf": Case(variant(RUN, safety={"field": {"k": math.inf}}),
                                ("safety.field.k", "finite number")),
    "task w_q inf": Case(variant(RUN, task={"w_q": math.inf}),
                         ("task.w_q", "inf", "finite number")),
    "task h_ref_offset nan": Case(variant(RUN, task={"h_ref_offset_ft": math.nan}),
                                  ("task.h_ref_offset_ft", "nan", "finite number")),
    "task envelope inf": Case(variant(RUN, task={"envelope_h_ft": math.inf}),
                              ("task.envelope_h_ft", "inf", "finite number")),
    "vt_fps nan says not finite": Case(variant(RUN, conditions=[{"vt_fps": math.nan}]),
                                       ("conditions[0].vt_fps", "nan", "finite number")),
    "h_ft inf": Case(variant(RUN, conditions=[{"h_ft": math.inf}]),
                     ("conditions[0].h_ft", "inf", "finite number")),
    "decay factor nan": Case(variant(RUN, protocol__decay_factor=math.nan),
                             ("protocol.decay_factor", "nan", "finite number")),
    "rate_hz inf": Case(variant(JSBSIM, env={"rate_hz": math.inf}),
                        ("env.rate_hz", "inf", "finite number")),
    # ---- disturbances
    "turbulence extreme": Case(variant(RUN, env={"turbulence": "extreme"}),
                               ("env.turbulence", "extreme", "'moderate'")),
    "gust without its extent": Case(variant(RUN, env={"gust": {"amplitude_fps": 5.0}}),
                                    ("env.gust", "exactly one")),
    "gust onset between agent steps": Case(
        variant(RUN, env={"gust": {"amplitude_fps": 5.0, "onset_s": 0.3, "duration_s": 1.0}}),
        ("env.gust.onset_s", "0.3", "whole number")),
    "gust amplitude inf": Case(
        variant(RUN, env={"gust": {"amplitude_fps": math.inf, "duration_s": 1.0}}),
        ("env.gust.amplitude_fps", "inf", "finite number")),
    "sensor noise unknown level": Case(variant(RUN, env={"sensor_noise": "loud"}),
                                       ("env.sensor_noise", "loud", "one of low, high")),
    "sensor noise negative sigma": Case(
        variant(RUN, env={"sensor_noise": {"h_err_ft": -1.0}}),
        ("env.sensor_noise", "h_err_ft", "sigma >= 0")),
    "actuator on a linear backend": Case(variant(RUN, env={"actuator": True}),
                                         ("env.actuator", "backend jsbsim", "lti-thesis")),
    "actuator in fbw": Case(variant(JSBSIM, env={"actuator": True, "pitch_mode": "fbw"}),
                            ("env.actuator", "direct pitch mode", "'fbw'")),
    "actuator not a bool": Case(variant(JSBSIM, env={"actuator": "yes"}),
                                ("env.actuator", "yes", "bool")),
    "tabular alpha nan": Case(variant(RUN, agents__0__params={"alpha": math.nan}),
                              ("agents[0].params.alpha", "nan", "finite number")),
    "tabular q_init -inf": Case(variant(RUN, agents__0__params={"q_init": -math.inf}),
                                ("agents[0].params.q_init", "finite number")),
    "bins low nan": Case(
        variant(RUN, agents__0__bins={"lows": [math.nan], "highs": [1.0], "counts": [2]}),
        ("agents[0].bins.lows[0]", "finite number")),
    "dqn learning rate nan": Case(variant(DQN, agents__0__params={"learning_rate": math.nan}),
                                  ("agents[0].params.learning_rate", "finite number")),
    "dqn k_q inf": Case(variant(DQN, agents__0__params={"k_q": math.inf}),
                        ("agents[0].params.k_q", "finite number")),
    # ---- time steps and episode lengths
    "dt tiny": Case(variant(RUN, task={"dt": 1e-9, "duration_s": 1e-6}),
                    ("task.dt", "1e-09", "time step in")),
    "dt huge": Case(variant(RUN, task={"dt": 1.0e6, "duration_s": 1.0e6}),
                    ("task.dt", "1000000.0", "time step in")),
    "dt not whole jsbsim steps": Case(variant(JSBSIM, task={"dt": 0.125, "duration_s": 3.0},
                                              env={"rate_hz": 100.0}),
                                      ("task.dt", "0.125", "whole number", "rate_hz=100")),
    "dt below one jsbsim step": Case(variant(JSBSIM, task={"dt": 0.001, "duration_s": 1.0}),
                                     ("task.dt", "0.001", "whole number")),
    "episode rounds to 0 steps": Case(variant(RUN, task={"duration_s": 1e-12}),
                                      ("task.duration_s", "1e-12", "at least one step")),
    "duration 1e308 (YAML 1.2 float)": Case("name: bad\nbackends: [lti-thesis]\n"
                                            "task: {duration_s: 1e308}\n",
                                            ("task.duration_s", "1e+308", "at most")),
    "duration 1.0e+308": Case(variant(RUN, task={"duration_s": 1.0e308}),
                              ("task.duration_s", "at most 1000000 steps")),
    "duration not whole dt": Case(variant(RUN, task={"duration_s": 10.1}),
                                  ("task.duration_s", "10.1", "whole number")),
    "huge episode count": Case(variant(RUN, protocol__episodes=10**12),
                               ("protocol.episodes", "1000000000000", "less than or equal")),
    "huge step count": Case(
        "name: bad\nbackends: [lti-thesis]\nprotocol: {steps: 100000000000000000}\n",
        ("protocol.steps", "100000000000000000", "less than or equal")),
    "zero episodes": Case(variant(RUN, protocol__episodes=0),
                          ("protocol.episodes", "0", "greater than or equal to 1")),
    "negative episodes": Case(variant(RUN, protocol__episodes=-3),
                              ("protocol.episodes", "-3", "greater than or equal to 1")),
    "boolean episodes": Case(variant(RUN, protocol__episodes=True),
                             ("protocol.episodes", "True", "valid integer")),
    "float episodes": Case(variant(RUN, protocol__episodes=2.5),
                           ("protocol.episodes", "2.5", "valid integer")),
    "episodes 1e9 is a float": Case("name: bad\nprotocol: {episodes: 1e9}\n",
                                    ("protocol.episodes", "1000000000.0", "valid integer")),
    "boolean gain": Case(variant(RUN, safety={"rpf_k": True}),
                         ("safety.rpf_k", "True", "valid number")),
    "boolean n_levels": Case(variant(RUN, task={"n_levels": True}),
                             ("task.n_levels", "True", "valid integer")),
    "negative seed": Case(variant(RUN, protocol__train_seeds=[-1]),
                          ("protocol.train_seeds[0]", "-1", "greater than or equal to 0")),
    "no seeds": Case(variant(RUN, protocol__train_seeds=[]),
                     ("protocol.train_seeds", "at least 1")),
    "negative altitude": Case(variant(RUN, conditions=[{"h_ft": -1.0}]),
                              ("conditions[0].h_ft", "-1.0", "greater than or equal to 0")),
    "string airspeed": Case(variant(RUN, conditions=[{"vt_fps": "fast"}]),
                            ("conditions[0].vt_fps", "'fast'", "valid number")),
    "no backends": Case(variant(RUN, backends=[]), ("backends", "at least 1")),
    "no conditions": Case(variant(RUN, conditions=[]), ("conditions", "at least 1")),
    "agent without kind": Case(variant(RUN, agents=[{"name": "q"}]),
                               ("agents[0].kind", "missing")),
    "unknown executor": Case(variant(RUN, executor="gpu"), ("executor", "'gpu'")),
    "dqn zero threads": Case(variant(DQN, agents__0__params={"torch_threads": 0}),
                             ("agents[0].params.torch_threads", "0")),
    # ---- sizes with no cap
    "n_levels 1e9 table": Case(variant(RUN, task={"n_levels": 10**9}),
                               ("task.n_levels", "1000000000", "the machine has", "GB")),
    "bin counts table too big": Case(
        variant(RUN, agents__0__bins={"lows": [-1.0] * 4, "highs": [1.0] * 4,
                                      "counts": [1000] * 4}),
        ("agents[0].bins.counts", "the machine has", "TB")),
    "dqn buffer 1e11": Case(variant(DQN, agents__0__params={"buffer_size": 10**11}),
                            ("agents[0].params.buffer_size", "100000000000",
                             "replay buffer", "the machine has")),
    "dqn net_arch 200000x200000": Case(
        variant(DQN, agents__0__params={"net_arch": [200000, 200000]}),
        ("agents[0].params.net_arch", "200000", "Q-network", "the machine has")),
    "two dqn runs at once do not fit": Case(
        variant(DQN, protocol__train_seeds=[0, 1],
                agents__0__params={"buffer_size": int(0.6 * machine_memory_bytes() / 68)}),
        ("agents[0].params.buffer_size", "2 jobs at once", "fewer --workers"),
        args=("--workers", "2")),
    "dqn n_levels 1e9": Case(variant(DQN, task={"n_levels": 10**9}),
                             ("task.n_levels", "the machine has")),
    "20000 train seeds": Case(variant(RUN, protocol__train_seeds=list(range(20_000))),
                              ("protocol.train_seeds", "at most 10000")),
    "20000 eval seeds": Case(variant(RUN, protocol__eval_seeds=list(range(20_000))),
                             ("protocol.eval_seeds", "at most 10000")),
    "10^6 seeds (file too large)": Case(variant(RUN, protocol__train_seeds=list(range(10**6))),
                                        ("larger than 1048576 bytes",)),
    "too many runs": Case(
        variant(RUN, agents__0__safety=["pure", "rpf", "qpf", "qpf-backtracking",
                                        "qpf-softmax"],
                protocol__train_seeds=list(range(5000))),
        ("protocol.train_seeds: 5000 seeds", "runs; expected at most 20000")),
    # ---- names and paths
    "scenario name too long": Case(variant(RUN, name="n" * 300),
                                   ("name:", "characters; expected at most 255")),
    "agent name too long": Case(variant(RUN, agents__0__name="a" * 250),
                                ("name:", "expected at most 255")),
    "results is a file": Case(variant(RUN), ("--results", "is a file, not a directory"),
                              args=("--results", "{tmp}/res"), extra={"results_file": True}),
    "a run directory is a file": Case(
        variant(RUN), ("--results", "bad__lti-thesis__vt900-h20000__q__pure__seed0 is a file"),
        extra={"results_file": "bad__lti-thesis__vt900-h20000__q__pure__seed0"}),
    "sweep directory is a file": Case(variant(SWEEP), ("--results", "is a file"),
                                      command="sweep", extra={"results_file": "bad"}),
    "results under a file": Case(variant(RUN), ("--results", "is a file, not a directory"),
                                 args=("--results", "{tmp}/res/sub"),
                                 extra={"results_file": True}),
    # ---- files that are not YAML text
    "latin-1 file": Case("name: b\xe4d\n".encode("latin-1"), ("not UTF-8", "line 1")),
    "utf-16 with BOM": Case("name: bad\n".encode("utf-16"), ("UTF-16", "expected UTF-8")),
    "utf-32 with BOM": Case("name: bad\n".encode("utf-32"), ("UTF-32", "expected UTF-8")),
    "NUL byte": Case(b"name: bad\x00\n", ("not valid YAML",)),
    "/dev/zero": Case(None, ("not a regular file",), file="/dev/zero"),
    "a directory": Case(None, ("is a directory",), file="{tmp}"),
    "missing file": Case(None, ("cannot read", "No such file"), file="{tmp}/nope.yaml"),
    "2 MB file": Case("# " + "x" * (2 << 20) + "\n", ("larger than 1048576 bytes",)),
    "50000-deep nesting in the file": Case(nested(50_000), ("nested deeper than 32",)),
    "deep nesting in a list": Case("name: bad\nconditions: " + "[" * 100 + "]" * 100 + "\n",
                                   ("nested deeper than 32", "line 2")),
    "top-level list": Case("- 1\n- 2\n", ("(top level)", "expected a mapping")),
    "top-level scalar": Case("hello\n", ("(top level)", "expected a mapping")),
    "tab indentation": Case("protocol:\n\tepisodes: 3\n", ("not valid YAML", "line 2")),
    "unclosed bracket": Case("backends: [jsbsim\n", ("not valid YAML",)),
    "python object tag": Case("name: !!python/object/apply:os.system ['true']\n",
                              ("not valid YAML",)),
    "empty file": Case("", ("no scenario keys", "empty")),
    "comment-only file": Case("# nothing here\n\n# at all\n", ("no scenario keys",)),
    "empty mapping": Case("{}\n", ("no scenario keys",)),
    "duplicate top-level key": Case(
        "name: bad\nprotocol: {episodes: 2}\nbackends: [lti-thesis]\nprotocol: {episodes: 3}\n",
        ("duplicate key 'protocol'", "lines 2 and 4")),
    "duplicate nested key": Case(
        "name: bad\nprotocol:\n  episodes: 2\n  greedy_last: 1\n  episodes: 5\n",
        ("duplicate key 'episodes'", "lines 3 and 5")),
    "duplicate key in flow mapping": Case("name: bad\ntask: {dt: 0.2, dt: 0.1}\n",
                                          ("duplicate key 'dt'", "twice on line 2")),
    # ---- --set edge cases
    "--set negative index": Case(variant(RUN), ("agents[-1]", "negative indices"),
                                 args=("--set", "agents[-1].name=x")),
    "--set index out of range": Case(variant(RUN), ("agents[5]", "out of range",
                                                    "the list has 1 entry"),
                                     args=("--set", "agents[5].name=x")),
    "--set last index out of range": Case(variant(RUN),
                                          ("protocol.train_seeds[3]", "out of range"),
                                          args=("--set", "protocol.train_seeds[3]=1")),
    "--set without =": Case(variant(RUN), ("--set", "expected key.path=value"),
                            args=("--set", "protocol.episodes")),
    "--set empty key": Case(variant(RUN), ("--set", "expected key.path=value"),
                            args=("--set", "=5")),
    "--set empty path part": Case(variant(RUN), ("--set", "dot-separated"),
                                  args=("--set", "protocol..episodes=5")),
    "--set bad YAML value": Case(variant(RUN), ("--set", "not valid YAML"),
                                 args=("--set", "protocol.episodes=[unclosed")),
    "--set 50000-deep value": Case(variant(RUN), ("--set", "nested deeper than 32"),
                                   args=("--set", "protocol.episodes=" + "[" * 50_000
                                         + "]" * 50_000)),
    "--set 50000-key path": Case(variant(RUN), ("--set", "at most 16"),
                                 args=("--set", ".".join(["a"] * 50_000) + "=1")),
    "--set duplicate keys in value": Case(variant(RUN), ("--set", "duplicate key 'dt'"),
                                          args=("--set", "task={dt: 0.2, dt: 0.1}")),
    "--set inf": Case(variant(RUN), ("protocol.episodes", "inf", "valid integer"),
                      args=("--set", "protocol.episodes=.inf")),
    "--set nan gain": Case(variant(RUN), ("--set safety.rpf_k=.nan", "finite number"),
                           args=("--set", "safety.rpf_k=.nan")),
    "--set null section": Case(variant(RUN), ("protocol", "valid dictionary"),
                               args=("--set", "protocol=null")),
    "--workers 0": Case(variant(RUN), ("--workers 0", "expected an integer >= 1"),
                        args=("--workers", "0")),
    # ---- sweeps
    "sweep untrimmable condition": Case(
        variant({**SWEEP, "backends": ["jsbsim"]},
                sweep={"parameters": [{"name": "vt_fps", "values": [900.0, 100.0]}]},
                conditions=[{"vt_fps": 900.0, "h_ft": 45000.0}]),
        ("sweep.parameters[0]", "vt_fps=", "cannot trim"), command="sweep"),
    "sweep listed condition untrimmable": Case(
        variant({**SWEEP, "backends": ["lti-jsbsim"]},
                conditions=[{"vt_fps": 100.0, "h_ft": 45000.0}]),
        ("conditions[0]", "cannot trim"), command="sweep"),
    "sweep range stop inf": Case(
        variant(SWEEP, sweep={"parameters": [{"name": "alpha", "range": {
            "start": 0.1, "stop": math.inf, "step": 0.1}}]}),
        ("sweep.parameters[0].range.stop", "inf", "finite number"), command="sweep"),
    "sweep range stop nan": Case(
        variant(SWEEP, sweep={"parameters": [{"name": "alpha", "range": {
            "start": 0.1, "stop": math.nan, "step": 0.1}}]}),
        ("sweep.parameters[0].range.stop", "nan", "finite number"), command="sweep"),
    "sweep step 1e-320": Case(
        variant(SWEEP, sweep={"parameters": [{"name": "alpha", "range": {
            "start": 0.1, "stop": 0.9, "step": 1e-320}}]}),
        ("sweep.parameters[0].range.step", "1e-320", "at most 10000 values"), command="sweep"),
    "sweep range of 1e9 values": Case(
        variant(SWEEP, sweep={"parameters": [{"name": "q_init", "range": {
            "start": 0.0, "stop": 1.0e9, "step": 1.0}}]}),
        ("sweep.parameters[0].range.step", "at most 10000 values", "1e+09"), command="sweep"),
    "sweep range overflow": Case(
        variant(SWEEP, sweep={"parameters": [{"name": "q_init", "range": {
            "start": -1.0e308, "stop": 1.0e308, "step": 1.0}}]}),
        ("sweep.parameters[0].range.step", "at most 10000 values"), command="sweep"),
    "sweep step 0": Case(
        variant(SWEEP, sweep={"parameters": [{"name": "alpha", "range": {
            "start": 0.1, "stop": 0.9, "step": 0.0}}]}),
        ("sweep.parameters[0].range.step", "greater than 0"), command="sweep"),
    "sweep stop before start": Case(
        variant(SWEEP, sweep={"parameters": [{"name": "alpha", "range": {
            "start": 0.9, "stop": 0.1, "step": 0.1}}]}),
        ("sweep.parameters[0].range", "expected stop >= start"), command="sweep"),
    "sweep unknown parameter": Case(
        variant(SWEEP, sweep={"parameters": [{"name": "w_hh", "values": [1e-4]}]}),
        ("sweep.parameters[0].name", "'w_hh'", "'w_h'", "'u_high'"), command="sweep"),
    "sweep negative reward weight": Case(
        variant(SWEEP, sweep={"parameters": [{"name": "w_h", "values": [1e-4, -1.0]}]}),
        ("sweep.parameters[0]", "w_h", "-1.0"), command="sweep"),
    "sweep shield threshold 0": Case(
        variant(SWEEP, sweep={"parameters": [{"name": "u_high", "values": [0.0]}]}),
        ("sweep.parameters[0]", "u_high", "greater than 0"), command="sweep"),
    "sweep no values": Case(
        variant(SWEEP, sweep={"parameters": [{"name": "alpha", "values": []}]}),
        ("sweep.parameters[0].values", "at least 1"), command="sweep"),
    "sweep value nan": Case(
        variant(SWEEP, sweep={"parameters": [{"name": "alpha", "values": [math.nan]}]}),
        ("sweep.parameters[0].values[0]", "finite number"), command="sweep"),
    "sweep grid of 1e9 points": Case(
        variant(SWEEP, sweep={"mode": "grid", "parameters": [
            {"name": n, "range": {"start": 0.001, "stop": 1.0, "step": 0.001}}
            for n in ("alpha", "gamma", "epsilon")]}),
        ("sweep.parameters", "points: expected at most 100000"), command="sweep"),
    "sweep too many runs": Case(
        variant(SWEEP, sweep={"seeds": list(range(5000)), "parameters": [
            {"name": "alpha", "values": [0.1, 0.2, 0.3, 0.4, 0.5]}]}),
        ("sweep.seeds: 5000 seeds", "runs; expected at most 20000"), command="sweep"),
    "sweep results is a file": Case(variant(SWEEP), ("--results", "is a file"),
                                    args=("--results", "{tmp}/res"), command="sweep",
                                    extra={"results_file": True}),
    "sweep empty file": Case("", ("no scenario keys",), command="sweep"),
    "sweep duplicate key": Case("name: bad\nsweep: {}\nsweep: {}\n", ("duplicate key 'sweep'",),
                                command="sweep"),
    "sweep name too long": Case(variant(SWEEP, name="s" * 300),
                                ("name:", "expected at most 255"), command="sweep"),
    "sweep dqn buffer too big": Case(
        variant({**DQN, "sweep": {"parameters": [{"name": "vt_fps", "values": [900.0]}]}},
                agents__0__params={"buffer_size": 10**11}),
        ("agents[0].params.buffer_size", "the machine has"), command="sweep"),
    # ---- gridworld study files
    "study latin-1": Case("name: b\xe4d\n".encode("latin-1"), ("not UTF-8",),
                          command="gridworld"),
    "study duplicate key": Case("name: a\nname: b\n", ("duplicate key 'name'",),
                                command="gridworld"),
    "study empty": Case("# nothing\n", ("holds no keys",), command="gridworld"),
    "study 1e9 seeds": Case(variant(STUDY, seeds=10**9), ("seeds", "<= 10000"),
                            command="gridworld"),
    "study tiny sweep step": Case(
        variant(STUDY, kind="sensitivity", sweep={"step": 1e-9}),
        ("sweep.step", "1e-09"), command="gridworld"),
    "study huge episodes": Case(variant(STUDY, schedule={"n_episodes": 10**12}),
                                ("schedule.n_episodes", "less than or equal to 10000000"),
                                command="gridworld"),
    "study memory": Case(variant(STUDY, seeds=10_000, schedule={"n_episodes": 10_000_000}),
                         ("the machine has",), command="gridworld"),
    "study nesting": Case(nested(50_000), ("nested deeper than 32",), command="gridworld"),
    "study /dev/zero": Case(None, ("not a regular file",), file="/dev/zero",
                            command="gridworld"),
    "study map is /dev/zero": Case(variant(STUDY, map="/dev/zero"),
                                   ("map: /dev/zero is not a regular file",),
                                   command="gridworld"),
    "study map is a directory": Case(variant(STUDY, map="/tmp"), ("map: /tmp is not a regular",),
                                     command="gridworld"),
    "study name ..": Case(variant(STUDY, name=".."), ("name: got '..'", "directory name"),
                          command="gridworld"),
    "study name too long": Case(variant(STUDY, name="g" * 300),
                                ("name:", "study name", "expected at most 255"),
                                command="gridworld"),
    "study hyper nan": Case(variant(STUDY, hyper={"alpha": math.nan}), ("hyper", "alpha"),
                            command="gridworld"),
    "study boolean seeds": Case(variant(STUDY, seeds=True), ("seeds", "True"),
                                command="gridworld"),
    "study out is a file": Case(variant(STUDY), ("--out", "is a file"),
                                args=("--out", "{tmp}/res"), command="gridworld",
                                extra={"results_file": True}),
}


def _run(case: Case, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    if case.file is not None:
        target = case.file.replace("{tmp}", str(tmp_path))
    else:
        target = str(tmp_path / "bad.yaml")
        data = case.text if isinstance(case.text, bytes) else str(case.text).encode()
        Path(target).write_bytes(data)
    inside = case.extra.get("results_file")
    if inside is True:
        (tmp_path / "res").write_text("not a directory\n")
    elif inside:  # a file where the command would make a directory
        (tmp_path / "res").mkdir()
        (tmp_path / "res" / inside).write_text("not a directory\n")
    args = [a.replace("{tmp}", str(tmp_path)) for a in case.args]
    if not any(a in ("--results", "--out") for a in args):
        args += ["--out" if case.command == "gridworld" else "--results", str(tmp_path / "res")]
    try:
        status = cli.main([case.command, target, *args])
    except SystemExit as exc:  # argparse's own errors
        status = int(exc.code or 0)
    captured = capsys.readouterr()
    return status, captured.err


@pytest.mark.parametrize("name", list(CASES))
def test_malformed_input_is_refused_before_anything_is_written(tmp_path, capsys, name):
    case = CASES[name]
    status, err = _run(case, tmp_path, capsys)
    lines = err.strip().splitlines()
    assert status == 2, err
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for text in case.expect:
        assert text in lines[0], (text, lines[0])
    if case.file is None:
        assert "bad.yaml" in lines[0] or "--results" in lines[0] or "--out" in lines[0] or (
            "--set" in lines[0] or "--workers" in lines[0]), lines[0]
    res = tmp_path / "res"
    inside = case.extra.get("results_file")
    if inside:
        blocker = res if inside is True else res / inside
        assert blocker.read_text() == "not a directory\n"
        if inside is not True:
            assert [p.name for p in res.iterdir()] == [inside]
    else:
        assert not res.exists(), sorted(res.rglob("*"))
    assert sorted(p.name for p in tmp_path.iterdir()) in ([], ["bad.yaml"], ["bad.yaml", "res"],
                                                          ["res"])


def test_the_table_covers_every_command_and_a_hundred_inputs():
    commands = {c.command for c in CASES.values()}
    assert commands == {"run", "sweep", "gridworld"}
    assert len(CASES) >= 100


def test_a_refused_input_prints_no_traceback_from_the_console_script(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(variant(JSBSIM, conditions=[{"vt_fps": 100.0, "h_ft": 45000.0}]))
    proc = subprocess.run([sys.executable, "-m", "scenarios.cli", "run", str(bad), "--results",
                           str(tmp_path / "res")], capture_output=True, text=True, cwd=tmp_path,
                          env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"}, check=False)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "cannot trim" in proc.stderr
    assert not (tmp_path / "res").exists()


# --------------------------------------------------------------------------- the env itself


@pytest.mark.parametrize(("kwargs", "error", "text"), [
    ({"vt_fps": "fast"}, TypeError, "vt_fps='fast'"),
    ({"h_ft": math.nan}, ValueError, "h_ft=nan"),
    ({"vt_fps": True}, TypeError, "vt_fps=True"),
    ({"rate_hz": 0}, ValueError, "rate_hz=0"),
    ({"rate_hz": "fast"}, TypeError, "rate_hz='fast'"),
    ({"pitch_mode": "loop"}, ValueError, "pitch_mode='loop'"),
    ({"thesis_corrected": "yes"}, TypeError, "thesis_corrected='yes'"),
    ({"lateral_hold": 3}, TypeError, "lateral_hold=3"),
    ({"continuous": 1}, ValueError, "continuous=1"),
    ({"backend": "xplane"}, ValueError, "backend='xplane'"),
    ({"task": {"dt": "x"}}, ValueError, "dt='x'"),
])
def test_env_constructor_names_the_bad_argument(kwargs, error, text):
    kwargs = {"backend": "lti-thesis", **kwargs}
    with pytest.raises(error, match=re.escape(text)):
        gym.make("flightbench/F16PitchTrack-v0", **kwargs)


# --------------------------------------------------------------------------- the bare command


def test_version_prints_the_package_version(capsys):
    from importlib.metadata import version

    with pytest.raises(SystemExit) as exc:
        cli.main(["--version"])
    assert exc.value.code == 0
    assert version("flightbench") in capsys.readouterr().out


def test_bare_command_prints_help_and_succeeds(capsys):
    assert cli.main([]) == 0
    out = capsys.readouterr().out
    assert "usage: flightbench" in out and "run" in out and "sweep" in out
