"""Optimal-control docking of the forklift into a pallet (the paper's Section 6), in Drake.

Modules (import what you need; nothing heavy is imported here):

* :mod:`docking.dynamics` -- the scalar-generic vehicle equations ``vehicle_dynamics(state,
  input, params)`` and the Drake system ``ForkliftPlant``; derivation in docs/vehicle_model.md.
* :mod:`docking.ocp` -- ``DockingOcp`` (built once, re-solved in place), ``DockingPlan``,
  ``PlanStatus``, ``OcpSettings``, ``OcpWeights``, ``DockingInputError``.
* :mod:`docking.collocation` -- the Hermite-Simpson defects with exact first and second derivatives.
* :mod:`docking.ipm` -- the exact-Hessian interior-point solver ``DockingOcp`` uses first.
* :mod:`docking.guess` -- engagement pose, reachability pre-check, kinematic initial guess.
* :mod:`docking.verify` -- open-loop Simulator check of a plan.
* :mod:`docking.profile` -- steer-profile CSV + JSON sidecar export and reading.
* :mod:`docking.plot` -- Figure-13-style plots.
"""
