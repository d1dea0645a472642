"""Typed, validated settings: the one loader of conversion profiles, model/training configs and
site presets.

A settings schema is a tree of dataclasses. Each field carries its type, its default and, next
to the default, its range: ``voxel_size: float = bounded(1.0, gt=0)  # m``. A bound is a number
or another field's key path from the tree's top, optionally scaled (``gt="lidar.min_range"``,
``ge="0.5 * heightmap.size_m"``). A string enum is a ``Literal`` field
(``fusion: Literal["poe", "concat"] = "poe"``), not an if-chain.

``build(cls, raw, source)`` turns a mapping (a YAML file as PyYAML reads it, a preset, a
``config.json``) into the dataclass tree:

- each value is converted to its field's type: the string ``"1e-3"`` (PyYAML 1.1 reads that
  number as a string) becomes a float, ``64.0`` an integer, ``'no'`` false; a tuple of names
  may be one comma-separated string (``lidar,camera``); a null section is an empty one;
- a key that is no field is an error naming the closest field (difflib), a missing field takes
  its default (a field without one is required);
- then every bound and every ``Literal`` of the tree is checked (``check``).

``apply_overrides(obj, {"key.path": value})`` sets fields of a built tree (``--set``, a config
file's keys): the tree is turned back into plain data, each key path set there (a mapping
merges into the mapping at its path), and the result built again, so an override meets the same
conversion and checks as a file. ``parse_assignments(["key.path=value"])`` reads ``--set``
items, each value parsed as a YAML scalar, as it would be in a file.

Every error is one ``SettingsError`` (a ``forestdata.errors.InputError``: one line, exit
status 2) naming the file, the key path and the value::

    robot.yaml: odometry.voxel_size: must be > 0, got -1.0
    robot.yaml: unknown key 'heightmap.cell' (did you mean 'heightmap.cells'?)
    --set: model.fusion: expected one of poe, concat, got 'pooe' (did you mean 'poe'?)

A schema's own rules across fields (a unit quaternion, known terrain names) raise ``Invalid``
inside ``reported(source)``, which turns it into the same error. A module may pass its own
``SettingsError`` subclass (``ProfileError``) as ``error``.

Why a small helper of our own and not pydantic: the schemas stay plain (frozen) dataclasses that
the stages, ``dataclasses.replace``, ``asdict`` and ``episode.json`` already use; bounds may
name other fields of the tree (``max_range > lidar.min_range``), which pydantic expresses only
as hand-written model validators; pydantic's messages do not suggest the closest name; and the
type conversion here is exactly the one the shipped profiles were validated with, so every
shipped file loads to the same values. The whole loader is this module (no new dependency).
"""

from __future__ import annotations

import difflib
import json
import math
import operator
import re
import types
import typing
from collections.abc import Iterable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import MISSING, field, fields, is_dataclass
from typing import Any, Literal, TypeVar

import yaml

from forestdata.errors import InputError, UnknownNameError

T = TypeVar("T")


class SettingsError(InputError):
    """A settings file, preset or override that does not fit its schema: the message names the
    file (or ``--set``), the key path and the value."""


class UnknownKeyError(SettingsError, UnknownNameError):
    """A key that is no field of the schema (also a ``KeyError``), with the closest field."""


class Invalid(Exception):
    """A value that does not fit, at key path ``path`` (``None``: the message names it); raised
    inside ``reported``, which turns it into a ``SettingsError`` naming the file."""

    def __init__(self, path: str | None, msg: str, unknown: bool = False) -> None:
        super().__init__(msg)
        self.path, self.msg, self.unknown = path, msg, unknown


@contextmanager
def reported(source: str, error: type[SettingsError] = SettingsError) -> Iterator[None]:
    """Turn an ``Invalid`` raised inside into ``error("SOURCE: KEY.PATH: message")``; with the
    default ``error``, an unknown key is an ``UnknownKeyError``."""
    try:
        yield
    except Invalid as e:
        where = f"{e.path}: " if e.path else ""
        cls = UnknownKeyError if e.unknown and error is SettingsError else error
        raise cls(f"{source}: {where}{e.msg}") from None


