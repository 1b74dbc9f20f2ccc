"""``flightbench bench``: throughput measured against references taken in the same run.

Every figure is the median of several repeats, and every ratio compares two loops timed
back to back on the same machine, so that machine noise affects both sides alike.
"""

from __future__ import annotations

import functools
import importlib.util
import math
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from aircraft import JSBSimF16, TrimCondition, make_aircraft
from aircraft.jsbsim_model import ELEVATOR_FULL_SCALE_DEG
from envs.wrappers import THESIS_TABLE1, PotentialField, WrapperStack
from scenarios.config.names import BACKENDS, NOMINAL
from scenarios.results.provenance import machine_description

__all__ = [
    "FULL_STACK", "JSBGYM_F16_ENV", "BenchResult", "machine_description", "median_ratio",
    "run_aircraft_benchmarks", "run_env_benchmarks", "run_jsbgym_benchmarks",
    "run_jsbsim_env_benchmarks", "run_safety_benchmarks",
]

#: Every safety wrapper at once, at its defaults, as the heaviest scenario stacks them.
FULL_STACK = WrapperStack(field=PotentialField(), shaping="rpf", shield=True,
                          bins=THESIS_TABLE1)

@dataclass(frozen=True)
class BenchResult:
    """One measured throughput.

    Args:
        name: what was timed.
        rate: median units per second over the repeats.
        unit: what one unit is.
        ratio: against the reference named in ``reference`` (``None`` where there is none).
        reference: name of the reference row.
    """

    name: str
    rate: float
    unit: str
    ratio: float | None = None
    reference: str | None = None


def median_rate(loop: Callable[[], int], repeats: int) -> float:
    """Median of ``units / seconds`` over ``repeats`` calls of ``loop`` (which returns units)."""
    rates = []
    for _ in range(repeats):
        start = time.perf_counter()
        units = loop()
        rates.append(units / (time.perf_counter() - start))
    return statistics.median(rates)


def median_ratio(rates: Sequence[float], references: Sequence[float]) -> float:
    """Median over the repeats of each repeat's ratio to the reference timed in it.

    A ratio of the two medians would set a fast moment of one loop against a slow one of the
    other; within a repeat the two run a fraction of a second apart, so the drift of a noisy
    machine falls on both.
    """
    return statistics.median(rate / reference
                             for rate, reference in zip(rates, references, strict=True))


def _interleaved_episode_rates(
    envs: Sequence[Any], actions: np.ndarray, repeats: int, plain_reset: bool
) -> list[float]:
    """Median env steps/s of each env over one fixed episode of ``actions``.

    The envs take turns within every repeat, so the drift of a noisy machine falls on all of
    them alike and their ratio stays meaningful. ``plain_reset`` times the episode after a
    second, unseeded reset (the reset of a running benchmark, not a fresh trim).
    """
    def episode(env: Any) -> int:
        env.reset(seed=0)
        if plain_reset:
            env.reset()
        step = env.step
        for a in actions:
            step(a)
        return len(actions)

    rates: list[list[float]] = [[] for _ in envs]
    for _ in range(repeats):
        for env, env_rates in zip(envs, rates, strict=True):
            env_rates.append(median_rate(functools.partial(episode, env), 1))
    return [statistics.median(env_rates) for env_rates in rates]


def run_aircraft_benchmarks(
    condition: TrimCondition = NOMINAL,
    seconds_per_repeat: float = 0.5,
    repeats: int = 7,
    batch_sizes: tuple[int, ...] = (1, 256, 4096),
) -> list[BenchResult]:
    """Raw ``fdm.run()``, the jsbsim backend, and the batched LTI backend.

    The jsbsim ratio is ``agent_steps/s * substeps / raw iterations/s``, the median of each
    repeat's own (:func:`median_ratio`): 1.0 means the backend (elevator mapping, lateral
    hold, state read-back, validity checks) costs nothing over JSBSim's own integration loop.
    """
    plane = JSBSimF16(condition)
    # One 100 s episode per repeat: longer raw runs would spiral into NaN territory.
    agent_steps = round(100.0 / plane.dt)
    raw_iterations = agent_steps * plane.substeps

    def raw_loop() -> int:
        plane.reset()
        run = plane.fdm.run  # each reset loads a new model
        for _ in range(raw_iterations):
            run()
        return raw_iterations

    def backend_loop() -> int:
        plane.reset()
        step = plane.step
        for k in range(agent_steps):
            step(0.3 if k % 10 < 5 else -0.3)
        return agent_steps

    raw, backend = [], []
    for _ in range(repeats):  # interleaved, so drifts in machine load hit both alike
        raw.append(median_rate(raw_loop, 1))
        backend.append(median_rate(backend_loop, 1))
    results = [
        BenchResult("jsbsim raw fdm.run() at 120 Hz", statistics.median(raw), "iterations/s"),
        BenchResult(
            f"jsbsim backend, dt={plane.dt:g} s ({plane.substeps} substeps)",
            statistics.median(backend), "agent steps/s",
            ratio=median_ratio([rate * plane.substeps for rate in backend], raw),
            reference="jsbsim raw fdm.run() at 120 Hz",
        ),
    ]
    for batch in batch_sizes:
        lti = make_aircraft("lti-thesis", condition, batch_size=batch)
        elevator = np.linspace(-0.75, 0.75, batch)
        steps = max(10, int(seconds_per_repeat * 2e6 / max(batch, 20)))

        def lti_loop(lti=lti, elevator=elevator, steps=steps, batch=batch) -> int:
            lti.reset()
            for _ in range(steps):
                lti.step(elevator)
            return steps * batch

        results.append(BenchResult(
            f"lti-thesis backend, B={batch}", median_rate(lti_loop, repeats), "aircraft-steps/s"
        ))
    return results


