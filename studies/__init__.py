"""Studies of trained models: ``nocsforge audit`` (augmentation variants x seeds,
:mod:`studies.audit`) and ``nocsforge transfer`` (source -> target domain gap,
:mod:`studies.transfer`), built from shared parts: config, data, runs, statistics
and tables."""
