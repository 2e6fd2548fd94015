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
from design.spec.problems import show

__all__ = ["example_names", "example_text", "load_spec", "parse_yaml"]


# What a spec may reasonably be; past these a document is refused before it is
# expanded or validated (an alias bomb of a few hundred bytes expands to
# billions of nodes; very deep nesting exhausts the parser's recursion).
MAX_CHARACTERS = 1_000_000
MAX_DEPTH = 32
MAX_NODES = 200_000
MAX_EXTENDS = 16

_INT_RE = re.compile(r"^[-+]?[0-9]+$")
_FLOAT_RE = re.compile(
    r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
    |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
    |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
    |[-+]?\.(?:inf|Inf|INF)
    |\.(?:nan|NaN|NAN))$""",
    re.X,
)


class _TooDeep(Exception):
    def __init__(self, mark: Any) -> None:
        self.mark = mark


class _Loader(yaml.SafeLoader):
    """A safe loader with the scalars of YAML 1.2 (as editors read a file) and size limits.

    ``1e5`` is a number; ``yes``, ``on``, ``33:31`` and ``2011-01-01`` are
    strings (in YAML 1.1 they are a boolean, a base-60 integer and a date);
    integers are decimal.  A key given twice in one mapping is an error, not
    "the last one wins".  Nesting deeper than :data:`MAX_DEPTH` is refused
    while it is parsed.
    """

    yaml_implicit_resolvers: dict[str, list[tuple[str, re.Pattern[str]]]] = {}

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                raise _TooDeep(self.peek_event().start_mark)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        seen: dict[Any, Any] = {}
        for key_node, _ in node.value:
            merge = key_node.tag == "tag:yaml.org,2002:merge"
            if merge or not isinstance(key_node, yaml.ScalarNode):
                continue
            if key_node.value in seen:
                raise _DuplicateKey(key_node.value, seen[key_node.value], key_node.start_mark)
            seen[key_node.value] = key_node.start_mark
        return super().construct_mapping(node, deep=deep)


class _DuplicateKey(Exception):
    def __init__(self, key: str, first: Any, again: Any) -> None:
        self.key, self.first, self.again = key, first, again


def _construct_int(loader: _Loader, node: Any) -> int | str:
    text = loader.construct_scalar(node)
    # An integer longer than any field allows stays text and is refused as such.
    return int(text.replace("+", "", 1), 10) if len(text) <= 40 else text


for _tag, _regex, _first in (
    ("tag:yaml.org,2002:null", re.compile(r"^(?:~|null|Null|NULL|)$"), ["~", "n", "N", ""]),
    ("tag:yaml.org,2002:bool", re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$"), list("tTfF")),
    ("tag:yaml.org,2002:int", _INT_RE, list("-+0123456789")),
    ("tag:yaml.org,2002:float", _FLOAT_RE, list("-+0123456789.")),
    ("tag:yaml.org,2002:merge", re.compile(r"^(?:<<)$"), ["<"]),
):
    _Loader.add_implicit_resolver(_tag, _regex, _first)
_Loader.add_constructor("tag:yaml.org,2002:int", _construct_int)


def _expanded_nodes(root: Any) -> int:
    """Nodes of the document once every alias is expanded (a shared node counts each time)."""
    sizes: dict[int, int] = {}

    def size(node: Any) -> int:
        key = id(node)
        if key not in sizes:
            sizes[key] = 1  # a recursive alias counts once per visit, and is refused by the budget
            if isinstance(node, yaml.SequenceNode):
                sizes[key] = 1 + sum(size(child) for child in node.value)
            elif isinstance(node, yaml.MappingNode):
                sizes[key] = 1 + sum(size(k) + size(v) for k, v in node.value)
        return min(sizes[key], MAX_NODES + 1)

    return size(root)


def example_names() -> list[str]:
    """Names of the built-in example specs."""
    root = resources.files("design.spec") / "examples"
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".yaml"))


def example_text(name: str) -> str:
    if name not in example_names():
        raise SpecError(
            [Problem("example", show(name), "one of " + ", ".join(example_names()))],
            source="example",
        )
    return (resources.files("design.spec") / "examples" / f"{name}.yaml").read_text()


def _where(mark: Any) -> str:
    return f"line {mark.line + 1}, column {mark.column + 1}" if mark else "document"


def parse_yaml(text_: str, source: str) -> Any:
    """The YAML document in ``text_`` (YAML 1.2 scalars), or a :class:`SpecError` saying where.

    Raises
    ------
    SpecError
        If the text is not YAML, repeats a key, nests deeper than
        :data:`MAX_DEPTH`, is longer than :data:`MAX_CHARACTERS` or expands
        (through aliases) to more than :data:`MAX_NODES` nodes.
    """
    if len(text_) > MAX_CHARACTERS:
        raise SpecError([Problem("document", f"{len(text_)} characters",
                                 f"a spec of at most {MAX_CHARACTERS} characters")], source)
    loader = _Loader(text_)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        nodes = _expanded_nodes(node)
        if nodes > MAX_NODES:
            raise SpecError([Problem("document", f"more than {MAX_NODES} nodes once its aliases "
                                     "are expanded", f"at most {MAX_NODES} (anchors and aliases "
                                     "repeat what they name)")], source)
        return loader.construct_document(node)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        reason = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise SpecError([Problem(_where(mark), "malformed YAML", f"valid YAML ({reason})")],
                        source) from None
    except _TooDeep as exc:
        raise SpecError([Problem(_where(exc.mark), f"nesting deeper than {MAX_DEPTH} levels",
                                 f"at most {MAX_DEPTH} levels of mappings and lists")],
                        source) from None
    except _DuplicateKey as exc:
        raise SpecError([Problem(_where(exc.again), f"the key {show(exc.key)} again "
                                 f"(first at {_where(exc.first)})",
                                 "each key once in a mapping")], source) from None
    finally:
        loader.dispose()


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
            [Problem("extends", show(parent), "a built-in example name or a spec path")], source
        )
    path = (here / parent) if here else Path(parent)
    if path.is_file():
        identity, parent_text, parent_dir = str(path.resolve()), None, path.parent
    elif parent in example_names():
        identity, parent_text, parent_dir = f"example:{parent}", example_text(parent), None
    else:
        raise SpecError(
            [Problem("extends", show(parent), "a built-in example or an existing file")], source
        )
    if identity in (i for i, _ in seen):
        chain = " -> ".join([name for _, name in seen] + [parent])
        raise SpecError([Problem("extends", show(parent), f"no cycle ({chain})")], source)
    if len(seen) > MAX_EXTENDS:
        raise SpecError([Problem("extends", show(parent), f"a chain of at most {MAX_EXTENDS} "
                                 f"specs (this one is spec {len(seen) + 1} of the chain)")], source)
    if parent_text is None:
        try:
            parent_text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise SpecError([Problem("extends", show(parent), f"a readable UTF-8 file ({exc})")],
                            source) from None
    parent_data = _resolve_extends(
        parse_yaml(parent_text, parent), parent, parent_dir, seen + ((identity, parent),)
    )
    if not isinstance(parent_data, Mapping):
        raise SpecError([Problem("extends", show(parent), "a spec: a YAML mapping at the top "
                                 f"level (found {type(parent_data).__name__})")], source)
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
            raise SpecError([Problem("file", show(source), "an existing YAML file")], source)
        try:
            text_ = p.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise SpecError([Problem("file", show(source), f"a readable UTF-8 file ({exc})")])
        here = p.parent
        identity = str(p.resolve())
    data = _resolve_extends(parse_yaml(text_, source), source, here, ((identity, source),))
    return spec_from_mapping(data, source, spec_dir=here)


def load_spec_text(text: str, source: str, here: str | Path) -> DesignSpec:
    """A spec from YAML ``text`` that would live in folder ``here`` (its ``extends`` resolve there).

    ``source`` names the text in problems (the file it is about to become).

    Raises
    ------
    SpecError
        If the text is malformed or the spec is invalid.
    """
    here = Path(here)
    data = _resolve_extends(parse_yaml(text, source), source, here,
                            ((str((here / Path(source).name).resolve()), source),))
    return spec_from_mapping(data, source, spec_dir=here)
