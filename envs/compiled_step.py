"""The single JSBSim env's step flown, scored and returned by one compiled call.

Why
    Python run between two agent steps' frames slows JSBSim's next frames by several times
    its own time (the interpreter's and the libraries' code and data displace the model's
    in the caches; ``flightbench bench`` times it). With the frames compiled
    (:mod:`aircraft.jsbsim_frames`), the env's own Python around them, the action check,
    the score, the ``info`` dict, was what kept the bare env at 60 Hz near 0.9 of JSBSim's
    raw ``fdm.run()`` loop. Here a step that only flies on is one call of a compiled
    object: it flies and scores the step in one numba function and builds the Gymnasium
    step tuple in C, without running any Python.

How
    :func:`step_kernel` is a numba C function: the backend's elevator command
    (:func:`~aircraft.jsbsim_frames.stick_command`), its compiled frames and quick validity
    test (:func:`~aircraft.jsbsim_frames.fly`), and the task's score
    (:func:`envs.fused.evaluate_row`), each from its one home. The extension type
    ``envs._step.CompiledStep`` (Cython, built when the package is installed) holds an
    episode's buffers and calls the kernel, and returns the step tuple itself where the
    step ends nothing: a state that passed the test, inside the envelope, before the last
    step. Any other step it has flown goes back to the env's Python
    (``F16PitchTrackEnv._conclude_compiled_step``), which concludes it as every step is
    concluded. A step it cannot fly (an action that is not an integer level, a gust
    armed, a diverged state) it leaves to the env's Python step before anything is flown.

    The two paths give the same step, bit for bit (``tests/envs/test_compiled_step.py``
    compares whole episodes, infos included).

When
    The env uses it for the discrete jsbsim env whose backend has compiled frames, with no
    sensor noise and no render mode, where the extension is built.
    ``FLIGHTBENCH_PYTHON_STEP=1`` keeps the Python step (``FLIGHTBENCH_PYTHON_FRAMES=1``
    the Python frames too).
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, Any

import numba
import numpy as np
from numba import types

from aircraft.jsbsim_frames import N_ADDRESSES, N_READINGS, fly, stick_command
from envs import fused

if TYPE_CHECKING:
    from envs.f16 import F16PitchTrackEnv

_compiled_step_type: Any
try:
    from envs._step import CompiledStep as _compiled_step_type
except ImportError:  # the extension is not built: the env steps in Python
    _compiled_step_type = None

__all__ = ["N_OUTPUTS", "compiled_step_available", "compiled_step_for", "step_kernel"]

#: What :func:`step_kernel` writes into its ``outputs``, in order: whether the state passed
#: the quick test (1.0 / 0.0), ``q_err``, ``h_err``, reward, cost, whether it is outside the
#: envelope (1.0 / 0.0) and the executed elevator deviation in degrees.
N_OUTPUTS = 7
_N_SCALARS = len(fused.TaskParams._fields) - 1  # all but obs_high (fused.task_scalars)

_float64_array = types.CPointer(types.float64)
_KERNEL_SIGNATURE = types.void(
    types.CPointer(types.uint64), types.float64, types.float64, types.int64,  # addresses...
    _float64_array, _float64_array, _float64_array, _float64_array,  # trim_readings...
    types.float64, types.float64, types.float64, types.int64,  # q_ref...
    types.CPointer(types.float32), _float64_array, _float64_array, _float64_array,  # obs...
    _float64_array,  # outputs
)

@numba.cfunc(_KERNEL_SIGNATURE, cache=True)
def _env_step(address_data: Any, elevator_deg: float, trim_stick: float, frames: int,
              trim_data: Any, states_data: Any, readings_data: Any, last_valid_data: Any,
              q_ref: float, sin_phase: float, cos_phase: float, steps_left: int,
              obs_data: Any, state_data: Any, scalars_data: Any, obs_high_data: Any,
              outputs_data: Any) -> None:
    outputs = numba.carray(outputs_data, N_OUTPUTS)
    states = numba.carray(states_data, (1, 5))
    command, command_deg = stick_command(trim_stick, elevator_deg)
    passed = fly(numba.carray(address_data, N_ADDRESSES), command, frames,
                 numba.carray(trim_data, 5), states, numba.carray(readings_data, N_READINGS),
                 numba.carray(last_valid_data, 5))
    q_err, h_err, reward, cost, outside = fused.evaluate_row(
        states, q_ref, sin_phase, cos_phase, steps_left, numba.carray(obs_data, 6),
        numba.carray(state_data, 5), numba.carray(scalars_data, _N_SCALARS),
        numba.carray(obs_high_data, 6))
    outputs[0] = 1.0 if passed else 0.0
    outputs[1] = q_err
    outputs[2] = h_err
    outputs[3] = reward
    outputs[4] = cost
    outputs[5] = 1.0 if outside else 0.0
    outputs[6] = command_deg


def step_kernel() -> int:
    """The address of the numba C function of one env step over an episode's buffers.

    The C function takes, in order: the frames' ``addresses``, the elevator deviation (deg)
    and the trimmed stick, the frames per step, ``trim_readings``, the ``(1, 5)`` state
    buffer, ``readings`` and ``last_valid``
    (:class:`~aircraft.jsbsim_frames.CompiledFrames`); then the step's reference ``q_ref``,
    its phase ``sin`` and ``cos`` and ``steps_left``, and the ``obs`` (6, float32) and state
    copy (5) it writes, the task's :func:`~envs.fused.task_scalars` and ``obs_high``, and
    the ``outputs`` of :data:`N_OUTPUTS`. It is cached on disk; as for the kernels that
    inline :mod:`envs.fused`, numba checks the cache against this file only, so after
    editing :mod:`aircraft.jsbsim_frames` or :mod:`envs.fused` delete
    ``envs/__pycache__/compiled_step*.nb[ic]``.
    """
    address = _env_step.address
    assert address is not None
    return int(address)


def compiled_step_available() -> bool:
    """Whether the extension is built and ``FLIGHTBENCH_PYTHON_STEP`` does not switch it off."""
    return _compiled_step_type is not None and os.environ.get(
        "FLIGHTBENCH_PYTHON_STEP", "") in ("", "0")


def compiled_step_for(env: F16PitchTrackEnv) -> Any:
    """The compiled step of ``env``'s episode just reset, or ``None`` where it steps in Python.

    ``None`` unless the env is discrete, without sensor noise or a render mode, and its
    backend has compiled frames (module docstring).
    """
    if not compiled_step_available() or env.continuous or env.render_mode is not None:
        return None
    if env.sensor_noise_active:
        return None
    frames = getattr(env.aircraft, "compiled_frames", None)
    if frames is None:
        return None
    scorer = env.step_scorer
    q_ref, sin_phase, cos_phase = scorer.reference_tables()
    max_steps = env.task.max_steps
    return _compiled_step_type(
        env, env.aircraft, frames, step_kernel(), frames.addresses,
        frames.trim_stick, frames.frames, frames.trim_readings, frames.readings,
        frames.last_valid, q_ref, sin_phase, cos_phase, np.array(scorer.scalars, float),
        np.array(scorer.obs_high, float),  # writable copies: the buffers are passed by address
        np.array(env.action_levels_deg, float), np.empty((max_steps + 1, 6), np.float32),
        np.empty((max_steps + 1, 5)), max_steps, env.task.dt)
