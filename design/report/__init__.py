"""Stage 6, the report: records rendered for people -- HTML, Markdown and figures.

Owns the design report rendered from the JSON records of a run folder alone
(:mod:`design.report.render`, templates in ``templates/``) and the figures
in the style of the paper's Figures 2-7 (:mod:`design.report.figures`).
May import: :mod:`design.records`, :mod:`design.errors`, matplotlib, Jinja2;
the only stage that imports matplotlib.  It reads records, never the spec
objects or the models.
"""
