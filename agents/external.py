"""Agents from the user's own package, named by an entry point ``"package.module:factory"``.

A scenario's ``kind: external`` agent names a factory ``factory(params: dict, seed: int)``
that returns an object with the :class:`~agents.base.Agent` methods (``train``, ``act``,
``save``, ``load``). The runner treats it as it treats the built-in agents: it trains it on the
run's env stack, evaluates it on the eval seeds with the mechanism on and off, and stores
what its own ``save`` writes in the run folder.

Importing the module is what the scenario asks for: the user names their own code, and it
runs with the user's rights, as ``python -m`` would. Nothing the store holds is imported:
an external agent's files are read back by that agent's ``load``, never unpickled here.
"""

from __future__ import annotations

import importlib
import os
import re
from collections.abc import Callable, Mapping
from typing import Any

from agents.base import missing_methods

__all__ = ["ENTRY_POINT", "EntryPointError", "load_external", "make_external", "resolve"]

#: ``module.path:attribute.path``, the form of Python packaging's entry points.
ENTRY_POINT = r"^[A-Za-z_][\w]*(\.[A-Za-z_][\w]*)*:[A-Za-z_][\w]*(\.[A-Za-z_][\w]*)*$"


class EntryPointError(ValueError):
    """An entry point that names no usable factory, or a factory whose agent lacks methods."""


def resolve(entry_point: str) -> Callable[..., Any]:
    """The callable ``entry_point`` names; :class:`EntryPointError` says why there is none."""
    if not re.match(ENTRY_POINT, entry_point):
        raise EntryPointError(f"entry_point {entry_point!r}: expected 'package.module:factory'")
    module_name, _, attribute = entry_point.partition(":")
    try:
        target: Any = importlib.import_module(module_name)
    except ImportError as exc:
        raise EntryPointError(f"entry_point {entry_point!r}: module {module_name!r} cannot be "
                              f"imported ({type(exc).__name__}: {exc}); expected a module on "
                              "the Python path (install the package or set PYTHONPATH)"
                              ) from None
    for part in attribute.split("."):
        if not hasattr(target, part):
            raise EntryPointError(f"entry_point {entry_point!r}: {module_name} has no "
                                  f"attribute {attribute!r}; expected the agent factory")
        target = getattr(target, part)
    if not callable(target):
        raise EntryPointError(f"entry_point {entry_point!r}: {attribute} is a "
                              f"{type(target).__name__}, not callable; expected a factory "
                              "make_agent(params, seed) -> Agent")
    return target


def make_external(entry_point: str, params: Mapping[str, Any], seed: int,
                  name: str = "external") -> Any:
    """The agent the factory returns for ``params`` and ``seed``, checked for the protocol.

    ``name`` is the scenario's agent name, for the message of a missing method.
    """
    agent = resolve(entry_point)(dict(params), int(seed))
    missing = missing_methods(agent)
    if missing:
        raise EntryPointError(
            f"agent {name!r} (entry_point {entry_point!r}): the factory returned a "
            f"{type(agent).__name__} without method(s) {', '.join(missing)}; expected the "
            "agents.base.Agent protocol: train, act, save, load")
    return agent


def load_external(entry_point: str, params: Mapping[str, Any], seed: int,
                  path: str | os.PathLike[str], name: str = "external") -> Any:
    """A fresh agent of the factory with what its ``save`` wrote at ``path`` loaded.

    ``load`` may be a classmethod that returns the loaded agent or a method that loads into
    its agent and returns ``None``; either way the loaded agent is returned.
    """
    agent = make_external(entry_point, params, seed, name)
    loaded = agent.load(path)
    return agent if loaded is None else loaded
