"""Studies of trained models: ``nocsforge audit`` (augmentation variants x seeds,
:mod:`training.studies.audit`) and ``nocsforge transfer`` (source -> target domain gap,
:mod:`training.studies.transfer`), built from shared parts: config, data, runs, statistics
and tables."""
