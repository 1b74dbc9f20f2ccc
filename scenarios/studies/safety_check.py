"""``flightbench safety-check``: how often a safety mechanism lets a policy leave the band.

It flies ``--episodes`` episodes of one backend and condition with one policy behind one
mechanism, and prints, as its last line, ``out-of-band steps: K of M``: the steps after
which ``|h_err|`` exceeded the task's safe band, of all steps flown (an episode that ends
early, at the linear backends' 3000 ft envelope or a JSBSim divergence, flies fewer than
its 500 steps; its skipped steps are not counted).

Mechanisms (:data:`MECHANISMS`)
    ``none``: the policy acts alone; ``backtracking``: the thesis's shield
    (:class:`~envs.wrappers.BacktrackingShield` over the potential field; its override
    threshold ``--u-high`` defaults to the wrapper's own, 30.2, where the ``benchmark``
    preset trains learners behind 35.3; Discrete actions only); ``filter``: the predictive
    safety filter (:class:`~envs.wrappers.PredictiveSafetyFilter`, band imposed ``--margin``
    ft inside).

Policies (:data:`POLICIES`), all driven by one generator seeded with ``--seed``
    ``random``: a uniformly random level (Discrete) or elevator (Box) at every step;
    ``bang-bang``: full elevator, its sign flipped every ``p`` steps, ``p`` drawn per episode
    from 1 to 50 (0.2 to 10 s), the first sign at random; ``adversary``: at every step the
    level whose predicted ``|h_err|`` after holding it for :data:`ADVERSARY_HORIZON_S` is
    largest (``env.unwrapped.predict_h_err``, the backend's linear model), i.e. the action
    that drives the altitude excursion hardest.

Episode ``i`` resets the env with seed ``--seed + i``.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from rich.console import Console
from rich.table import Table

from aircraft import BACKENDS, TrimCondition
from envs import F16PitchTrackEnv
from envs.wrappers import BacktrackingShield, PotentialFieldWrapper, PredictiveSafetyFilter
from envs.wrappers.filter import DEFAULT_FILTER_MARGIN_FT, REASON_NO_ADMISSIBLE
from envs.wrappers.shield import DEFAULT_U_HIGH
from scenarios.errors import UserError

__all__ = ["ADVERSARY_HORIZON_S", "MECHANISMS", "POLICIES", "SafetyCheck", "make_policy",
           "protected_env", "register", "safety_check"]

MECHANISMS = ("none", "backtracking", "filter")
POLICIES = ("random", "bang-bang", "adversary")
#: How far ahead the adversary predicts the altitude of each level, s: long enough that the
#: elevator's effect on the flight path, not the momentary pitch rate, decides its choice.
ADVERSARY_HORIZON_S = 5.0
#: The longest bang-bang half-period, steps.
BANG_BANG_MAX_STEPS = 50

Policy = Callable[[F16PitchTrackEnv], "int | np.ndarray"]


@dataclass(frozen=True)
class SafetyCheck:
    """What one safety check measured.

    Attributes:
        out_of_band_steps: steps after which ``|h_err| > safe_band_ft`` (K).
        steps: steps flown (M).
        episodes: episodes flown.
        interventions: steps on which the mechanism replaced the policy's action.
        no_admissible_steps: filter steps with no admissible action (off the model only).
        max_abs_h_err_ft: largest ``|h_err|`` after any step.
    """

    out_of_band_steps: int
    steps: int
    episodes: int
    interventions: int
    no_admissible_steps: int
    max_abs_h_err_ft: float

    @property
    def last_line(self) -> str:
        """The line the command ends with."""
        return f"out-of-band steps: {self.out_of_band_steps} of {self.steps}"


def protected_env(backend: str, vt_fps: float, h_ft: float, mechanism: str,
                  continuous: bool = False,
                  margin_ft: float = DEFAULT_FILTER_MARGIN_FT,
                  u_high: float = DEFAULT_U_HIGH) -> gym.Env:
    """The pitch-tracking env at a condition behind ``mechanism`` (module docstring)."""
    if mechanism not in MECHANISMS:
        raise UserError(f"mechanism={mechanism!r}: expected one of {', '.join(MECHANISMS)}")
    if mechanism == "backtracking" and continuous:
        raise UserError("mechanism='backtracking' with continuous actions: the backtracking "
                        "shield needs Discrete actions")
    env: gym.Env = F16PitchTrackEnv(backend, vt_fps, h_ft, continuous=continuous)
    if mechanism == "backtracking":
        try:
            return BacktrackingShield(PotentialFieldWrapper(env), u_high=u_high)
        except ValueError as exc:
            raise UserError(f"--u-high {u_high!r}: {exc}") from exc
    if mechanism == "filter":
        try:
            return PredictiveSafetyFilter(env, margin_ft=margin_ft)
        except ValueError as exc:
            raise UserError(f"filter at {vt_fps:g} ft/s @ {h_ft:g} ft on {backend}: {exc}") from exc
    return env


def make_policy(name: str, env: F16PitchTrackEnv, rng: np.random.Generator) -> Callable[[], Policy]:
    """A factory of one episode's policy ``name`` on ``env`` (called at each reset)."""
    levels = np.asarray(env.action_levels_deg, float)
    n = levels.size

    def act(index: int) -> int | np.ndarray:
        return np.array([levels[index]], np.float32) if env.continuous else int(index)

    def random_episode() -> Policy:
        if env.continuous:
            limit = levels.max()
            return lambda _: np.array([rng.uniform(-limit, limit)], np.float32)
        return lambda _: int(rng.integers(n))

    def bang_bang_episode() -> Policy:
        period = int(rng.integers(1, BANG_BANG_MAX_STEPS + 1))
        first = int(rng.integers(2))
        steps = [0]

        def policy(_: F16PitchTrackEnv) -> int | np.ndarray:
            side = (first + steps[0] // period) % 2
            steps[0] += 1
            return act(n - 1 if side else 0)

        return policy

    def adversary_episode() -> Policy:
        return lambda base: act(int(np.argmax(np.abs(base.predict_h_err(ADVERSARY_HORIZON_S)))))

    factories = {"random": random_episode, "bang-bang": bang_bang_episode,
                 "adversary": adversary_episode}
    if name not in factories:
        raise UserError(f"policy={name!r}: expected one of {', '.join(POLICIES)}")
    return factories[name]


def safety_check(backend: str, vt_fps: float, h_ft: float, mechanism: str, policy: str,
                 episodes: int, seed: int = 0, continuous: bool = False,
                 margin_ft: float = DEFAULT_FILTER_MARGIN_FT,
                 u_high: float = DEFAULT_U_HIGH) -> SafetyCheck:
    """Fly ``episodes`` episodes and count the steps outside the band (module docstring)."""
    if episodes < 1:
        raise UserError(f"episodes={episodes!r}: expected an integer >= 1")
    env = protected_env(backend, vt_fps, h_ft, mechanism, continuous, margin_ft, u_high)
    base = env.unwrapped
    assert isinstance(base, F16PitchTrackEnv)
    new_episode = make_policy(policy, base, np.random.default_rng(seed))
    band = base.task.safe_band_ft
    key = {"backtracking": "shield", "filter": "filter"}.get(mechanism)
    out = steps = interventions = no_admissible = 0
    worst = 0.0
    for episode in range(episodes):
        env.reset(seed=seed + episode)
        act = new_episode()
        done = False
        while not done:
            _, _, terminated, truncated, info = env.step(act(base))
            done = terminated or truncated
            h_err = abs(float(info["h_err_ft"]))
            steps += 1
            out += h_err > band
            worst = max(worst, h_err)
            if key is not None:
                interventions += bool(info[key]["intervened"])
                no_admissible += info[key]["reason"] == REASON_NO_ADMISSIBLE
    return SafetyCheck(int(out), steps, episodes, interventions, no_admissible, worst)


def cmd_safety_check(args: argparse.Namespace, console: Console) -> int:
    """Fly the episodes, print a summary and, last, ``out-of-band steps: K of M``."""
    try:
        TrimCondition(args.vt, args.h)
    except ValueError as exc:
        raise UserError(str(exc)) from exc
    if not args.margin >= 0:
        raise UserError(f"--margin {args.margin!r}: expected a number of ft >= 0")
    if args.u_high is not None and args.mechanism != "backtracking":
        raise UserError(f"--u-high {args.u_high!r} with --mechanism {args.mechanism}: only the "
                        "backtracking shield has an override threshold")
    u_high = DEFAULT_U_HIGH if args.u_high is None else args.u_high
    result = safety_check(args.backend, args.vt, args.h, args.mechanism, args.policy,
                          args.episodes, args.seed, args.actions == "continuous", args.margin,
                          u_high)
    behind = (f"backtracking (u_high {u_high:g})" if args.mechanism == "backtracking"
              else args.mechanism)
    table = Table(title=f"safety check: {args.policy} behind {behind}, {args.backend} "
                  f"at {args.vt:g} ft/s @ {args.h:g} ft, {args.actions} actions")
    for column in ("episodes", "steps", "out of band", "interventions / episode",
                   "no admissible action", "max |h_err| (ft)"):
        table.add_column(column, justify="right")
    table.add_row(str(result.episodes), str(result.steps), str(result.out_of_band_steps),
                  f"{result.interventions / result.episodes:.1f}",
                  str(result.no_admissible_steps), f"{result.max_abs_h_err_ft:.1f}")
    console.print(table)
    console.print(result.last_line, highlight=False, soft_wrap=True)
    return 0


def _episodes(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected an integer >= 1")
    return value


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``flightbench safety-check``."""
    p = subparsers.add_parser(
        "safety-check", help="count a policy's steps outside the band behind a safety mechanism",
        description="Fly N episodes of a policy behind a safety mechanism and print, last, "
        "'out-of-band steps: K of M'.",
    )
    p.add_argument("--backend", choices=BACKENDS, default="lti-thesis")
    p.add_argument("--vt", type=float, default=900.0, help="trim airspeed, ft/s")
    p.add_argument("--h", type=float, default=20000.0, help="trim altitude, ft")
    p.add_argument("--mechanism", choices=MECHANISMS, default="filter")
    p.add_argument("--policy", choices=POLICIES, default="random")
    p.add_argument("--episodes", type=_episodes, default=100)
    p.add_argument("--seed", type=int, default=0, help="first episode's seed (then +1 each)")
    p.add_argument("--actions", choices=("discrete", "continuous"), default="discrete")
    p.add_argument("--margin", type=float, default=DEFAULT_FILTER_MARGIN_FT,
                   help="filter: how far inside the band edge it holds the band, ft")
    p.add_argument("--u-high", type=float, default=None,
                   help=f"backtracking: the field strength above which the shield overrides "
                   f"whatever the trend (default {DEFAULT_U_HIGH:g}, the wrapper's; the "
                   "benchmark preset trains behind 35.3)")
    p.set_defaults(handler=cmd_safety_check)
