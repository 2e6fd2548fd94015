"""Stage 5, synthesis: the gain-scheduled PI observer of eq 11, certified cell by cell.

Owns the partition of the scheduling space (:mod:`design.synthesis.partition`),
the LPV model and its polytopes per cell (:mod:`design.synthesis.lpv`), the
LMIs in cvxpy + Clarabel (:mod:`design.synthesis.lmi`; common Lyapunov
groups in :mod:`design.synthesis.groups`), one cell's design, scaling and
discretisation (:mod:`design.synthesis.cells`), the verification in numpy
independent of the solver (:mod:`design.synthesis.verify`), the solve of
every cell in one process pool (:mod:`design.synthesis.solve`) and the gains
export, ``gains.json`` and ``design.json`` (:mod:`design.synthesis.export`).
May import: :mod:`design.spec`, :mod:`design.model`, :mod:`design.assembly`
(the runtime settings it exports), :mod:`design.errors`,
:mod:`design.records`, ``observers``; the only stage that imports cvxpy or
Clarabel.
"""
