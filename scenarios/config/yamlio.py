"""Reading a config file: strict YAML, plain data only, every problem one line.

Used for scenario files, ``--set`` values and the gridworld study files alike.
"""

from __future__ import annotations

import codecs
import os
import re
import stat
from pathlib import Path
from typing import Any

import yaml

from scenarios.config.limits import MAX_FILE_BYTES, MAX_NESTING
from scenarios.config.problems import ScenarioError

__all__ = ["parse_yaml", "read_yaml_file", "yaml_problem"]


class _ConfigLoader(yaml.SafeLoader):
    """PyYAML's safe loader (plain data only), stricter about what a config file may hold.

    * A key given twice in one mapping is an error naming both lines (PyYAML keeps the last
      one silently, and a duplicated section then shows defaults the user never wrote).
    * Nesting deeper than :data:`MAX_NESTING` is an error (PyYAML's composer recurses and
      would raise ``RecursionError`` at a few thousand levels).
    * ``1e-3`` is a float, as in YAML 1.2 (YAML 1.1 reads a number without a dot as text).
    """

    _depth = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        """Compose one node, counting how deep the collections nest."""
        self._depth += 1
        try:
            if self._depth > MAX_NESTING:
                raise yaml.composer.ComposerError(
                    problem=f"mappings and lists nested deeper than {MAX_NESTING} levels; "
                    "expected a scenario's few levels",
                    problem_mark=self.peek_event().start_mark)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        """Build a mapping, refusing a key given twice."""
        if isinstance(node, yaml.MappingNode):
            first_line: dict[Any, int] = {}
            for key_node, _ in node.value:
                if not isinstance(key_node, yaml.ScalarNode) or key_node.tag.endswith(":merge"):
                    continue
                key = self.construct_object(key_node)
                line = key_node.start_mark.line + 1
                if key in first_line:
                    lines = (f"twice on line {line}" if first_line[key] == line
                             else f"at lines {first_line[key]} and {line}")
                    raise yaml.constructor.ConstructorError(
                        problem=f"duplicate key {key!r} {lines}; expected each key once",
                        problem_mark=key_node.start_mark)
                first_line[key] = line
        return super().construct_mapping(node, deep)


_ConfigLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def parse_yaml(text: str) -> Any:
    """Parse YAML text into plain data with :class:`_ConfigLoader` (raises yaml.YAMLError)."""
    loader = _ConfigLoader(text)
    try:
        return loader.get_single_data()
    finally:
        loader.dispose()


def yaml_problem(exc: yaml.YAMLError) -> str:
    """A YAML error as ``not valid YAML at line L, column C: problem``."""
    mark = getattr(exc, "problem_mark", None)
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
    problem = getattr(exc, "problem", None) or str(exc).replace("\n", " ")
    return f"not valid YAML{where}: {problem}"


_OTHER_ENCODINGS = ((codecs.BOM_UTF32_LE, "UTF-32"), (codecs.BOM_UTF32_BE, "UTF-32"),
                    (codecs.BOM_UTF16_LE, "UTF-16"), (codecs.BOM_UTF16_BE, "UTF-16"))


def read_yaml_file(path: str | Path, what: str = "scenario file") -> Any:
    """Read a YAML config file into plain data; every problem is one :class:`ScenarioError`.

    Only a regular file of at most :data:`MAX_FILE_BYTES` in UTF-8 is read (a device such as
    ``/dev/zero`` would be read until memory runs out).
    """
    source = str(path)
    try:
        info = os.stat(path)
        if not stat.S_ISREG(info.st_mode):
            kind = "a directory" if stat.S_ISDIR(info.st_mode) else "not a regular file"
            raise ScenarioError(f"{source}: cannot read the {what}: it is {kind}; expected a "
                                "YAML file")
        with open(path, "rb") as fh:
            data = fh.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ScenarioError(f"{source}: cannot read the {what} "
                            f"({exc.strerror or exc})") from None
    if len(data) > MAX_FILE_BYTES:
        raise ScenarioError(f"{source}: the {what} is larger than {MAX_FILE_BYTES} bytes; "
                            "expected a YAML file of a few kilobytes")
    for bom, encoding in _OTHER_ENCODINGS:
        if data.startswith(bom):
            raise ScenarioError(f"{source}: the {what} is {encoding} text; expected UTF-8")
    try:
        text = data.removeprefix(codecs.BOM_UTF8).decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[:exc.start].count(b"\n") + 1
        raise ScenarioError(f"{source}: byte {data[exc.start]:#04x} at line {line} is not "
                            f"UTF-8 text; expected a UTF-8 {what}") from None
    try:
        return parse_yaml(text)
    except yaml.YAMLError as exc:
        raise ScenarioError(f"{source}: {yaml_problem(exc)}") from None
