"""One helper for every config dataclass (model, training, pipeline): from a mapping, to a mapping,
and dotted ``key=value`` overrides, with type checks and one-line errors naming the valid keys.

Values are checked against the fields' type hints (``int``, ``float``, ``bool``, ``str``,
``X | None``, ``list``/``tuple``, nested dataclasses). A node may choose the type of its ``options``
field from its ``method`` field (a class method ``options_type(method) -> type | None``); such a
node also takes its options' keys directly, so ``registration.max_seeds=32`` sets
``registration.options.max_seeds``.
"""

from __future__ import annotations

import dataclasses
import os
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

import yaml

from horyon.errors import HoryonInputError

C = TypeVar("C")


class MethodOptions:
    """Mixin of a ``method`` + ``options`` config node: after construction ``options`` is an instance
    of ``options_type(method)`` (its defaults when None; a mapping is converted), or None for a
    method without options."""

    def __post_init__(self) -> None:
        cls = self.options_type(self.method)  # type: ignore[attr-defined]
        where = f"{type(self).__name__}(method={self.method!r})"  # type: ignore[attr-defined]
        if cls is None:
            if self.options not in (None, {}):  # type: ignore[has-type]
                raise HoryonInputError(f"{where} takes no options, got {self.options!r}")  # type: ignore[has-type]
            self.options = None
        elif self.options is None:  # type: ignore[has-type]
            self.options = cls()
        elif isinstance(self.options, dict):  # type: ignore[has-type]
            self.options = from_dict(cls, self.options, where)
        elif not isinstance(self.options, cls):
            raise HoryonInputError(f"{where}: options must be a {cls.__name__}, got {type(self.options).__name__}")


def to_dict(config: Any) -> dict:
    """The config as plain nested dicts and lists (what YAML, JSON config files and checkpoints hold:
    tuples become lists; :func:`from_dict` turns them back)."""
    return _plain(dataclasses.asdict(config))


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def valid_keys(cls: type, prefix: str = "") -> list[str]:
    """Every dotted key a config class takes (options keys for the default method included)."""
    out = []
    hints = _hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for name, f in fields.items():
        sub = _dataclass_of(hints[name])
        if name == "options" and hasattr(cls, "options_type"):
            options_cls = cls.options_type(_default(fields["method"], cls))
            out += valid_keys(options_cls, prefix) if options_cls is not None else []
        elif sub is not None:
            out += valid_keys(sub, f"{prefix}{f.name}.")
        else:
            out.append(prefix + f.name)
    return out


