"""Field descriptions from the docstring under each attribute of a class.

The config models and the dataclasses they mirror document each field with a string right
after it. Those strings become the descriptions of the scenario's JSON schema
(:func:`describe_fields`), read when a schema is made rather than when a model class is
created: pydantic's own ``use_attribute_docstrings`` looks each model's source up through
the call stack as the class is built, which cost about 0.7 s at the start of every
``flightbench`` command that reads a scenario or a store.
"""

from __future__ import annotations

import ast
import inspect
import textwrap
from typing import Any

__all__ = ["attribute_docstrings", "describe_fields"]


def attribute_docstrings(cls: type) -> dict[str, str]:
    """``{field: docstring}`` of the annotated attributes of ``cls``'s own body.

    Empty for a class without source (one made by ``pydantic.create_model``, whose fields
    carry their descriptions already).
    """
    try:
        source = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):
        return {}
    body = ast.parse(source).body[0]
    assert isinstance(body, ast.ClassDef)
    docs: dict[str, str] = {}
    for node, after in zip(body.body, body.body[1:], strict=False):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                and isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant)
                and isinstance(after.value.value, str)):
            docs[node.target.id] = inspect.cleandoc(after.value.value)
    return docs


def describe_fields(schema: dict[str, Any], model: type) -> None:
    """Give each property of ``model``'s JSON schema without a description its docstring.

    A pydantic ``json_schema_extra`` hook. Inherited fields take the docstring of the class
    that declares them, and a subclass's docstring wins over its base's.
    """
    docs: dict[str, str] = {}
    for cls in reversed(model.__mro__):
        if cls.__module__.startswith("scenarios."):
            docs.update(attribute_docstrings(cls))
    for name, prop in schema.get("properties", {}).items():
        if name in docs and not prop.get("description"):
            prop["description"] = docs[name]
