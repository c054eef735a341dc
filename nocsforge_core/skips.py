"""The one exception of something a run leaves out and counts: a mesh file, a background
frame, or a whole frame. In the core (it imports nothing of ours), so mesh and
background readers, assets, sampling and the worker all raise and count the same thing.

A mesh's or background's skip is counted by its asset report (``asset_skips`` in the
manifest) under its ``reason``; met while a frame is made, it becomes the frame's skip
(:meth:`Skipped.as_frame`), counted under ``mesh_<reason>`` / ``background_<reason>``.
"""
from __future__ import annotations

KINDS = ("frame", "mesh", "background")
# The reasons an asset file is left out for (a frame's reasons are open: e.g. ``no_plane``,
# ``nothing_visible``, the asset reasons prefixed by their kind).
MESH_SKIP_REASONS = ("unreadable", "empty", "too_many_faces", "non_finite", "degenerate", "flat", "orientation",
                     "texture_refused", "override")
BG_SKIP_REASONS = ("unreadable", "size_mismatch", "bad_depth_format", "no_valid_depth")
_ASSET_REASONS = {"mesh": MESH_SKIP_REASONS, "background": BG_SKIP_REASONS}


class Skipped(Exception):
    """Something that cannot be used. ``kind``: ``frame``, ``mesh`` or ``background``.
    ``reason``: a short key counted in the run's summary or the asset report (one of
    :data:`MESH_SKIP_REASONS` / :data:`BG_SKIP_REASONS` for a file). ``detail``: one line on
    why. ``path``: the file (mesh and background), None for a frame.

    ``Skipped(reason, detail)`` is a frame's; :meth:`mesh` and :meth:`background` make a
    file's."""

    def __init__(self, reason: str, detail: str = "", *, kind: str = "frame", path=None):
        if kind not in KINDS:
            raise ValueError(f"unknown skip kind {kind!r}; expected one of {KINDS}")
        reasons = _ASSET_REASONS.get(kind)
        if reasons is not None and reason not in reasons:
            raise ValueError(f"unknown skip reason {reason!r}; expected one of {reasons}")
        self.kind, self.reason, self.detail = kind, reason, detail
        self.path = None if path is None else str(path)
        if kind == "frame":
            super().__init__(f"{reason}: {detail}" if detail else reason)
        else:
            super().__init__(f"skipped {kind} {path}: {reason}" + (f" ({detail})" if detail else ""))

    def __reduce__(self):  # keyword arguments: pickled across worker processes intact
        return _rebuild, (self.reason, self.detail, self.kind, self.path)

    @classmethod
    def mesh(cls, reason: str, path, detail: str = "") -> "Skipped":
        """A mesh file that cannot be used; ``reason`` one of :data:`MESH_SKIP_REASONS`."""
        return cls(reason, detail, kind="mesh", path=path)

    @classmethod
    def background(cls, reason: str, path, detail: str = "") -> "Skipped":
        """A background frame's files that cannot be used; ``reason`` one of :data:`BG_SKIP_REASONS`."""
        return cls(reason, detail, kind="background", path=path)

    def as_frame(self) -> "Skipped":
        """The skip of the frame that met this one: a file's reason prefixed by its kind
        (``mesh_unreadable``) and its path before the detail; a frame's skip as it is."""
        if self.kind == "frame":
            return self
        return Skipped(f"{self.kind}_{self.reason}", f"{self.path}: {self.detail}")


def _rebuild(reason: str, detail: str, kind: str, path) -> Skipped:
    return Skipped(reason, detail, kind=kind, path=path)
