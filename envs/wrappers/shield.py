"""A post-posed backtracking shield driven by the potential field (SPEC §5, thesis Alg. 2).

The thesis folds backtracking into its ε-greedy policy. Here it is a wrapper between any
agent and the env, so every learner can be run with and without it:

1. the agent proposes an action for the current state;
2. the shield looks at ``U`` of the current state (the last ``info["apf"]``) and of the one
   before it. If ``U >= u_high`` (*field high*), or ``U > 0`` and ``U`` rose over the last
   step (*field rising*), and the proposed action is not one of
   ``env.unwrapped.recovery_actions()``, it executes a recovery action instead;
3. it reports what it did in ``info["shield"]`` and the penalty the agent should charge to
   the proposed action (the thesis's "Q[s, a] -= penalty"; the shield never touches the
   reward, so an unshielded evaluation of the same agent sees the same reward function).

The thesis's other ingredient, halving ε while the field is present, belongs to the agent;
``info["shield"]["field_present"]`` tells it when. The thesis charges its penalty to the
*previous* state-action pair (the one that led into the field); this shield reports it for
the overridden *proposed* action, and an agent that wants the thesis variant can charge its
own previous pair instead. The thesis also switches backtracking off in its greedy phase: a
shield built with ``in_greedy=False`` says so, and the trainers honour it through
:func:`episode_shield`. The wrapper shields one env; vector envs need it per sub-env.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from typing import Any, Literal

import gymnasium as gym
import numpy as np
from gymnasium.core import ObsType

from envs import fused
from envs.layers import find_wrapper, generator_from_state
from envs.wrappers.shaping import read_apf

__all__ = ["DEFAULT_PENALTY", "DEFAULT_U_HIGH", "OVERRIDES", "BacktrackingShield", "Override",
           "episode_shield"]

Override = Literal["random", "strongest", "nearest"]

#: How the executed recovery action is picked: uniformly at random among the recovery
#: actions, the one with the largest elevator magnitude, or the one whose level is closest
#: to the proposed action's.
OVERRIDES: tuple[str, ...] = ("random", "strongest", "nearest")
assert OVERRIDES.index("random") == fused.OVERRIDE_RANDOM
assert OVERRIDES.index("strongest") == fused.OVERRIDE_STRONGEST
assert OVERRIDES.index("nearest") == fused.OVERRIDE_NEAREST

#: ``info["shield"]["reason"]`` by :func:`envs.fused.shield_alarm` code.
_REASONS = {fused.REASON_NONE: None, fused.REASON_HIGH: "field high",
            fused.REASON_RISING: "field rising"}

#: Default ``u_high``: the thesis field at |h_err| = 250 ft, half the task's default
#: +-500 ft safe band (``thesis_field(250.0)`` = 30.2). Below that only a *rising* field
#: triggers the shield, which acts like rate feedback. A lower threshold is worse, not safer:
#: forcing recovery whenever the field is merely high keeps pushing the nose toward the
#: reference while the aircraft is already returning, and the overshoot grows. Measured on
#: lti-thesis, 900 ft/s, 20 000 ft, uniformly random policy, seeds 0-9: steps outside the
#: band 3353 unshielded; shielded 501 at u_high = 10.2 (70 ft), 0 at 20.0 (117 ft) and at
#: 30.2, with max |h_err| 887, 349 and 181 ft. That is a fixed policy behind the shield; for
#: a learner trained behind it the ``benchmark`` scenario preset overrides from the band edge
#: instead (35.3, the calibration in ``results/calibration``).
DEFAULT_U_HIGH = 30.2

#: Default penalty: about two worst-case steps of the default task reward (tracking the full
#: reference amplitude wrong costs about 3, the band edge 5), so an overridden action looks
#: clearly worse than any action the agent could have taken freely.
DEFAULT_PENALTY = 10.0


class BacktrackingShield(
    gym.Wrapper[ObsType, np.int64, ObsType, np.int64], gym.utils.RecordConstructorArgs
):
    """Override the agent's action with a recovery action when the field is high or rising.

    ``info["shield"]`` at every step is a dict with:

    - ``proposed``, ``executed``: action indices (``-1`` at reset);
    - ``intervened``: whether ``executed != proposed`` because of the field;
    - ``reason``: ``None``, ``"field high"`` or ``"field rising"``;
    - ``penalty``: the penalty to charge to the proposed action when intervened, else 0.0;
    - ``field_present``: ``info["apf"] > 0`` for the state just returned, for agents that
      halve their exploration there.

    With ``enabled=False`` (the constructor argument, or setting :attr:`enabled` later) actions
    pass through unchanged and the dict still comes with ``intervened=False``, so evaluations
    with the shield off keep the same telemetry columns.

    ``in_greedy=False`` marks a shield that must not act in a trainer's greedy (exploitation)
    episodes, as the thesis has it. The shield does not know which episodes are greedy: the
    trainers wrap each episode in :func:`episode_shield`, which switches it off for those.

    The ``random`` override draws from the shield's own generator, which a seeded ``reset``
    reseeds; it is part of a run's resumable state through
    :class:`~envs.layers.RandomStateful` (:meth:`rng_state`, :meth:`set_rng_state`).

    Example:
        >>> import gymnasium as gym
        >>> import envs  # registers flightbench/*
        >>> from envs.wrappers import PotentialFieldWrapper
        >>> env = gym.make("flightbench/F16PitchTrack-v0")
        >>> env = BacktrackingShield(PotentialFieldWrapper(env))
        >>> _, info = env.reset(seed=0)
        >>> _, _, _, _, info = env.step(0)
        >>> sorted(info["shield"])
        ['executed', 'field_present', 'intervened', 'penalty', 'proposed', 'reason']
    """

    def __init__(
        self,
        env: gym.Env[ObsType, np.int64],
        u_high: float = DEFAULT_U_HIGH,
        penalty: float = DEFAULT_PENALTY,
        override: Override = "random",
        enabled: bool = True,
        in_greedy: bool = True,
    ):
        """Wrap ``env``.

        Args:
            env: an env with a ``Discrete`` action space whose ``info`` carries ``"apf"``
                (stack it above :class:`~envs.wrappers.potential.PotentialFieldWrapper`) and
                whose ``unwrapped`` offers ``recovery_actions()`` (and ``action_levels_deg``
                for the ``strongest`` and ``nearest`` overrides).
            u_high: field strength at which the shield overrides regardless of trend, > 0.
            penalty: penalty reported for an overridden action, >= 0.
            override: how to pick the executed recovery action, one of :data:`OVERRIDES`.
            enabled: start switched on.
            in_greedy: act in greedy training episodes too (``False``: the thesis's
                backtracking, off in the greedy phase; see :func:`episode_shield`).
        """
        if not isinstance(env.action_space, gym.spaces.Discrete):
            raise ValueError(
                f"action_space={env.action_space!r}: BacktrackingShield needs a Discrete "
                "action space"
            )
        u_high, penalty = float(u_high), float(penalty)
        if not (math.isfinite(u_high) and u_high > 0):
            raise ValueError(f"u_high={u_high!r}: expected a finite value > 0")
        if not (math.isfinite(penalty) and penalty >= 0):
            raise ValueError(f"penalty={penalty!r}: expected a finite value >= 0")
        if override not in OVERRIDES:
            raise ValueError(f"override={override!r}: expected one of {OVERRIDES}")
        if not isinstance(in_greedy, bool):
            raise ValueError(f"in_greedy={in_greedy!r}: expected a bool")
        base = env.unwrapped
        recovery_actions = getattr(base, "recovery_actions", None)
        if not callable(recovery_actions):
            raise ValueError(f"env {base!r} has no recovery_actions(): the shield needs it")
        # Only the overrides that compare actions need their elevator levels.
        levels = np.asarray(getattr(base, "action_levels_deg", ()), dtype=float)
        if override != "random" and levels.shape != (int(env.action_space.n),):
            raise ValueError(
                f"override={override!r} needs action_levels_deg with one level per action "
                f"({int(env.action_space.n)},), got shape {levels.shape}"
            )
        gym.utils.RecordConstructorArgs.__init__(
            self, u_high=u_high, penalty=penalty, override=override, enabled=bool(enabled),
            in_greedy=in_greedy,
        )
        gym.Wrapper.__init__(self, env)
        self.u_high = u_high
        self.penalty = penalty
        self.override = override
        self._override_code = OVERRIDES.index(override)
        self._enabled = bool(enabled)
        #: Whether the shield acts in greedy training episodes (:func:`episode_shield`).
        self.in_greedy = in_greedy
        #: ``env.unwrapped.recovery_actions``: the boolean mask of the levels that recover.
        self._recovery_actions: Callable[[], np.ndarray] = recovery_actions
        self._levels = np.ascontiguousarray(levels.reshape(-1))
        self._candidates = np.empty(int(env.action_space.n), dtype=np.int64)
        self._rng = np.random.default_rng()
        self._u: float | None = None
        self._u_prev: float | None = None

    @property
    def enabled(self) -> bool:
        """Whether the shield may override actions; set it to switch the shield on or off.

        Off, actions pass through unchanged (an evaluation of the policy alone) and
        ``info["shield"]`` still reports every step, with ``intervened=False``.
        """
        return self._enabled

    @enabled.setter
    def enabled(self, value: bool) -> None:
        self._enabled = bool(value)

    def set_enabled(self, value: bool) -> None:
        """Deprecated alias of setting :attr:`enabled` (kept for older callers)."""
        warnings.warn("BacktrackingShield.set_enabled(v) is deprecated: set "
                      "shield.enabled = v", DeprecationWarning, stacklevel=2)
        self.enabled = value

    # ------------------------------------------------------ randomness contract
    def rng_state(self) -> dict[str, Any]:
        """The state of the override generator, ``{"rng": bit_generator_state}``."""
        return {"rng": self._rng.bit_generator.state}

    def set_rng_state(self, state: Mapping[str, Any]) -> None:
        """Restore what :meth:`rng_state` returned."""
        if set(state) != {"rng"}:
            raise ValueError(f"BacktrackingShield owns one generator, 'rng'; got the labels "
                             f"{sorted(state)}")
        self._rng = generator_from_state(state["rng"])

    def reason(self) -> str | None:
        """Why the shield would override now, from the current and previous ``U``."""
        u, u_prev = self._u, self._u_prev
        if u is None:
            raise gym.error.ResetNeeded("BacktrackingShield: call reset() before step()")
        has_prev = u_prev is not None
        return _REASONS[fused.shield_alarm(u, 0.0 if u_prev is None else u_prev, has_prev,
                                           self.u_high)]

    def _report(self, proposed: int, executed: int, reason: str | None) -> dict[str, Any]:
        intervened = reason is not None
        return {
            "proposed": proposed,
            "executed": executed,
            "intervened": intervened,
            "reason": reason,
            "penalty": self.penalty if intervened else 0.0,
            "field_present": bool(self._u is not None and self._u > 0.0),
        }

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[ObsType, dict[str, Any]]:
        """Reset; a seed also reseeds the shield's own generator (used by ``random``)."""
        obs, info = self.env.reset(seed=seed, options=options)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._u_prev, self._u = None, read_apf(info, type(self).__name__)
        info["shield"] = self._report(-1, -1, None)
        return obs, info

    def step(self, action: np.int64) -> tuple[ObsType, Any, bool, bool, dict[str, Any]]:
        """Step with the proposed action, or a recovery action when the field calls for one."""
        proposed = int(action)
        if not self.action_space.contains(np.int64(proposed)):
            raise ValueError(f"action={action!r}: expected an index in {self.action_space}")
        reason = self.reason() if self._enabled else None
        executed = proposed
        if reason is not None:
            recovery = np.ascontiguousarray(self._recovery_actions(), dtype=np.bool_)
            n_c = fused.recovery_candidates(proposed, recovery, self._candidates)
            if n_c == 0:  # already a recovery action, or there is none
                reason = None
            else:
                # the draw of rng.integers(n_c) (and rng.choice(candidates)), by the function
                # fused.choose_recovery makes it with in compiled code
                draw = (int(fused.bounded_value(self._rng, n_c)) if self.override == "random"
                        else 0)
                executed = int(fused.override_pick(proposed, self._candidates, n_c,
                                                   self._levels, self._override_code, draw))
        obs, reward, terminated, truncated, info = self.env.step(np.int64(executed))
        self._u_prev, self._u = self._u, read_apf(info, type(self).__name__)
        info["shield"] = self._report(proposed, executed, reason)
        return obs, reward, terminated, truncated, info


@contextmanager
def episode_shield(env: gym.Env, greedy: bool) -> Iterator[BacktrackingShield | None]:
    """Run one training episode of ``env`` with its shield as the episode calls for.

    In a greedy episode a shield with ``in_greedy=False`` is switched off (the thesis runs
    its greedy phase without backtracking) and back on afterwards, even if the episode
    raised; otherwise the shield is left as it is. Yields the shield, ``None`` without one.

    >>> import gymnasium as gym
    >>> import envs  # registers flightbench/*
    >>> from envs.wrappers import PotentialFieldWrapper
    >>> env = BacktrackingShield(PotentialFieldWrapper(gym.make("flightbench/F16PitchTrack-v0")),
    ...                          in_greedy=False)
    >>> with episode_shield(env, greedy=True) as shield:
    ...     shield.enabled
    False
    >>> env.enabled
    True
    """
    shield = find_wrapper(env, BacktrackingShield)
    if shield is None or not greedy or shield.in_greedy or not shield.enabled:
        yield shield
        return
    shield.enabled = False
    try:
        yield shield
    finally:
        shield.enabled = True
