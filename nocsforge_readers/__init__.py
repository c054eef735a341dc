"""Frame readers for the layouts training reads: nocsforge, CAMERA25, REAL275 and BOP.

``open_dataset(root, layout, split)`` -> a :class:`DatasetIndex`; ``index.read(i)`` -> a
:class:`FrameRecord` with one :class:`GtInstance` per labelled category instance. The shared
parts and the formats are in :mod:`nocsforge_readers.base`, one module per layout next to it.
"""
from nocsforge_readers.base import (CACHE_VERSION, LAYOUTS, DatasetIndex, FrameRecord, GtInstance, detect_layout,
                                   open_dataset)
from nocsforge_readers.bop import BopIndex
from nocsforge_readers.camera25 import Camera25Index
from nocsforge_readers.nocsforge import NocsforgeIndex
from nocsforge_readers.pose_recovery import ransac_umeyama
from nocsforge_readers.real275 import Real275Index

__all__ = ["CACHE_VERSION", "LAYOUTS", "DatasetIndex", "FrameRecord", "GtInstance", "detect_layout", "open_dataset",
           "ransac_umeyama", "NocsforgeIndex", "Camera25Index", "Real275Index", "BopIndex"]
