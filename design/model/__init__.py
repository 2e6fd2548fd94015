"""Stage 2, the model: the robot and its friction as CasADi expressions, compiled to C.

Owns the symbolic arm model -- H(q), the Christoffel Coriolis matrix, gravity,
the end-effector Jacobian, LuGre friction with the load-dependent levels of
eqs 4 and 7, F_L(q') of eq 8 and the closed loop of eq 9
(:mod:`design.model.arm`) -- its compilation to C callables
(:mod:`design.model.native`) and the CVODES/IDAS reference closed loop that
checks the simulator (:mod:`design.model.reference`).  The rigid-body terms
of a URDF robot come from adam-robotics (:mod:`design.model.urdf`); its
plant's accelerations and ``C^T q'`` from fixed-base recursions over adam's
tree (:mod:`design.model.recursion`).
May import: :mod:`design.spec`, :mod:`design.errors`, ``sim`` (numeric types
only), CasADi, adam; the only stage that imports CasADi.
"""