def _bare_jsbsim_env(condition: TrimCondition, rate_hz: float, turbulence: str) -> Any:
    """The jsbsim env as the env benchmark times it: no wrappers and nothing added.

    Its ``gust`` and ``sensor_noise`` (and whatever else the env may add later) stay at their
    defaults, off. Turbulence is JSBSim's own model, so it runs in the raw loop it is compared
    with too: the ratio is the cost of the env and the backend around JSBSim's own frames,
    not of another model.
    """
    from envs import F16PitchTrackEnv

    return F16PitchTrackEnv("jsbsim", condition.vt_fps, condition.h_ft, rate_hz=rate_hz,
                            turbulence=turbulence)


def run_jsbsim_env_benchmarks(
    condition: TrimCondition = NOMINAL,
    repeats: int = 7,
    rates_hz: tuple[float, ...] = (120.0, 60.0),
    episode_steps: int = 500,
    turbulence: tuple[str, ...] = ("none", "moderate"),
) -> list[BenchResult]:
    """The bare jsbsim env against JSBSim's raw ``fdm.run()`` loop, at each rate and turbulence.

    Each repeat times, back to back on the env's own freshly reset model, ``episode_steps``
    env steps (100 s at the default, a fixed pseudo-random action sequence) and the same
    number of frames as a bare loop of ``fdm.run()`` (``episode_steps * substeps``). The
    resets are outside the timed loops: they load a new model on both sides alike, with the
    same turbulence. The ratio is ``env steps/s * substeps / raw frames/s``, the median of
    each repeat's own (:func:`median_ratio`): 1.0 means that the env, the backend and the
    lateral hold cost nothing over JSBSim's own frames.
    """
    actions = np.random.default_rng(0).integers(0, 11, size=episode_steps)
    results: list[BenchResult] = []
    for rate_hz in rates_hz:
        for level in turbulence:
            results += _time_bare_env(_bare_jsbsim_env(condition, rate_hz, level), actions,
                                      repeats, f"{rate_hz:g} Hz" + _turbulence_label(level))
    return results


def _raw_frame_rate(run: Callable[[], Any], frames: int) -> float:
    """Frames per second of a bare loop of ``frames`` calls of a model's ``fdm.run``."""
    start = time.perf_counter()
    for _ in range(frames):
        run()
    return frames / (time.perf_counter() - start)


def _interleaved(repeats: int, loops: Sequence[Callable[[], float]]) -> list[list[float]]:
    """Each loop's rate in each repeat, the loops run in turn: drifts in load hit all alike."""
    rates: list[list[float]] = [[] for _ in loops]
    for _ in range(repeats):
        for loop, timed in zip(loops, rates, strict=True):
            timed.append(loop())
    return rates


def _env_row(name: str, steps_per_s: list[float], substeps: int, raw: list[float],
             raw_name: str) -> BenchResult:
    """An env's row against the raw loop: env steps/s, as frames/s over the raw frames/s."""
    return BenchResult(name, statistics.median(steps_per_s), "env steps/s",
                       ratio=median_ratio([rate * substeps for rate in steps_per_s], raw),
                       reference=raw_name)


def _turbulence_label(level: str) -> str:
    return "" if level == "none" else f", {level} turbulence"