def from_dict(cls: type[C], data: Any, where: str = "config", path: str = "") -> C:
    """Build ``cls`` from a mapping, checking keys and value types (nested mappings for nested configs).

    Errors read ``"{where}: {path}key: ..."``: ``where`` names the source (a file, ``--set``),
    ``path`` the dotted position of this node in the tree.
    """
    if dataclasses.is_dataclass(data) and isinstance(data, cls):
        return data
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise HoryonInputError(f"{where}: {path.rstrip('.') or 'config'}: expected a mapping, got {data!r}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    hints = _hints(cls)
    data = dict(data)
    kwargs: dict[str, Any] = {}
    options_cls = None
    if "options" in fields and hasattr(cls, "options_type"):
        method = _coerce(data.get("method", _default(fields["method"], cls)), str, where, f"{path}method")
        options_cls = cls.options_type(method)
        options = data.pop("options", None)
        flat = {k: data.pop(k) for k in list(data) if k not in fields}
        if options_cls is not None:
            stray = sorted(set(flat) - {f.name for f in dataclasses.fields(options_cls)})
            if stray:
                raise HoryonInputError(f"{where}: unknown key {path}{stray[0]}; valid keys: {_valid(cls, options_cls, path)}")
            merged = {**(to_dict(options) if dataclasses.is_dataclass(options) else options or {}), **flat}
            kwargs["options"] = from_dict(options_cls, merged, where, path)
        elif flat or options:
            raise HoryonInputError(f"{where}: {path}method {method!r} takes no options, got {sorted(flat) or options}")
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise HoryonInputError(f"{where}: unknown key {path}{unknown[0]}; valid keys: {_valid(cls, options_cls, path)}")
    for name, value in data.items():
        kwargs[name] = _coerce(value, hints[name], where, path + name)
    try:
        return cls(**kwargs)
    except TypeError as exc:
        raise HoryonInputError(f"{where}: {path.rstrip('.') or cls.__name__}: {exc}") from None


def _valid(cls: type, options_cls: type | None, path: str) -> str:
    """The keys a node takes, for error messages: with a chosen method, its options' keys (not the default's)."""
    if not hasattr(cls, "options_type"):
        return ", ".join(path + k for k in valid_keys(cls))
    own = [path + f.name for f in dataclasses.fields(cls) if f.name != "options"]
    return ", ".join(own + ([path + k for k in valid_keys(options_cls)] if options_cls is not None else []))


def partial_dict(cls: type, data: Any, where: str = "config", path: str = "") -> dict:
    """Some of ``cls``'s fields as a dict (the keys given, nothing filled in), each value type-checked
    and kept in the form YAML and JSON hold (tuples as lists)."""
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise HoryonInputError(f"{where}: {path.rstrip('.')}: expected a mapping, got {data!r}")
    hints = _hints(cls)
    unknown = sorted(set(data) - set(hints))
    if unknown:
        raise HoryonInputError(f"{where}: unknown key {path}{unknown[0]}; valid keys: {', '.join(path + k for k in valid_keys(cls))}")
    out = {k: _coerce(v, hints[k], where, path + k) for k, v in data.items()}
    return {k: list(v) if isinstance(v, tuple) else v for k, v in out.items()}


def parse_overrides(items: list[str] | tuple[str, ...]) -> dict:
    """``["optim.lr=3e-4", "registration.max_seeds=32"]`` → nested dict with YAML-typed values."""
    out: dict = {}
    for item in items:
        if "=" not in item:
            raise HoryonInputError(f"--set {item!r}: expected key=value (e.g. registration.max_seeds=32)")
        key, raw = item.split("=", 1)
        parts = key.strip().split(".")
        if not all(parts):
            raise HoryonInputError(f"--set {item!r}: empty key component")
        try:
            value = yaml.safe_load(raw) if raw.strip() else ""
        except yaml.YAMLError as exc:
            raise HoryonInputError(f"--set {item!r}: value is not valid YAML: {exc}") from exc
        node = out
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise HoryonInputError(f"--set {item!r}: {p} is set both as a value and a section")
        node[parts[-1]] = value
    return out


def merge(base: dict, extra: dict) -> dict:
    """Recursive dict merge; ``extra`` wins. A node whose ``method`` changes drops its old ``options``."""
    out = dict(base)
    if "method" in extra and extra["method"] != base.get("method"):
        out.pop("options", None)
    for k, v in extra.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def apply_overrides(config: C, overrides: list[str] | dict | None, where: str = "--set") -> C:
    """A copy of ``config`` with ``key=value`` strings (or a nested / dotted-key dict) applied."""
    if not overrides:
        return config
    nested = _nest(flatten(overrides)) if isinstance(overrides, dict) else parse_overrides(overrides)
    return from_dict(type(config), merge(to_dict(config), nested), where)


def read_yaml(path: str | Path, what: str = "--config") -> dict:
    """A YAML mapping from ``path`` (safe loader), with errors naming the file."""
    path = Path(path)
    if not path.is_file():
        raise HoryonInputError(f"{what}: file not found: {path}")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise HoryonInputError(f"{path}: not valid YAML: {exc}") from exc
    if not isinstance(data, dict):
        raise HoryonInputError(f"{path}: expected a mapping of sections at the top level")
    return data


def flatten(d: dict, prefix: str = "") -> dict:
    """``{"a": {"b": 1}}`` → ``{"a.b": 1}``."""
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(flatten(v, f"{prefix}{k}."))
        else:
            out[prefix + k] = v
    return out


def _nest(flat: dict) -> dict:
    """``{"a.b": 1}`` → ``{"a": {"b": 1}}`` (the inverse of :func:`flatten`)."""
    out: dict = {}
    for key, value in flat.items():
        *parents, leaf = key.split(".")
        node = out
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return out


def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _default(f: dataclasses.Field, cls: type) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    raise HoryonInputError(f"{cls.__name__}.{f.name} has no default")


def _dataclass_of(hint: Any) -> type | None:
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return hint
    return None


def _coerce(value: Any, hint: Any, where: str, key: str) -> Any:
    """``value`` as type ``hint``; errors name ``where`` and the dotted ``key``."""
    if hint is Any:
        return value
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in (a for a in args if a is not type(None)):
            try:
                return _coerce(value, arg, where, key)
            except HoryonInputError as exc:
                errors.append(str(exc))
        raise HoryonInputError(errors[0] if len(errors) == 1 else f"{where}: {key}: {value!r} fits none of {hint}")
    sub = _dataclass_of(hint)
    if sub is not None:
        return from_dict(sub, value, where, key + ".")
    if origin in (list, tuple):
        if isinstance(value, (str, int, float)):
            value = [value]
        if not isinstance(value, (list, tuple)):
            raise HoryonInputError(f"{where}: {key}: expected a list, got {value!r}")
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise HoryonInputError(f"{where}: {key}: expected {len(args)} values, got {list(value)!r}")
            return tuple(_coerce(v, a, where, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
        item = args[0] if args else Any
        items = [_coerce(v, item, where, f"{key}[{i}]") for i, v in enumerate(value)]
        return items if origin is list else tuple(items)
    if origin is dict or hint is dict:
        if not isinstance(value, dict):
            raise HoryonInputError(f"{where}: {key}: expected a mapping, got {value!r}")
        return dict(value)
    if hint is bool:
        if not isinstance(value, bool):
            raise HoryonInputError(f"{where}: {key}: expected true or false, got {value!r}")
        return value
    if hint in (int, float):
        if isinstance(value, str):
            try:  # PyYAML (YAML 1.1) reads "1e-3" as a string
                value = float(value) if any(c in value for c in ".eE") else int(value)
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise HoryonInputError(f"{where}: {key}: expected a number, got {value!r}")
        if hint is int:
            if isinstance(value, float) and not value.is_integer():
                raise HoryonInputError(f"{where}: {key}: expected an integer, got {value!r}")
            return int(value)
        return float(value)
    if hint is str:
        if isinstance(value, os.PathLike):
            return os.fspath(value)
        if isinstance(value, bool) or not isinstance(value, (str, int, float)):
            raise HoryonInputError(f"{where}: {key}: expected a string, got {value!r}")
        return str(value)
    return value


def with_overrides(config: C, overrides: dict[str, Any], what: str) -> C:
    """``config`` with keyword ``overrides`` of its fields (type-checked); an unknown name is an error
    listing the valid ones."""
    if not overrides:
        return config
    return from_dict(type(config), {**to_dict(config), **overrides}, what)
