"""Build frozen dataclasses from parsed YAML/JSON, refusing unknown keys, missing fields
and wrong types with a message that names the file, the field path and the value."""
from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any, TypeVar

import yaml

from pimd.errors import ConfigError

T = TypeVar("T")


def _fail(where: str, path: str, msg: str) -> ConfigError:
    return ConfigError(f"{where}: field '{path}': {msg}")


# what a field's value must be, beyond its type (NaN is none of them); a mapping's values are checked one by one
KINDS = {
    "finite": ("a finite number", lambda x: -math.inf < x < math.inf),
    "positive": ("a finite number > 0", lambda x: 0 < x < math.inf),
    "nonneg": ("a finite number >= 0", lambda x: 0 <= x < math.inf),
    "unit": ("a number in [0, 1]", lambda x: 0 <= x <= 1),
    "share": ("a number in (0, 1]", lambda x: 0 < x <= 1),
    "count": ("an integer >= 1", lambda x: x >= 1),
    "counts0": ("an integer >= 0", lambda x: x >= 0),
    "range": ("[low, high], finite, low <= high", lambda r: -math.inf < r[0] <= r[1] < math.inf),
    "nonneg_range": ("[low, high], finite, 0 <= low <= high", lambda r: 0 <= r[0] <= r[1] < math.inf),
    "positive_range": ("[low, high], finite, 0 < low <= high", lambda r: 0 < r[0] <= r[1] < math.inf),
    "finite3": ("three finite numbers", lambda v: all(-math.inf < x < math.inf for x in v)),
}


class _UniqueKeyLoader(yaml.SafeLoader):
    """safe_load that refuses a key given twice in one mapping: plain YAML keeps the last, so a
    joint's limits pasted twice (one of them edited) would silently lose the other edit."""

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen = set()
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":  # '<<: *base' then overrides: meant to repeat keys
                    continue
                key = self.construct_object(key_node, deep=True)
                if isinstance(key, (list, dict)):
                    continue  # unhashable: the base constructor names it
                if key in seen:
                    raise yaml.constructor.ConstructorError(None, None, f"key {key!r} given twice in one mapping",
                                                            key_node.start_mark)
                seen.add(key)
        return super().construct_mapping(node, deep)


def parse_yaml(text: str, where: str) -> Any:
    """YAML text -> plain data; bad YAML (syntax, a repeated key, absurd nesting) is one line."""
    try:
        return yaml.load(text, Loader=_UniqueKeyLoader)  # a SafeLoader subclass: no tags that run code
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        at = f" at line {mark.line + 1}" if mark else ""
        raise ConfigError(f"{where}: not valid YAML{at}: {getattr(e, 'problem', None) or e}") from None
    except RecursionError:
        raise ConfigError(f"{where}: not valid YAML: nested too deeply") from None


def check_fields(obj: Any, where: str, path: str, **kinds: tuple[str, ...]) -> None:
    """Each named field of obj is of its kind (KINDS: positive=("kp", ...), range=(...), ...): for a
    dataclass's `validate(where, path)`, so from_dict refuses a value of the right type but no meaning."""
    for kind, names in kinds.items():
        want, ok = KINDS[kind]
        for name in names:
            value = getattr(obj, name)
            p = f"{path}.{name}" if path else name
            for key, v in (value.items() if isinstance(value, dict) else ((None, value),)):
                if not ok(v):
                    raise _fail(where, p if key is None else f"{p}.{key}", f"{v!r} is not {want}")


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
