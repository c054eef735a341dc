"""Fitting a scene's depth sensor and harmonisation to a target camera's unlabelled RGB-D frames
(``nocsforge fit``, :mod:`training.fit.command`).

Modules: :mod:`~training.fit.measures` (the statistics and their distances, reusing
:mod:`training.gap`'s measures), :mod:`~training.fit.space` (the searched parameters),
:mod:`~training.fit.search` (render once, re-compose per candidate, SciPy's differential
evolution), :mod:`~training.fit.report` (``fit.json``, ``report.html``).
"""
