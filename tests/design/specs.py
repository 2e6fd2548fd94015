"""Spec variants several tests build."""

from __future__ import annotations

from typing import Any

from design.spec import load_spec

__all__ = ["workspace_mapping"]


def workspace_mapping(example: str) -> dict[str, Any]:
    """Built-in ``example``'s mapping designed over its workspace: no configuration
    axes, one speed interval per joint from its band to its top speed."""
    m = load_spec(example=example).to_mapping()
    sch = m["scheduling"]
    sch["structure"] = "workspace"
    sch["configuration"] = []
    sch["speed"] = [{"joint": a["joint"], "breakpoints_rad_s": [a["breakpoints_rad_s"][0],
                                                                a["breakpoints_rad_s"][-1]]}
                    for a in sch["speed"]]
    return m
