"""Helpers for frozen dataclass configs: strict dict loading and ``key.path=value`` overrides."""

from __future__ import annotations

import ast
import dataclasses
import types
import typing
from typing import Any, TypeVar

T = TypeVar("T")


def _field_types(cls) -> dict[str, Any]:
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def _is_dataclass_type(tp) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _convert(tp, value, path: str):
    """Turn a JSON-like ``value`` into type ``tp``: nested dataclasses, optional and tuple types."""
    if value is None:
        return None
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        options = [a for a in typing.get_args(tp) if a is not type(None)]
        for option in options:
            if _is_dataclass_type(option) and isinstance(value, dict):
                return from_dict(option, value, path)
        return _convert(options[0], value, path) if len(options) == 1 else value
    if _is_dataclass_type(tp) and isinstance(value, dict):
        return from_dict(tp, value, path)
    if origin is tuple and isinstance(value, list | tuple):
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{path}[{i}]") for i, v in enumerate(value))
        if args and len(args) == len(value):
            return tuple(_convert(a, v, f"{path}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True)))
        return tuple(value)
    if isinstance(value, list):
        return tuple(value)
    return value


def from_dict(cls: type[T], data: dict[str, Any], path: str = "") -> T:
    """Build the dataclass ``cls`` from a (nested) dict; unknown keys raise ``KeyError``.

    Missing keys keep their defaults. Nested dataclass fields accept nested dicts.
    """
    if not isinstance(data, dict):
        raise TypeError(f"config {path or cls.__name__} must be a dict, got {type(data).__name__}")
    fields = _field_types(cls)
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise KeyError(f"unknown config key(s) {unknown} in {path or cls.__name__}; valid keys: {sorted(fields)}")
    kwargs = {key: _convert(fields[key], value, f"{path}.{key}" if path else key) for key, value in data.items()}
    return cls(**kwargs)


def to_dict(cfg) -> dict[str, Any]:
    """The dataclass as a plain nested dict (tuples become lists)."""

    def convert(v):
        if dataclasses.is_dataclass(v):
            return {f.name: convert(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, tuple | list):
            return [convert(x) for x in v]
        return v

    return convert(cfg)


def _parse_value(text: str, current: Any) -> Any:
    if isinstance(current, bool):
        low = text.lower()
        if low in ("1", "true", "yes", "on"):
            return True
        if low in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"expected a boolean, got {text!r}")
    if isinstance(current, str) or current is None:
        try:
            return ast.literal_eval(text) if current is None else text
        except (ValueError, SyntaxError):
            return text
    value = ast.literal_eval(text)
    if isinstance(current, float) and isinstance(value, int):
        value = float(value)
    if isinstance(current, tuple) and isinstance(value, list | tuple):
        value = tuple(value)
    if not isinstance(value, type(current)):
        raise ValueError(f"expected {type(current).__name__}, got {text!r}")
    return value


def apply_overrides(cfg: T, overrides: list[str] | tuple[str, ...]) -> T:
    """Return ``cfg`` with ``dotted.key=value`` overrides applied (``dataclasses.replace`` all the way).

    Example: ``apply_overrides(cfg, ["rewards.feet_air_time=1.5", "commands.lin_vel_x=(-1.0, 2.0)"])``.
    The overrides of one dataclass are applied together, so that fields it validates against each
    other (e.g. a planner's ``samples`` and ``elites``) can change in one call; a key given twice
    takes its last value. Unknown keys and values of the wrong type raise with the offending key named.
    """
    tree: dict = {}
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"override {item!r} must look like key.path=value")
        key, text = item.split("=", 1)
        parts = key.strip().split(".")
        node = tree
        for part in parts[:-1]:
            if not isinstance(node.get(part), dict):
                node[part] = {}
            node = node[part]
        node[parts[-1]] = (text.strip(), key)
    return _replace_tree(cfg, tree) if tree else cfg


def _replace_tree(obj, tree: dict):
    """``obj`` with every field named in ``tree`` replaced at once: a ``(text, full key)`` leaf is
    parsed against the field's current value, a dict recurses into the nested dataclass."""
    changes = {}
    for name, sub in tree.items():
        if not dataclasses.is_dataclass(obj) or name not in {f.name for f in dataclasses.fields(obj)}:
            full_key = sub[1] if isinstance(sub, tuple) else _first_key(sub)
            valid = [f.name for f in dataclasses.fields(obj)] if dataclasses.is_dataclass(obj) else []
            raise KeyError(f"unknown config key {full_key!r} (at {name!r}; valid: {valid})")
        current = getattr(obj, name)
        if isinstance(sub, tuple):
            text, full_key = sub
            try:
                changes[name] = _parse_value(text, current)
            except (ValueError, SyntaxError) as err:
                raise ValueError(f"bad value for {full_key!r}: {err}") from None
        else:
            changes[name] = _replace_tree(current, sub)
    return dataclasses.replace(obj, **changes)


def _first_key(tree: dict) -> str:
    """The full key of the first leaf under ``tree`` (for error messages)."""
    sub = next(iter(tree.values()))
    return sub[1] if isinstance(sub, tuple) else _first_key(sub)