def _time_bare_env(env: Any, actions: np.ndarray, repeats: int,
                   label: str) -> list[BenchResult]:
    """The raw-loop and bare-env rows of one env (:func:`run_jsbsim_env_benchmarks`).

    Between the raw loop and the env, two rows split the difference. The raw loop that also
    sets the elevator command before each step's frames, as the env does: what JSBSim itself
    spends on a moving elevator (its actuator, its flight-control components), which no env
    can save. And the backend's ``step`` alone (command, frames, state read and divergence
    checks, no task): where it costs more than the commanded loop by more than its few
    lines of Python, JSBSim's frames run slower after Python has run between them.
    """
    substeps = env.aircraft.substeps
    frames = len(actions) * substeps
    commands = [float(v) / ELEVATOR_FULL_SCALE_DEG for v in env.action_levels_deg[actions]]

    def raw_loop() -> float:
        env.reset(seed=0)
        return _raw_frame_rate(env.aircraft.fdm.run, frames)  # each reset loads a new model

    def commanded_loop() -> float:
        env.reset(seed=0)
        run = env.aircraft.fdm.run
        command = env.aircraft.fdm.get_property_manager().get_node(
            env.aircraft.elevator_command_property).set_double_value
        start = time.perf_counter()
        for value in commands:
            command(value)
            for _ in range(substeps):
                run()
        return frames / (time.perf_counter() - start)

    elevators_deg = [float(v) for v in env.action_levels_deg[actions]]

    def backend_loop() -> float:
        env.reset(seed=0)
        step = env.aircraft.step
        start = time.perf_counter()
        for value in elevators_deg:
            step(value)
        return frames / (time.perf_counter() - start)

    def env_loop() -> float:
        env.reset(seed=0)
        step = env.step
        start = time.perf_counter()
        for a in actions:
            step(a)
        return len(actions) / (time.perf_counter() - start)

    raw, commanded, backend, bare = _interleaved(
        repeats, (raw_loop, commanded_loop, backend_loop, env_loop))
    raw_name = f"jsbsim raw fdm.run() at {label} (env's model)"
    return [BenchResult(raw_name, statistics.median(raw), "iterations/s"),
            BenchResult(f"jsbsim raw fdm.run() at {label}, elevator command set each step",
                        statistics.median(commanded), "iterations/s",
                        ratio=median_ratio(commanded, raw), reference=raw_name),
            BenchResult(f"jsbsim backend step alone at {label}", statistics.median(backend),
                        "iterations/s", ratio=median_ratio(backend, raw), reference=raw_name),
            _env_row(f"jsbsim env, bare, {label} ({substeps} frames a step)", bare, substeps,
                     raw, raw_name)]


#: jsbgym's F-16 env without FlightGear: JSBSim at 60 Hz, 12 frames an agent step.
JSBGYM_F16_ENV = "F16-HeadingControlTask-Shaping.STANDARD-NoFG-v0"


def run_jsbgym_benchmarks(repeats: int = 7, episode_steps: int = 80) -> list[BenchResult]:
    """The F-16 env of jsbgym against the raw ``fdm.run()`` loop on its model, where installed.

    The same ratio as the bare env's in :func:`run_jsbsim_env_benchmarks`, for another
    JSBSim benchmark timed in the same run. jsbgym is not a dependency: without it the list
    is empty. Each repeat flies ``episode_steps`` agent steps with the controls centred
    (its episodes end near 87 steps so) and, after its own reset, the same frames as a bare
    loop of ``fdm.run()``.
    """
    if importlib.util.find_spec("jsbgym") is None:
        return []
    import gymnasium as gym
    import jsbgym  # type: ignore[import-not-found]  # noqa: F401  (registers its envs)

    env: Any = gym.make(JSBGYM_F16_ENV).unwrapped
    substeps = int(env.sim_steps_per_agent_step)
    frames = episode_steps * substeps
    centred = np.zeros(env.action_space.shape)

    def raw_loop() -> float:
        env.reset(seed=0)
        return _raw_frame_rate(env.sim.jsbsim.run, frames)

    def env_loop() -> float:
        env.reset(seed=0)
        step = env.step
        start = time.perf_counter()
        for _ in range(episode_steps):
            step(centred)
        return episode_steps / (time.perf_counter() - start)

    raw, stepped = _interleaved(repeats, (raw_loop, env_loop))
    raw_name = f"jsbgym raw fdm.run() at {env.JSBSIM_DT_HZ} Hz (its env's model)"
    return [BenchResult(raw_name, statistics.median(raw), "iterations/s"),
            _env_row(f"jsbgym F-16 env ({substeps} frames a step)", stepped, substeps, raw,
                     raw_name)]


