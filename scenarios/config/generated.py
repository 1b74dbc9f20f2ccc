"""The scenario sections generated from the dataclasses that use them.

The task, tabular, LQR, reference and field sections mirror
:class:`~envs.task.TaskConfig`, :class:`~agents.tabular.TabularConfig`,
:class:`~agents.classical.LQRConfig`, :class:`~agents.reference.ReferenceConfig` and
:class:`~envs.wrappers.PotentialField` (:func:`section_model`), so their fields, defaults,
descriptions and range checks have one source: the dataclass, whose own checks run after
the types.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import operator
import re
import types
import typing
from collections.abc import Callable
from typing import Annotated, Any, Literal

from pydantic import BaseModel, Field, ValidationError, WrapValidator, create_model, model_validator

from agents.classical import LQRConfig
from agents.reference import ReferenceConfig
from agents.tabular import TabularConfig
from envs.task import TaskConfig
from envs.wrappers.potential import PotentialField
from scenarios.config.docstrings import attribute_docstrings
from scenarios.config.limits import DT_RANGE_S, MAX_EPISODE_STEPS, STRICT


def _field_docs(cls: type) -> dict[str, str]:
    """Per-field descriptions of a dataclass: attribute docstrings or its ``Attributes:`` list.

    An ``Attributes:`` entry may describe several fields at once (``a, b: ...``).
    """
    docs: dict[str, str] = {}
    lines = inspect.cleandoc(cls.__doc__ or "").splitlines()
    if "Attributes:" in lines:
        current: list[str] = []
        for line in lines[lines.index("Attributes:") + 1:]:
            if line and not line.startswith(" "):
                break
            match = re.match(r"^    (\w+(?:, \w+)*): (.*)$", line)
            if match:
                current = match.group(1).split(", ")
                docs.update(dict.fromkeys(current, match.group(2)))
            elif current and line.strip():
                for name in current:
                    docs[name] += " " + line.strip()
    docs.update(attribute_docstrings(cls))
    return docs


def _listify(hint: Any) -> Any:
    """YAML has lists, not tuples: accept a list wherever the dataclass holds a tuple."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
        return types.GenericAlias(list, (_listify(args[0]),))
    if origin in (typing.Union, types.UnionType):
        return functools.reduce(operator.or_, (_listify(a) for a in args))
    return hint


def _one_line_union(hint: Any) -> Any:
    """A union with a ``Literal`` member reports a value none accepts once, not per member."""
    members = typing.get_args(hint) if typing.get_origin(hint) in (typing.Union,
                                                                     types.UnionType) else ()
    literals = [v for m in members if typing.get_origin(m) is Literal for v in typing.get_args(m)]
    if not literals:
        return hint
    names = [m.__name__ for m in members if isinstance(m, type) and m is not type(None)]
    options = [*("a finite number" if n in ("float", "int") else f"a {n}" for n in names),
               *map(repr, literals), *(["null"] if type(None) in members else [])]
    accepted = ", ".join(options[:-1]) + f" or {options[-1]}"

    def once(value: Any, handler: Callable[[Any], Any]) -> Any:
        try:
            return handler(value)
        except ValidationError:
            raise ValueError(f"expected {accepted}") from None

    return Annotated[hint, WrapValidator(once)]


def section_model(
    cls: type, name: str, doc: str, exclude: tuple[str, ...] = (),
    bounds: Callable[[BaseModel], None] | None = None,
) -> type[BaseModel]:
    """A strict pydantic model mirroring dataclass ``cls``; its own checks run after the types.

    ``bounds`` runs first: limits the dataclass does not know (and that keep its own checks
    from overflowing), raising ``ValueError`` naming the field.
    """
    hints = typing.get_type_hints(cls)
    docs = _field_docs(cls)
    fields: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.name in exclude:
            continue
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            raise TypeError(f"{cls.__name__}.{f.name} has no default: a scenario section "
                            "needs one for every field")
        if isinstance(default, tuple):
            default = list(default)
        fields[f.name] = (_one_line_union(_listify(hints[f.name])),
                          Field(default=default, description=docs.get(f.name)))

    def build(self: BaseModel) -> BaseModel:
        if bounds is not None:
            bounds(self)
        cls(**self.model_dump())  # raises ValueError naming the field and the bad value
        return self

    validators: dict[str, Any] = {"_dataclass_checks": model_validator(mode="after")(build)}
    return create_model(name, __config__=STRICT, __doc__=doc, __validators__=validators,
                        **fields)


def _task_bounds(task: Any) -> None:
    """A usable time step, and an episode of at least one and at most MAX_EPISODE_STEPS steps."""
    low, high = DT_RANGE_S
    if not low <= task.dt <= high:
        raise ValueError(f"dt={task.dt!r}: expected a time step in [{low:g}, {high:g}] s")
    steps = task.duration_s / task.dt
    if not steps <= MAX_EPISODE_STEPS:
        raise ValueError(f"duration_s={task.duration_s!r}: expected at most "
                         f"{MAX_EPISODE_STEPS} steps of dt={task.dt!r} s per episode "
                         f"(this is {steps:.3g})")
    if round(steps) < 1:
        raise ValueError(f"duration_s={task.duration_s!r}: expected at least one step of "
                         f"dt={task.dt!r} s per episode")


TaskSection = section_model(
    TaskConfig, "TaskSection", "Task parameters: overrides of envs.task.TaskConfig.",
    bounds=_task_bounds,
)
TabularParams = section_model(
    TabularConfig, "TabularParams", "Hyperparameters of the tabular agent (TabularConfig)."
)
LQRParams = section_model(
    LQRConfig, "LQRParams", "Design parameters of the LQR reference agent (LQRConfig)."
)
ReferenceParams = section_model(
    ReferenceConfig, "ReferenceParams", "The reference controller and its settings "
    "(agents.reference.ReferenceConfig)."
)
FieldSection = section_model(
    PotentialField, "FieldSection", "The potential field over the altitude error (SPEC §5)."
)
