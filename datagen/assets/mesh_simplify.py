"""Heavy scans made light: quadric decimation to a face budget and texture downscaling.

Decimation is ``fast-simplification`` (Fast-Quadric-Mesh-Simplification, Garland and
Heckbert's quadric error metric, "Surface Simplification Using Quadric Error Metrics",
SIGGRAPH 1997). It runs on the seam-split mesh (a vertex per position and UV / colour), so
texture seams are mesh borders, which the simplifier keeps; each kept vertex keeps the
attribute of a source vertex it absorbed (``replay_simplification``'s index mapping).
"""
from __future__ import annotations

import numpy as np
from PIL import Image


def simplify(vertices: np.ndarray, faces: np.ndarray, attrs: np.ndarray, labels: np.ndarray,
             face_budget: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Decimate to at most about ``face_budget`` faces.

    vertices (V, 3), faces (F, 3), attrs (V, k) per-vertex UV or RGBA, labels (F,) bool (a
    mug's handle faces named by the file). Returns the same four for the decimated mesh; a
    face's label is the majority label of its vertices' source faces.
    """
    import fast_simplification

    pts = np.ascontiguousarray(vertices, np.float32)
    tri = np.ascontiguousarray(faces, np.int64)
    _, _, collapses = fast_simplification.simplify(pts, tri, target_count=int(face_budget), return_collapses=True)
    new_v, new_f, mapping = fast_simplification.replay_simplification(pts, tri, collapses)
    mapping = np.asarray(mapping, np.int64)
    first = np.full(len(new_v), -1, np.int64)
    order = np.argsort(mapping, kind="stable")
    uniq, start = np.unique(mapping[order], return_index=True)
    first[uniq] = order[start]  # a source vertex of each kept vertex (the lowest index)
    first = np.where(first < 0, 0, first)
    vlabel = np.zeros(len(vertices), bool)
    vlabel[np.asarray(faces)[np.asarray(labels, bool)].ravel()] = True
    new_f = np.asarray(new_f, np.int64).reshape(-1, 3)
    flabel = vlabel[first][new_f].sum(1) >= 2
    # Positions from the float32 pass; the caller re-normalises and cleans the result.
    return np.asarray(new_v, np.float64), new_f, attrs[first], flabel


def downscale_texture(image: Image.Image, max_px: int) -> Image.Image:
    """The image with its longer side at most ``max_px`` (Lanczos); UVs are unchanged."""
    w, h = image.size
    if max(w, h) <= max_px:
        return image
    f = max_px / max(w, h)
    return image.resize((max(1, round(w * f)), max(1, round(h * f))), Image.Resampling.LANCZOS)
