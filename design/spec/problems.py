"""Pydantic's validation errors as the spec's problems: dotted path, value found, what was expected.

A pydantic error locates its problem by a tuple such as
``('simulation', 'scenarios', 0, 'faults', 1, 'step', 'joint')`` (the tag of
a discriminated union included).  :func:`problems_from` walks that location
through the spec's classes to the field it names, writes the path as a user
reads it (``simulation.scenarios[0].faults[1].joint``) and says what the
field accepts in the words of its :class:`~design.spec.fields.Accepts`
record, so every message reads alike whatever pydantic's error type was.
"""

from __future__ import annotations

import reprlib
import types
import typing
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

from pydantic import BaseModel, ValidationError

from design.errors import Problem
from design.spec.fields import RULE_ERROR, Accepts, RuleProblem, accepted_text

__all__ = ["MAX_PROBLEMS", "MISSING", "capped", "join_path", "problems_from", "show"]

MISSING = "<missing>"
MAX_PROBLEMS = 50  # a message a person reads; past this, the rest are counted
_SHOWN = 80
_REPR = reprlib.Repr()
_REPR.maxlevel = 3
_REPR.maxtuple = _REPR.maxlist = _REPR.maxdict = _REPR.maxset = _REPR.maxfrozenset = 8
_REPR.maxdeque = _REPR.maxarray = 8
_REPR.maxstring = _REPR.maxother = _SHOWN
_REPR.maxlong = 40


def show(value: Any) -> str:
    """``repr`` of a value found in a document, cut to a readable length.

    The ``repr`` is built with bounds on depth and length, so a huge value (an
    alias bomb, a list of a million entries) costs no more than a small one.
    """
    text = _REPR.repr(value)
    return text if len(text) <= _SHOWN else text[: _SHOWN - 3] + "..."


def join_path(base: str, tail: str) -> str:
    """``base`` and a relative ``tail`` (``name``, ``[i]``, ``name[i].x``) as one dotted path."""
    if not tail:
        return base
    if not base or tail.startswith("["):
        return base + tail
    return f"{base}.{tail}"


@dataclass
class _Node:
    """The type found at a location, with the metadata of the field that declared it."""

    annotation: Any
    metadata: list[Any] = field(default_factory=list)

    @property
    def accepts(self) -> Accepts | None:
        return next((m for m in self.metadata if isinstance(m, Accepts)), None)


def _unwrap(node: _Node) -> _Node:
    """Strip ``Annotated`` (keeping its metadata) and ``X | None``."""
    tp, meta = node.annotation, list(node.metadata)
    while True:
        if typing.get_origin(tp) is typing.Annotated:
            tp, *extra = typing.get_args(tp)
            meta += extra
            continue
        args = typing.get_args(tp)
        if _is_union(tp) and type(None) in args and len(args) == 2:
            tp = next(a for a in args if a is not type(None))
            continue
        return _Node(tp, meta)


def _is_union(tp: Any) -> bool:
    return typing.get_origin(tp) in (typing.Union, types.UnionType)


def _is_model(tp: Any) -> bool:
    return isinstance(tp, type) and issubclass(tp, BaseModel)


def _variants(tp: Any) -> dict[str, type[BaseModel]]:
    """``kind`` tag -> class of a discriminated union (empty if ``tp`` is none)."""
    if not _is_union(tp):
        return {}
    out: dict[str, type[BaseModel]] = {}
    for member in typing.get_args(tp):
        member = _unwrap(_Node(member)).annotation
        if not _is_model(member) or "kind" not in member.model_fields:
            return {}
        kind = _unwrap(_Node(member.model_fields["kind"].annotation)).annotation
        for tag in typing.get_args(kind):
            out[tag] = member
    return out


def _item(tp: Any) -> _Node | None:
    """The item type of ``tuple[X, ...]``."""
    if typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return _Node(args[0])
    return None


def _keys(model: type[BaseModel]) -> str:
    return ", ".join(model.model_fields)


