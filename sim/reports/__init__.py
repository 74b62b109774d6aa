"""The documents generated from lockstep runs, one module per document.

* :mod:`sim.reports.thesis` - ``docs/thesis-reproduction.md`` (``cluster report thesis``):
  the thesis's experiments, each judged against its claim.

A writer turns results into Markdown (and its figures) and knows the layout of its
document.  The runs themselves live in :mod:`sim.runner`, the figures of a run in
:mod:`sim.plots`.  Nothing outside ``sim.reports`` imports a writer except the CLI layer.
"""
