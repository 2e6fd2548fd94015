"""Stage 3, code generation: the runtime monitors as dependency-free C99.

Owns the C export of a gains file -- the PI observer's gain table and cell
lookup, the band, the disturbance observer, thresholds and detector, written
operation for operation as the numpy runtime computes them
(:mod:`design.codegen.c_export`) -- and the C driver of the compiled closed
loop; the Jinja2 templates are in ``templates/``.
May import: ``observers`` (to validate what it exports), :mod:`design.errors`,
:mod:`design.records`, Jinja2.  It reads gains files, never the spec.
"""
