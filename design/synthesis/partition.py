"""The partition of the scheduling space into cells (section 3.1 of the paper).

The PI observer's gains are scheduled over boxes of the scheduling variables
``rho = (q_2 .. q_n, q'_1 .. q'_n)``: intervals of the configuration angles
``H(q)`` depends on, and of the speed magnitudes (with their signs) that
``F_L(q')`` depends on.  Speeds below the low-velocity band's enter speed are
excluded; a cell may leave some joints in the band (a *pattern* of observable
joints), so each pattern has its own cells.  The empty pattern (every joint in
the band) has one cell per configuration box: there the observer estimates
only the band joints' disturbances.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

from design.spec import DesignSpec
from observers.gains import widened_interval

__all__ = ["Cell", "Partition", "build_partition"]


@dataclass(frozen=True)
class Cell:
    """One box of the scheduling space.

    Attributes
    ----------
    index:
        Position in :attr:`Partition.cells`.
    observable:
        0-based joints whose loads this cell estimates; the others are in the
        band, their loads held and their disturbances estimated (none: every
        joint in the band).
    config:
        Per configuration joint (2..n): ``(lo, hi)`` of the wrapped angle, rad:
        its interval widened on both sides by the lookup hysteresis (a share
        of the interval's width), since the runtime keeps a cell's gain while
        the state stays inside those widened bounds.
    config_index:
        Interval index per configuration joint.
    speed:
        Per observable joint: ``(sign, lo, hi)`` of the velocity, rad/s,
        widened alike, but not below the band's enter speed (a joint is
        observable only above it).
    speed_index:
        Interval index (of the magnitude) per observable joint.
    """

    index: int
    observable: tuple[int, ...]
    config: tuple[tuple[float, float], ...]
    config_index: tuple[int, ...]
    speed: tuple[tuple[int, float, float], ...]
    speed_index: tuple[int, ...]

    def key(self) -> str:
        """Readable identifier, e.g. ``J12 q2[0] v1+[1] v2-[0]``."""
        joints = "".join(str(j + 1) for j in self.observable)
        parts = [f"J{joints or '-'}"]  # J-: every joint in the band
        parts += [f"q{j + 2}[{i}]" for j, i in enumerate(self.config_index)]
        for j, (s, _, _), i in zip(self.observable, self.speed, self.speed_index, strict=True):
            parts.append(f"v{j + 1}{'+' if s > 0 else '-'}[{i}]")
        return " ".join(parts)


@dataclass(frozen=True)
class Partition:
    """Breakpoints and the resulting cells."""

    n: int
    config_breakpoints: tuple[tuple[float, ...], ...]
    speed_breakpoints: tuple[tuple[float, ...], ...]
    hysteresis: float
    cells: tuple[Cell, ...]

    def patterns(self) -> list[tuple[int, ...]]:
        """Observable-joint patterns, full pattern first."""
        return sorted({c.observable for c in self.cells}, key=lambda p: (-len(p), p))


def build_partition(spec: DesignSpec) -> Partition:
    """All cells of ``spec.scheduling``, for every pattern of observable joints."""
    sch = spec.scheduling
    if sch is None:
        raise ValueError("spec has no scheduling section")
    n = spec.n_joints
    config_bp = tuple(tuple(a.breakpoints_rad) for a in sch.configuration)
    speed_bp = tuple(tuple(a.breakpoints_rad_s) for a in sch.speed)
    enter = spec.observers.band.enter_rad_s
    config_cells = list(
        itertools.product(*[range(len(bp) - 1) for bp in config_bp])
    ) or [()]
    cells: list[Cell] = []
    # Down to the empty pattern: with every joint in the band the observer
    # still estimates the band joints' disturbances, so that they are current
    # when a joint leaves the band.
    for k in range(n, -1, -1):
        for observable in itertools.combinations(range(n), k):
            speed_choices = [
                [(s, i) for s in (1, -1) for i in range(len(speed_bp[j]) - 1)] for j in observable
            ]
            for ci in config_cells:
                for sc in itertools.product(*speed_choices):
                    cells.append(
                        Cell(
                            index=len(cells),
                            observable=observable,
                            config=tuple(
                                widened_interval(config_bp[a][i], config_bp[a][i + 1], sch.hysteresis)
                                for a, i in enumerate(ci)
                            ),
                            config_index=tuple(ci),
                            speed=tuple(
                                (s, *_speed_box(speed_bp[j][i], speed_bp[j][i + 1],
                                                sch.hysteresis, enter[j]))
                                for j, (s, i) in zip(observable, sc, strict=True)
                            ),
                            speed_index=tuple(i for _, i in sc),
                        )
                    )
    return Partition(n, config_bp, speed_bp, sch.hysteresis, tuple(cells))


def _speed_box(lo: float, hi: float, hysteresis: float, enter: float) -> tuple[float, float]:
    """A speed interval widened by the hysteresis, not below the band's enter
    speed: a joint is observable only at or above it (observers.core)."""
    low, high = widened_interval(lo, hi, hysteresis)
    return max(low, enter), high

