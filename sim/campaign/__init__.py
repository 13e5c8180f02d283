"""Campaigns: many closed-loop docking trials on a Dask cluster, results as JSON Lines.

* :mod:`.config` -- the campaign file (typed nested dataclasses, Drake's ``yaml_load_typed``):
  trial classes with their scenario, seeds, sensor, camera, mismatch, faults and counts.
* :mod:`.trial` -- one trial: the scenario, the closed loop, its JSON record (shared with
  ``rlpf-dock bench docking``).
* :mod:`.store` -- the results file: one atomic append per trial, a torn last line handled,
  the finished trials of a resumed campaign.
* :mod:`.runner` -- trials on ``dask.distributed`` (a ``LocalCluster`` or a scheduler).
* :mod:`.report` -- per class: outcomes, failures by cause, the failure rate's 95 %
  Clopper-Pearson upper bound, error percentiles; a PNG.
"""
