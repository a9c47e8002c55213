"""Typed configuration: TOML files loaded into (nested) dataclasses with strict checking.

Every config in astro-teleop is a dataclass whose fields carry a default and a docstring-style
comment with its unit. :func:`load_toml` / :func:`from_mapping` build it from TOML and reject
unknown keys, wrong types and invalid choices with a :class:`ConfigError` that names the full
dotted key and lists the valid choices, e.g.::

    ConfigError: ik.rate_hzz: unknown key; valid keys: rate_hz, dt_s, robot_config
"""

from __future__ import annotations

import dataclasses
import tomllib
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin, get_type_hints

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration value is missing, unknown, of the wrong type or not a valid choice.

    Attributes:
        key: dotted path of the offending key (``"tasks.left_hand.frame"``).
        reason: what is wrong with it, including the valid choices when there is a closed set.
    """

    def __init__(self, key: str, reason: str, source: str | None = None) -> None:
        self.key = key
        self.reason = reason
        self.source = source
        where = f"{source}: " if source else ""
        super().__init__(f"{where}{key}: {reason}")


def _join(prefix: str, key: str) -> str:
    return f"{prefix}.{key}" if prefix else key


def _convert(value: Any, hint: Any, key: str) -> Any:
    """Convert a TOML value to ``hint``, raising :class:`ConfigError` naming ``key``."""
    origin = get_origin(hint)
    if hint is Any:
        return value
    if origin is Literal:
        choices = get_args(hint)
        if value not in choices:
            valid = ", ".join(repr(c) for c in choices)
            raise ConfigError(key, f"invalid choice {value!r}; valid choices: {valid}")
        return value
    if origin in (typing.Union, types.UnionType):
        args = get_args(hint)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(value, arg, key)
            except ConfigError as exc:
                errors.append(exc.reason)
        raise ConfigError(key, "; or ".join(errors))
    if dataclasses.is_dataclass(hint):
        if not isinstance(value, Mapping):
            raise ConfigError(key, f"expected a table, got {type(value).__name__}")
        return from_mapping(hint, value, key)
    if origin in (list, tuple):
        if not isinstance(value, list | tuple):
            raise ConfigError(key, f"expected an array, got {type(value).__name__}")
        args = get_args(hint)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise ConfigError(key, f"expected {len(args)} items, got {len(value)}")
            return tuple(
                _convert(v, a, f"{key}[{i}]")
                for i, (v, a) in enumerate(zip(value, args, strict=True))
            )
        item = args[0] if args else Any
        items = [_convert(v, item, f"{key}[{i}]") for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if origin in (dict, Mapping) or hint is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(key, f"expected a table, got {type(value).__name__}")
        args = get_args(hint)
        val_hint = args[1] if len(args) == 2 else Any
        return {str(k): _convert(v, val_hint, _join(key, str(k))) for k, v in value.items()}
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(key, f"expected a number, got {value!r}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(key, f"expected an integer, got {value!r}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(key, f"expected true or false, got {value!r}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(key, f"expected a string, got {value!r}")
        return value
    if hint is Path:
        if not isinstance(value, str):
            raise ConfigError(key, f"expected a path string, got {value!r}")
        return Path(value)
    raise ConfigError(key, f"unsupported config type {hint!r}")


def require_positive(obj: Any, names: tuple[str, ...], allow_zero: bool = False) -> None:
    """Raise :class:`ConfigError` naming the first of ``names`` on ``obj`` that is not > 0
    (``>= 0`` with ``allow_zero``); NaN fails both. For dataclass ``__post_init__`` checks."""
    for name in names:
        value = getattr(obj, name)
        ok = value >= 0.0 if allow_zero else value > 0.0
        if not ok:
            raise ConfigError(name, f"must be {'>=' if allow_zero else '>'} 0, got {value}")


def _field_default(field: dataclasses.Field[Any]) -> Any:
    """The value a dataclass field gets when it is not given (``MISSING`` if required)."""
    if field.default is not dataclasses.MISSING:
        return field.default
    if field.default_factory is not dataclasses.MISSING:
        return field.default_factory()
    return dataclasses.MISSING


def from_mapping(cls: type[T], data: Mapping[str, Any], prefix: str = "", base: Any = None) -> T:
    """Build dataclass ``cls`` from ``data``; unknown keys and bad values raise ConfigError.

    A key not in ``data`` keeps its default: the field's value in ``base`` when given, else the
    field's own default. A nested table given in part is merged onto the *field's* default
    instance (not onto the nested class's defaults), so ``{"zenoh": {"mode": "router"}}`` keeps
    every other key of the parent's ``zenoh`` default.
    """
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}  # type: ignore[arg-type]
    unknown = [k for k in data if k not in fields]
    if unknown:
        valid = ", ".join(sorted(fields))
        raise ConfigError(_join(prefix, unknown[0]), f"unknown key; valid keys: {valid}")
    kwargs: dict[str, Any] = {}
    for name, field in fields.items():
        key = _join(prefix, name)
        default = getattr(base, name) if base is not None else _field_default(field)
        if name not in data:
            if default is dataclasses.MISSING:
                raise ConfigError(key, "required key is missing")
            if base is not None:
                kwargs[name] = default
        elif dataclasses.is_dataclass(default) and isinstance(data[name], Mapping):
            kwargs[name] = from_mapping(type(default), data[name], key, base=default)
        else:
            kwargs[name] = _convert(data[name], hints[name], key)
    try:
        obj = cls(**kwargs)
    except ConfigError as exc:
        if prefix and not exc.key.startswith(prefix):
            raise ConfigError(_join(prefix, exc.key), exc.reason) from None
        raise
    return obj


def load_toml(
    cls: type[T], path: str | Path | None, overrides: Mapping[str, Any] | None = None
) -> T:
    """Load ``cls`` from a TOML file (or defaults when ``path`` is None), then apply overrides.

    Overrides are a nested mapping merged over the file's contents (used by CLI flags).
    Errors name the file and the dotted key.
    """
    data: dict[str, Any] = {}
    source = None
    if path is not None:
        source = str(path)
        try:
            with open(path, "rb") as f:
                data = tomllib.load(f)
        except FileNotFoundError:
            raise ConfigError("<file>", f"config file not found: {path}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError("<file>", f"invalid TOML: {exc}", source) from None
    if overrides:
        data = deep_merge(data, overrides)
    try:
        return from_mapping(cls, data)
    except ConfigError as exc:
        raise ConfigError(exc.key, exc.reason, source) from None


def deep_merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """Return ``base`` with ``over`` merged in recursively (tables merge, values replace)."""
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = v
    return out


def to_mapping(obj: Any) -> Any:
    """Dataclass -> plain TOML-able data (Paths become strings; derived fields left out)."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_mapping(getattr(obj, f.name)) for f in dataclasses.fields(obj) if f.init}
    if isinstance(obj, list | tuple):
        return [to_mapping(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_mapping(v) for k, v in obj.items()}
    if isinstance(obj, Path):
        return str(obj)
    return obj
