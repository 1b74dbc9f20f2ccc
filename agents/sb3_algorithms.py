"""Any stable-baselines3 (or sb3-contrib) algorithm, by name, behind the common agent surface.

A scenario's ``kind: sb3`` agent names an algorithm (``algo: PPO``) and its constructor
arguments (``params``). :class:`SB3AlgorithmAgent` trains it with the loop every SB3 agent
shares (:class:`agents.sb3_agent.SB3Agent`): the schedule episode by episode, greedy
episodes in between, checkpoints of plain data resumed from. What this module adds:

- **Which algorithms** (:func:`algorithms`): the classes ``stable_baselines3`` exports, and
  those of ``sb3_contrib`` when it is installed (the ``contrib`` extra), imported on first
  use.
- **Which arguments** (:func:`unknown_arguments`): the keys of ``params`` are checked against
  the signature of the class's ``__init__`` before anything runs.
- **Which actions** (:func:`action_kinds`): SB3 checks the env's action space against the
  spaces each algorithm declares (``supported_action_spaces``, passed to ``BaseAlgorithm``
  and not kept as an attribute), so the declaration is read by building the class, without
  its networks, on a tiny env of each kind. The runner flies ``Discrete`` levels
  (``F16PitchTrack-v0``) when the algorithm takes them, else the continuous elevator
  (``F16PitchTrackContinuous-v0``), unless the scenario says which.
- **On-policy algorithms, episode by episode** (:class:`EpisodeBoundedOnPolicy`): PPO and
  A2C collect a rollout of ``n_steps`` before each update; here the rollout buffer keeps its
  rows across the episode-bounded ``learn`` calls (:class:`HeldRolloutBuffer`), so the
  update cadence is SB3's own whatever the episode length. (With gSDE the noise matrix is
  drawn again at each step.)

The model's torch state is what SB3 itself saves as tensors (``_get_torch_save_params``:
the policy, its optimisers, learnt scalars such as SAC's ``log_ent_coef``), stored as
``torch.save`` bytes read back with ``weights_only=True``; the rest is JSON and plain arrays.
Nothing is ever unpickled: SB3's own zip is not used.
"""

from __future__ import annotations

import ast
import copy
import dataclasses
import importlib
import inspect
import math
import os
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from functools import cache
from typing import Any

import gymnasium as gym
import numpy as np

from agents.params import check_choice, check_int, check_real, scale_tuple

__all__ = ["AGENT_ARGUMENTS", "ALGORITHM_PACKAGES", "INTEGRATION_INFO", "MECHANISMS",
           "RESERVED_ARGUMENTS", "SAFETY_MECHANISMS", "UNSUPPORTED", "Mechanism",
           "SB3AlgorithmConfig", "SpacesEnv", "action_kinds", "algorithm_class", "algorithms",
           "argument_default", "construction_problem", "constructor_arguments",
           "literal_policy_kwargs", "mechanism_problem", "mechanism_table", "read_zoo_params",
           "supporting", "unknown_arguments", "unsupported_mechanism"]

#: The packages whose algorithms ``kind: sb3`` may name (the second is optional).
ALGORITHM_PACKAGES = ("stable_baselines3", "sb3_contrib")
#: Constructor arguments the agent sets itself: the env, the seed (the run's), whether the
#: networks are built, the rollout buffer it keeps between episodes, and its silence.
RESERVED_ARGUMENTS = ("env", "seed", "_init_setup_model", "rollout_buffer_class", "verbose",
                      "tensorboard_log")
#: Keys of ``params`` that are the agent's, not the algorithm's: the observation divisors,
#: torch's thread count, and whether continuous actions are normalised to ``[-1, 1]``.
AGENT_ARGUMENTS = ("obs_scale", "torch_threads", "normalise_actions")


#: Installed algorithms the episode-by-episode loop cannot drive, and why.
UNSUPPORTED = {
    "ARS": "it is neither an on- nor an off-policy algorithm (no rollout or replay to bound "
           "by episode)",
    "MaskablePPO": "it needs action masks, which the env does not publish",
    "RecurrentPPO": "it keeps its LSTM states in a rollout buffer of its own",
}


