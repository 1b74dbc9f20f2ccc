"""An agent step's JSBSim frames flown by one compiled call instead of a Python loop.

Why
    Every Python-level call made between two agent steps' frames (into numpy, numba or the
    ``jsbsim`` binding) costs JSBSim's next frames more time than the call itself takes:
    the interpreter's and the libraries' code and data displace the model's in the caches
    (``flightbench bench`` times the effect). A Python loop of ``fdm.run()`` and a property
    read per state variable made the backend's ``step`` the slowest part of the bare env at
    60 Hz. :func:`fly` does the whole agent step, the elevator command, the frames, the
    seven readings and the validity test, in one call.

How
    The ``jsbsim`` wheel's extension exports JSBSim's C++ entry points
    (``JSBSim::FGFDMExec::Run``, ``SGPropertyNode::getDoubleValue`` and
    ``setDoubleValue``). :func:`fly` is a numba function that calls them by address, on the
    C++ objects behind the episode's Python ``FGFDMExec`` and ``FGPropertyNode`` s: three
    small numba intrinsics call a C function pointer held in a ``uint64``. The entry
    points' addresses are looked up with ctypes, and the objects' addresses are read from
    the Python objects at the offsets of the wheel's Cython layout, which :func:`bind`
    checks before the path is used: the wheel version is one the layout was read from
    (:data:`VERIFIED_JSBSIM_VERSIONS`), the objects have the layout's sizes, the executive's
    two copies of its pointer agree, and every node reads the same value both ways. Where
    any check fails, :func:`bind` answers ``None`` and the backend flies its Python loop.
    The same C++ functions run either way, so the flight is bit for bit the same (the tests
    compare whole episodes). Every address is an argument, never a constant of the compiled
    code, so :func:`fly` and what inlines it are cached on disk like the other kernels.

    The single env flies the same :func:`fly` inside its own compiled step
    (:mod:`envs.compiled_step`), with :func:`stick_command`, the one home of the elevator
    command that every path sets.

    The Python objects keep the C++ ones alive (``JSBSimF16`` holds the model and its nodes
    for the episode), so an address is never used past its object.

Errors
    JSBSim raises C++ exceptions from ``Run`` only on a model misconfigured at load (which
    loading the bundled F-16 has already passed) and in its sanity checks of debug level
    16, which the backend never sets. Through the compiled frames such an exception would
    end the process rather than raise; ``FLIGHTBENCH_PYTHON_FRAMES=1`` flies the Python
    loop, which turns it into a Python exception, to find out.
"""

from __future__ import annotations

import ctypes
import importlib
import inspect
import math
import os
from typing import Any, NamedTuple

import jsbsim
import numba
import numpy as np
from llvmlite import ir  # type: ignore[import-untyped]
from numba import types
from numba.extending import intrinsic

from aircraft.jsbsim_model import (
    ALPHA_TABLE_DEG,
    ALTITUDE_RANGE_FT,
    ELEVATOR_FULL_SCALE_DEG,
    STICK_LIMITS,
    Nodes,
)

__all__ = ["N_ADDRESSES", "N_READINGS", "VERIFIED_JSBSIM_VERSIONS", "CompiledFrames", "bind",
           "certainly_valid", "compiled_frames_enabled", "fly", "stick_command"]

#: Wheels whose Cython object layout the offsets below were read from (jsbsim's
#: ``python/jsbsim.pyx.in``): ``FGFDMExec`` is ``PyObject_HEAD``, ``FGJSBBase.baseptr``,
#: its own ``thisptr`` and a dict; ``FGPropertyNode`` is ``PyObject_HEAD``, a vtable
#: pointer and its ``SGSharedPtr``, whose one member is the node's address.
VERIFIED_JSBSIM_VERSIONS = ("1.3.3",)
_EXECUTIVE_SIZE, _EXECUTIVE_BASE_OFFSET, _EXECUTIVE_OFFSET = 40, 16, 24
_NODE_SIZE, _NODE_OFFSET = 32, 24

#: Itanium-ABI names of the three entry points; a member function takes ``this`` first.
_RUN_SYMBOL = "_ZN6JSBSim9FGFDMExec3RunEv"
_GET_SYMBOL = "_ZNK14SGPropertyNode14getDoubleValueEv"
_SET_SYMBOL = "_ZN14SGPropertyNode14setDoubleValueEd"

#: Order of :attr:`CompiledFrames.addresses`: the three entry points, then the objects
#: (the readings' nodes in the order of ``readings``).
_RUN, _GET, _SET, _COMMAND, _EXECUTIVE, _READINGS = 0, 1, 2, 3, 4, 5
N_READINGS = 7  # Vt, alpha, theta, q, h (StateIndex), height above ground, gear force
N_ADDRESSES = _READINGS + N_READINGS  # the length of CompiledFrames.addresses


