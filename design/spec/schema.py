"""A small declarative schema for frozen dataclasses read from YAML.

The spec is a tree of ``@dataclass(frozen=True, kw_only=True, slots=True)``
classes; every field declares its constraints with :func:`number`,
:func:`integer`, :func:`text`, :func:`flag`, :func:`vector`, :func:`section`,
:func:`sections` or :func:`variant`.  :func:`build` walks a mapping (from
``yaml.safe_load``) into that tree and collects *every* problem it meets
(dotted path, value received, what was expected) instead of stopping at the
first, so a user fixes a spec in one pass.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import MISSING, fields, is_dataclass
from typing import Any

from design.errors import Problem

__all__ = [
    "INVALID",
    "Collector",
    "build",
    "flag",
    "integer",
    "number",
    "section",
    "sections",
    "text",
    "to_mapping",
    "variant",
    "vector",
]


class _Invalid:
    """Marker for a value that failed to parse (its problems are recorded)."""

    def __repr__(self) -> str:
        return "<invalid>"


INVALID: Any = _Invalid()
_ABSENT = "<missing>"


class Collector:
    """Accumulates :class:`~design.errors.Problem` records."""

    def __init__(self) -> None:
        self.problems: list[Problem] = []
        self.structural = 0  # problems that leave a value unusable

    def add(self, path: str, received: Any, expected: str, *, semantic: bool = False) -> None:
        """Record a problem; ``semantic`` ones leave the value built (and checkable)."""
        shown = received if isinstance(received, str) and received == _ABSENT else _show(received)
        self.problems.append(Problem(path or "<top level>", shown, expected))
        if not semantic:
            self.structural += 1


class _Semantic:
    """A view of a :class:`Collector` whose problems do not invalidate values."""

    def __init__(self, out: Collector) -> None:
        self._out = out

    def add(self, path: str, received: Any, expected: str) -> None:
        self._out.add(path, received, expected, semantic=True)


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _field(kind: str, default: Any, **meta: Any) -> Any:
    meta["kind"] = kind
    if default is MISSING:
        return dataclasses.field(metadata=meta)
    if isinstance(default, (list, dict)):
        raise TypeError("use tuples or None for defaults")
    return dataclasses.field(default=default, metadata=meta)


def number(
    *,
    unit: str = "",
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    default: Any = MISSING,
    doc: str = "",
) -> Any:
    """A finite real number with optional bounds; ``unit`` is shown in messages."""
    return _field("number", default, unit=unit, gt=gt, ge=ge, lt=lt, le=le, doc=doc)


def integer(
    *, ge: int | None = None, le: int | None = None, default: Any = MISSING, doc: str = ""
) -> Any:
    """An integer (booleans are refused) with optional bounds."""
    return _field("integer", default, ge=ge, le=le, doc=doc)


def text(
    *,
    choices: tuple[str, ...] | None = None,
    allow_empty: bool = False,
    default: Any = MISSING,
    doc: str = "",
) -> Any:
    """A string, optionally one of ``choices``; empty only if ``allow_empty``."""
    return _field("text", default, choices=choices, allow_empty=allow_empty, doc=doc)


def flag(*, default: Any = MISSING, doc: str = "") -> Any:
    """A boolean (``true``/``false``; numbers are refused)."""
    return _field("flag", default, doc=doc)


def vector(
    *,
    unit: str = "",
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    length: int | None = None,
    min_length: int = 1,
    default: Any = MISSING,
    doc: str = "",
) -> Any:
    """A list of finite numbers, each within the bounds; becomes a tuple."""
    return _field(
        "vector",
        default,
        unit=unit,
        gt=gt,
        ge=ge,
        lt=lt,
        le=le,
        length=length,
        min_length=min_length,
        doc=doc,
    )


def section(cls: type, *, default: Any = MISSING, doc: str = "") -> Any:
    """A nested mapping parsed into dataclass ``cls``."""
    return _field("section", default, cls=cls, doc=doc)


def sections(cls: type, *, min_length: int = 0, default: Any = MISSING, doc: str = "") -> Any:
    """A list of mappings, each parsed into ``cls``; becomes a tuple."""
    return _field("sections", default, cls=cls, min_length=min_length, doc=doc)


def variant(
    choices: Mapping[str, type],
    *,
    many: bool = False,
    min_length: int = 0,
    default: Any = MISSING,
    doc: str = "",
) -> Any:
    """A mapping whose ``kind`` key selects the dataclass (a list of them if ``many``)."""
    return _field(
        "variant", default, choices=dict(choices), many=many, min_length=min_length, doc=doc
    )


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def _bounds_text(meta: Mapping[str, Any]) -> str:
    parts = []
    for key, symbol in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<=")):
        if meta.get(key) is not None:
            parts.append(f"{symbol} {meta[key]:g}")
    text_ = " and ".join(parts)
    unit = meta.get("unit")
    if unit:
        text_ = f"{text_} {unit}".strip() if text_ else f"in {unit}"
    return text_


def describe(meta: Mapping[str, Any]) -> str:
    """Human description of what a field accepts, used in messages."""
    kind = meta["kind"]
    if kind == "number":
        b = _bounds_text(meta)
        return f"a finite number {b}".rstrip()
    if kind == "integer":
        b = _bounds_text(meta)
        return f"an integer {b}".rstrip()
    if kind == "text":
        if meta.get("choices"):
            return "one of " + ", ".join(repr(c) for c in meta["choices"])
        return "a string"
    if kind == "flag":
        return "true or false"
    if kind == "vector":
        n = meta.get("length")
        size = f"{n} " if n else ""
        b = _bounds_text(meta)
        return f"a list of {size}finite numbers {b}".rstrip()
    if kind == "section":
        return "a mapping with keys " + ", ".join(f.name for f in fields(meta["cls"]))
    if kind == "sections":
        return "a list of mappings with keys " + ", ".join(f.name for f in fields(meta["cls"]))
    if kind == "variant":
        kinds = ", ".join(repr(k) for k in meta["choices"])
        return f"a mapping with 'kind' one of {kinds}" + (" (a list of them)" if meta["many"] else "")
    raise AssertionError(kind)


def _check_number(value: Any, path: str, meta: Mapping[str, Any], out: Collector) -> Any:
    expected = describe({**meta, "kind": "number"})
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        out.add(path, value, expected)
        return INVALID
    try:
        value = float(value)
    except OverflowError:
        out.add(path, value, expected)
        return INVALID
    if not math.isfinite(value):
        out.add(path, value, expected)
        return INVALID
    bad = (
        (meta.get("gt") is not None and not value > meta["gt"])
        or (meta.get("ge") is not None and not value >= meta["ge"])
        or (meta.get("lt") is not None and not value < meta["lt"])
        or (meta.get("le") is not None and not value <= meta["le"])
    )
    if bad:
        out.add(path, value, expected)
        return INVALID
    return value


def _parse(value: Any, path: str, meta: Mapping[str, Any], out: Collector) -> Any:
    kind = meta["kind"]
    if kind == "number":
        return _check_number(value, path, meta, out)
    if kind == "integer":
        if isinstance(value, bool) or not isinstance(value, int):
            out.add(path, value, describe(meta))
            return INVALID
        if (meta.get("ge") is not None and value < meta["ge"]) or (
            meta.get("le") is not None and value > meta["le"]
        ):
            out.add(path, value, describe(meta))
            return INVALID
        return value
    if kind == "text":
        if not isinstance(value, str) or (not value.strip() and not meta.get("allow_empty")):
            out.add(path, value, describe(meta) if meta.get("choices") else "a non-empty string")
            return INVALID
        if meta.get("choices") and value not in meta["choices"]:
            out.add(path, value, describe(meta))
            return INVALID
        return value
    if kind == "flag":
        if not isinstance(value, bool):
            out.add(path, value, describe(meta))
            return INVALID
        return value
    if kind == "vector":
        if not isinstance(value, (list, tuple)):
            out.add(path, value, describe(meta))
            return INVALID
        n = meta.get("length")
        if (n is not None and len(value) != n) or len(value) < meta.get("min_length", 1):
            out.add(path, value, describe(meta))
            return INVALID
        items = [_check_number(v, f"{path}[{i}]", meta, out) for i, v in enumerate(value)]
        return INVALID if any(i is INVALID for i in items) else tuple(items)
    if kind == "section":
        return build(meta["cls"], value, path, out)
    if kind == "sections":
        if not isinstance(value, (list, tuple)) or len(value) < meta.get("min_length", 0):
            need = meta.get("min_length", 0)
            extra = f" (at least {need})" if need else ""
            out.add(path, value, describe(meta) + extra)
            return INVALID
        items = [build(meta["cls"], v, f"{path}[{i}]", out) for i, v in enumerate(value)]
        return INVALID if any(i is INVALID for i in items) else tuple(items)
    if kind == "variant":
        if meta["many"]:
            if not isinstance(value, (list, tuple)) or len(value) < meta.get("min_length", 0):
                out.add(path, value, describe(meta))
                return INVALID
            items = [_variant_one(v, f"{path}[{i}]", meta, out) for i, v in enumerate(value)]
            return INVALID if any(i is INVALID for i in items) else tuple(items)
        return _variant_one(value, path, meta, out)
    raise AssertionError(kind)


def _variant_one(value: Any, path: str, meta: Mapping[str, Any], out: Collector) -> Any:
    choices: dict[str, type] = meta["choices"]
    if not isinstance(value, Mapping):
        out.add(path, value, describe({**meta, "many": False}))
        return INVALID
    kind = value.get("kind", _ABSENT)
    if not isinstance(kind, str) or kind not in choices:
        out.add(_join(path, "kind"), kind, "one of " + ", ".join(repr(k) for k in choices))
        return INVALID
    return build(choices[kind], value, path, out)


def build(cls: type, data: Any, path: str, out: Collector) -> Any:
    """Parse ``data`` into dataclass ``cls``; return :data:`INVALID` on any problem.

    Unknown keys, missing required keys and every value problem below this
    level are recorded in ``out``.  A class may define ``check(self, path,
    out)`` for rules that involve several of its own fields.
    """
    if not isinstance(data, Mapping):
        out.add(path, data, describe({"kind": "section", "cls": cls}))
        return INVALID
    known = {f.name: f for f in fields(cls)}
    for key in data:
        if key not in known:
            out.add(
                _join(path, str(key)),
                data[key],
                f"no such field here; allowed: {', '.join(known)}",
            )
    kwargs: dict[str, Any] = {}
    failed = out.structural
    for name, f in known.items():
        sub = _join(path, name)
        if name not in data:
            if f.default is not MISSING:
                kwargs[name] = f.default
            else:
                out.add(sub, _ABSENT, "a required field: " + describe(f.metadata))
            continue
        value = data[name]
        if value is None and f.default is None:
            kwargs[name] = None
            continue
        kwargs[name] = _parse(value, sub, f.metadata, out)
    if out.structural > failed:
        return INVALID
    obj = cls(**kwargs)
    check = getattr(obj, "check", None)
    if check is not None:
        # Rules local to one section run as soon as it is built, so they are
        # reported together with structural problems elsewhere in the spec.
        check(path, _Semantic(out))
    return obj


def to_mapping(obj: Any) -> Any:
    """Canonical plain-data form of a spec tree (tuples become lists)."""
    if is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_mapping(getattr(obj, f.name)) for f in fields(obj)}
    if isinstance(obj, (tuple, list)):
        return [to_mapping(v) for v in obj]
    return obj


def field_docs(cls: type) -> list[tuple[str, str, str]]:
    """``(name, accepted values, doc)`` rows for documenting a section."""
    return [(f.name, describe(f.metadata), f.metadata.get("doc", "")) for f in fields(cls)]
