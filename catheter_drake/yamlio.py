"""Typed, validating YAML loading into dataclasses.

Every model file (catheter, environment, scenario, axes) is loaded through
:func:`load_dataclass`: unknown keys are rejected, every value is checked against the
field's type annotation, and each dataclass may define ``validate(self, where)`` for its
own rules. All failures raise :class:`ConfigError`, whose message names the file, the
field path, the offending value and the rule, e.g.::

    models/catheters/bad.yaml: segments[1].youngs_modulus = -3.0: must be > 0

The loader is plain Python (no Drake), so the numerical core can use it.

Why this module rather than a library: ``pydrake.common.yaml.yaml_load_typed`` (the
design's first choice) also rejects unknown keys, but its errors name neither the file nor
the field path of nested lists (``segments[1]``) nor the rule a value broke, and it needs
Drake in the core; pydantic or dacite would add a dependency whose messages are generic
("value is not a valid float") and would still need every domain rule (a cable inside the
wall, lengths in metres) written by hand. Here each failure says file, field, value and
rule in one line, which is what a user needs to fix a model file, and the rules live beside
the fields in each dataclass's ``validate``.
"""
from __future__ import annotations

import dataclasses
import math
import re
import types
import typing
from pathlib import Path
from typing import Any, Union, get_args, get_origin, get_type_hints

import yaml

__all__ = ["ConfigError", "Where", "load_dataclass", "load_yaml", "from_dict", "check", "check_metres"]


class _Loader(yaml.SafeLoader):
    """SafeLoader with YAML 1.2 floats: PyYAML (YAML 1.1) reads ``2.1e7`` as a string."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
    |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
    |\.[0-9_]+(?:[eE][-+][0-9]+)?
    |[-+]?\.(?:inf|Inf|INF)
    |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."))


def load_yaml(text: str):
    """Parse YAML text (safe, YAML 1.2 floats)."""
    return yaml.load(text, Loader=_Loader)


class ConfigError(ValueError):
    """A model or scenario file (or dict) broke a rule. The message names file, field, value, rule."""

    def __init__(self, source: str, field: str, value: Any, rule: str):
        self.source = source
        self.field = field
        self.value = value
        self.rule = rule
        shown = repr(value)
        if len(shown) > 80:
            shown = shown[:77] + "..."
        loc = f"{source}: {field}" if field else source
        super().__init__(f"{loc} = {shown}: {rule}" if field else f"{loc}: {rule}")


@dataclasses.dataclass(frozen=True)
class Where:
    """Where a value came from: the source file and the dotted field path."""

    source: str
    path: str = ""

    def child(self, name: str | int) -> "Where":
        if isinstance(name, int):
            return Where(self.source, f"{self.path}[{name}]")
        return Where(self.source, f"{self.path}.{name}" if self.path else name)

    def fail(self, value: Any, rule: str) -> "ConfigError":
        return ConfigError(self.source, self.path, value, rule)


def check(cond: bool, where: Where, value: Any, rule: str) -> None:
    """Raise ``ConfigError`` at ``where`` unless ``cond``."""
    if not cond:
        raise where.fail(value, rule)


def _interval(lo: float, hi: float, lo_open: bool, hi_open: bool) -> str:
    return f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"


def check_metres(value: float, where: Where, lo: float, hi: float, *, lo_open: bool = False,
                 hi_open: bool = False, what: str = "") -> None:
    """Plausibility bounds of a length (m): raise ``ConfigError`` at ``where`` unless ``value``
    is in [lo, hi] (open ends with ``lo_open`` / ``hi_open``). The rule says that lengths
    are in metres and, when the value read as millimetres would fit, what it would be in
    metres (the usual mistake: ``150`` for 150 mm)."""
    v = float(value)
    ok = (lo < v if lo_open else lo <= v) and (v < hi if hi_open else v <= hi)
    if ok:
        return
    mm = v * 1e-3
    fits = (lo < mm if lo_open else lo <= mm) and (mm < hi if hi_open else mm <= hi)
    hint = f"; if {v:g} is in mm, write {mm:g}" if fits else ""
    raise where.fail(value, f"{what + ' ' if what else ''}must be in {_interval(lo, hi, lo_open, hi_open)} m "
                            f"(lengths are in metres{hint})")


def _is_optional(tp) -> tuple[bool, Any]:
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(get_args(tp)) == 2:
            return True, args[0]
    return False, tp


def _convert(value: Any, tp, where: Where):
    optional, inner = _is_optional(tp)
    if value is None:
        if optional:
            return None
        raise where.fail(value, "must be given (null is not allowed here)")
    tp = inner
    origin = get_origin(tp)
    if tp is Any:
        return value
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, where)
    if origin is typing.Literal:
        allowed = get_args(tp)
        if value not in allowed:
            raise where.fail(value, f"must be one of {list(allowed)}")
        return value
    if origin in (list, tuple) or tp in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise where.fail(value, "must be a list")
        args = get_args(tp)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise where.fail(value, f"must be a list of {len(args)} items")
            return tuple(_convert(v, a, where.child(i)) for i, (v, a) in enumerate(zip(value, args)))
        item = args[0] if args else Any
        out = [_convert(v, item, where.child(i)) for i, v in enumerate(value)]
        return tuple(out) if origin is tuple else out
    if origin is dict or tp is dict:
        if not isinstance(value, dict):
            raise where.fail(value, "must be a mapping")
        kt, vt = get_args(tp) or (Any, Any)
        return {_convert(k, kt, where.child(str(k))): _convert(v, vt, where.child(str(k)))
                for k, v in value.items()}
    if tp is bool:
        if not isinstance(value, bool):
            raise where.fail(value, "must be true or false")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise where.fail(value, "must be an integer")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise where.fail(value, "must be a number")
        v = float(value)
        if not math.isfinite(v):
            raise where.fail(value, "must be a finite number")
        return v
    if tp is str:
        if not isinstance(value, str):
            raise where.fail(value, "must be a string")
        return value
    raise where.fail(value, f"unsupported field type {tp!r}")  # pragma: no cover - schema bug


def _build(cls, data: Any, where: Where):
    if isinstance(data, cls):
        return data
    if not isinstance(data, dict):
        raise where.fail(data, f"must be a mapping with the fields of {cls.__name__}")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(map(str, data)) - set(fields))
    if unknown:
        raise where.child(unknown[0]).fail(
            data[unknown[0]], f"unknown key in {cls.__name__} (allowed: {', '.join(sorted(fields))})")
    kwargs = {}
    for name, f in fields.items():
        if name in data:
            kwargs[name] = _convert(data[name], hints[name], where.child(name))
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise where.child(name).fail(None, f"required field of {cls.__name__} is missing")
    obj = cls(**kwargs)
    validate = getattr(obj, "validate", None)
    if callable(validate):
        validate(where)
    return obj


def from_dict(cls, data: Any, source: str = "<dict>"):
    """Build dataclass ``cls`` from plain data, validating like :func:`load_dataclass`."""
    return _build(cls, data, Where(source))


def load_dataclass(cls, path: str | Path):
    """Load YAML file ``path`` into dataclass ``cls`` (unknown keys rejected, rules checked)."""
    path = Path(path)
    source = str(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise ConfigError(source, "", None, f"cannot be read ({e.strerror})") from e
    try:
        data = load_yaml(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise ConfigError(source, "", None, f"is not valid YAML{at}: {getattr(e, 'problem', e)}") from e
    if data is None:
        raise ConfigError(source, "", None, "is empty")
    return _build(cls, data, Where(source))