@cache
def algorithms() -> dict[str, type]:
    """Algorithm name -> class, of the installed packages of :data:`ALGORITHM_PACKAGES`.

    The on- and off-policy algorithms, less :data:`UNSUPPORTED`.
    """
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
    from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm

    found: dict[str, type] = {}
    for package in ALGORITHM_PACKAGES:
        try:
            module = importlib.import_module(package)
        except ImportError:
            continue
        for name in getattr(module, "__all__", dir(module)):
            value = getattr(module, name, None)
            if (isinstance(value, type) and name not in UNSUPPORTED
                    and issubclass(value, (OnPolicyAlgorithm, OffPolicyAlgorithm))):
                found.setdefault(name, value)
    return found


def algorithm_class(name: str) -> type:
    """The class of algorithm ``name``; ``ValueError`` lists the known ones."""
    known = algorithms()
    if name not in known:
        contrib = "" if "sb3_contrib" in _installed() else (
            " (sb3-contrib's are not installed: pip install 'flightbench[contrib]')")
        why = f" ({name} is not supported: {UNSUPPORTED[name]})" if name in UNSUPPORTED else ""
        raise ValueError(f"algo {name!r}: expected one of {', '.join(sorted(known))}{contrib}"
                         f"{why}")
    return known[name]


def _installed() -> set[str]:
    return {cls.__module__.partition(".")[0] for cls in algorithms().values()}


def constructor_arguments(cls: type) -> tuple[set[str], bool]:
    """The keyword arguments ``cls.__init__`` takes (less the reserved), and whether ``**kw``."""
    parameters = inspect.signature(cls.__init__).parameters  # type: ignore[misc]
    names = {n for n, p in parameters.items()
             if n != "self" and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}
    variadic = any(p.kind is p.VAR_KEYWORD for p in parameters.values())
    return names - set(RESERVED_ARGUMENTS), variadic


def argument_default(cls: type, name: str, fallback: Any) -> Any:
    """The default of ``cls.__init__``'s argument ``name`` (``fallback`` where it has none)."""
    parameter = inspect.signature(cls.__init__).parameters.get(name)  # type: ignore[misc]
    if parameter is None or parameter.default is inspect.Parameter.empty:
        return fallback
    return parameter.default


def unknown_arguments(cls: type, params: Mapping[str, Any]) -> list[str]:
    """The keys of ``params`` that are neither arguments of ``cls`` nor the agent's own."""
    names, variadic = constructor_arguments(cls)
    reserved = [k for k in params if k in RESERVED_ARGUMENTS]
    if variadic:
        return reserved
    return [k for k in params if k not in names and k not in AGENT_ARGUMENTS]


class SpacesEnv(gym.Env[np.ndarray, Any]):
    """A one-step env of the given spaces: what a model is built on without the task's env.

    It answers which action spaces an algorithm takes (:func:`action_kinds`), and gives a
    stored agent's model its spaces when it is loaded.
    """

    def __init__(self, action_space: gym.spaces.Space[Any],
                 observation_space: gym.spaces.Box | None = None) -> None:
        self.observation_space = observation_space or gym.spaces.Box(-1.0, 1.0, shape=(6,),
                                                                     dtype=np.float32)
        self.action_space = action_space
        self._zero = np.zeros(self.observation_space.shape or (), dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        """The zero observation."""
        return self._zero.copy(), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """One step that ends the episode."""
        return self._zero.copy(), 0.0, True, False, {}


@cache
def action_kinds(cls: type) -> tuple[str, ...]:
    """Which of ``"discrete"`` and ``"continuous"`` actions the algorithm declares it takes.

    Built without networks (``_init_setup_model=False``) on a :class:`SpacesEnv` of each kind:
    SB3 refuses an undeclared action space with an ``AssertionError`` in ``BaseAlgorithm``.
    """
    spaces = {"discrete": gym.spaces.Discrete(3),
              "continuous": gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)}
    kinds = []
    for kind, space in spaces.items():
        try:
            cls("MlpPolicy", SpacesEnv(space), _init_setup_model=False, verbose=0)
        except AssertionError:
            continue
        except Exception:  # another check of the class: the space itself was accepted
            pass
        kinds.append(kind)
    return tuple(kinds)


# --------------------------------------------------------------------------- mechanisms


def _off_policy(cls: type) -> bool:
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

    return issubclass(cls, OffPolicyAlgorithm)


def _epsilon_greedy(cls: type) -> bool:
    """SB3's ε-greedy algorithms (DQN, QRDQN): they take ``exploration_initial_eps``."""
    return _off_policy(cls) and "exploration_initial_eps" in constructor_arguments(cls)[0]


