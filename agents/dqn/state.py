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
does not fit is a :class:`~agents.base.StoredFileError` naming the file.
"""

from __future__ import annotations

import io
import numbers
import re
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.utils import ConstantSchedule

from agents.base import StoredFileError, stored_fields
from agents.dqn.algorithm import FlightDQN

__all__ = ["BUFFER_ARRAYS", "COUNTERS", "buffer_state", "model_state", "read_state_dicts",
           "restore_buffer", "restore_model"]

#: SB3's learning counters a resumed run continues from: steps (learning start, train
#: frequency), ``_on_step`` calls (target updates), gradient steps and episodes (logging),
#: the exploration rate and progress, and the shield's penalty rows (telemetry).
COUNTERS = {"num_timesteps": int, "_n_calls": int, "_n_updates": int, "_episode_num": int,
            "penalty_rows": int, "exploration_rate": float,
            "_current_progress_remaining": float}
#: The replay buffer's arrays (SB3's plain ``ReplayBuffer``), stored as ``buffer_<name>``.
BUFFER_ARRAYS = ("observations", "next_observations", "actions", "rewards", "dones",
                 "timeouts")
#: The torch state dicts, stored as byte members of these names.
STATE_DICTS = ("policy", "optimizer")


def model_state(model: FlightDQN) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The model's counters (JSON-able) and its state dicts as byte arrays."""
    counters: dict[str, Any] = {name: kind(getattr(model, name)) for name, kind in
                                COUNTERS.items()}
    progress = model.progress_override
    counters["progress_override"] = None if progress is None else float(progress)
    schedule = model.exploration_schedule
    # train() holds ε constant per episode; otherwise SB3's linear schedule, rebuilt from the
    # config.
    counters["exploration_constant"] = (float(schedule.val)
                                        if isinstance(schedule, ConstantSchedule) else None)
    blobs = {"policy": _tensor_bytes(model.policy.state_dict()),
             "optimizer": _tensor_bytes(model.policy.optimizer.state_dict())}
    return counters, blobs


def read_state_dicts(arrays: Mapping[str, np.ndarray], path: Any,
                     what: str) -> dict[str, Any]:
    """The state dicts stored by :func:`model_state`, read with ``weights_only=True``.

    Anything but tensors and plain containers (a pickled object, a class reference) is
    refused by torch's restricted unpickler before it is built.
    """
    out = {}
    for name in STATE_DICTS:
        blob = arrays[name]
        if blob.dtype != np.uint8 or blob.ndim != 1:
            raise StoredFileError(f"{path} is not a {what}: member {name!r} must be the bytes "
                                  f"of a torch file, got dtype {blob.dtype} and shape "
                                  f"{blob.shape}")
        try:
            state = th.load(io.BytesIO(blob.tobytes()), map_location="cpu", weights_only=True)
        except Exception as exc:  # torch's UnpicklingError, RuntimeError, EOFError, ...
            raise StoredFileError(f"{path} is not a {what}: member {name!r} is not a plain "
                                  f"tensor state dict ({_torch_reason(exc)})") from exc
        if not isinstance(state, dict):
            raise StoredFileError(f"{path} is not a {what}: member {name!r} holds a "
                                  f"{type(state).__name__}, expected a state dict")
        out[name] = state
    return out


def restore_model(model: FlightDQN, counters: Mapping[str, Any],
                  state_dicts: Mapping[str, Any], path: Any, what: str) -> None:
    """Load :func:`model_state`'s counters and state dicts into a model built from the config."""
    with stored_fields(path, what):
        values = {name: _number(counters[name], kind, name) for name, kind in COUNTERS.items()}
        progress = _optional_float(counters["progress_override"], "progress_override")
        constant = _optional_float(counters["exploration_constant"], "exploration_constant")
        # strict: every tensor of this network, no other, each of its shape.
        model.policy.load_state_dict(state_dicts["policy"], strict=True)
        optimizer = model.policy.optimizer
        _check_optimizer_state(state_dicts["optimizer"], optimizer)
        optimizer.load_state_dict(state_dicts["optimizer"])
    for name, value in values.items():
        setattr(model, name, value)
    model.progress_override = progress
    if constant is not None:
        model.exploration_schedule = ConstantSchedule(constant)