# --- declaring fields ---------------------------------------------------------------------------

#: The comparisons a field's bounds may name (``bounded``), with the sign an error shows.
BOUND_OPS = {
    "gt": (operator.gt, ">"),
    "ge": (operator.ge, ">="),
    "lt": (operator.lt, "<"),
    "le": (operator.le, "<="),
}


def bounded(default: Any, **bounds: float | str) -> Any:
    """A field with ``default`` whose value must satisfy ``bounds`` (``gt``, ``ge``, ``lt``,
    ``le``): each a number, or another field's key path from the tree's top, optionally scaled
    (``"lidar.min_range"``, ``"2 * heightmap.map_radius_m"``). Checked by ``check``."""
    unknown = set(bounds) - set(BOUND_OPS)
    if unknown:
        raise TypeError(f"unknown bound(s) {sorted(unknown)}; known: {', '.join(BOUND_OPS)}")
    return field(default=default, metadata={"bounds": bounds})


# --- names and hints ----------------------------------------------------------------------------


def key_path(path: str, key: Any) -> str:
    """``path.key`` (``key`` alone at the top)."""
    return f"{path}.{key}" if path else str(key)


def hint(name: Any, known: Iterable[Any], prefix: str = "") -> str:
    """``did you mean 'X'?`` with the closest known name (difflib), else the known names."""
    known = [str(k) for k in known]
    close = difflib.get_close_matches(str(name), known, n=1)
    return (
        f"did you mean '{key_path(prefix, close[0])}'?" if close else f"known: {', '.join(known)}"
    )


def check_names(names: Iterable[Any], known: Iterable[str], what: str, path: str) -> None:
    """Each of ``names`` is one of ``known``: else ``Invalid`` naming the unknown one, the key
    path it is under and the closest known name (``unknown modality 'lidr' in
    'model.modalities' (did you mean 'lidar'?)``)."""
    known = list(known)
    for name in names:
        if name not in known:
            raise Invalid(None, f"unknown {what} {name!r} in '{path}' ({hint(name, known)})")


# --- converting values --------------------------------------------------------------------------

_BOOLS = {"true": True, "false": False, "yes": True, "no": False, "on": True, "off": False}


def _scalar(tp: type, value: Any, path: str) -> Any:
    """``value`` as a bool, int, float or str; ``Invalid`` when it is not one."""
    if tp is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.strip().lower() in _BOOLS:
            return _BOOLS[value.strip().lower()]
        raise Invalid(path, f"expected true or false, got {value!r}")
    if tp is str:
        if isinstance(value, str):
            return value
        if isinstance(value, int | float) and not isinstance(value, bool):
            return str(value)
        raise Invalid(path, f"expected a string, got {value!r}")
    number = None if isinstance(value, bool) else value
    if isinstance(number, str):
        try:
            number = float(number)
        except ValueError:
            number = None
    if tp is int:
        if isinstance(number, int):
            return number
        if isinstance(number, float) and number.is_integer():
            return int(number)
        raise Invalid(path, f"expected an integer, got {value!r}")
    if isinstance(number, int | float) and not math.isnan(number):
        return float(number)
    raise Invalid(path, f"expected a number, got {value!r}")


def _literal(args: tuple, value: Any, path: str) -> Any:
    """``value`` if it is one of the ``Literal`` choices ``args``, else ``Invalid``."""
    if value in args:
        return value
    choices = ", ".join(str(a) for a in args)
    close = difflib.get_close_matches(str(value), [str(a) for a in args], n=1)
    tip = f" (did you mean '{close[0]}'?)" if close else ""
    raise Invalid(path, f"expected one of {choices}, got {value!r}{tip}")


