"""Every agent class takes exactly the parameters of the Agent protocol.

The runner passes ``checkpoint_path``, ``checkpoint_every`` and ``info`` to any agent without
inspecting it, so each class must declare them with the protocol's names, kinds and defaults.
"""

import inspect

import pytest

from agents.base import Agent
from agents.classical import LQRAgent
from agents.dqn import DQNConfig
from agents.sb3_generic import SB3AlgorithmAgent
from agents.tabular import TabularAgent

AGENTS = [TabularAgent, SB3AlgorithmAgent, LQRAgent]
#: A fresh agent of each class (the SB3 agent of the DQN preset: it has no default algorithm).
FRESH = {TabularAgent: TabularAgent, SB3AlgorithmAgent: lambda: SB3AlgorithmAgent(DQNConfig()),
         LQRAgent: LQRAgent}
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
    assert isinstance(FRESH[cls](), Agent)


@pytest.mark.parametrize("cls", AGENTS, ids=lambda cls: cls.__name__)
def test_agents_share_the_protocols_one_train(cls):
    assert cls.train is Agent.train


def test_an_agent_need_not_subclass_the_base():
    class Structural:
        def train(self, env, schedule, seed, callback=None, *, checkpoint_path=None,
                  checkpoint_every=0):
            return []

        def act(self, obs, greedy=True, info=None):
            return 0

        def save(self, path):
            pass

        @classmethod
        def load(cls, path):
            return cls()

    assert isinstance(Structural(), Agent)


@pytest.mark.parametrize("cls", AGENTS, ids=lambda cls: cls.__name__)
def test_bad_checkpoint_every_is_refused_before_anything_runs(cls):
    with pytest.raises(ValueError, match="checkpoint_every"):
        FRESH[cls]().train(None, None, 0, checkpoint_every=-1)
