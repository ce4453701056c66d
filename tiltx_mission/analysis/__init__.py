"""Analysis of bench-top characterisation logs: the paper's metrics, tables and figures.

* :mod:`~tiltx_mission.analysis.metrics` — eq pos_error, pos_mean, pos_std (population σ) and
  orientation errors;
* :mod:`~tiltx_mission.analysis.quaternion` — quaternion algebra and Markley averaging;
* :mod:`~tiltx_mission.analysis.bench` — measured poses per held point, references, grouping;
* :mod:`~tiltx_mission.analysis.figures` — PNG figures like the paper's;
* :mod:`~tiltx_mission.analysis.run` — the ``tiltx-mission analyze`` pipeline;
* :mod:`~tiltx_mission.analysis.logio` — the one place the flight log (MCAP) is read.

Importing this package is cheap (no matplotlib); figures import it when drawn.
"""