def convert(tp: Any, value: Any, path: str) -> Any:
    """``value`` (as YAML or JSON read it) converted to the type ``tp`` of the field at key path
    ``path``: a dataclass, ``X | None``, ``Literal``, ``list``, ``tuple``, ``dict`` or a
    scalar. ``Invalid`` when it does not fit."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if is_dataclass(tp):
        return to_dataclass(tp, value, path)
    if origin in (typing.Union, types.UnionType):  # X | None
        if value is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return convert(inner, value, path)
    if origin is Literal:
        return _literal(args, value, path)
    if origin is tuple:
        variadic = len(args) == 2 and args[1] is Ellipsis
        if variadic and isinstance(value, str):  # "a,b,c"
            value = [v.strip() for v in value.split(",") if v.strip()]
        if not isinstance(value, list | tuple):
            raise Invalid(path, f"expected a list, got {value!r}")
        if not variadic and len(value) != len(args):
            raise Invalid(path, f"expected a list of {len(args)}, got {value!r}")
        item_types = [args[0]] * len(value) if variadic else args
        return tuple(
            convert(t, v, f"{path}[{i}]")
            for i, (t, v) in enumerate(zip(item_types, value, strict=True))
        )
    if origin is list:
        if not isinstance(value, list | tuple):
            raise Invalid(path, f"expected a list, got {value!r}")
        return [convert(args[0], v, f"{path}[{i}]") for i, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, dict):
            raise Invalid(path, f"expected a mapping, got {value!r}")
        return {str(k): convert(args[1], v, key_path(path, k)) for k, v in value.items()}
    return _scalar(tp, value, path)


def yaml_keys(cls: type) -> list[str]:
    """The fields of ``cls`` a file may set (all but those with metadata ``yaml: False``)."""
    return [f.name for f in fields(cls) if f.metadata.get("yaml", True)]


def to_dataclass(cls: type[T], raw: Any, path: str = "", given: Mapping | None = None) -> T:
    """A ``cls`` from the mapping ``raw``: each key converted to its field's type, unknown keys
    rejected, missing ones at their defaults; ``given`` fields are set as they are (not keys of
    ``raw``). A null section is an empty one. ``Invalid`` when it does not fit."""
    raw = {} if raw is None else raw
    if not isinstance(raw, dict):
        raise Invalid(path or None, f"expected a mapping, got {raw!r}")
    given = dict(given or {})
    hints = typing.get_type_hints(cls)
    keys = [k for k in yaml_keys(cls) if k not in given]
    values = dict(given)
    for key, value in raw.items():
        if key not in keys:
            msg = f"unknown key '{key_path(path, key)}' ({hint(key, keys, path)})"
            raise Invalid(None, msg, unknown=True)
        values[key] = convert(hints[key], value, key_path(path, key))
    for f in fields(cls):
        if f.name not in values and f.default is MISSING and f.default_factory is MISSING:
            raise Invalid(key_path(path, f.name), "missing (required)")
    return cls(**values)


# --- checking values ----------------------------------------------------------------------------

_BOUND_PATH = re.compile(r"(?:(?P<scale>[0-9.]+) \* )?(?P<path>[a-z_][a-z0-9_.]*)")


def bound_value(root: Any, bound: float | str) -> tuple[float, str]:
    """A bound's value in the tree ``root`` and how an error names it (``lidar.min_range = 1``)."""
    if not isinstance(bound, str):
        return bound, f"{bound:g}"
    m = _BOUND_PATH.fullmatch(bound)
    if m is None:
        raise TypeError(f"bound {bound!r}: expected a number or '[k * ]key.path'")
    value: Any = root
    for part in m["path"].split("."):
        value = getattr(value, part)
    value *= float(m["scale"] or 1.0)
    return value, f"{bound} = {value:g}"


def check(obj: Any, root: Any = None, path: str = "") -> None:
    """Each ``bounded`` field of the dataclass ``obj`` and of its dataclass fields against its
    bounds (key paths resolved from ``root``, default ``obj``), and each ``Literal`` field's
    value among its choices (a field set in code since the build): ``Invalid`` otherwise."""
    root = obj if root is None else root
    hints = typing.get_type_hints(type(obj))
    for f in fields(obj):
        value, key = getattr(obj, f.name), key_path(path, f.name)
        if is_dataclass(value):
            check(value, root, key)
        if typing.get_origin(hints[f.name]) is Literal:
            _literal(typing.get_args(hints[f.name]), value, key)
        for op, bound in f.metadata.get("bounds", {}).items():
            if value is None:  # an optional field left unset (``X | None``)
                break
            compare, sign = BOUND_OPS[op]
            limit, text = bound_value(root, bound)
            if not compare(value, limit):
                raise Invalid(key, f"must be {sign} {text}, got {value!r}")


