"""Build frozen dataclasses from parsed YAML/JSON, refusing unknown keys, missing fields
and wrong types with a message that names the file, the field path and the value."""
from __future__ import annotations

import dataclasses
import types
import typing
from typing import Any, TypeVar

from pimd.errors import ConfigError

T = TypeVar("T")


def _fail(where: str, path: str, msg: str) -> ConfigError:
    return ConfigError(f"{where}: field '{path}': {msg}")


def _convert(tp: Any, value: Any, where: str, path: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors: list[ConfigError] = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(arg, value, where, path)
            except ConfigError as e:
                errors.append(e)
        if len(errors) == 1:
            raise errors[0]
        raise _fail(where, path, f"value {value!r} matches none of {tp}")
    if origin is typing.Literal:
        if value not in args:
            raise _fail(where, path, f"value {value!r} is not one of {list(args)}")
        return value
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, where, path)
    if origin in (list, tuple) or tp in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise _fail(where, path, f"expected a list, got {value!r}")
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(args) != len(value):
                raise _fail(where, path, f"expected {len(args)} items, got {len(value)}: {value!r}")
            return tuple(_convert(a, v, where, f"{path}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
        item = args[0] if args else Any
        return tuple(_convert(item, v, where, f"{path}[{i}]") for i, v in enumerate(value))
    if origin is dict or tp is dict:
        if not isinstance(value, dict):
            raise _fail(where, path, f"expected a mapping, got {value!r}")
        kt, vt = args if args else (Any, Any)
        return {_convert(kt, k, where, f"{path}.{k}"): _convert(vt, v, where, f"{path}.{k}") for k, v in value.items()}
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise _fail(where, path, f"expected a number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise _fail(where, path, f"expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise _fail(where, path, f"expected true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise _fail(where, path, f"expected a string, got {value!r}")
        return value
    raise TypeError(f"typed_config cannot convert {tp}")


def from_dict(cls: type[T], data: Any, where: str, path: str = "") -> T:
    """``where`` names the source (a file path); ``path`` is the dotted field prefix."""
    if not isinstance(data, dict):
        raise _fail(where, path or "<root>", f"expected a mapping, got {data!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        p = f"{path}.{unknown[0]}" if path else str(unknown[0])
        raise _fail(where, p, f"unknown key (known: {', '.join(fields)})")
    kwargs = {}
    for name, f in fields.items():
        p = f"{path}.{name}" if path else name
        if name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise _fail(where, p, "missing")
            continue
        kwargs[name] = _convert(hints[name], data[name], where, p)
    obj = cls(**kwargs)
    check = getattr(obj, "validate", None)
    if check is not None:
        check(where, path)
    return obj


def to_dict(obj: Any) -> Any:
    """Plain JSON/YAML-able form of a (nested) config dataclass."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj
