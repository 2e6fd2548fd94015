"""The published JSON Schema of a spec file, for editors and other tools.

``loadwatch schema`` prints it.  It describes the file as a user writes it:
either a complete document (:class:`~design.spec.document.DesignSpec`), or a
document that says ``extends: NAME_OR_PATH`` and overrides only some keys.
In the second form every key of a mapping is optional, but a list replaces
its parent's list as a whole (see :func:`design.spec.loading.load_spec`), so
what stands in a list is complete; a mapping with a ``kind`` says its kind.

Types, bounds, units and descriptions come from the models themselves.
Rules that tie several fields together (Fs >= Fc, one entry per joint, ...)
are beyond JSON Schema; ``loadwatch check`` reports them.
"""

from __future__ import annotations

import copy
from typing import Any

from design.spec.document import SCHEMA_VERSION, DesignSpec

__all__ = ["spec_json_schema"]

_DIALECT = "https://json-schema.org/draft/2020-12/schema"
_PARTIAL = "Partial"


def _partial_refs(node: Any, partial: set[str]) -> Any:
    """``node`` with every reference to a mapping reached through mapping keys made partial."""
    if isinstance(node, dict):
        if node.get("type") == "array":
            return node  # a list replaces its parent's list: its items stay complete
        out = {}
        for key, value in node.items():
            if key == "$ref" and value.rsplit("/", 1)[-1] in partial:
                out[key] = value.replace("#/$defs/", f"#/$defs/{_PARTIAL}")
            elif key == "mapping":  # a discriminator's kind -> definition
                out[key] = {k: v.replace("#/$defs/", f"#/$defs/{_PARTIAL}")
                            for k, v in value.items()}
            else:
                out[key] = _partial_refs(value, partial)
        return out
    if isinstance(node, list):
        return [_partial_refs(v, partial) for v in node]
    return node


def _partial(definition: dict[str, Any], partial: set[str]) -> dict[str, Any]:
    out = copy.deepcopy(definition)
    kept = [k for k in out.get("required", []) if k == "kind"]  # a variant names its kind
    out.pop("required", None)
    if kept:
        out["required"] = kept
    out["properties"] = {k: _partial_refs(v, partial) for k, v in out["properties"].items()}
    return out


def spec_json_schema() -> dict[str, Any]:
    """JSON Schema (draft 2020-12) of a spec file, complete or with ``extends``.

    Returns
    -------
    dict
        The schema; ``json.dumps`` it to publish.
    """
    full = DesignSpec.model_json_schema(mode="validation")
    defs: dict[str, Any] = full.pop("$defs")
    defs["DesignSpec"] = full
    models = {name for name, d in defs.items() if d.get("type") == "object" and "properties" in d}
    partial = {f"{_PARTIAL}{name}": _partial(defs[name], models) for name in sorted(models)}
    child = partial[f"{_PARTIAL}DesignSpec"]
    child["properties"] = {
        "extends": {
            "type": "string",
            "pattern": r"\S",
            "description": "The spec this one builds on: a built-in example's name "
                           "(`loadwatch examples`) or a path relative to this file; "
                           "this file overrides it key by key",
        },
        **child["properties"],
    }
    child["required"] = ["extends"]
    child["title"] = "DesignSpec that extends another"
    return {
        "$schema": _DIALECT,
        "title": f"Loadwatch design spec (schema_version {SCHEMA_VERSION})",
        "description": (
            "A Loadwatch design problem: robot, friction, controller, observers, detector, "
            "simulation, checks, and optionally the scheduling, LMI and campaign sections. "
            "Cross-field rules are checked by `loadwatch check`."
        ),
        "type": "object",
        "if": {"required": ["extends"]},
        "then": {"$ref": f"#/$defs/{_PARTIAL}DesignSpec"},
        "else": {"$ref": "#/$defs/DesignSpec"},
        "$defs": {**defs, **partial},
    }