def buffer_state(buffer: ReplayBuffer) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The buffer's position (JSON-able) and its filled rows."""
    filled = buffer.buffer_size if buffer.full else buffer.pos
    arrays = {f"buffer_{name}": getattr(buffer, name)[:filled] for name in BUFFER_ARRAYS}
    return {"pos": int(buffer.pos), "full": bool(buffer.full)}, arrays


def restore_buffer(buffer: ReplayBuffer, position: Mapping[str, Any],
                   arrays: Mapping[str, np.ndarray], path: Any, what: str) -> None:
    """Fill a fresh buffer with :func:`buffer_state`'s rows, after checking they fit it."""
    with stored_fields(path, what):
        pos, full = position["pos"], position["full"]
        if not (isinstance(full, bool) and _is_int(pos) and 0 <= pos < buffer.buffer_size):
            raise ValueError(f"buffer position {pos!r} (full={full!r}) does not fit a buffer "
                             f"of {buffer.buffer_size} rows")
    filled = buffer.buffer_size if full else pos
    rows = {}
    for name in BUFFER_ARRAYS:
        key, target = f"buffer_{name}", getattr(buffer, name)
        saved = arrays.get(key)
        expected = (filled, *target.shape[1:])
        if saved is None or saved.dtype != target.dtype or saved.shape != expected:
            got = "nothing" if saved is None else f"dtype {saved.dtype}, shape {saved.shape}"
            raise StoredFileError(f"{path} is not a {what}: member {key!r} must be "
                                  f"{target.dtype} of shape {expected}, got {got}")
        rows[name] = saved
    for name, saved in rows.items():
        getattr(buffer, name)[:filled] = saved
    buffer.pos, buffer.full = int(pos), full


def _tensor_bytes(state: Mapping[str, Any]) -> np.ndarray:
    data = io.BytesIO()
    th.save(state, data)
    return np.frombuffer(data.getvalue(), dtype=np.uint8)


def _torch_reason(exc: Exception) -> str:
    """What torch's refusal refused (its message is mostly advice on how to load anyway)."""
    refused = re.search(r"Unsupported (global: GLOBAL \S+|operand \d+)", str(exc))
    if refused is not None:
        return f"weights_only refused it: {refused.group(0)}"
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    return f"{type(exc).__name__}: {lines[0]}" if lines else type(exc).__name__


def _check_optimizer_state(state: Mapping[str, Any], optimizer: th.optim.Optimizer) -> None:
    """Each stored moment has its parameter's shape (``load_state_dict`` does not check)."""
    params = [p for group in optimizer.param_groups for p in group["params"]]
    per_param = state["state"]
    if not isinstance(per_param, Mapping):
        raise TypeError(f"optimizer state must be a mapping, got {type(per_param).__name__}")
    for index, entry in per_param.items():
        if not (_is_int(index) and 0 <= index < len(params)) or not isinstance(entry, Mapping):
            raise ValueError(f"optimizer state entry {index!r} matches no parameter")
        for key, value in entry.items():
            if not isinstance(value, th.Tensor) or (
                value.ndim > 0 and value.shape != params[index].shape
            ):
                raise ValueError(f"optimizer state {key!r} of parameter {index} must be a "
                                 f"tensor of shape {tuple(params[index].shape)}")


def _number(value: Any, kind: type, name: str) -> int | float:
    if kind is int and not _is_int(value):
        raise TypeError(f"{name} must be an integer, got {value!r}")
    if kind is float and (isinstance(value, bool) or not isinstance(value, numbers.Real)):
        raise TypeError(f"{name} must be a number, got {value!r}")
    return kind(value)


def _optional_float(value: Any, name: str) -> float | None:
    return None if value is None else float(_number(value, float, name))


def _is_int(value: object) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)
