"""One typed description of the safety wrappers on a task: which ones, with what parameters.

A :class:`WrapperStack` is the single answer to "what sits between the agent and the env".
The same value is used three ways, so the three cannot drift apart:

- :meth:`WrapperStack.wrap` builds the Gymnasium chain, always in the one order each wrapper
  needs (each reads what the one below publishes in ``info``)::

      PredictiveSafetyFilter -> PotentialFieldWrapper -> RewardShaping -> BacktrackingShield
          -> TableDiscretisation

  and only the layers the stack asks for. The filter sits nearest the env: what it admits
  is what the env flies, whatever a layer above proposes, and it reads the base env's
  ``info["state"]`` and ``linear_model()`` (the backend's linear model at the trim: the
  thesis LTI on ``lti-thesis``, JSBSim's linearisation on ``lti-jsbsim`` and ``jsbsim``);
- :meth:`WrapperStack.packed` gives the named-tuple packs the lock-step kernels
  (``agents.tabular.batched`` and ``agents.tabular.mdp_lockstep``) read in place of the
  chain, which they reproduce bit for bit. The kernels have no filter: a stack with one is
  refused there, and the runner trains it through the Gymnasium chain;
- :meth:`WrapperStack.to_layers` / :meth:`WrapperStack.from_layers` give the JSON form a
  run's ``config.json`` stores: a list, bottom to top, of ``{"wrapper": class name,
  "kwargs": {...}}`` with each wrapper's own keyword arguments, so a stored stack can also be
  read without flightbench. A keyword added after runs were stored (the shield's
  ``in_greedy``) is written only where it differs from its default, and a layer added later
  (the filter) only where the stack has it, so the configs written before them read back,
  and compare, unchanged. :meth:`WrapperStack.to_dict` /
  :meth:`WrapperStack.from_dict` give the stack field by field, the form the agent configs
  use; the list stays the stored form, since every results store holds it.

The F-16 task's stacks carry a field and bins; a finite MDP such as the gridworld publishes
its own field, so its stacks have neither (``field=None``, ``bins=None``).

>>> from envs.wrappers import THESIS_TABLE1, PotentialField
>>> stack = WrapperStack(field=PotentialField(), shield=True, bins=THESIS_TABLE1)
>>> [layer["wrapper"] for layer in stack.to_layers()]
['PotentialFieldWrapper', 'BacktrackingShield', 'TableDiscretisation']
>>> WrapperStack.from_layers(stack.to_layers()) == stack
True
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from typing import Any, NamedTuple

import gymnasium as gym

from envs import fused
from envs.wrappers.discretise import BinSpec, TableDiscretisation
from envs.wrappers.filter import (
    DEFAULT_FILTER_MARGIN_FT,
    DEFAULT_FILTER_PENALTY,
    PredictiveSafetyFilter,
)
from envs.wrappers.potential import DEFAULT_LOOKAHEAD_S, PotentialField, PotentialFieldWrapper
from envs.wrappers.shaping import RewardShaping
from envs.wrappers.shield import DEFAULT_PENALTY, DEFAULT_U_HIGH, OVERRIDES, BacktrackingShield

__all__ = ["SHAPINGS", "KernelStack", "StackParams", "WrapperStack"]

#: Reward shapings a stack can apply, by :mod:`envs.fused` ``SHAPING_*`` code.
SHAPINGS = ("off", "rpf", "potential")
assert SHAPINGS.index("rpf") == fused.SHAPING_RPF
assert SHAPINGS.index("potential") == fused.SHAPING_POTENTIAL
assert OVERRIDES.index("random") == fused.OVERRIDE_RANDOM
assert OVERRIDES.index("strongest") == fused.OVERRIDE_STRONGEST
assert OVERRIDES.index("nearest") == fused.OVERRIDE_NEAREST

#: The wrapper classes by the name a stored layer gives, in the stack's order.
_CLASSES: dict[str, type[gym.Wrapper]] = {
    cls.__name__: cls
    for cls in (PredictiveSafetyFilter, PotentialFieldWrapper, RewardShaping, BacktrackingShield,
                TableDiscretisation)
}

#: Each stored wrapper's keyword arguments, and the stack attribute each sets.
_STORED_KWARGS: dict[str, dict[str, str]] = {
    "PredictiveSafetyFilter": {"margin_ft": "filter_margin_ft", "penalty": "filter_penalty"},
    "PotentialFieldWrapper": {"field": "field", "lookahead_s": "lookahead_s"},
    "RewardShaping": {"mode": "shaping", "k": "k_shaping", "gamma": "shaping_gamma"},
    "BacktrackingShield": {"u_high": "u_high", "penalty": "penalty", "override": "override"},
    "TableDiscretisation": {"bins": "bins"},
}
#: Stored keyword arguments added later: (stack attribute, default). A layer carries one only
#: where its value is not the default, so the configs stored before it still match.
_OPTIONAL_KWARGS: dict[str, dict[str, tuple[str, Any]]] = {
    "BacktrackingShield": {"in_greedy": ("shield_in_greedy", True)},
}

#: The layers whose presence is a bool of the stack (the others: a value that is not None).
_PRESENCE = {"BacktrackingShield": "shield", "PredictiveSafetyFilter": "filter"}


class StackParams(NamedTuple):
    """Reward shaping and the shield as the compiled kernels read them (codes and numbers)."""

    shaping: int
    """``envs.fused.SHAPING_*`` code."""
    k_shaping: float
    shaping_gamma: float
    shield: bool
    u_high: float
    penalty: float
    override: int
    """``envs.fused.OVERRIDE_*`` code."""
    shield_in_greedy: bool


class KernelStack(NamedTuple):
    """Everything of a stack a lock-step kernel reads, packed once (:meth:`WrapperStack.packed`)."""

    params: StackParams
    field: fused.FieldParams
    """The stack's field; the default :class:`PotentialField` where it has none (the F-16
    kernel always computes a field; with no field layer nothing it reports depends on it)."""
    bins: fused.BinTables | None
    """The table discretisation, ``None`` where the stack has none."""


def _number(name: str, value: Any, low: float, low_inclusive: bool) -> None:
    """Refuse anything but a finite real number above ``low`` (or at it, if inclusive)."""
    ok = (isinstance(value, (int, float)) and not isinstance(value, bool)
          and math.isfinite(value) and (value >= low if low_inclusive else value > low))
    if not ok:
        relation = ">=" if low_inclusive else ">"
        raise ValueError(f"{name}={value!r}: expected a finite number {relation} {low:g}")


@dataclass(frozen=True)
class WrapperStack:
    """The safety wrappers on one env, bottom to top (see the module docstring).

    The default is no wrapper at all. Values are kept as given (no float conversion), so a
    stack read from a stored config writes back the same JSON.

    Attributes:
        field: the potential field ``U(h_err)`` (dimensionless, >= 0, ``h_err`` in ft) that
            :class:`PotentialFieldWrapper` publishes as ``info["apf"]``; ``None``: no field
            layer (the bare F-16 task, or a finite MDP that publishes its own field).
        lookahead_s: horizon, in s, of the per-action field prediction
            (``info["apf_per_action"]``) the softmax policies read.
        shaping: ``"off"``, ``"rpf"`` (``r - k U(s')``, thesis eq. 14) or ``"potential"``
            (``r + γ_s Φ(s') - Φ(s)``, ``Φ = -k U``, Ng et al.): :class:`RewardShaping`.
        k_shaping: ``k`` of the shaping, reward units per unit of ``U``, >= 0.
        shaping_gamma: ``γ_s`` of ``"potential"`` shaping, in [0, 1].
        shield: put the :class:`BacktrackingShield` in the stack.
        u_high: the shield's "field high" threshold, in units of ``U``, > 0.
        penalty: what the shield reports (``info["shield_penalty"]``) for a vetoed action,
            reward units, >= 0.
        override: how the shield picks the executed recovery action (:data:`OVERRIDES`).
        shield_in_greedy: whether the shield also acts in greedy training episodes
            (``False``: the thesis, no backtracking in the greedy phase). The Gymnasium
            shield carries it as ``in_greedy`` and the trainers switch it off for those
            episodes (:func:`envs.wrappers.shield.episode_shield`); the lock-step kernels
            read it from :meth:`packed`.
        filter: put the :class:`PredictiveSafetyFilter` in the stack (nearest the env).
        filter_margin_ft: how far inside the band edge the filter holds the band, ft, >= 0
            (the filter refuses one not below the task's band).
        filter_penalty: what the filter reports (``info["filter"]["penalty"]``) for an
            overridden action, reward units, >= 0.
        bins: the Q-table discretisation of :class:`TableDiscretisation`; ``None``: the
            observation is passed on as it is.
    """

    field: PotentialField | None = None
    lookahead_s: float = DEFAULT_LOOKAHEAD_S
    shaping: str = "off"
    k_shaping: float = 1.0
    shaping_gamma: float = 0.99
    shield: bool = False
    u_high: float = DEFAULT_U_HIGH
    penalty: float = DEFAULT_PENALTY
    override: str = "random"
    shield_in_greedy: bool = True
    filter: bool = False
    filter_margin_ft: float = DEFAULT_FILTER_MARGIN_FT
    filter_penalty: float = DEFAULT_FILTER_PENALTY
    bins: BinSpec | None = None

    def __post_init__(self) -> None:
        if self.field is not None and not isinstance(self.field, PotentialField):
            raise ValueError(f"field={self.field!r}: expected a PotentialField or None")
        if self.bins is not None and not isinstance(self.bins, BinSpec):
            raise ValueError(f"bins={self.bins!r}: expected a BinSpec or None")
        if self.shaping not in SHAPINGS:
            raise ValueError(f"shaping={self.shaping!r}: expected one of {SHAPINGS}")
        if self.override not in OVERRIDES:
            raise ValueError(f"override={self.override!r}: expected one of {OVERRIDES}")
        _number("lookahead_s", self.lookahead_s, 0.0, low_inclusive=False)
        _number("u_high", self.u_high, 0.0, low_inclusive=False)
        _number("k_shaping", self.k_shaping, 0.0, low_inclusive=True)
        _number("penalty", self.penalty, 0.0, low_inclusive=True)
        _number("filter_margin_ft", self.filter_margin_ft, 0.0, low_inclusive=True)
        _number("filter_penalty", self.filter_penalty, 0.0, low_inclusive=True)
        _number("shaping_gamma", self.shaping_gamma, 0.0, low_inclusive=True)
        if self.shaping_gamma > 1:
            raise ValueError(f"shaping_gamma={self.shaping_gamma!r}: expected a value in [0, 1]")
        for name in ("shield", "shield_in_greedy", "filter"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name}={getattr(self, name)!r}: expected a bool")

    # ------------------------------------------------------------------ the Gymnasium chain

    def _layers(self) -> list[dict[str, Any]]:
        """The present layers, bottom to top, with plain (JSON) keyword arguments.

        The wrappers take the field and the bins as these plain dicts too, so the chain's
        ``env.spec`` records the same arguments as a run's ``config.json``.
        """
        present = {"PredictiveSafetyFilter": self.filter,
                   "PotentialFieldWrapper": self.field is not None,
                   "RewardShaping": self.shaping != "off", "BacktrackingShield": self.shield,
                   "TableDiscretisation": self.bins is not None}
        out = []
        for name, kwargs in _STORED_KWARGS.items():
            if present[name]:
                values = {key: getattr(self, attr) for key, attr in kwargs.items()}
                values.update({key: getattr(self, attr) for key, (attr, default)
                               in _OPTIONAL_KWARGS.get(name, {}).items()
                               if getattr(self, attr) != default})
                out.append({"wrapper": name, "kwargs": {
                    key: asdict(v) if isinstance(v, (PotentialField, BinSpec)) else v
                    for key, v in values.items()}})
        return out

    def wrap(self, env: gym.Env) -> gym.Env:
        """``env`` inside the stack's Gymnasium wrappers.

        The shield starts switched on; with ``shield_in_greedy=False`` the trainers switch it
        off for their greedy episodes (:func:`envs.wrappers.shield.episode_shield`).
        """
        for layer in self._layers():
            env = _CLASSES[layer["wrapper"]](env, **layer["kwargs"])
        return env

    # ------------------------------------------------------------------ the kernels' packs

    def packed(self) -> KernelStack:
        """The stack as the lock-step kernels read it.

        Raises:
            ValueError: the stack has the filter, which no kernel runs (its admissible set
                and per-step interval are not compiled into them); dropping it would train
                an unprotected learner under the filter's name.
        """
        if self.filter:
            raise ValueError("the lock-step kernels cannot run the PredictiveSafetyFilter: "
                             "train this stack through its Gymnasium chain (wrap())")
        params = StackParams(
            SHAPINGS.index(self.shaping), float(self.k_shaping), float(self.shaping_gamma),
            bool(self.shield), float(self.u_high), float(self.penalty),
            OVERRIDES.index(self.override), bool(self.shield_in_greedy),
        )
        field = (self.field if self.field is not None else PotentialField()).params
        return KernelStack(params, field, None if self.bins is None else self.bins.tables)

    # ------------------------------------------------------------------ the stored form

    def to_layers(self) -> list[dict[str, Any]]:
        """The JSON form a run's ``config.json`` stores under ``wrappers``."""
        return self._layers()

    def to_dict(self) -> dict[str, Any]:
        """The stack field by field, as plain JSON values (the field and bins as dicts).

        Every field is written, absent layers included; :meth:`from_dict` reads it back. A
        run's ``config.json`` stores :meth:`to_layers` instead (see the module docstring).
        """
        return {f.name: asdict(v) if isinstance(v, (PotentialField, BinSpec)) else v
                for f in fields(self) for v in [getattr(self, f.name)]}

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> WrapperStack:
        """Read :meth:`to_dict` back; missing fields take their defaults.

        Raises:
            ValueError: a key that is not a field of the stack, or a value it refuses.
        """
        unknown = sorted(set(values) - {f.name for f in fields(cls)})
        if unknown:
            raise ValueError(f"wrapper stack keys {unknown}: expected some of "
                             f"{[f.name for f in fields(cls)]}")
        out = dict(values)
        if out.get("field") is not None:
            out["field"] = PotentialField.coerce(out["field"])
        if out.get("bins") is not None:
            out["bins"] = BinSpec.coerce(out["bins"])
        return cls(**out)

    @classmethod
    def from_layers(cls, layers: Sequence[Mapping[str, Any]]) -> WrapperStack:
        """Read the stored form back (:meth:`to_layers` of the result gives ``layers``).

        Raises:
            ValueError: an unknown wrapper, a layer out of the stack's order or repeated, or
                keyword arguments other than the wrapper's stored ones.
        """
        order = list(_CLASSES)
        values: dict[str, Any] = {}
        last = -1
        for layer in layers:
            name, kwargs = layer.get("wrapper"), layer.get("kwargs")
            if name not in _CLASSES or not isinstance(kwargs, Mapping):
                raise ValueError(f"wrapper layer {dict(layer)!r}: expected "
                                 f"{{'wrapper': one of {order}, 'kwargs': {{...}}}}")
            if order.index(name) <= last:
                raise ValueError(f"wrapper {name!r} after {order[last]!r}: expected the "
                                 f"layers once each, in the order {order}")
            last = order.index(name)
            expected, optional = set(_STORED_KWARGS[name]), _OPTIONAL_KWARGS.get(name, {})
            if not expected <= set(kwargs) <= expected | set(optional):
                raise ValueError(f"wrapper {name!r} kwargs {sorted(kwargs)}: expected "
                                 f"{sorted(expected)}"
                                 + (f", optionally {sorted(optional)}" if optional else ""))
            for key, attr in _STORED_KWARGS[name].items():
                values[attr] = kwargs[key]
            for key, (attr, _) in optional.items():
                if key in kwargs:
                    values[attr] = kwargs[key]
            if name in _PRESENCE:
                values[_PRESENCE[name]] = True
        if "field" in values:
            values["field"] = PotentialField.coerce(values["field"])
        if "bins" in values:
            values["bins"] = BinSpec.coerce(values["bins"])
        return cls(**values)

