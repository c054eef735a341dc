"""nocsforge's shared core, the bottom layer: categories and symmetry, geometry and frames, the
CAMERA25 format, safe pickles, files (atomic writes, content keys, JSON), seeds (the one
derivation of every random stream), configuration (the strict base, the error formatter and the
loader), the skip type, the report writer, image statistics and the built-in scenes
and configs. It imports nothing of ours (checked by ``tests/core/test_architecture.py``)."""