def _sb3_dqn(cls: type) -> bool:
    """SB3's DQN and its subclasses: the Q-network the modifier subclasses is theirs."""
    from stable_baselines3 import DQN

    return issubclass(cls, DQN)


def _off_policy_of(kind: str) -> Callable[[type], bool]:
    def fits(cls: type) -> bool:
        return _off_policy(cls) and kind in action_kinds(cls)

    return fits


def _check_k_q(value: Any) -> float:
    check_real("k_q", value, 0.0, math.inf)
    return float(value)


def _check_apf_cap(value: Any) -> float:
    check_real("apf_cap", value, 0.0, math.inf, low_open=True)
    return float(value)


def _check_factor(value: Any) -> float:
    check_real("factor", value, 0.0, 1.0)
    return float(value)


def _check_schedule(value: Any) -> str:
    from agents.dqn.config import EXPLORATION_SCHEDULES

    check_choice("schedule", value, EXPLORATION_SCHEDULES)
    return str(value)


@dataclass(frozen=True)
class Mechanism:
    """An extension of the SB3 agent that reaches into the algorithm, and what it fits.

    The torch side of each (a mixin of the model class, a policy, a hook of the agent) is
    in :mod:`agents.sb3_generic`; here is what the scenario check and the config need
    without torch: which algorithms have the internals it changes, and its settings.

    Attributes:
        name: its key in a config's ``mechanisms``.
        does: what it changes, in one line.
        fits_whom: the algorithms it fits, in words (the ``expected`` of a refusal).
        fits: whether an algorithm class has what it needs.
        settings: each setting's default and its check (which returns the value to keep).
        safety: the ``kind: sb3`` safety integration that switches it on (``None``: it is
            asked for by name in ``mechanisms`` only).
        safety_runs_only: listed in a ``kind: sb3`` agent's ``mechanisms``, it gives the
            settings of its safety's runs and is off in the others (the Q-value modifier
            reads the field that its integration stacks); otherwise a listed mechanism is
            on in every run.
    """

    name: str
    does: str
    fits_whom: str
    fits: Callable[[type], bool]
    settings: Mapping[str, tuple[Any, Callable[[Any], Any]]] = field(default_factory=dict)
    safety: str | None = None
    safety_runs_only: bool = False

    def resolved(self, values: Mapping[str, Any] | None) -> dict[str, Any]:
        """The settings ``values`` completed with the defaults, each checked."""
        values = dict(values or {})
        unknown = sorted(set(values) - set(self.settings))
        if unknown:
            raise ValueError(f"mechanism {self.name!r}: unknown settings {unknown}; expected "
                             f"some of {sorted(self.settings)}")
        return {key: check(values.get(key, default))
                for key, (default, check) in self.settings.items()}


#: The mechanisms that need the algorithm's internals, each declaring which algorithms it
#: fits; a config naming one for another algorithm is refused. The wrappers (shaping, the
#: shield and the filter as env layers) need none and fit every algorithm.
MECHANISMS: dict[str, Mechanism] = {m.name: m for m in (
    Mechanism("q-modifier", "the Q-value modifier Q~ = Q - k_q U_a in the Q-network "
              "(agents.dqn.policies)", "SB3's DQN (the Q-network the modifier subclasses)",
              _sb3_dqn,
              {"k_q": (1.0, _check_k_q), "apf_cap": (1.0e4, _check_apf_cap)},
              safety="q-modifier", safety_runs_only=True),
    Mechanism("shield-replay", "the replay buffer stores what the shield or filter executed, "
              "and the replaced proposal at its penalty", "the off-policy algorithms of "
              "discrete actions", _off_policy_of("discrete"), safety="shield"),
    Mechanism("executed-replay", "the replay buffer stores the continuous action the filter "
              "executed instead of the proposal", "the off-policy algorithms of continuous "
              "actions", _off_policy_of("continuous")),
    Mechanism("episode-epsilon", "ε is set per episode from the schedule and held for all "
              "of it (linear: SB3's schedule over the episodes; thesis: the schedule's "
              "decays)", "the ε-greedy algorithms", _epsilon_greedy,
              {"schedule": ("linear", _check_schedule)}),
    Mechanism("field-epsilon", "ε is multiplied by factor where the potential field is "
              "present (info['apf'] > 0)", "the ε-greedy algorithms", _epsilon_greedy,
              {"factor": (1.0, _check_factor)}),
)}
#: The mechanism each ``kind: sb3`` safety integration switches on.
SAFETY_MECHANISMS = {m.safety: m.name for m in MECHANISMS.values() if m.safety is not None}
#: The ``info`` keys each integration needs from the env (at reset, at every step): a
#: missing one means the wrapper is not stacked, and the agent says so before training.
INTEGRATION_INFO: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "none": ((), ()), "rpf": ((), ("shaping",)), "potential": ((), ("shaping",)),
    "q-modifier": ((), ()), "shield": (("shield",), ()), "filter": (("filter",), ("filter",)),
}


