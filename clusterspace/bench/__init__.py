"""``cluster bench``: the speed figures of BENCHMARKS.md, installed with the wheel.

:mod:`clusterspace.bench.suite` runs every part; the parts time the controllers
(:mod:`~clusterspace.bench.controllers`), the control-loop latency of a live cluster
(:mod:`~clusterspace.bench.latency`), the lockstep simulator
(:mod:`~clusterspace.bench.simulators`) and the agent (:mod:`~clusterspace.bench.agent`);
:mod:`~clusterspace.bench.common` holds free loopback ports, the machine's identity and a
recorder of robot states.  Developer-only scripts (fuzz campaign, live resilience runs,
MPC solver comparison, ...) stay in the source tree's ``benchmarks/`` and import these.
"""