class CompiledFrames(NamedTuple):
    """One loaded model's addresses and buffers, for :func:`fly` (made by :func:`bind`)."""

    addresses: np.ndarray  # uint64: the entry points, command node, executive, reading nodes
    frames: int  # integration steps per agent step
    trim_stick: float  # the trimmed stick, what an elevator deviation is taken from
    trim_readings: np.ndarray  # (5,) what a deviation is taken from
    readings: np.ndarray  # (7,) the last step's absolute readings, in reading order
    last_valid: np.ndarray  # (5,) the deviation of the last step that passed the test


_ALPHA_LOW_DEG, _ALPHA_HIGH_DEG = ALPHA_TABLE_DEG
_TOP_FT = ALTITUDE_RANGE_FT[1]
_STICK_LOW, _STICK_HIGH = STICK_LIMITS


@numba.njit(cache=True)
def stick_command(trim_stick: float, elevator_deg: float) -> tuple[float, float]:
    """``(command, command_deg)`` of an elevator deviation ``elevator_deg`` from trim.

    The stick, ``trim_stick + elevator_deg`` at :data:`ELEVATOR_FULL_SCALE_DEG` per unit,
    is held within :data:`STICK_LIMITS`; ``command`` is its deviation from trim (what the
    model's command property is set to) and ``command_deg`` the surface deviation that
    commands. Compiled, for the one compiled call that flies an env step
    (:mod:`envs.compiled_step`) to share it with the backend's own steps.
    """
    stick = trim_stick + elevator_deg / ELEVATOR_FULL_SCALE_DEG
    if stick < _STICK_LOW:
        stick = _STICK_LOW
    elif stick > _STICK_HIGH:
        stick = _STICK_HIGH
    command = stick - trim_stick
    return command, command * ELEVATOR_FULL_SCALE_DEG


@numba.njit(cache=True)
def certainly_valid(vt: float, alpha: float, theta: float, q: float, h: float,
                    height_agl: float, gear_force: float) -> bool:
    """True only for readings every check of ``JSBSimF16._check`` passes.

    The one test a step's state meets when nothing happened: clear of the ground, finite,
    inside the atmosphere and the alpha tables. A NaN fails every comparison; a finite state
    whose sum overflows fails too and is cleared by the full checks. Both of the backend's
    frame loops call it.
    """
    return (height_agl > 0.0 and gear_force == 0.0 and h <= _TOP_FT
            and math.isfinite(vt + theta + q + h)
            and _ALPHA_LOW_DEG <= math.degrees(alpha) <= _ALPHA_HIGH_DEG)


def compiled_frames_enabled() -> bool:
    """False where ``FLIGHTBENCH_PYTHON_FRAMES`` asks for the Python loop."""
    return os.environ.get("FLIGHTBENCH_PYTHON_FRAMES", "") in ("", "0")


def bind(fdm: Any, nodes: Nodes, trim_stick: float, trim_readings: tuple[float, ...],
         frames: int) -> CompiledFrames | None:
    """The compiled frames of model ``fdm``, or ``None`` where they cannot be trusted.

    ``None`` where they are switched off, the wheel is not a verified one, its entry points
    are missing, an object is not exactly the binding's type, or any layout check fails
    (module docstring); the caller then flies the Python loop.
    """
    if not compiled_frames_enabled():
        return None
    entry_points = _resolve()
    if entry_points is None:
        return None
    if type(fdm) is not jsbsim.FGFDMExec or type(fdm).__basicsize__ != _EXECUTIVE_SIZE:
        return None
    executive = _field(fdm, _EXECUTIVE_OFFSET)
    if executive == 0 or executive != _field(fdm, _EXECUTIVE_BASE_OFFSET):
        return None
    property_nodes = (nodes.elevator_cmd, *nodes.state_nodes, nodes.agl, nodes.gear_force)
    if any(type(node) is not jsbsim.FGPropertyNode or type(node).__basicsize__ != _NODE_SIZE
           for node in property_nodes):
        return None
    node_addresses = [_field(node, _NODE_OFFSET) for node in property_nodes]
    if 0 in node_addresses or any(
            _read(address) != node.get_double_value()
            for address, node in zip(node_addresses, property_nodes, strict=True)):
        return None
    entry_addresses = [_address(point) for point in entry_points]
    if 0 in entry_addresses:
        return None
    addresses = np.array([*entry_addresses, node_addresses[0], executive, *node_addresses[1:]],
                         np.uint64)
    return CompiledFrames(addresses, int(frames), float(trim_stick),
                          np.array(trim_readings, float), np.zeros(N_READINGS), np.zeros(5))


def _address(function: Any) -> int:
    """The address of a ctypes function pointer."""
    return int(ctypes.cast(function, ctypes.c_void_p).value or 0)


def _field(obj: Any, offset: int) -> int:
    """The pointer-sized field at ``offset`` bytes into ``obj`` (inside its basic size)."""
    return int(ctypes.c_uint64.from_address(id(obj) + offset).value)


