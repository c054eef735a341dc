"""The one exception of a frame that cannot be made; the bottom module of datagen (no imports
of ours), so assets, sampling and the worker all raise and count the same thing."""
from __future__ import annotations


class FrameSkipped(Exception):
    """A frame that cannot be made (e.g. its background has no usable plane). ``reason``
    is a short key counted in the run's summary."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason
        self.detail = detail