def mechanism_problem(name: str, cls: type) -> str | None:
    """Why algorithm ``cls`` cannot take mechanism ``name`` (``None``: it can)."""
    if name not in MECHANISMS:
        return f"mechanism {name!r} is unknown; expected one of {', '.join(MECHANISMS)}"
    mechanism = MECHANISMS[name]
    if mechanism.fits(cls):
        return None
    return (f"mechanism {name!r} reaches into the algorithm's internals, which it has for "
            f"{mechanism.fits_whom} (installed: {', '.join(supporting(name)) or 'none'}), "
            f"not for {cls.__name__}")


def supporting(name: str) -> list[str]:
    """The installed algorithms that mechanism ``name`` fits, by name."""
    return [algo for algo, cls in sorted(algorithms().items()) if MECHANISMS[name].fits(cls)]


def mechanism_table() -> str:
    """The README's tables of :data:`MECHANISMS` and of the installed algorithms x them.

    Derived from the declarations, so it cannot drift: a test checks that the README holds
    this very text.
    """
    names = list(MECHANISMS)
    lines = ["| mechanism | what it changes | fits | switched on by |", "|---|---|---|---|"]
    for m in MECHANISMS.values():
        by = f"`safety: {m.safety}`, or `mechanisms`" if m.safety else "`mechanisms`"
        if m.safety_runs_only:
            by = f"`safety: {m.safety}` (`mechanisms` gives its settings)"
        settings = ", ".join(f"`{k}` ({d})" for k, (d, _) in m.settings.items())
        lines.append(f"| `{m.name}` | {m.does}{'; settings ' + settings if settings else ''} "
                     f"| {m.fits_whom} | {by} |")
    lines += ["", "| algorithm | actions | " + " | ".join(f"`{n}`" for n in names) + " |",
              "|---|---|" + "---|" * len(names)]
    for algo, cls in sorted(algorithms().items()):
        package = " (sb3-contrib)" if cls.__module__.startswith("sb3_contrib") else ""
        cells = ["yes" if MECHANISMS[n].fits(cls) else "" for n in names]
        lines.append(f"| {algo}{package} | {', '.join(action_kinds(cls))} | "
                     + " | ".join(cells) + " |")
    return "\n".join(lines)