_entry_points: tuple[Any, Any, Any] | None = None
_resolved = False


def _resolve() -> tuple[Any, Any, Any] | None:
    """``(run, get, set)`` of the loaded wheel, or ``None`` where it is not a verified one."""
    global _entry_points, _resolved
    if not _resolved:
        _resolved = True
        if jsbsim.__version__ in VERIFIED_JSBSIM_VERSIONS:
            # The extension is loaded already: dlopen answers its handle, loading nothing.
            extension = importlib.import_module("jsbsim._jsbsim")
            library = ctypes.CDLL(extension.__file__)
            try:
                _entry_points = (
                    ctypes.CFUNCTYPE(ctypes.c_bool, ctypes.c_uint64)((_RUN_SYMBOL, library)),
                    ctypes.CFUNCTYPE(ctypes.c_double, ctypes.c_uint64)((_GET_SYMBOL, library)),
                    ctypes.CFUNCTYPE(ctypes.c_bool, ctypes.c_uint64, ctypes.c_double)(
                        (_SET_SYMBOL, library)),
                )
            except AttributeError:  # a symbol is not exported
                _entry_points = None
    return _entry_points


def _read(address: int) -> float:
    """A node's value through the compiled path's getter (for :func:`bind`'s check)."""
    entry_points = _resolve()
    assert entry_points is not None
    return float(entry_points[1](address))


#: The C types the entry points take and answer, as LLVM and as numba types. An address
#: (``this``) is a 64-bit integer; a C++ ``bool`` is one byte.
_C_TYPES = {
    "address": (ir.IntType(64), types.uint64),
    "double": (ir.DoubleType(), types.float64),
    "bool": (ir.IntType(8), types.boolean),
}


def _call_at(name: str, result: str, *parameters: str) -> Any:
    """A numba intrinsic that calls the C function at the address it is first given.

    The intrinsic ``name(function, *arguments)`` passes ``arguments`` (of the C types
    ``parameters``) to the function at address ``function`` (a ``uint64``) and answers its
    ``result``.

    Written once for the three entry points, so each differs only in its C signature. A
    ``bool`` result is compared with zero, since C++ promises nothing of its other bits.
    """
    llvm_signature = ir.FunctionType(_C_TYPES[result][0],
                                     [_C_TYPES[parameter][0] for parameter in parameters])
    numba_signature = _C_TYPES[result][1](
        types.uint64, *(_C_TYPES[parameter][1] for parameter in parameters))

    def typing(typingctx: Any, function: Any, *arguments: Any) -> Any:
        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            callee = builder.inttoptr(args[0], llvm_signature.as_pointer())
            answer = builder.call(callee, list(args[1:]))
            if result == "bool":
                return builder.icmp_unsigned("!=", answer, ir.Constant(ir.IntType(8), 0))
            return answer

        return numba_signature, codegen

    # numba folds a call's arguments by the typing function's signature; a fixed one keeps
    # them separate arguments instead of a ``*arguments`` tuple.
    typing.__signature__ = inspect.Signature([  # type: ignore[attr-defined]
        inspect.Parameter(parameter, inspect.Parameter.POSITIONAL_ONLY)
        for parameter in ("typingctx", "function", *(f"argument_{i}" for i in
                                                     range(len(parameters))))])
    typing.__name__ = typing.__qualname__ = name
    return intrinsic(typing)


# ``bool FGFDMExec::Run(this)``, ``double SGPropertyNode::getDoubleValue(this)`` and
# ``bool SGPropertyNode::setDoubleValue(this, value)``, each at the address it is given.
_run_at = _call_at("_run_at", "bool", "address")
_get_at = _call_at("_get_at", "double", "address")
_set_at = _call_at("_set_at", "bool", "address", "double")


@numba.njit(cache=True)
def fly(addresses: np.ndarray, command: float, frames: int, trim_readings: np.ndarray,
        state: np.ndarray, readings: np.ndarray, last_valid: np.ndarray) -> bool:
    """One agent step: command, frames, readings, and the deviation into ``state[0]``.

    ``addresses`` are :attr:`CompiledFrames.addresses` (made by :func:`bind`). The result of
    :func:`certainly_valid`; where it is True, ``last_valid`` holds the state too, and
    otherwise the caller runs the full checks on ``readings``.
    """
    _set_at(addresses[_SET], addresses[_COMMAND], command)
    for _ in range(frames):
        _run_at(addresses[_RUN], addresses[_EXECUTIVE])
    for i in range(N_READINGS):
        readings[i] = _get_at(addresses[_GET], addresses[_READINGS + i])
    for i in range(5):
        state[0, i] = readings[i] - trim_readings[i]
    valid = certainly_valid(readings[0], readings[1], readings[2], readings[3], readings[4],
                            readings[5], readings[6])
    if valid:
        for i in range(5):
            last_valid[i] = state[0, i]
    return valid
