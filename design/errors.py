"""Exception types of the design layer.

They subclass builtins (as python-control does), so a caller that catches
``ValueError`` or ``RuntimeError`` keeps working.  An infeasible LMI is a
*status* of a synthesis result, never one of these exceptions.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Problem:
    """One thing wrong with an input document.

    Attributes
    ----------
    path:
        Dotted path of the offending field, e.g. ``robot.links[0].mass_kg``.
    received:
        ``repr`` of the value found there (``"<missing>"`` when absent).
    expected:
        What would have been accepted.
    """

    path: str
    received: str
    expected: str

    def __str__(self) -> str:
        return f"{self.path}: got {self.received}; expected {self.expected}"


class SpecError(ValueError):
    """A design spec that cannot be used, with every problem found in it."""

    def __init__(self, problems: list[Problem], source: str = "spec") -> None:
        self.problems = list(problems)
        self.source = source
        lines = [f"{source}: {len(self.problems)} problem(s)"]
        lines += [f"  - {p}" for p in self.problems]
        super().__init__("\n".join(lines))


class UsageError(ValueError):
    """A command line or API call that does not make sense (exit code 2)."""


class CompilerUnavailable(RuntimeError):
    """No working C compiler for the generated model code."""


class GeneratedCodeError(RuntimeError):
    """A working C compiler rejected the generated code: a defect of the generator, never
    a reason to fall back silently to slower code."""
