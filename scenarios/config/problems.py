"""Validation problems as one line each: the file, the key path, the value, what was expected.

A :class:`pydantic.ValidationError` of any config model becomes such lines
(:func:`error_lines`); checks made after the types name their key with
:func:`problem_line`. ``--set`` overrides that wrote a key are named beside the file.
"""

from __future__ import annotations

import re
import types
import typing
from collections.abc import Sequence
from functools import cache
from typing import Any, Literal

from pydantic import BaseModel, ValidationError

from scenarios.config.limits import MAX_PATH_KEYS
from scenarios.config.names import AGENT_KINDS
from scenarios.errors import UserError

__all__ = ["Overrides", "ScenarioError", "describe", "error_lines", "format_path",
           "parse_path", "problem_line"]

#: ``--set`` overrides as applied: each key path with the text that wrote it.
Overrides = Sequence[tuple[tuple[str | int, ...], str]]


class ScenarioError(UserError):
    """A scenario that failed validation; one line per problem (exit status 2)."""


def parse_path(path: str) -> tuple[str | int, ...]:
    """``agents[0].params.alpha`` or ``agents.0.params.alpha`` -> ``('agents', 0, ...)``."""
    parts: list[str | int] = []
    for token in re.sub(r"\[(-?\d+)\]", r".\1", path).split("."):
        if not token:
            raise ValueError(f"key path {path!r}: expected dot-separated keys like a.b.c")
        if re.fullmatch(r"-\d+", token):
            raise ValueError(f"index {token}: negative indices are not supported; expected "
                             "an index >= 0")
        parts.append(int(token) if token.isdigit() else token)
    if len(parts) > MAX_PATH_KEYS:
        raise ValueError(f"key path with {len(parts)} keys: expected at most {MAX_PATH_KEYS}")
    return tuple(parts)


def format_path(loc: Sequence[str | int]) -> str:
    """``('agents', 0, 'params')`` -> ``agents[0].params``."""
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "(top level)"


def _value_at(raw: Any, loc: Sequence[str | int]) -> tuple[bool, Any]:
    node = raw
    for part in loc:
        try:
            node = node[part]
        except (KeyError, IndexError, TypeError):
            return False, None
    return True, node


def describe(value: Any) -> str:
    """``repr(value)``, cut to 80 characters."""
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


@cache
def _known_keys(model: type[BaseModel]) -> tuple[str, ...]:
    return tuple(model.model_fields)


def _model_at(
    root: type[BaseModel] | None, loc: Sequence[str | int], raw: Any
) -> type[BaseModel] | None:
    """The model under ``root`` that owns the mapping at ``loc`` (to list the keys it accepts)."""
    model: Any = root
    for depth, part in enumerate((*loc, None)):
        while typing.get_origin(model) in (list, typing.Annotated):
            model = typing.get_args(model)[0]
        if isinstance(part, int):
            continue
        if typing.get_origin(model) in (typing.Union, types.UnionType):
            options = [m for m in typing.get_args(model) if m is not type(None)]
            if all(isinstance(m, type) and issubclass(m, BaseModel) and "kind" in m.model_fields
                   for m in options):
                # The agents union: pick the member whose kind the file names.
                _, kind = _value_at(raw, (*loc[:depth], "kind"))
                members = [m for m in options
                           if m.model_fields["kind"].annotation == Literal[kind]]
                model = members[0] if members else None
            else:
                # An optional section (``X | None``): the non-None member.
                model = options[0] if len(options) == 1 else None
            while typing.get_origin(model) in (list, typing.Annotated):
                model = typing.get_args(model)[0]
        if part is None:
            break
        if not (isinstance(model, type) and issubclass(model, BaseModel)):
            return None
        if part not in model.model_fields:
            return None
        model = model.model_fields[part].annotation
    return model if isinstance(model, type) and issubclass(model, BaseModel) else None


def _strip_tags(loc: Sequence[str | int]) -> tuple[str | int, ...]:
    # A discriminated union puts the tag (the agent's kind) after the list index.
    out = list(loc)
    if len(out) > 2 and out[0] == "agents" and out[2] in AGENT_KINDS:
        del out[2]
    return tuple(out)


def error_lines(
    exc: ValidationError,
    raw: Any,
    source: str,
    overrides: Overrides,
    prefix: tuple[str | int, ...] = (),
    known_fields: Sequence[str] = (),
    root: type[BaseModel] | None = None,
) -> list[str]:
    """One line per problem of ``exc``, raised validating ``raw`` (read from ``source``).

    ``root`` is the model validated (to list the keys a mapping accepts), ``prefix`` the key
    path of ``raw`` within the file, ``known_fields`` the keys where no model says them.
    """
    lines = []
    for err in exc.errors():
        loc = prefix + _strip_tags(err["loc"])
        msg = err["msg"]
        if err["type"] == "value_error":
            msg = msg.removeprefix("Value error, ")
            # A check may start its message with the key path it is about: "a.b[0]: ...".
            lead = re.match(r"^([a-z_]+(?:\.[a-z_]+|\[\d+\])*): (.*)$", msg)
            if lead and "." in lead.group(1):
                loc = (*loc, *parse_path(lead.group(1)))
                lines.append(problem_line(loc, lead.group(2), raw, source, overrides))
                continue
            # A section's own checks name the field in their message: point at it.
            owner = _model_at(root, loc, raw)
            fields = list(owner.model_fields) if owner else list(known_fields)
            hits = [(m.start(), f) for f in fields
                    if (m := re.search(rf"\b{re.escape(f)}\b", msg))]
            if hits:
                loc = (*loc, min(hits)[1])
        where = _where(source, loc, overrides)
        found, value = _value_at(raw, loc)
        if err["type"] == "extra_forbidden":
            owner = _model_at(root, loc[:-1], raw)
            keys = _known_keys(owner) if owner else tuple(known_fields)
            expected = f"expected one of the keys {', '.join(keys)}" if keys else "not allowed"
            lines.append(f"{where}: {format_path(loc)}: unknown key; {expected}")
            continue
        if err["type"] in ("union_tag_invalid", "union_tag_not_found"):
            tags = ", ".join(repr(kind) for kind in AGENT_KINDS)
            loc = (*loc, "kind")
            found, value = _value_at(raw, loc)
            got = f"got {describe(value)}; " if found else "missing; "
            lines.append(f"{where}: {format_path(loc)}: {got}expected one of {tags}")
            continue
        if err["type"] == "missing":
            lines.append(f"{where}: {format_path(loc)}: missing; expected a value")
            continue
        expected = msg.replace("Input should be ", "expected ", 1)
        # A section's own checks already quote the value; repeat it only when it is short.
        scalar = not isinstance(value, dict | list)
        got = f"got {describe(value)}; " if found and scalar else ""
        lines.append(f"{where}: {format_path(loc)}: {got}{expected}")
    return lines


def problem_line(
    loc: Sequence[str | int], expected: str, raw: Any, source: str,
    overrides: Overrides = (),
) -> str:
    """One error line: the file (and the --set that wrote the key), the key path, the value."""
    found, value = _value_at(raw, loc)
    got = f"got {describe(value)}; " if found and not isinstance(value, dict | list) else ""
    return f"{_where(source, loc, overrides)}: {format_path(loc)}: {got}{expected}"


def _where(source: str, loc: Sequence[str | int], overrides: Overrides) -> str:
    """The file, and the last ``--set`` that wrote the key at ``loc`` or a key around it."""
    where = source
    for path, text in overrides:
        n = min(len(path), len(loc))
        if tuple(path[:n]) == tuple(loc[:n]):
            where = f"{source} (with --set {text})"
    return where