@dataclass(frozen=True)
class SB3AlgorithmConfig:
    """An SB3 agent: the algorithm, its constructor arguments, the mechanisms it takes.

    ``kind: sb3`` writes one directly; ``kind: dqn`` and ``kind: sac`` are presets of it
    (:meth:`agents.dqn.DQNConfig.to_sb3`, :meth:`agents.sac.SACConfig.to_sb3`).

    Attributes:
        algo: the algorithm's class name in stable_baselines3 or sb3_contrib (``PPO``).
        params: its constructor arguments (``policy`` defaults to ``MlpPolicy``), and the
            agent's own (:data:`AGENT_ARGUMENTS`): ``obs_scale``, per-entry divisors of the
            observation (default: :data:`~agents.dqn.config.F16_OBS_SCALE`, ``None``: none);
            ``torch_threads`` (default 1); ``normalise_actions`` (default true: a
            continuous algorithm acts in ``[-1, 1]``, mapped onto the env's bounds).
        mechanisms: name -> settings of each :data:`MECHANISMS` entry the agent uses; the
            settings are completed with their defaults, and an algorithm the mechanism does
            not fit is refused.
        integration: the safety integration (:data:`INTEGRATION_INFO`), whose ``info`` keys
            the agent checks the env publishes.
    """

    algo: str
    params: dict[str, Any] = field(default_factory=dict)
    mechanisms: dict[str, dict[str, Any]] = field(default_factory=dict)
    integration: str = "none"

    def __post_init__(self) -> None:
        if not isinstance(self.mechanisms, Mapping):
            raise ValueError(f"mechanisms must be a mapping of names to settings, got "
                             f"{self.mechanisms!r}")
        cls = algorithm_class(self.algo)
        resolved = {}
        for name, values in self.mechanisms.items():
            problem = mechanism_problem(name, cls)
            if problem is not None:
                raise ValueError(problem)
            resolved[name] = MECHANISMS[name].resolved(values)
        object.__setattr__(self, "mechanisms", resolved)
        check_choice("integration", self.integration, tuple(INTEGRATION_INFO))
        if "obs_scale" in self.params and self.params["obs_scale"] is not None:
            scale_tuple(self.params["obs_scale"])
        check_int("torch_threads", self.params.get("torch_threads", 1), 1)
        if not isinstance(self.params.get("normalise_actions", True), bool):
            raise ValueError(f"normalise_actions must be true or false, got "
                             f"{self.params['normalise_actions']!r}")

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> SB3AlgorithmConfig:
        """From a run config's agent params; an unknown algorithm or argument is an error."""
        unknown = sorted(set(values) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise ValueError(f"unknown SB3 config keys {unknown}; expected some of "
                             f"{[f.name for f in dataclasses.fields(cls)]}")
        config = cls(str(values["algo"]), dict(values.get("params") or {}),
                     dict(values.get("mechanisms") or {}),
                     str(values.get("integration", "none")))
        bad = unknown_arguments(algorithm_class(config.algo), config.params)
        if bad:
            raise ValueError(f"params {bad!r}: not arguments of {config.algo}")
        return config

    def to_dict(self) -> dict[str, Any]:
        """The JSON form (a run's ``agent.params``)."""
        return dataclasses.asdict(self)

    def obs_scale(self) -> list[float] | None:
        """The observation divisors (``None``: none)."""
        from agents.dqn.config import F16_OBS_SCALE

        scale = self.params.get("obs_scale", F16_OBS_SCALE)
        return None if scale is None else [float(v) for v in scale]

    def torch_threads(self) -> int:
        """``torch.set_num_threads`` while training and acting (process-wide)."""
        return int(self.params.get("torch_threads", 1))

    def normalise_actions(self) -> bool:
        """Whether a continuous algorithm acts in ``[-1, 1]`` (mapped onto the env's bounds)."""
        return bool(self.params.get("normalise_actions", True))

    def required_info(self) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """The ``info`` keys the env must publish (at reset, at every step)."""
        reset, step = INTEGRATION_INFO[self.integration]
        if self.mechanisms.get("field-epsilon", {}).get("factor", 1.0) != 1.0:
            reset, step = (*reset, "apf"), (*step, "apf")
        return reset, step

    def arguments(self) -> dict[str, Any]:
        """The constructor arguments, ``policy`` first, as a deep copy.

        SB3 writes into some (A2C adds its optimiser to ``policy_kwargs``), and the config
        must stay as written.
        """
        args = {k: copy.deepcopy(v) for k, v in self.params.items() if k not in AGENT_ARGUMENTS}
        return {"policy": args.pop("policy", "MlpPolicy"), **args}


def unsupported_mechanism(safety: str, cls: type) -> str | None:
    """Why algorithm ``cls`` cannot take integration ``safety`` (``None``: it can).

    The integrations that are env layers fit every algorithm; those that switch on a
    mechanism (:data:`SAFETY_MECHANISMS`) fit the algorithms the mechanism declares.
    """
    if safety not in SAFETY_MECHANISMS:
        return None
    problem = mechanism_problem(SAFETY_MECHANISMS[safety], cls)
    return None if problem is None else f"safety {safety!r}: {problem}"


# --------------------------------------------------------------------------- rl-zoo files

#: Zoo keys that are no constructor arguments but are dropped at these values: the length
#: of training is the scenario's protocol, and one un-normalised env is what the runner has.
_ZOO_NO_OPS: dict[str, Any] = {"n_envs": 1, "normalize": False}
#: Zoo keys dropped whatever their value (the scenario's protocol decides).
_ZOO_DROPPED = ("n_timesteps",)


def read_zoo_params(path: str | os.PathLike[str], entry: str | None) -> dict[str, Any]:
    """The constructor arguments of entry ``entry`` of an rl-zoo style hyperparameter file.

    Read with ``yaml.safe_load``: data only, nothing executed. ``n_timesteps`` is dropped
    (the protocol sets the length), ``n_envs: 1`` and ``normalize: false`` too; other zoo
    keys are left for the signature check to refuse. A ``policy_kwargs`` string (the zoo
    writes ``"dict(net_arch=[64, 64])"``) is parsed by :func:`literal_policy_kwargs`. Zoo
    schedule strings (``lin_3e-4``) are refused. Raises ``ValueError`` saying what is wrong.
    """
    import yaml

    try:
        with open(path, encoding="utf-8") as fh:
            data = yaml.safe_load(fh)
    except OSError as exc:
        raise ValueError(f"cannot be read ({exc.strerror or exc})") from None
    except yaml.YAMLError as exc:
        raise ValueError(f"is not YAML ({' '.join(str(exc).split())})") from None
    if not isinstance(data, dict) or not data:
        raise ValueError("expected a mapping of entries (env ids) to hyperparameters")
    if entry is None:
        if len(data) != 1:
            raise ValueError(f"holds {len(data)} entries {sorted(map(str, data))}: expected "
                             "one, or params_entry naming one")
        entry = next(iter(data))
    if entry not in data:
        raise ValueError(f"has no entry {entry!r}: expected one of {sorted(map(str, data))}")
    values = data[entry]
    if not isinstance(values, dict):
        raise ValueError(f"entry {entry!r} is a {type(values).__name__}, expected a mapping")
    params: dict[str, Any] = {}
    for key, value in values.items():
        if key in _ZOO_DROPPED or (key in _ZOO_NO_OPS and value == _ZOO_NO_OPS[key]):
            continue
        if key == "policy_kwargs" and isinstance(value, str):
            value = literal_policy_kwargs(value)
        elif isinstance(value, str) and re.match(r"^(lin|exp)_", value):
            raise ValueError(f"{key}: {value!r} is a zoo schedule string, which is not read; "
                             "expected a number")
        params[str(key)] = value
    return params


def literal_policy_kwargs(text: str) -> dict[str, Any]:
    """A zoo ``policy_kwargs`` string as a dict, when it is made of literals only.

    ``"{'net_arch': [64, 64]}"`` and ``"dict(net_arch=[64, 64], ortho_init=False)"`` are
    read, each value through ``ast.literal_eval``; anything naming code
    (``activation_fn=nn.ReLU``) is refused, since reading it would mean running it.
    """
    try:
        tree = ast.parse(text.strip(), mode="eval").body
    except SyntaxError:
        raise ValueError(f"policy_kwargs {text!r}: not a Python expression") from None
    if isinstance(tree, ast.Call) and isinstance(tree.func, ast.Name) and (
            tree.func.id == "dict") and not tree.args:
        out = {}
        for keyword in tree.keywords:
            if keyword.arg is None:
                raise ValueError(f"policy_kwargs {text!r}: ** is not read")
            try:
                out[keyword.arg] = ast.literal_eval(keyword.value)
            except ValueError:
                raise ValueError(f"policy_kwargs {text!r}: {keyword.arg} is not a literal "
                                 "(code such as nn.ReLU is not read); write policy_kwargs "
                                 "as a mapping of literals in params") from None
        return out
    try:
        value = ast.literal_eval(tree)
    except ValueError:
        raise ValueError(f"policy_kwargs {text!r}: expected a dict literal or dict(...) of "
                         "literals") from None
    if not isinstance(value, dict):
        raise ValueError(f"policy_kwargs {text!r}: expected a dict, got a "
                         f"{type(value).__name__}")
    return value


def construction_problem(cls: type, config: SB3AlgorithmConfig, continuous: bool) -> str | None:
    """Why ``cls`` refuses the config's arguments (a bad value, not a bad key), or ``None``.

    The model is built once, networks and buffers included, on a :class:`SpacesEnv` of the
    task's observation and the chosen actions, so a value SB3 rejects is reported before any
    run starts rather than by each run. The process's generators are left as they were.
    """
    import torch as th
    from stable_baselines3.common.vec_env import DummyVecEnv

    space: gym.spaces.Space[Any] = (gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
                                    if continuous else gym.spaces.Discrete(3))
    state = np.random.get_state()
    try:
        with th.random.fork_rng(devices=[]):
            cls(env=DummyVecEnv([lambda: SpacesEnv(space)]), verbose=0,
                **{"device": "cpu", **config.arguments()})
    except Exception as exc:  # whatever SB3 or torch raise for a value they refuse
        return f"{cls.__name__} refused them ({type(exc).__name__}: {' '.join(str(exc).split())})"
    finally:
        np.random.set_state(state)
    return None
