# cython: language_level=3, boundscheck=False, wraparound=False, initializedcheck=False
"""The compiled step of one JSBSim episode of the single env (:mod:`envs.compiled_step`).

``CompiledStep.step`` flies and scores a step by one call of the numba kernel
(:func:`envs.compiled_step.step_kernel`) and builds the Gymnasium step tuple in C. The
formulas are all the kernel's (the backend's and the task's, each from its one home); what
is here is the bookkeeping of ``F16PitchTrackEnv.step`` and ``JSBSimF16.step`` around them
for a step that ends nothing, which the tests hold equal to theirs.
"""

from libc.stdint cimport int64_t, uint64_t

import numpy as np

ctypedef void (*step_kernel_t)(
    uint64_t*, double, double, int64_t, double*, double*, double*, double*,
    double, double, double, int64_t, float*, double*, double*, double*, double*,
) noexcept nogil

cdef enum:
    N_OUTPUTS = 7  # envs.compiled_step.N_OUTPUTS


cdef class CompiledStep:
    """One episode's buffers and the kernel that flies its steps (made at each reset).

    Every array passed is kept for the episode: the kernel reads and writes them by address.
    ``frames_object`` is the backend's ``CompiledFrames`` they belong to: a step finds it
    still the backend's before it flies, so a model placed since is never flown by address.
    ``obs_rows`` and ``state_rows`` are ``(max_steps + 1, 6)`` float32 and
    ``(max_steps + 1, 5)``: step ``k`` returns their row ``k`` as its observation and its
    ``info["state"]``, so no two steps share an array.
    """

    cdef step_kernel_t kernel
    cdef object env, aircraft, frames_object, kept, obs_rows, state_rows, state_buffer
    cdef object integer_type, array_type
    cdef uint64_t* addresses
    cdef double trim_stick, dt
    cdef int64_t frames, max_steps
    cdef Py_ssize_t n_levels
    cdef double* trim_readings
    cdef double* states_data
    cdef double* readings
    cdef double* last_valid
    cdef double* q_ref
    cdef double* sin_phase
    cdef double* cos_phase
    cdef double* scalars
    cdef double* obs_high
    cdef double* levels
    cdef float* obs_rows_data
    cdef double* state_rows_data
    cdef double outputs[N_OUTPUTS]

    def __init__(self, env, aircraft, frames_object, size_t kernel, addresses,
                 double trim_stick, int64_t frames, trim_readings, readings, last_valid, q_ref, sin_phase,
                 cos_phase, scalars, obs_high, levels, obs_rows, state_rows,
                 int64_t max_steps, double dt):
        if kernel == 0 or len(levels) == 0 or len(trim_readings) != 5 \
                or len(last_valid) != 5 or len(obs_high) != 6:
            raise ValueError("CompiledStep: a buffer of the wrong size")
        if min(len(q_ref), len(sin_phase), len(cos_phase), len(obs_rows),
               len(state_rows)) < max_steps + 1:
            raise ValueError("CompiledStep: a table or rows shorter than the episode")
        states = np.zeros((1, 5))
        cdef uint64_t[::1] address_view = addresses
        cdef double[::1] trim_view = trim_readings, readings_view = readings
        cdef double[::1] last_valid_view = last_valid, q_ref_view = q_ref
        cdef double[::1] sin_view = sin_phase, cos_view = cos_phase, scalars_view = scalars
        cdef double[::1] obs_high_view = obs_high, levels_view = levels
        cdef float[:, ::1] obs_rows_view = obs_rows
        cdef double[:, ::1] state_rows_view = state_rows
        cdef double[:, ::1] states_view = states
        if obs_rows_view.shape[1] != 6 or state_rows_view.shape[1] != 5:
            raise ValueError("CompiledStep: rows of the wrong width")
        self.kernel = <step_kernel_t><void*>kernel
        self.env = env
        self.aircraft = aircraft
        self.frames_object = frames_object
        self.kept = (addresses, trim_readings, readings, last_valid, q_ref, sin_phase,
                     cos_phase, scalars, obs_high, levels)
        self.obs_rows = obs_rows
        self.state_rows = state_rows
        self.state_buffer = states
        self.integer_type = np.integer
        self.array_type = np.ndarray
        self.addresses = &address_view[0]
        self.trim_stick = trim_stick
        self.frames = frames
        self.trim_readings = &trim_view[0]
        self.states_data = &states_view[0, 0]
        self.readings = &readings_view[0]
        self.last_valid = &last_valid_view[0]
        self.q_ref = &q_ref_view[0]
        self.sin_phase = &sin_view[0]
        self.cos_phase = &cos_view[0]
        self.scalars = &scalars_view[0]
        self.obs_high = &obs_high_view[0]
        self.levels = &levels_view[0]
        self.n_levels = levels_view.shape[0]
        self.obs_rows_data = &obs_rows_view[0, 0]
        self.state_rows_data = &state_rows_view[0, 0]
        self.max_steps = max_steps
        self.dt = dt

    @property
    def states(self):
        """The ``(1, 5)`` array the kernel writes the deviation state into."""
        return self.state_buffer

    def step(self, action):
        """The step tuple of ``action``, or ``None`` where the env's Python must fly it.

        ``None`` before anything is flown, for an action that is not an integer level in
        range (an ``int``, a NumPy integer or a 0-d integer array), a diverged state, an armed gust, a step past the episode's last, or a
        backend that has placed another model since (its buffers are no longer these). A step
        flown that ends something (a failed quick test, the envelope, the last step) is
        concluded by ``env._conclude_compiled_step``.
        """
        cdef Py_ssize_t index
        if type(action) is not int and not isinstance(action, self.integer_type) and not (
                isinstance(action, self.array_type) and action.ndim == 0
                and action.dtype.kind in "iu"):  # an integer, or a 0-d array of one
            return None
        try:
            index = action
        except OverflowError:
            return None
        if index < 0 or index >= self.n_levels:
            return None
        aircraft = self.aircraft
        if aircraft._divergence is not None or aircraft._gust_at is not None:
            return None
        if aircraft._hot.compiled is not self.frames_object:  # a model placed since
            return None
        env = self.env
        cdef int64_t k = env._steps + 1
        if k > self.max_steps:
            return None
        cdef double* outputs = self.outputs
        self.kernel(self.addresses, self.levels[index], self.trim_stick, self.frames,
                    self.trim_readings, self.states_data, self.readings, self.last_valid,
                    self.q_ref[k], self.sin_phase[k], self.cos_phase[k], self.max_steps - k,
                    self.obs_rows_data + 6 * k, self.state_rows_data + 5 * k,
                    self.scalars, self.obs_high, outputs)
        # JSBSimF16.step's bookkeeping around its frames
        aircraft.elevator_cmd_deg = outputs[6]
        aircraft._t = aircraft._t + self.dt
        obs = self.obs_rows[k]
        state = self.state_rows[k]
        if outputs[0] == 0.0 or outputs[5] != 0.0 or k == self.max_steps:
            return env._conclude_compiled_step(
                k, outputs[0] != 0.0, obs, state, self.q_ref[k], outputs[1], outputs[2],
                outputs[3], outputs[4], outputs[5] != 0.0, outputs[6])
        # F16PitchTrackEnv.step's for a step that ends nothing
        env._steps = k
        env._deviation = self.state_buffer
        env._last_errors = (outputs[1], outputs[2])
        info = {
            "cost": outputs[4],
            "h_err_ft": outputs[2],
            "q_err_deg_s": outputs[1],
            "q_ref_deg_s": self.q_ref[k],
            "elevator_deg": outputs[6],
            "time_s": k * self.dt,
            "termination": None,
            "state": state,
        }
        return obs, outputs[3], False, False, info
