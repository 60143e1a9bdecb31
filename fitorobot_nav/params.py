"""Parameter validation at the edge.

Parameter groups are frozen dataclasses whose fields carry metadata:
``field(default=..., metadata={"range": (lo, hi), "doc": "...", "choices": (...)})``.
:func:`from_mapping` builds one from a YAML mapping and rejects an unknown key,
a wrong type or an out-of-range value with a message that names the key, the value
and what is allowed. Core code receives only validated dataclasses.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from typing import Any, TypeVar

T = TypeVar("T")


def _unique_keys_loader() -> type:
    """libyaml's safe loader (PyYAML's own without it) that refuses a key given twice in one
    mapping: YAML 1.2 forbids it and PyYAML would keep the last silently (issue 27: an overlay
    with ``ros__parameters:`` twice under one node lost the first block)."""
    import yaml

    base = getattr(yaml, "CSafeLoader", yaml.SafeLoader)

    class UniqueKeyLoader(base):  # type: ignore[misc,valid-type]
        def construct_mapping(self, node: Any, deep: bool = False) -> Any:
            if isinstance(node, yaml.MappingNode):
                self.flatten_mapping(node)  # merge keys (<<) first: what they bring may be overridden
                seen: dict[Any, Any] = {}
                for key_node, _ in node.value:
                    key = self.construct_object(key_node, deep=True)
                    try:
                        first = seen.setdefault(key, key_node)
                    except TypeError:  # an unhashable key: the base class reports it
                        continue
                    if first is not key_node:
                        raise yaml.constructor.ConstructorError(
                            "while constructing a mapping", node.start_mark,
                            f"found duplicate key {key!r} (first at line {first.start_mark.line + 1})",
                            key_node.start_mark)
            return super().construct_mapping(node, deep)

    return UniqueKeyLoader


def load_yaml(source: Any) -> Any:
    """A YAML document (text or an open file) with the safe constructors, through libyaml's
    parser when PyYAML has it (about 8x quicker: the configuration is parsed on every run,
    every experiment worker and every node process); a key given twice in a mapping is a
    ``yaml.YAMLError`` naming it and both lines."""
    import yaml

    return yaml.load(source, Loader=_unique_keys_loader())


class ConfigError(ValueError):
    """A configuration value is unknown, of the wrong type, or out of range."""


def _type_ok(value: Any, tp: Any) -> tuple[bool, Any]:
    origin = typing.get_origin(tp)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return False, value
        return True, float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            return False, value
        return True, value
    if tp is bool:
        return isinstance(value, bool), value
    if tp is str:
        return isinstance(value, str), value
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            return False, value
        if len(args) == 2 and args[1] is Ellipsis:
            items = [_type_ok(v, args[0]) for v in value]
        else:
            if len(args) != len(value):
                return False, value
            items = [_type_ok(v, a) for v, a in zip(value, args)]
        if not all(ok for ok, _ in items):
            return False, value
        return True, tuple(v for _, v in items)
    if origin is typing.Union or origin is types.UnionType:
        for a in typing.get_args(tp):
            if a is type(None) and value is None:
                return True, None
            ok, v = _type_ok(value, a)
            if ok:
                return True, v
        return False, value
    return True, value


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def describe(cls: type) -> list[dict[str, Any]]:
    """One row per parameter: name, type, default, range/choices, doc (for docs and --help)."""
    rows = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        default = f.default if f.default is not dataclasses.MISSING else (
            f.default_factory() if f.default_factory is not dataclasses.MISSING else None)  # type: ignore[misc]
        rows.append({
            "name": f.name,
            "type": _type_name(hints[f.name]),
            "default": default,
            "range": f.metadata.get("range"),
            "choices": f.metadata.get("choices"),
            "doc": f.metadata.get("doc", ""),
        })
    return rows


def _field_default(f: dataclasses.Field[Any]) -> Any:
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return None if f.default is dataclasses.MISSING else f.default


def from_mapping(cls: type[T], values: Mapping[str, Any] | None, where: str = "", base: T | None = None) -> T:
    """Build the dataclass ``cls`` from ``values``, validating every key.

    Keys not given keep the value of ``base`` (default: the class defaults). A nested
    section starts from its field's own default, not from its class's defaults, so an
    overlay of one key of, e.g., ``vo.pan`` keeps the pan camera's other defaults."""
    if values is not None and not isinstance(values, Mapping):
        raise ConfigError(f"parameters of '{where or cls.__name__}' must be a mapping of names to values, "
                          f"got {type(values).__name__} {values!r}")
    values = dict(values or {})
    prefix = f"{where}." if where else ""
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ConfigError(
            f"unknown parameter '{prefix}{unknown[0]}' (allowed: {', '.join(sorted(fields))})"
        )
    kwargs: dict[str, Any] = {}
    for name, value in values.items():
        f = fields[name]
        tp = hints[name]
        if dataclasses.is_dataclass(tp) and isinstance(tp, type):
            if not isinstance(value, Mapping):
                raise ConfigError(f"parameter '{prefix}{name}' must be a mapping, got {value!r}")
            nested = getattr(base, name) if base is not None else _field_default(f)
            kwargs[name] = from_mapping(tp, value, where=f"{prefix}{name}",
                                        base=nested if isinstance(nested, tp) else None)
            continue
        ok, conv = _type_ok(value, tp)
        if not ok:
            raise ConfigError(
                f"parameter '{prefix}{name}' must be of type {_type_name(tp)}, got {value!r}"
            )
        items = conv if isinstance(conv, tuple) else (conv,)
        for k, item in enumerate(items):
            if isinstance(item, float) and not math.isfinite(item):
                which = f"[{k}]" if isinstance(conv, tuple) else ""
                raise ConfigError(f"parameter '{prefix}{name}{which}' must be finite, got {value!r}")
        rng = f.metadata.get("range")
        if rng is not None and conv is not None:
            lo, hi = rng
            for item in items:
                if not isinstance(item, (int, float)):
                    continue
                if (lo is not None and not item >= lo) or (hi is not None and not item <= hi):
                    raise ConfigError(
                        f"parameter '{prefix}{name}' = {value!r} is out of range [{lo}, {hi}]"
                    )
        choices = f.metadata.get("choices")
        if choices is not None and conv not in choices:
            raise ConfigError(
                f"parameter '{prefix}{name}' = {value!r} is not one of {', '.join(map(str, choices))}"
            )
        kwargs[name] = conv
    try:
        return dataclasses.replace(base, **kwargs) if base is not None else cls(**kwargs)  # type: ignore[type-var]
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where or cls.__name__}: {exc}") from None


def check_choices(obj: Any) -> None:
    """For a parameter dataclass's __post_init__: every field with ``choices`` metadata
    holds one of them (direct construction gets the same check as :func:`from_mapping`)."""
    for f in dataclasses.fields(obj):
        choices = f.metadata.get("choices")
        if choices is not None and getattr(obj, f.name) not in choices:
            raise ValueError(f"{f.name} must be one of {tuple(choices)}, got {getattr(obj, f.name)!r}")


def _as_lists(v: Any) -> Any:
    return [_as_lists(x) for x in v] if isinstance(v, tuple) else v


def to_mapping(obj: Any) -> dict[str, Any]:
    """Plain-dict view of a parameter dataclass (tuples as lists), e.g. for summary.json."""
    out = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            v = to_mapping(v)
        elif isinstance(v, tuple):
            v = _as_lists(v)
        out[f.name] = v
    return out
