"""The state of an SB3 SAC model as plain data: JSON counters and tensor state dicts.

As for DQN (:mod:`agents.dqn.state`), SB3's own ``save``/``load`` would pickle the model, so
the agent stores the policy (actor, critics and target critics), both optimisers and the
learnt entropy coefficient with its optimiser as ``torch.save`` bytes read back with
``weights_only=True``, and SB3's learning counters as JSON. The model itself is rebuilt from
the agent's :class:`~agents.sac.config.SACConfig` and the stored spaces.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch as th

from agents.base import stored_fields
from agents.sac.algorithm import FlightSAC
from agents.sb3 import check_optimizer_state, counters_of, read_counters, set_counters, tensor_bytes

__all__ = ["COUNTERS", "STATE_DICTS", "model_state", "restore_model"]

#: SB3's learning counters a resumed run continues from: steps (learning start, train
#: frequency), gradient steps, episodes, and the progress SB3's schedules read.
COUNTERS = {"num_timesteps": int, "_n_updates": int, "_episode_num": int,
            "replaced_actions": int, "_current_progress_remaining": float}
#: The torch state dicts, stored as byte members of these names. ``entropy`` holds the
#: learnt ``log_ent_coef`` and its optimiser's state (empty for a fixed ``ent_coef``).
STATE_DICTS = ("policy", "actor_optimizer", "critic_optimizer", "entropy")


def model_state(model: FlightSAC) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The model's counters (JSON-able) and its state dicts as byte arrays."""
    counters = counters_of(model, COUNTERS)
    entropy: dict[str, Any] = {}
    if model.ent_coef_optimizer is not None:
        assert model.log_ent_coef is not None  # SB3 learns alpha through it
        entropy = {"log_ent_coef": model.log_ent_coef.detach().clone(),
                   "optimizer": model.ent_coef_optimizer.state_dict()}
    blobs = {"policy": tensor_bytes(model.policy.state_dict()),
             "actor_optimizer": tensor_bytes(model.actor.optimizer.state_dict()),
             "critic_optimizer": tensor_bytes(model.critic.optimizer.state_dict()),
             "entropy": tensor_bytes(entropy)}
    return counters, blobs


def restore_model(model: FlightSAC, counters: Mapping[str, Any],
                  state_dicts: Mapping[str, Any], path: Any, what: str) -> None:
    """Load :func:`model_state`'s counters and state dicts into a model built from the config."""
    with stored_fields(path, what):
        values, progress = read_counters(counters, COUNTERS)
        # strict: every tensor of these networks, no other, each of its shape.
        model.policy.load_state_dict(state_dicts["policy"], strict=True)
        for name, optimizer in (("actor_optimizer", model.actor.optimizer),
                                ("critic_optimizer", model.critic.optimizer)):
            check_optimizer_state(state_dicts[name], optimizer)
            optimizer.load_state_dict(state_dicts[name])
        entropy = state_dicts["entropy"]
        learnt = model.ent_coef_optimizer is not None
        if set(entropy) != ({"log_ent_coef", "optimizer"} if learnt else set()):
            raise ValueError(f"entropy state {sorted(entropy)} does not fit "
                             f"ent_coef={'auto' if learnt else 'fixed'}")
        if learnt:
            assert model.log_ent_coef is not None
            log_ent_coef = entropy["log_ent_coef"]
            if not isinstance(log_ent_coef, th.Tensor) or (
                    log_ent_coef.shape != model.log_ent_coef.shape):
                raise ValueError(f"log_ent_coef must be a tensor of shape "
                                 f"{tuple(model.log_ent_coef.shape)}")
            assert model.ent_coef_optimizer is not None
            check_optimizer_state(entropy["optimizer"], model.ent_coef_optimizer)
            with th.no_grad():
                model.log_ent_coef.copy_(log_ent_coef)
            model.ent_coef_optimizer.load_state_dict(entropy["optimizer"])
    set_counters(model, values, progress)
