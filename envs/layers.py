"""Explicit contracts between the layers of an env stack: finding a wrapper, saving randomness.

Agents and the runner need two things from a stack of wrappers that they did not build: the
layer of a given kind (the shield, to switch it off for an evaluation) and the state of every
random generator in it (to checkpoint and resume a run bit for bit). Both go through what
the layers declare, never through their private attributes:

* :func:`find_wrapper` finds a layer by ``isinstance``;
* a layer that owns randomness besides the base env's ``np_random`` implements
  :class:`RandomStateful`: ``rng_state()`` returns ``{label: bit_generator_state}`` (NumPy's
  JSON-able state dicts) and ``set_rng_state()`` takes such a dict back.
  :func:`stack_rng_states` and :func:`set_stack_rng_states` walk the wrapper chain with it.

>>> import gymnasium as gym
>>> import envs
>>> from envs.wrappers import BacktrackingShield, PotentialFieldWrapper
>>> env = BacktrackingShield(PotentialFieldWrapper(gym.make("flightbench/F16PitchTrack-v0",
...                                                          backend="lti-thesis")))
>>> find_wrapper(env, BacktrackingShield) is env
True
>>> _ = env.reset(seed=0)
>>> sorted(stack_rng_states(env))
['0:BacktrackingShield.rng', '5:F16PitchTrackEnv.np_random']
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol, TypeVar, runtime_checkable

import gymnasium as gym
import numpy as np

__all__ = ["BASE_GENERATOR", "RandomStateful", "env_chain", "find_wrapper",
           "generator_from_state", "set_stack_rng_states", "stack_rng_states"]

#: The label of the base env's own ``np_random`` in :func:`stack_rng_states`.
BASE_GENERATOR = "np_random"

W = TypeVar("W", bound=gym.Env)


@runtime_checkable
class RandomStateful(Protocol):
    """A layer that owns random generators besides the base env's ``np_random``.

    ``rng_state()`` returns ``{label: generator.bit_generator.state}`` for each generator the
    layer owns, JSON-able; ``set_rng_state(state)`` puts such a dict back exactly (raising
    ``ValueError`` for labels it does not own), so that the layer draws the same numbers
    afterwards as it would have from the moment ``rng_state()`` was taken.
    """

    def rng_state(self) -> dict[str, Any]:
        """The bit-generator state of each generator this layer owns, by label."""
        ...

    def set_rng_state(self, state: Mapping[str, Any]) -> None:
        """Restore what :meth:`rng_state` returned."""
        ...


def env_chain(env: gym.Env) -> list[gym.Env]:
    """``env``, the env it wraps, and so on down to the base env (last)."""
    chain = [env]
    while isinstance(chain[-1], gym.Wrapper):
        chain.append(chain[-1].env)
    return chain


def find_wrapper(env: gym.Env, kind: type[W]) -> W | None:
    """The outermost layer of ``env``'s stack that is an instance of ``kind``, or ``None``."""
    for layer in env_chain(env):
        if isinstance(layer, kind):
            return layer
    return None


def stack_rng_states(env: gym.Env) -> dict[str, dict[str, Any]]:
    """The state of every generator in ``env``'s stack, keyed ``"depth:Class.label"``.

    Each layer that is :class:`RandomStateful` contributes its generators; the base env
    contributes its ``np_random`` (label :data:`BASE_GENERATOR`). Depth 0 is ``env`` itself.
    """
    chain = env_chain(env)
    states: dict[str, dict[str, Any]] = {}
    for depth, layer in enumerate(chain):
        owned = dict(layer.rng_state()) if isinstance(layer, RandomStateful) else {}
        if layer is chain[-1]:
            owned[BASE_GENERATOR] = layer.np_random.bit_generator.state
        for label, state in sorted(owned.items()):
            states[f"{depth}:{type(layer).__name__}.{label}"] = state
    return states


def set_stack_rng_states(env: gym.Env, states: Mapping[str, Any]) -> None:
    """Put back what :func:`stack_rng_states` returned on a stack of the same layers.

    Layers are matched by depth and class name. Raises ``ValueError`` naming the key if the
    stack lacks a layer or the layer a generator, and ``TypeError``/``ValueError`` for a state
    that is not one of NumPy's bit generators (the states come from stored files). A label
    with a leading underscore (``_np_random``, ``_rng``) is the attribute name that files
    written before this contract used, and is read as the label without it.
    """
    chain = env_chain(env)
    per_layer: dict[int, dict[str, Any]] = {}
    for key, state in states.items():
        position, _, name = str(key).partition(":")
        cls_name, _, label = name.partition(".")
        label = label.lstrip("_")
        depth = int(position) if position.isdigit() else len(chain)
        if depth >= len(chain) or type(chain[depth]).__name__ != cls_name:
            raise ValueError(f"generator {key!r}: this env stack has no such layer (layers "
                             f"{[type(layer).__name__ for layer in chain]})")
        per_layer.setdefault(depth, {})[label] = state
    for depth, owned in per_layer.items():
        layer = chain[depth]
        if layer is chain[-1] and BASE_GENERATOR in owned:
            layer.np_random = generator_from_state(owned.pop(BASE_GENERATOR))
        if not owned:
            continue
        if not isinstance(layer, RandomStateful):
            raise ValueError(f"generators {sorted(owned)} of layer {depth} "
                             f"({type(layer).__name__}): the layer owns no generators")
        layer.set_rng_state(owned)


def generator_from_state(state: Mapping[str, Any]) -> np.random.Generator:
    """A new generator in the ``bit_generator.state`` ``state`` (only NumPy's bit generators)."""
    if not isinstance(state, Mapping):
        raise TypeError(f"a generator state must be a mapping, got {type(state).__name__}")
    name = state.get("bit_generator")
    kind = getattr(np.random, name, None) if isinstance(name, str) else None
    if not (isinstance(kind, type) and issubclass(kind, np.random.BitGenerator)):
        raise ValueError(f"{name!r} is not one of NumPy's bit generators")
    generator = np.random.Generator(kind())
    generator.bit_generator.state = state
    return generator
