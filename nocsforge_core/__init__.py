"""nocsforge's shared core, the bottom layer: categories and symmetry, geometry and frames, the
CAMERA25 format, safe pickles, files (atomic writes, content keys, seeds, JSON), configuration
errors and loading, the skip type, the report writer, image statistics and the built-in scenes
and configs. It imports nothing of ours (checked by ``tests/core/test_architecture.py``)."""
