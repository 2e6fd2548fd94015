"""Reading design specs: YAML files, ``extends`` and the built-in examples.

:func:`load_spec` reads a file (or a built-in example by name) with a YAML
1.2-style safe loader (``1e5`` is a number) and returns a
:class:`~design.spec.document.DesignSpec`, or raises
:class:`~design.errors.SpecError` listing *every* problem found.  A spec may
say ``extends: NAME_OR_PATH`` and override only what differs.
"""

from __future__ import annotations

import copy
import re
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from design.errors import Problem, SpecError
from design.spec.document import DesignSpec, spec_from_mapping

__all__ = ["example_names", "example_text", "load_spec", "parse_yaml"]


class _Loader(yaml.SafeLoader):
    """SafeLoader that reads ``1e5`` as a float (YAML 1.2), not as a string."""


_FLOAT_RE = re.compile(
    r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
    |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
    |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
    |[-+]?\.(?:inf|Inf|INF)
    |\.(?:nan|NaN|NAN))$""",
    re.X,
)
_Loader.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT_RE, list("-+0123456789."))


def example_names() -> list[str]:
    """Names of the built-in example specs."""
    root = resources.files("design.spec") / "examples"
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".yaml"))


def example_text(name: str) -> str:
    if name not in example_names():
        raise SpecError(
            [Problem("example", repr(name), "one of " + ", ".join(example_names()))],
            source="example",
        )
    return (resources.files("design.spec") / "examples" / f"{name}.yaml").read_text()


def parse_yaml(text_: str, source: str) -> Any:
    """The YAML document in ``text_`` (``1e5`` a number), or a :class:`SpecError` at its line."""
    try:
        return yaml.load(text_, Loader=_Loader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "document"
        reason = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise SpecError([Problem(where, "malformed YAML", f"valid YAML ({reason})")], source)


def _merge(base: Any, override: Any) -> Any:
    """Override ``base`` key by key; lists, scalars and a changed ``kind`` replace."""
    if (
        isinstance(base, Mapping)
        and isinstance(override, Mapping)
        and base.get("kind") == override.get("kind")
    ):
        merged = dict(base)
        for key, value in override.items():
            merged[key] = _merge(base[key], value) if key in base else copy.deepcopy(value)
        return merged
    return copy.deepcopy(override)


def _resolve_extends(
    data: Any, source: str, here: Path | None, seen: tuple[tuple[str, str], ...]
) -> Any:
    """Apply ``extends: NAME_OR_PATH``: the parent's mapping, overridden key by key.

    ``seen`` holds ``(identity, name as written)`` of the chain so far; a file's
    identity is its resolved path, a built-in example's its name.
    """
    if not isinstance(data, Mapping) or "extends" not in data:
        return data
    parent = data["extends"]
    if not isinstance(parent, str) or not parent.strip():
        raise SpecError(
            [Problem("extends", repr(parent), "a built-in example name or a spec path")], source
        )
    path = (here / parent) if here else Path(parent)
    if path.is_file():
        identity, parent_text, parent_dir = str(path.resolve()), None, path.parent
    elif parent in example_names():
        identity, parent_text, parent_dir = f"example:{parent}", example_text(parent), None
    else:
        raise SpecError(
            [Problem("extends", repr(parent), "a built-in example or an existing file")], source
        )
    if identity in (i for i, _ in seen):
        chain = " -> ".join([name for _, name in seen] + [parent])
        raise SpecError([Problem("extends", repr(parent), f"no cycle ({chain})")], source)
    if parent_text is None:
        parent_text = path.read_text(encoding="utf-8")
    parent_data = _resolve_extends(
        parse_yaml(parent_text, parent), parent, parent_dir, seen + ((identity, parent),)
    )
    child = {k: v for k, v in data.items() if k != "extends"}
    return _merge(parent_data, child)


def load_spec(path: str | Path | None = None, *, example: str | None = None) -> DesignSpec:
    """Load a spec file, or a built-in example by name.

    Parameters
    ----------
    path:
        A YAML file.  Exactly one of ``path`` and ``example`` is given.
    example:
        Name of a built-in example (see :func:`example_names`).

    Raises
    ------
    SpecError
        If the file is missing or malformed, or the spec is invalid.
    """
    if (path is None) == (example is None):
        raise SpecError([Problem("arguments", "path and example", "exactly one of them")])
    if example is not None:
        source, text_, here = example, example_text(example), None
        identity = f"example:{example}"
    else:
        p = Path(path)  # type: ignore[arg-type]
        source = str(p)
        if not p.is_file():
            raise SpecError([Problem("file", repr(source), "an existing YAML file")], source)
        try:
            text_ = p.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise SpecError([Problem("file", repr(source), f"a readable UTF-8 file ({exc})")])
        here = p.parent
        identity = str(p.resolve())
    data = _resolve_extends(parse_yaml(text_, source), source, here, ((identity, source),))
    return spec_from_mapping(data, source)