def describe_type(node: _Node) -> str:
    """What the field at ``node`` accepts, in words."""
    node = _unwrap(node)
    if node.accepts is not None:
        return accepted_text(node.accepts)
    tp = node.annotation
    if _is_model(tp):
        return "a mapping with keys " + _keys(tp)
    kinds = _variants(tp)
    if kinds:
        return "a mapping with 'kind' one of " + ", ".join(repr(k) for k in kinds)
    item = _item(tp)
    if item is not None:
        inner = _unwrap(item).annotation
        if _is_model(inner):
            return "a list of mappings with keys " + _keys(inner)
        kinds = _variants(inner)
        if kinds:
            one = ", ".join(repr(k) for k in kinds)
            return f"a mapping with 'kind' one of {one} (a list of them)"
    return f"a value of type {getattr(tp, '__name__', tp)}"


def _locate(
    root: type[BaseModel], loc: Sequence[str | int]
) -> tuple[str, _Node, type[BaseModel] | None]:
    """Dotted path, the node at ``loc``, and (for an unknown key) the section it is in."""
    path = ""
    node = _Node(root)
    for part in loc:
        current = _unwrap(node)
        tp = current.annotation
        if _is_model(tp):
            if part not in tp.model_fields:
                return join_path(path, str(part)), current, tp
            info = tp.model_fields[str(part)]
            node = _Node(info.annotation, list(info.metadata))
            path = join_path(path, str(part))
        elif isinstance(part, int) and _item(tp) is not None:
            node = _item(tp)  # type: ignore[assignment]
            if current.accepts is not None and current.accepts.kind == "vector":
                # An item of a vector accepts what the vector says of each number.
                node.metadata.append(replace(current.accepts, kind="number"))
            path += f"[{part}]"
        elif _variants(tp) and part in _variants(tp):
            node = _Node(_variants(tp)[str(part)])  # the tag is not part of the user's path
        else:
            path = join_path(path, f"[{part}]" if isinstance(part, int) else str(part))
    return path, node, None


def _length_bounds(node: _Node) -> tuple[int | None, int | None]:
    lo = hi = None
    for m in _unwrap(node).metadata:
        lo = getattr(m, "min_length", None) if getattr(m, "min_length", None) is not None else lo
        hi = getattr(m, "max_length", None) if getattr(m, "max_length", None) is not None else hi
    return lo, hi


def _length_ok(node: _Node, value: Any) -> bool:
    """Whether a list's length meets its field's bounds (pydantic counts only valid items)."""
    lo, hi = _length_bounds(node)
    try:
        n = len(value)
    except TypeError:
        return False
    return (lo is None or n >= lo) and (hi is None or n <= hi)


def problems_from(error: ValidationError, root: type[BaseModel]) -> list[Problem]:
    """Every problem of a validation error of ``root``, in document terms."""
    found: list[Problem] = []
    for e in error.errors(include_url=False):
        path, node, section = _locate(root, e["loc"])
        kind = e["type"]
        where = path or "<top level>"
        if kind == RULE_ERROR:
            for p in e["ctx"]["problems"]:
                rp: RuleProblem = p
                found.append(Problem(join_path(path, rp.path) or "<top level>", show(rp.received),
                                     rp.expected))
        elif kind == "extra_forbidden":
            assert section is not None
            found.append(Problem(where, show(e["input"]),
                                 "no such field here; allowed: " + _keys(section)))
        elif kind == "missing":
            found.append(Problem(where, MISSING, "a required field: " + describe_type(node)))
        elif kind in ("union_tag_invalid", "union_tag_not_found"):
            tags = _variants(_unwrap(node).annotation)
            received = e["input"].get("kind", MISSING) if isinstance(e["input"], dict) else MISSING
            found.append(Problem(join_path(path, "kind"),
                                 received if received == MISSING else show(received),
                                 "one of " + ", ".join(repr(k) for k in tags)))
        elif kind in ("too_short", "too_long") and _length_ok(node, e["input"]):
            continue  # an artefact of bad items, which are reported themselves
        else:
            expected = describe_type(node)
            need, _ = _length_bounds(node)
            inner = _item(_unwrap(node).annotation)
            if need and inner is not None and _is_model(_unwrap(inner).annotation):
                expected += f" (at least {need})"  # a list of sections
            found.append(Problem(where, show(e["input"]), expected))
    return found


def capped(problems: list[Problem]) -> list[Problem]:
    """At most :data:`MAX_PROBLEMS` problems, the rest counted in a last line."""
    if len(problems) <= MAX_PROBLEMS:
        return problems
    rest = len(problems) - MAX_PROBLEMS
    return [*problems[:MAX_PROBLEMS],
            Problem("...", f"{rest} more problem(s)", "the ones above fixed first")]
