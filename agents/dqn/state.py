"""The state of an SB3 DQN model as plain data: JSON counters, tensor state dicts, arrays.

SB3's own ``save``/``load`` pickle the model's attributes (``cloudpickle`` in the zip's
``data``), so loading a planted file runs its code. The agent stores instead:

- the policy's and the optimiser's ``state_dict`` as ``torch.save`` bytes, read back with
  ``torch.load(..., weights_only=True)``, which accepts tensors and plain containers only;
- the counters SB3 advances while learning (:data:`COUNTERS`, plus the exploration state) as
  JSON;
- the replay buffer's filled rows as plain arrays.

The model itself is rebuilt from the agent's :class:`~agents.dqn.config.DQNConfig` and the
env's spaces, and this state is loaded into it; every part is checked first, and a part that
does not fit is a :class:`~agents.base.StoredFileError` naming the file. The generic parts
(tensor bytes, the buffer rows, the counters) live in :mod:`agents.sb3`, and the checkpoint
around them in :class:`agents.sb3_agent.SB3Agent`, shared with SAC.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from stable_baselines3.common.utils import ConstantSchedule

from agents.base import stored_fields
from agents.dqn.algorithm import FlightDQN
from agents.sb3 import (
    check_optimizer_state,
    counters_of,
    optional_float,
    read_counters,
    set_counters,
    tensor_bytes,
)

__all__ = ["COUNTERS", "STATE_DICTS", "model_state", "restore_model"]

#: SB3's learning counters a resumed run continues from: steps (learning start, train
#: frequency), ``_on_step`` calls (target updates), gradient steps and episodes (logging),
#: the exploration rate and progress, and the shield's penalty rows (telemetry).
COUNTERS = {"num_timesteps": int, "_n_calls": int, "_n_updates": int, "_episode_num": int,
            "penalty_rows": int, "exploration_rate": float,
            "_current_progress_remaining": float}
#: The torch state dicts, stored as byte members of these names.
STATE_DICTS = ("policy", "optimizer")


def model_state(model: FlightDQN) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The model's counters (JSON-able) and its state dicts as byte arrays."""
    counters = counters_of(model, COUNTERS)
    schedule = model.exploration_schedule
    # train() holds ε constant per episode; otherwise SB3's linear schedule, rebuilt from the
    # config.
    counters["exploration_constant"] = (float(schedule.val)
                                        if isinstance(schedule, ConstantSchedule) else None)
    blobs = {"policy": tensor_bytes(model.policy.state_dict()),
             "optimizer": tensor_bytes(model.policy.optimizer.state_dict())}
    return counters, blobs


def restore_model(model: FlightDQN, counters: Mapping[str, Any],
                  state_dicts: Mapping[str, Any], path: Any, what: str) -> None:
    """Load :func:`model_state`'s counters and state dicts into a model built from the config."""
    with stored_fields(path, what):
        values, progress = read_counters(counters, COUNTERS)
        constant = optional_float(counters["exploration_constant"], "exploration_constant")
        # strict: every tensor of this network, no other, each of its shape.
        model.policy.load_state_dict(state_dicts["policy"], strict=True)
        optimizer = model.policy.optimizer
        check_optimizer_state(state_dicts["optimizer"], optimizer)
        optimizer.load_state_dict(state_dicts["optimizer"])
    set_counters(model, values, progress)
    if constant is not None:
        model.exploration_schedule = ConstantSchedule(constant)
