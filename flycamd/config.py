"""Strict YAML config: dataclass schemas with documented, bounded fields, and a loader that names the line.

A schema section is a frozen dataclass whose fields are declared with `opt(default, doc, ...)`.
Unknown keys, wrong types and out-of-range values are `ConfigError`s of the form
`FILE:LINE: section.key: what is wrong (expected ...)`.
`example_yaml(Config)` renders every key with its description and default: the example config
under `systemd/` is generated from it, so the documentation cannot drift from the schema.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from pathlib import Path
from typing import Any

import yaml

from flycamd.errors import ConfigError


def opt(default: Any, doc: str, *, min: float | None = None, max: float | None = None,
        choices: tuple[Any, ...] | None = None) -> Any:
    """A config field with a default, a one-line description and optional bounds or choices."""
    meta = {"doc": doc, "min": min, "max": max, "choices": choices}
    if isinstance(default, (list, dict)):
        return dataclasses.field(default_factory=lambda: type(default)(default), metadata=meta)
    if dataclasses.is_dataclass(default):
        return dataclasses.field(default_factory=lambda: default, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def section(cls: type, doc: str) -> Any:
    """A nested section field whose default is the section with all defaults."""
    return dataclasses.field(default_factory=cls, metadata={"doc": doc})


def _type_name(tp: Any) -> str:
    if tp is type(None):
        return "null"
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in typing.get_args(tp))
    if origin is list:
        return f"list of {_type_name(typing.get_args(tp)[0])}"
    return getattr(tp, "__name__", str(tp))


def _check_scalar(value: Any, tp: Any, where: str) -> Any:
    """Return `value` converted to `tp`, or raise ConfigError naming `where`."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        for option in typing.get_args(tp):
            try:
                return _check_scalar(value, option, where)
            except ConfigError:
                continue
        raise ConfigError(f"{where}: expected {_type_name(tp)}, got {value!r}")
    if tp is type(None):
        if value is None:
            return None
    elif tp is bool:
        if isinstance(value, bool):
            return value
    elif tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
    elif tp is str:
        if isinstance(value, str):
            return value
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return str(value)  # e.g. a camera index given as a number where a source string is expected
    elif origin is list:
        if isinstance(value, list):
            (item_tp,) = typing.get_args(tp)
            return [_check_scalar(v, item_tp, f"{where}[{i}]") for i, v in enumerate(value)]
    elif tp is Any:
        return value
    raise ConfigError(f"{where}: expected {_type_name(tp)}, got {value!r}")


def _check_bounds(value: Any, meta: dict[str, Any], where: str) -> None:
    choices = meta.get("choices")
    if choices is not None and value not in choices:
        raise ConfigError(f"{where}: must be one of {', '.join(map(str, choices))}, got {value!r}")
    lo, hi = meta.get("min"), meta.get("max")
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if lo is not None and value < lo:
            raise ConfigError(f"{where}: must be >= {lo}, got {value!r}")
        if hi is not None and value > hi:
            raise ConfigError(f"{where}: must be <= {hi}, got {value!r}")


def _build(cls: type, node: yaml.Node | None, source: str, prefix: str) -> Any:
    if node is None:
        return cls()
    line = node.start_mark.line + 1
    if not isinstance(node, yaml.MappingNode):
        raise ConfigError(f"{source}:{line}: {prefix or 'config'}: expected a mapping of keys")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    values: dict[str, Any] = {}
    for key_node, value_node in node.value:
        key = key_node.value
        key_line = key_node.start_mark.line + 1
        dotted = f"{prefix}.{key}" if prefix else key
        where = f"{source}:{key_line}: {dotted}"
        if key not in fields:
            known = ", ".join(fields)
            raise ConfigError(f"{source}:{key_line}: unknown key {dotted!r} (known keys here: {known})")
        if key in values:
            raise ConfigError(f"{where}: key given twice")
        tp = hints[key]
        if dataclasses.is_dataclass(tp):
            values[key] = _build(tp, value_node, source, dotted)
            continue
        try:
            raw = yaml.safe_load(yaml.serialize(value_node))
        except yaml.YAMLError as exc:
            raise ConfigError(f"{where}: {exc}") from exc
        value = _check_scalar(raw, tp, where)
        _check_bounds(value, dict(fields[key].metadata), where)
        values[key] = value
    obj = cls(**values)
    validate = getattr(obj, "validate", None)
    if validate is not None:
        try:
            validate()
        except ValueError as exc:
            raise ConfigError(f"{source}:{line}: {prefix or 'config'}: {exc}") from exc
    return obj


def load(cls: type, text: str, source: str = "<config>") -> Any:
    """Parse YAML text into the schema `cls`, strictly."""
    try:
        root = yaml.compose(text)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark
        where = f"{source}:{mark.line + 1}" if mark else source
        raise ConfigError(f"{where}: invalid YAML: {exc.problem}") from exc
    except yaml.YAMLError as exc:  # e.g. a ReaderError for a control character (found by hypothesis)
        raise ConfigError(f"{source}: invalid YAML: {' '.join(str(exc).split())}") from exc
    return _build(cls, root, source, "")


def load_file(cls: type, path: str | Path) -> Any:
    """Parse a YAML config file into the schema `cls`, strictly."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read config: {exc.strerror}") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: cannot read config: not UTF-8 text (byte {exc.start})") from exc
    return load(cls, text, str(path))


def replace_path(obj: Any, dotted: str, value: Any) -> Any:
    """A copy of the config `obj` with the field at `dotted` (e.g. 'tracker.name') replaced."""
    head, _, rest = dotted.partition(".")
    if rest:
        return dataclasses.replace(obj, **{head: replace_path(getattr(obj, head), rest, value)})
    return dataclasses.replace(obj, **{head: value})


def example_yaml(cls: type, indent: int = 0) -> str:
    """Every key of the schema with its description and default, as commented YAML."""
    lines: list[str] = []
    hints = typing.get_type_hints(cls)
    pad = "  " * indent
    for f in dataclasses.fields(cls):
        doc = f.metadata.get("doc", "")
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp):
            lines.append(f"{pad}# {doc}")
            lines.append(f"{pad}{f.name}:")
            lines.append(example_yaml(tp, indent + 1))
            continue
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        bounds = []
        if f.metadata.get("choices"):
            bounds.append("one of " + ", ".join(map(str, f.metadata["choices"])))
        if f.metadata.get("min") is not None:
            bounds.append(f">= {f.metadata['min']}")
        if f.metadata.get("max") is not None:
            bounds.append(f"<= {f.metadata['max']}")
        extra = f" ({'; '.join(bounds)})" if bounds else ""
        lines.append(f"{pad}# {doc}{extra}")
        rendered = yaml.safe_dump({f.name: default}, default_flow_style=True, width=1000).strip()
        lines.append(f"{pad}{rendered[1:-1]}")
    return "\n".join(lines)
