"""Stage 4, assembly: the spec and the model turned into the numeric objects ``sim`` runs.

Owns the compiled plant and the controller's model terms, the computed-torque
controller and the compiled closed loop (:mod:`design.assembly.plant`), the
runtime monitors configured from the spec (:mod:`design.assembly.monitors`)
and the numeric scenarios (:mod:`design.assembly.scenarios`).  Only numbers,
compiled callables and ``observers``/``sim`` objects leave this stage; no
symbolic object does.
May import: :mod:`design.spec`, :mod:`design.model`, :mod:`design.codegen`,
``observers``, ``sim``.
"""
