"""The documents generated from lockstep runs, one module per document.

* :mod:`sim.reports.thesis` - ``docs/thesis-reproduction.md`` (``cluster report thesis``):
  the thesis's experiments, each judged against its claim;
* :mod:`sim.reports.resilience` - the section "Lockstep sweep: loss and delay" of
  ``docs/resilience.md`` (``cluster sim grid --doc``), from a sweep of :mod:`sim.sweep`.

A writer turns results into Markdown (and its figures) and knows the layout of its
document; it runs nothing it does not have to (the thesis writer runs its experiments,
the resilience writer takes a finished sweep).  The runs themselves live in
:mod:`sim.runner` and :mod:`sim.sweep`.  Nothing outside ``sim.reports`` imports a writer
except the CLI layer.
"""
