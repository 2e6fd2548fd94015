"""Field types of the design spec: strict values, their units and what a message says of them.

Every field of the spec is declared with one of the annotation factories here
-- :func:`Number`, :func:`Integer`, :func:`Text`, :func:`Choice`,
:func:`Flag` (a type), :func:`Vector` -- in the way pydantic's own ``confloat``
or ``conlist`` are used.  Each returns an ``Annotated`` type whose pydantic
constraints do the validating (a finite number, no booleans for numbers, no
floats for integers, bounds per item of a vector) and whose :class:`Accepts`
record says, in words, what the field takes.  The same record gives the JSON
Schema its unit and :func:`accepted_text` turns it into the "expected ..." of
every problem message, so a rule is written once.

:class:`Section` is the base of every section: frozen, unknown keys refused.
A section's own rules (several of its fields together) are model validators
that report through :func:`broken_rules`, with paths relative to the section.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo
from pydantic_core import PydanticCustomError

__all__ = [
    "Accepts",
    "Choice",
    "Flag",
    "Integer",
    "Number",
    "RULE_ERROR",
    "RuleProblem",
    "Section",
    "Text",
    "Vector",
    "accepted_text",
    "broken_rules",
    "local_rules_apply",
]

RULE_ERROR = "spec_rule"


@dataclass(frozen=True, slots=True)
class Accepts:
    """What a field accepts, in the terms a message and the JSON Schema use."""

    kind: str  # "number", "integer", "text", "choice", "flag", "vector"
    unit: str = ""
    gt: float | None = None
    ge: float | None = None
    lt: float | None = None
    le: float | None = None
    length: int | None = None
    min_length: int = 0
    choices: tuple[str, ...] = ()
    expected: str = ""  # a field-specific description that replaces the generic one
    max_length: int | None = None


def _bounds_text(a: Accepts) -> str:
    parts = [f"{symbol} {value:g}" for symbol, value in
             ((">", a.gt), (">=", a.ge), ("<", a.lt), ("<=", a.le)) if value is not None]
    text = " and ".join(parts)
    if a.unit:
        text = f"{text} {a.unit}".strip() if text else f"in {a.unit}"
    return text


def accepted_text(a: Accepts) -> str:
    """In words, what a field accepts: the \"expected ...\" of a problem message."""
    if a.expected:
        return a.expected
    if a.kind == "number":
        return f"a finite number {_bounds_text(a)}".rstrip()
    if a.kind == "integer":
        return f"an integer {_bounds_text(a)}".rstrip()
    if a.kind == "text":
        return "a non-empty string" if a.min_length else "a string"
    if a.kind == "choice":
        return "one of " + ", ".join(repr(c) for c in a.choices)
    if a.kind == "flag":
        return "true or false"
    if a.kind == "vector":
        size = f"{a.length} " if a.length else (
            f"{a.min_length} to {a.max_length} " if a.max_length else "")
        return f"a list of {size}finite numbers {_bounds_text(a)}".rstrip()
    raise ValueError(f"unknown field kind {a.kind!r}")


def _doc(doc: str, unit: str) -> str | None:
    text = doc[:1].upper() + doc[1:] if doc else ""
    if unit:
        text = f"{text} [{unit}]".strip()
    return text or None


def _extra(a: Accepts) -> dict[str, Any]:
    return {"x-unit": a.unit} if a.unit else {}


def Number(  # noqa: N802 - used in annotations, like pydantic's confloat
    *,
    unit: str = "",
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    doc: str = "",
) -> Any:
    """A finite real number (integers become floats; booleans and strings are refused)."""
    a = Accepts("number", unit, gt, ge, lt, le)
    return Annotated[float, Field(strict=True, allow_inf_nan=False, gt=gt, ge=ge, lt=lt, le=le,
                                  description=_doc(doc, unit), json_schema_extra=_extra(a)), a]


def Integer(*, ge: int | None = None, le: int | None = None, doc: str = "") -> Any:  # noqa: N802
    """An integer (booleans and floats such as ``2011.0`` are refused)."""
    a = Accepts("integer", ge=ge, le=le)
    return Annotated[int, Field(strict=True, ge=ge, le=le, description=_doc(doc, ""),
                                json_schema_extra=_extra(a)), a]


def Text(  # noqa: N802
    *,
    allow_empty: bool = False,
    pattern: str | None = None,
    max_length: int | None = None,
    expected: str = "",
    doc: str = "",
) -> Any:
    """A string; unless ``allow_empty``, with at least one character that is not blank."""
    a = Accepts("text", min_length=0 if allow_empty else 1, expected=expected)
    regex = pattern if pattern is not None else (None if allow_empty else r"\S")
    return Annotated[str, Field(strict=True, pattern=regex, max_length=max_length,
                                description=_doc(doc, ""), json_schema_extra=_extra(a)), a]


def Choice(*choices: str, doc: str = "") -> Any:  # noqa: N802
    """One of the given strings."""
    a = Accepts("choice", choices=tuple(choices))
    return Annotated[Literal[choices], Field(description=_doc(doc, ""),  # type: ignore[valid-type]
                                             json_schema_extra=_extra(a)), a]


Flag: Any = Annotated[bool, Field(strict=True, json_schema_extra=_extra(Accepts("flag"))),
                      Accepts("flag")]
"""``true`` or ``false`` (numbers and strings such as ``yes`` are refused)."""


def Vector(  # noqa: N802
    *,
    unit: str = "",
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    length: int | None = None,
    min_length: int = 1,
    max_length: int | None = None,
    doc: str = "",
) -> Any:
    """A list of finite numbers, each within the bounds; becomes a tuple."""
    a = Accepts("vector", unit, gt, ge, lt, le, length, min_length, max_length=max_length)
    item = Annotated[float, Field(strict=True, allow_inf_nan=False, gt=gt, ge=ge, lt=lt, le=le)]
    return Annotated[
        tuple[item, ...],  # type: ignore[valid-type]
        Field(min_length=length if length is not None else min_length,
              max_length=length if length is not None else max_length,
              description=_doc(doc, unit), json_schema_extra=_extra(a)),
        a,
    ]


class Section(BaseModel):
    """Base of every spec section: frozen, and a key it does not know is an error."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    def to_mapping(self) -> dict[str, Any]:
        """Canonical plain-data form: JSON types only (tuples become lists)."""
        return self.model_dump(mode="json")


@dataclass(frozen=True, slots=True)
class RuleProblem:
    """A rule of a section broken at ``path`` (relative to the section, ``""`` for itself)."""

    path: str
    received: Any
    expected: str


def local_rules_apply(info: ValidationInfo) -> bool:
    """Whether a section's own rules run in this validation (see :func:`spec_from_mapping`).

    :func:`design.spec.document.spec_from_mapping` validates a second time
    with them off, so that the rules across sections are reported together
    with the broken rules of single sections.
    """
    return not (isinstance(info.context, dict) and info.context.get("local_rules") is False)


def broken_rules(problems: Iterable[RuleProblem]) -> None:
    """Raise one validation error carrying every broken rule, or return if there is none."""
    found = list(problems)
    if found:
        text = "; ".join(f"{p.path or 'here'}: got {p.received!r}; expected {p.expected}"
                         for p in found)
        raise PydanticCustomError(RULE_ERROR, "{summary}", {"summary": text, "problems": found})