def run_env_benchmarks(
    condition: TrimCondition = NOMINAL,
    repeats: int = 7,
    backends: tuple[str, ...] = BACKENDS,
    vector_batch: int = 4096,
) -> list[BenchResult]:
    """Env steps/s per backend, bare and through the full wrapper stack, back to back.

    Each repeat is one 100 s episode (500 steps) with a fixed pseudo-random action sequence;
    the ratio is stack/bare, so 1.0 means the wrappers cost nothing.
    """
    from envs import BatchedLTIVectorEnv, F16PitchTrackEnv

    actions = np.random.default_rng(0).integers(0, 11, size=500)
    results: list[BenchResult] = []
    for backend in backends:
        def make(backend=backend):
            return F16PitchTrackEnv(backend, condition.vt_fps, condition.h_ft)

        # Time the plain reset of a running benchmark, not a fresh trim.
        bare_rate, stack_rate = _interleaved_episode_rates(
            (make(), FULL_STACK.wrap(make())), actions, repeats, plain_reset=True)
        results.append(BenchResult(f"{backend} env, bare", bare_rate, "env steps/s"))
        results.append(BenchResult(
            f"{backend} env, APF + shaping + shield + discretisation", stack_rate,
            "env steps/s", ratio=stack_rate / bare_rate, reference=f"{backend} env, bare",
        ))

    vector = BatchedLTIVectorEnv(vector_batch, backend="lti-thesis")
    batch_actions = np.random.default_rng(1).integers(0, 11, size=(100, vector_batch))

    def vector_loop() -> int:
        vector.reset(seed=0)
        for a in batch_actions:
            vector.step(a)
        return batch_actions.size

    results.append(BenchResult(
        f"BatchedLTIVectorEnv lti-thesis, B={vector_batch}",
        median_rate(vector_loop, repeats), "aircraft-steps/s",
    ))
    return results


def run_safety_benchmarks(
    condition: TrimCondition = NOMINAL,
    repeats: int = 7,
    backends: tuple[str, ...] = ("lti-thesis", "lti-jsbsim"),
    box_episodes: int = 20,
) -> list[BenchResult]:
    """Env steps/s behind the backtracking shield and behind the predictive filter.

    Both are timed back to back on the same 100 s episode of uniformly random levels (the
    shield over its potential field, as it is stacked; the filter alone); the ratio is
    filter/shield. Then the Box filter's minimal change: microseconds per replaced action,
    closed form and OSQP, over ``box_episodes`` episodes of uniformly random elevators.
    """
    from envs import F16PitchTrackEnv
    from envs.wrappers import BacktrackingShield, PotentialFieldWrapper, PredictiveSafetyFilter

    actions = np.random.default_rng(0).integers(0, 11, size=500)
    results: list[BenchResult] = []
    for backend in backends:
        def make(backend=backend, continuous=False):
            return F16PitchTrackEnv(backend, condition.vt_fps, condition.h_ft,
                                    continuous=continuous)

        shield_rate, filter_rate = _interleaved_episode_rates(
            (BacktrackingShield(PotentialFieldWrapper(make())), PredictiveSafetyFilter(make())),
            actions, repeats, plain_reset=False)
        shield_name = f"{backend} env, APF + backtracking shield"
        results.append(BenchResult(shield_name, shield_rate, "env steps/s"))
        results.append(BenchResult(f"{backend} env, predictive safety filter", filter_rate,
                                   "env steps/s", ratio=filter_rate / shield_rate,
                                   reference=shield_name))
        for solver in ("interval", "osqp"):
            box = PredictiveSafetyFilter(make(continuous=True), qp_solver=solver)
            results.append(BenchResult(
                f"{backend} Box filter minimal change ({solver})",
                1e6 / _median_replacement_us(box, box_episodes), "replacements/s"))
    return results


def _median_replacement_us(env, episodes: int) -> float:
    """Median wall time of the Box filter's minimal change, us, over random elevators."""
    rng = np.random.default_rng(0)
    times = []
    for seed in range(episodes):
        env.reset(seed=seed)
        for _ in range(500):
            lo, hi = env.interval()
            proposal = float(np.float32(rng.uniform(-0.75, 0.75)))
            if not lo <= proposal <= hi:
                start = time.perf_counter()
                env._replacement(proposal, lo, hi)
                times.append(time.perf_counter() - start)
            env.step(np.array([proposal], np.float32))
    return 1e6 * statistics.median(times) if times else math.nan
