"""Configuration sections read from the option dataclasses: their keys, types, defaults and tables.

A section is a frozen dataclass, and its keys are its fields, read from the dataclass itself:

* a field of a plain type (``float``, ``int``, ``bool``, ``str``, a ``str`` Enum, ``Path``, a tuple
  of these, or one of these or ``None``) is one key; a TOML or ``--set`` value is converted by the
  field's type (:func:`convert`);
* a field whose type is a dataclass is a nested section: ``[flight.supervisor]`` in TOML,
  ``--set flight.supervisor.key=value``.

A component's options dataclass can be a section as it is (``[prediction]`` is
:class:`~crazympc.estimation.PredictionOptions`). A section that holds several components' options
in one flat table (``[solver]``: the controller's, IPOPT's, the SQP's and FATROP's) is declared with
:func:`section` and one :class:`Part` per component: each part's fields become keys of the section,
and a method named after the part builds that component's options from them. A new field of a
component's options is then a new key, with no edit here.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import math
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import MISSING, dataclass, field, fields
from enum import Enum
from pathlib import Path
from typing import Any

from crazympc.errors import ConfigError


@dataclass(frozen=True)
class Part:
    """One component's options dataclass inside a flat section.

    Attributes:
        cls: The options dataclass (all fields with defaults).
        prefix: Put before each field's name to make its key. The fields of a dataclass nested in
            ``cls`` get its field name and ``_`` as well (``compile.flags`` -> ``compile_flags``).
        keys: Field (dotted for a nested dataclass's: ``compile.enabled``) -> key, where the key is
            not the prefixed field name (names users have written since before the part existed).
        defaults: Key -> the configuration's default, where it differs from the field's (a value as
            TOML would give it, converted by the field's type).
        shared: Keys an earlier part of the section already has, read by this part too (one value
            for both, e.g. the grid's ``N`` and ``h``).
    """

    cls: type
    prefix: str = ""
    keys: Mapping[str, str] = field(default_factory=dict)
    defaults: Mapping[str, Any] = field(default_factory=dict)
    shared: tuple[str, ...] = ()


@dataclass(frozen=True)
class _Layout:
    """How one part's dataclass is filled from its section: field -> key, or -> a nested layout."""

    cls: type
    entries: dict[str, str | _Layout]

    def build(self, value: Callable[[str], Any]) -> Any:
        kwargs = {name: e.build(value) if isinstance(e, _Layout) else value(e) for name, e in self.entries.items()}
        return self.cls(**kwargs)


def section(**parts: Part) -> Callable[[type], type]:
    """Class decorator: a frozen dataclass of the class's own fields and the keys of ``parts``.

    Each part adds its fields as keys (see :class:`Part`) and a method of the part's name that
    returns the part's options built from them (``cfg.solver.sqp()`` -> ``SqpOptions``).

    Raises:
        TypeError: two parts give the same key (give one a prefix or a key), or a part's field has
            no default.
    """

    def wrap(cls: type) -> type:
        annotations = dict(inspect.get_annotations(cls))  # the class's own fields first
        layouts: dict[str, _Layout] = {}
        for name, part in parts.items():
            layouts[name] = _part_layout(cls, part, part.cls, part.prefix, "", annotations)
            _check_part(cls, part, layouts[name])
            setattr(cls, name, _accessor(name, part.cls))
        cls.__annotations__ = annotations
        cls.__parts__ = layouts  # type: ignore[attr-defined]
        return dataclass(frozen=True)(cls)

    return wrap


def _part_layout(target: type, part: Part, cls: type, prefix: str, dotted: str, taken: dict[str, Any]) -> _Layout:
    """The layout of ``cls`` (a part or a dataclass nested in it); adds its keys to ``taken`` (the
    section's annotations: key -> type) and their defaults to ``target``."""
    hints = typing.get_type_hints(cls)
    entries: dict[str, str | _Layout] = {}
    for f in fields(cls):
        if not f.init:
            continue
        path, hint = f"{dotted}{f.name}", hints[f.name]
        if _is_dataclass_type(hint):
            entries[f.name] = _part_layout(target, part, hint, f"{prefix}{f.name}_", f"{path}.", taken)
            continue
        key = part.keys.get(path, f"{prefix}{f.name}")
        entries[f.name] = key
        if key in part.shared:
            if key not in taken:
                raise TypeError(f"{target.__name__}: shared key {key!r} of {part.cls.__name__} is in no earlier part")
            continue
        if key in taken:
            raise TypeError(
                f"{target.__name__}: key {key!r} ({part.cls.__name__}.{path}) is taken; give the part a prefix or a key"
            )
        taken[key] = hint
        setattr(target, key, _field_default(target, part, f, key, hint))
    return _Layout(cls, entries)


def _paths(layout: _Layout, dotted: str = "") -> dict[str, str]:
    """Field path (dotted) -> key of every field of ``layout``."""
    out: dict[str, str] = {}
    for name, e in layout.entries.items():
        out.update(_paths(e, f"{dotted}{name}.") if isinstance(e, _Layout) else {f"{dotted}{name}": e})
    return out


def _check_part(target: type, part: Part, layout: _Layout) -> None:
    """A part names only fields and keys it has (a misspelt default would be silently ignored)."""
    paths = _paths(layout)
    for what, names, known in (
        ("keys", part.keys, paths),
        ("defaults", part.defaults, set(paths.values())),
        ("shared", part.shared, set(paths.values())),
    ):
        unknown = sorted(set(names) - set(known))
        if unknown:
            raise TypeError(f"{target.__name__}: {part.cls.__name__} has no {unknown} for its {what}")


def _field_default(target: type, part: Part, f: dataclasses.Field, key: str, hint: Any) -> Any:
    if key in part.defaults:
        return field(default=convert(part.defaults[key], hint, key))
    if f.default is not MISSING:
        return field(default=f.default)
    if f.default_factory is not MISSING:
        return field(default_factory=f.default_factory)
    raise TypeError(f"{target.__name__}: {part.cls.__name__}.{f.name} has no default")


def _accessor(name: str, cls: type) -> Callable[[Any], Any]:
    def build(self: Any) -> Any:
        return type(self).__parts__[name].build(lambda key: getattr(self, key))

    build.__name__ = build.__qualname__ = name
    build.__doc__ = f"The :class:`{cls.__module__}.{cls.__qualname__}` of this section's keys."
    return build


def check_parts(obj: Any) -> None:
    """Build every component's options of a section made by :func:`section` (nothing for others),
    which runs each component's own validation.

    Raises:
        ConfigError: a component rejects its keys' values.
    """
    for name in getattr(type(obj), "__parts__", {}):
        getattr(obj, name)()


# ---- a section's keys and nested sections ---------------------------------------------------------


def _is_dataclass_type(hint: Any) -> bool:
    return isinstance(hint, type) and dataclasses.is_dataclass(hint)


def keys_of(cls: type) -> dict[str, Any]:
    """The plain keys of a section: name -> type."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in fields(cls) if f.init and not _is_dataclass_type(hints[f.name])}


def subsections_of(cls: type) -> dict[str, type]:
    """The nested sections of a section: name -> dataclass."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in fields(cls) if f.init and _is_dataclass_type(hints[f.name])}


def check_table(cls: type, body: Mapping[str, Any], where: str) -> None:
    """Reject keys ``cls`` does not have, and non-tables for its nested sections.

    Raises:
        ConfigError: naming ``where`` (e.g. ``preset 'fair' [ocp]``), the unknown keys and the allowed ones.
    """
    keys, subs = keys_of(cls), subsections_of(cls)
    unknown = sorted(k for k in body if k not in keys and k not in subs)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}; allowed: {sorted([*keys, *subs])}")
    for name, sub in subs.items():
        if name in body:
            if not isinstance(body[name], Mapping):
                raise ConfigError(f"{where}: {name} is a section ([...{name}]), not a value")
            check_table(sub, body[name], f"{where[:-1]}.{name}]" if where.endswith("]") else f"{where}.{name}")


def merge(into: dict[str, Any], body: Mapping[str, Any], cls: type) -> None:
    """Lay the (checked) table ``body`` over ``into``: later values win, nested sections merge key by key."""
    subs = subsections_of(cls)
    for key, value in body.items():
        if key in subs:
            merge(into.setdefault(key, {}), value, subs[key])
        else:
            into[key] = value


def build(cls: type, values: Mapping[str, Any], where: str, base: Any = None) -> Any:
    """The section ``cls`` from the layered raw ``values`` (converted by each field's type); a nested
    section starts from its default in the enclosing dataclass (``base``: that default).

    Raises:
        ConfigError: a value of the wrong type, or one the dataclass itself rejects.
    """
    hints = typing.get_type_hints(cls)
    kwargs: dict[str, Any] = {}
    for f in fields(cls):
        if not f.init or f.name not in values:
            continue
        hint, key = hints[f.name], f"{where}.{f.name}"
        if _is_dataclass_type(hint):
            kwargs[f.name] = build(hint, values[f.name], key, _default_of(f))
        else:
            kwargs[f.name] = convert(values[f.name], hint, key)
    if base is not None:
        return dataclasses.replace(base, **kwargs)
    return cls(**kwargs)


def _default_of(f: dataclasses.Field) -> Any:
    if f.default is not MISSING:
        return f.default
    if f.default_factory is not MISSING:
        return f.default_factory()
    return None


# ---- values -------------------------------------------------------------------------------------


def convert(value: Any, hint: Any, key: str) -> Any:
    """``value`` (as TOML gives it) as a value of type ``hint``.

    ``None`` or ``"none"`` for an optional type; an Enum's value; an integer for a float; a list for
    a tuple (for a tuple of strings also one string, split on spaces: ``"-O3 -march=native"``).

    Raises:
        ConfigError: naming ``key``, the value and what is allowed.
    """
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if type(None) in args and (value is None or (isinstance(value, str) and value.lower() == "none")):
            return None
        inner = [a for a in args if a is not type(None)]
        return convert(value, inner[0], key)
    if isinstance(hint, type) and issubclass(hint, Enum):
        return enum_value(hint, value, key)
    if origin is tuple:
        return _convert_tuple(value, args, key)
    if hint in _SCALARS:
        return _SCALARS[hint](value, key)
    raise ConfigError(f"{key}: unsupported type {hint!r}")  # pragma: no cover


def enum_value(cls: type[Enum], value: Any, key: str) -> Any:
    """``cls(value)``, or a :class:`ConfigError` naming ``key``, the value and the allowed values."""
    try:
        return cls(value)
    except ValueError:
        raise ConfigError(f"{key} must be one of {[m.value for m in cls]}, got {value!r}") from None


def _convert_tuple(value: Any, args: tuple[Any, ...], key: str) -> tuple[Any, ...]:
    homogeneous = len(args) == 2 and args[1] is Ellipsis
    if homogeneous and args[0] is str and isinstance(value, str):
        value = value.split()
    if not isinstance(value, (list, tuple)):
        what = "strings" if homogeneous and args[0] is str else "numbers"
        raise ConfigError(f"{key} must be a list of {what}, got {value!r}")
    if homogeneous:
        return tuple(convert(v, args[0], f"{key}[{i}]") for i, v in enumerate(value))
    if len(value) != len(args):
        raise ConfigError(f"{key} must have {len(args)} entries, got {len(value)}: {list(value)}")
    return tuple(convert(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True)))


def _bool(value: Any, key: str) -> bool:
    if not isinstance(value, bool):
        raise ConfigError(f"{key} must be true or false, got {value!r}")
    return value


def _int(value: Any, key: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{key} must be an integer, got {value!r}")
    return value


def _float(value: Any, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{key} must be a finite number, got {value!r}")
    return float(value)


def _str(value: Any, key: str) -> str:
    if not isinstance(value, str):
        raise ConfigError(f"{key} must be a string, got {value!r}")
    return value


def _path(value: Any, key: str) -> Path:
    if not isinstance(value, (str, Path)):
        raise ConfigError(f"{key} must be a path (a string), got {value!r}")
    return Path(value)


_SCALARS: dict[Any, Callable[[Any, str], Any]] = {bool: _bool, int: _int, float: _float, str: _str, Path: _path}


# ---- back to TOML -------------------------------------------------------------------------------


def to_toml(tables: Mapping[str, Any], prefix: str = "") -> str:
    """TOML text of JSON-ready section tables (``RunConfig.to_dict()``'s): read back by
    :func:`~crazympc.config.load_config` (``--config``) to the same values; ``None`` is written
    ``"none"``, nested sections as ``[section.sub]``."""
    out: list[str] = []
    for name, body in tables.items():
        if not isinstance(body, Mapping):
            continue
        plain = [f"{key} = {_toml_value(value)}" for key, value in body.items() if not isinstance(value, Mapping)]
        out.append("\n".join([f"[{prefix}{name}]", *plain]))
        nested = to_toml({k: v for k, v in body.items() if isinstance(v, Mapping)}, f"{prefix}{name}.")
        if nested:
            out.append(nested)
    return "\n\n".join(out)


def _toml_value(value: Any) -> str:
    if value is None:
        return '"none"'
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return json.dumps(str(value))
