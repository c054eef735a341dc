"""Fitting a scene's depth sensor and harmonisation to a target camera's unlabelled RGB-D frames
(``nocsforge fit``, :mod:`studies.fit.command`).

Modules: :mod:`~studies.fit.measures` (the statistics and their distances, reusing
:mod:`studies.gap`'s measures), :mod:`~studies.fit.space` (the searched parameters),
:mod:`~studies.fit.search` (render once, re-compose per candidate, SciPy's differential
evolution), :mod:`~studies.fit.select` (``--model auto`` / ``--scope auto``: every camera model
on the whole frame and on the objects, the kept one), :mod:`~studies.fit.uncertainty` (the
bootstrap over frames: weights, intervals, worsened statistics), :mod:`~studies.fit.report`
(``fit.json``, ``report.html``).
"""
