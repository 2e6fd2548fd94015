"""Stage 7, validation: the design tried in closed-loop simulation and scored.

Owns the scenario runs with every controller and observer, their scores and
the spec's acceptance checks (:mod:`design.validation.validate`) and the
Monte Carlo campaigns with ROC curves and threshold design
(:mod:`design.validation.campaign`), and one scenario written as a robot
log (:mod:`design.validation.recording`).  Log replay and friction
identification against recorded data belong here as they arrive.
May import: :mod:`design.spec`, :mod:`design.model`, :mod:`design.assembly`,
:mod:`design.report` (figures), :mod:`design.logs`, :mod:`design.errors`, :mod:`design.records`,
``observers``, ``sim``.
"""
