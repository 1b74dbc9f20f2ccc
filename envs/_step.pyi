"""Types of the compiled step extension (``envs/_step.pyx``)."""

from typing import Any

import numpy as np

class CompiledStep:
    """One JSBSim episode's compiled env step (:mod:`envs.compiled_step`)."""

    def __init__(self, env: Any, aircraft: Any, frames_object: Any, kernel: int,
                 addresses: np.ndarray,
                 trim_stick: float, frames: int, trim_readings: np.ndarray,
                 readings: np.ndarray, last_valid: np.ndarray, q_ref: np.ndarray,
                 sin_phase: np.ndarray, cos_phase: np.ndarray, scalars: np.ndarray,
                 obs_high: np.ndarray, levels: np.ndarray, obs_rows: np.ndarray,
                 state_rows: np.ndarray, max_steps: int, dt: float) -> None: ...
    @property
    def states(self) -> np.ndarray: ...
    def step(
        self, action: Any
    ) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]] | None: ...
