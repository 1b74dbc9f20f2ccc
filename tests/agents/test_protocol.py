"""Every agent class takes exactly the parameters of the Agent protocol.

The runner passes ``checkpoint_path``, ``checkpoint_every`` and ``info`` to any agent without
inspecting it, so each class must declare them with the protocol's names, kinds and defaults.
"""

import inspect

import pytest

from agents.base import Agent
from agents.classical import LQRAgent
from agents.dqn import DQNAgent
from agents.tabular import TabularAgent

AGENTS = [TabularAgent, DQNAgent, LQRAgent]
METHODS = ["train", "act", "save", "load"]


def parameters(function):
    """Names, kinds and defaults, without ``self``/``cls`` (annotations are strings here)."""
    return [(p.name, p.kind, p.default) for p in
            inspect.signature(function).parameters.values() if p.name not in ("self", "cls")]


@pytest.mark.parametrize("cls", AGENTS, ids=lambda cls: cls.__name__)
@pytest.mark.parametrize("method", METHODS)
def test_agent_method_has_the_protocols_signature(cls, method):
    assert parameters(getattr(cls, method)) == parameters(getattr(Agent, method))


def test_protocol_declares_the_checkpoint_and_info_arguments():
    train = inspect.signature(Agent.train).parameters
    assert train["checkpoint_path"].kind is inspect.Parameter.KEYWORD_ONLY
    assert train["checkpoint_path"].default is None
    assert train["checkpoint_every"].default == 0
    assert inspect.signature(Agent.act).parameters["info"].default is None


@pytest.mark.parametrize("cls", AGENTS, ids=lambda cls: cls.__name__)
def test_instances_are_agents(cls):
    assert isinstance(cls(), Agent)
