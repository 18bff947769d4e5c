"""Reading YAML configuration with errors that name the file, the line and the field.

``load_yaml_model(path, Model)`` parses the file, validates it with a pydantic model
and turns any problem into one :class:`~minefish.core.errors.InvalidInputError` such as
``world.yaml: line 7: tunnels.width_m: Input should be greater than 0 (got -2)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ValidationError

from minefish.core.errors import InvalidInputError

M = TypeVar("M", bound=BaseModel)


def _node_line(root: yaml.Node | None, loc: Sequence[int | str]) -> int | None:
    """1-based line of the YAML node at ``loc`` (or of its deepest existing parent)."""
    node = root
    line = None if node is None else node.start_mark.line + 1
    for key in loc:
        if isinstance(node, yaml.MappingNode):
            for k, v in node.value:
                if isinstance(k, yaml.ScalarNode) and k.value == str(key):
                    node = v
                    line = k.start_mark.line + 1
                    break
            else:
                return line
        elif isinstance(node, yaml.SequenceNode) and isinstance(key, int):
            if 0 <= key < len(node.value):
                node = node.value[key]
                line = node.start_mark.line + 1
            else:
                return line
        else:
            return line
    return line


def read_yaml(path: str | Path) -> tuple[Any, yaml.Node | None, str]:
    """(data, composed node tree, text) of a YAML file; syntax errors name the line."""
    src = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise InvalidInputError("no such file", source=src) from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise InvalidInputError(f"cannot read ({exc})", source=src) from exc
    try:
        data = yaml.safe_load(text)
        node = yaml.compose(text)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f"line {mark.line + 1}" if mark is not None else None
        raise InvalidInputError(
            f"invalid YAML: {exc.problem or exc}", source=src, field=where
        ) from exc
    except yaml.YAMLError as exc:
        raise InvalidInputError(f"invalid YAML: {exc}", source=src) from exc
    return data, node, text


E = TypeVar("E", bound=InvalidInputError)


def validation_error(
    exc: ValidationError,
    source: str,
    node: yaml.Node | None,
    error_class: type[E],
    prefix: Sequence[str | int] = (),
) -> E:
    """The first pydantic error as one InvalidInputError naming line and field."""
    err = exc.errors()[0]
    loc = [
        *prefix,
        *[p for p in err["loc"] if not (isinstance(p, str) and p.startswith("function"))],
    ]
    line = _node_line(node, loc)
    field = ".".join(str(p) for p in loc) or "(top level)"
    where = f"line {line}: {field}" if line is not None else field
    value = err.get("input") if err["type"] != "missing" else None
    if isinstance(value, dict | list):
        value = None
    more = len(exc.errors()) - 1
    msg = err["msg"] + (f" (and {more} more problem{'s' if more > 1 else ''})" if more else "")
    return error_class(msg, source=source, field=where, value=value)


def load_yaml_model(
    path: str | Path,
    model: type[M],
    overrides: dict[str, Any] | None = None,
    *,
    defaults: dict[str, Any] | None = None,
) -> M:
    """Parse and validate a YAML file against ``model``; ``overrides`` replace top-level
    keys of the file (a command-line option over the file's setting), ``defaults`` fill
    top-level keys the file leaves out (a command's default under the file's setting)."""
    data, node, _ = read_yaml(path)
    if data is None:
        raise InvalidInputError("file is empty", source=str(path))
    if overrides or defaults:
        if not isinstance(data, dict):
            raise InvalidInputError("expected a mapping of settings", source=str(path))
        data = {**(defaults or {}), **data, **(overrides or {})}
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise validation_error(exc, str(path), node, InvalidInputError) from exc
