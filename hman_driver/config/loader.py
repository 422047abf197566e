"""One typed YAML loader for every config file of the stack.

YAML is parsed with PyYAML, then converted field by field into frozen dataclasses following their
type hints. Unknown keys, missing keys and wrong types are rejected with a :class:`ConfigError` that
names the file, the key path, the offending value and what was expected.

Why not pydantic or similar: the design card keeps the dependency set small (pyyaml only), and the
conversion needed here is ~150 lines for a closed set of types.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import re
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal, TypeVar, Union, get_args, get_origin, get_type_hints

import yaml

from .bounds import BoundError, check_bound

T = TypeVar("T")


class _Missing:
    def __repr__(self) -> str:
        return "<missing>"


MISSING = _Missing()


class ConfigError(ValueError):
    """A config file does not match its schema.

    Attributes name the file, the dotted key path, the value found and what was expected.
    """

    def __init__(self, file: str | Path | None, key: str, value: Any, expected: str) -> None:
        self.file = str(file) if file is not None else "<memory>"
        self.key = key or "<root>"
        self.value = value
        self.expected = expected
        where = f"{self.file}: {key}" if key else self.file  # no key: the file itself
        if value is MISSING:
            super().__init__(f"{where}: expected {expected}")
            return
        shown = repr(value)
        if len(shown) > 80:
            shown = shown[:77] + "..."
        super().__init__(
            f"{where} = {shown}: expected {expected}" if key else f"{where}: {shown}: expected {expected}"
        )


def _join(path: str, key: str | int) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else str(key)


def _type_name(tp: Any) -> str:
    origin = get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    if dataclasses.is_dataclass(tp):
        return f"a mapping ({tp.__name__})"
    if origin in (Union, types.UnionType):
        return " or ".join(_type_name(a) for a in get_args(tp))
    if origin is tuple:
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {_type_name(args[0])}"
        return f"a list of {len(args)} items ({', '.join(_type_name(a) for a in args)})"
    if origin in (dict, Mapping):
        return f"a mapping of {_type_name(get_args(tp)[1])}"
    if tp is type(None):
        return "null"
    return {int: "an integer", float: "a number", str: "a string", bool: "true or false"}.get(
        tp, getattr(tp, "__name__", str(tp))
    )


def convert(tp: Any, value: Any, file: str | Path | None, path: str) -> Any:
    """Convert a parsed YAML value into ``tp``, raising :class:`ConfigError` on mismatch."""
    origin = get_origin(tp)
    if tp is Any:
        return value
    if origin in (Union, types.UnionType):
        errors = []
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        for arg in args:
            if arg is type(None):
                continue
            try:
                return convert(arg, value, file, path)
            except ConfigError as exc:
                errors.append(exc)
        raise ConfigError(file, path, value, _type_name(tp))
    if origin is Literal:
        if value in get_args(tp) and not isinstance(value, bool):
            return value
        raise ConfigError(file, path, value, _type_name(tp))
    if dataclasses.is_dataclass(tp):
        return _convert_dataclass(tp, value, file, path)
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(file, path, value, _type_name(tp))
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(convert(args[0], v, file, _join(path, i)) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(file, path, value, _type_name(tp))
        return tuple(
            convert(a, v, file, _join(path, i)) for i, (a, v) in enumerate(zip(args, value, strict=True))
        )
    if origin in (dict, Mapping):
        key_t, val_t = get_args(tp)
        if not isinstance(value, dict):
            raise ConfigError(file, path, value, _type_name(tp))
        out = {}
        for k, v in value.items():
            out[convert(key_t, k, file, _join(path, str(k)))] = convert(val_t, v, file, _join(path, str(k)))
        return types.MappingProxyType(out)
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(file, path, value, _type_name(tp))
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise ConfigError(file, path, value, _type_name(tp))
    if tp is float:
        number: float | None = None
        if isinstance(value, int | float) and not isinstance(value, bool):
            number = float(value)
        # PyYAML (YAML 1.1) reads "1e-3" without a dot as a string: accept it as a number.
        elif isinstance(value, str):
            with contextlib.suppress(ValueError):
                number = float(value)
        if number is None:
            raise ConfigError(file, path, value, _type_name(tp))
        if not math.isfinite(number):  # .inf, .nan, "nan": no quantity of the stack is infinite
            raise ConfigError(file, path, value, "a finite number")
        return number
    if tp is str:
        if isinstance(value, str):
            return value
        raise ConfigError(file, path, value, _type_name(tp))
    raise TypeError(f"config schema uses unsupported type {tp!r} at {path}")


def _convert_dataclass(cls: type[T], value: Any, file: str | Path | None, path: str) -> T:
    if not isinstance(value, dict):
        raise ConfigError(file, path, value, _type_name(cls))
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(value) - set(fields), key=str)
    if unknown:
        key = unknown[0]
        raise ConfigError(
            file,
            _join(path, str(key)),
            value[key],
            "one of the known keys (" + ", ".join(fields) + ")",
        )
    kwargs = {}
    for name, field in fields.items():
        if name in value:
            kwargs[name] = convert(hints[name], value[name], file, _join(path, name))
            try:
                check_bound(_join(path, name), kwargs[name])
            except BoundError as exc:
                raise ConfigError(file, exc.key, exc.value, exc.expected) from None
        elif field.default is dataclasses.MISSING and field.default_factory is dataclasses.MISSING:
            raise ConfigError(file, _join(path, name), MISSING, _type_name(hints[name]) + " (required)")
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except ValueError as exc:  # __post_init__ checks of cross-field rules
        key = getattr(exc, "key", "")  # schema.KeyedValueError names the key it refuses
        if key:
            raise ConfigError(file, _join(path, key), exc.value, str(exc)) from None  # type: ignore[attr-defined]
        name = _named_field(str(exc), fields)
        if name is None:
            raise ConfigError(file, path, MISSING, str(exc)) from None
        raise ConfigError(file, _join(path, name), value.get(name, MISSING), str(exc)) from None


def _named_field(message: str, fields: Mapping[str, Any]) -> str | None:
    """The field a constructor's message names first (``"node_id in 1..127"`` → ``node_id``), so
    the error points at the key rather than the whole block; None if it names none."""
    found = [(m.start(), name) for name in fields if (m := re.search(rf"\b{re.escape(name)}\b", message))]
    return min(found)[1] if found else None


def read_yaml(path: str | Path) -> Any:
    """Parse a YAML file, turning I/O and syntax problems into :class:`ConfigError`."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(path, "", MISSING, "an existing YAML file") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(
            path, f"byte {exc.start}", MISSING, "a UTF-8 text file (YAML), not a binary one"
        ) from None
    except OSError as exc:
        raise ConfigError(path, "", MISSING, f"a readable file ({exc.strerror})") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "?"
        lines = text.splitlines()
        shown = lines[mark.line] if mark and mark.line < len(lines) else ""
        raise ConfigError(path, where, shown, f"valid YAML ({getattr(exc, 'problem', exc)})") from None


def load_dataclass(cls: type[T], path: str | Path, data: Any = MISSING) -> T:
    """Load ``path`` (or already-parsed ``data`` attributed to ``path``) into ``cls``."""
    if data is MISSING:
        data = read_yaml(path)
    if data is None:
        data = {}
    return convert(cls, data, path, "")


def merge(base: Mapping[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    """Deep-merge two parsed YAML mappings (override wins; lists are replaced, not merged)."""
    out = dict(base)
    for key, val in override.items():
        if isinstance(val, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merge(out[key], val)
        else:
            out[key] = val
    return out


def to_plain(obj: Any) -> Any:
    """Turn a config object back into plain YAML-able data (for recordings and `--dump`)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, Mapping):
        return {k: to_plain(v) for k, v in obj.items()}
    if isinstance(obj, tuple | list):
        return [to_plain(v) for v in obj]
    return obj


__all__ = ["MISSING", "ConfigError", "convert", "load_dataclass", "merge", "read_yaml", "to_plain"]
_ = typing  # keep typing imported for get_type_hints on string annotations