def build(
    cls: type[T],
    raw: Any,
    source: str,
    path: str = "",
    given: Mapping | None = None,
    error: type[SettingsError] = SettingsError,
) -> T:
    """A checked ``cls`` tree from the mapping ``raw`` (``to_dataclass``, then ``check``);
    ``source`` names the file (or ``--set``) in errors, ``path`` is the key path of ``raw``."""
    with reported(source, error):
        obj = to_dataclass(cls, raw, path, given)
        check(obj, path=path)
    return obj


# --- files and overrides ------------------------------------------------------------------------


def load_mapping(
    text: str, source: str, error: type[SettingsError] = SettingsError, is_json: bool = False
) -> dict[str, Any]:
    """The mapping a YAML (or, with ``is_json``, JSON) text holds; an empty text is ``{}``."""
    try:
        data = json.loads(text) if is_json else yaml.safe_load(text)
    except (yaml.YAMLError, json.JSONDecodeError) as e:
        raise error(f"{source}: not valid {'JSON' if is_json else 'YAML'}: {e}") from e
    data = {} if data is None else data
    if not isinstance(data, dict):
        raise error(f"{source}: expected a mapping at the top level, got {data!r}")
    return data


def parse_scalar(text: str) -> Any:
    """A ``--set`` value as a YAML scalar (``3e-4`` stays a string until its field converts
    it, ``false`` is false, ``[a, b]`` a list, ``{lidar: 2}`` a mapping); YAML that does not
    parse is the text itself."""
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def parse_assignments(items: Iterable[str] | None) -> dict[str, Any]:
    """``["model.belief_size=64", "steps=10"]`` -> ``{"model.belief_size": 64, "steps": 10}``,
    each value a YAML scalar (``parse_scalar``)."""
    out: dict[str, Any] = {}
    for item in items or []:
        if "=" not in item:
            raise SettingsError(f"--set: override {item!r} must be key=value")
        key, value = item.split("=", 1)
        out[key.strip()] = parse_scalar(value.strip())
    return out


def plain(obj: Any) -> Any:
    """A built tree as plain data that ``build`` reads back to it (its file keys only)."""
    if is_dataclass(obj):
        return {k: plain(getattr(obj, k)) for k in yaml_keys(type(obj))}
    if isinstance(obj, dict):
        return {k: plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [plain(v) for v in obj]
    return obj


def _merge(old: Any, new: Any) -> Any:
    """``new``, with a mapping merged key by key into the mapping ``old``."""
    if isinstance(old, dict) and isinstance(new, dict):
        return {**old, **{k: _merge(old.get(k), v) for k, v in new.items()}}
    return new


def apply_overrides(
    obj: T, overrides: Mapping[str, Any], source: str, error: type[SettingsError] = SettingsError
) -> T:
    """A new tree: ``obj`` with each ``key.path`` of ``overrides`` set to its value (a mapping
    merges into the mapping at that path), built and checked again; ``source`` names where the
    overrides come from (``--set``, a file) in errors."""
    raw = plain(obj)
    with reported(source, error):
        for key, value in overrides.items():
            *parents, last = key.split(".")
            node = raw
            for i, part in enumerate(parents):
                node = node.setdefault(part, {})
                if not isinstance(node, dict):
                    where = ".".join(parents[: i + 1])
                    raise Invalid(where, f"not a section, so '{key}' cannot be set")
            node[last] = _merge(node.get(last), value)
    keep = {f.name: getattr(obj, f.name) for f in fields(obj) if f.name not in yaml_keys(type(obj))}
    return build(type(obj), raw, source, given=keep, error=error)
