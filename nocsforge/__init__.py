"""nocsforge's shared core: categories, geometry, the CAMERA25 format, file helpers, errors,
built-in resources, and the ``nocsforge`` command (:mod:`nocsforge.cli`, the only module of
this package that imports the packages above it).

Layers, bottom to top: ``nocsforge`` (core) <- ``augment`` <- ``datagen``, ``training`` <-
``nocsforge.cli``. Nothing imports upward (checked by ``tests/test_architecture.py``).
"""
