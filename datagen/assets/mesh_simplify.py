"""Heavy scans made light: quadric decimation to a face budget and texture downscaling.

Decimation is ``fast-simplification`` (Fast-Quadric-Mesh-Simplification, Garland and
Heckbert's quadric error metric, "Surface Simplification Using Quadric Error Metrics",
SIGGRAPH 1997). It runs on the seam-split mesh (a vertex per position and UV / colour), so
texture seams are mesh borders, which the simplifier keeps; each kept vertex keeps the
attribute of a source vertex it absorbed (``replay_simplification``'s index mapping).

Quadric decimation stalls on meshes of long thin triangles: it refuses every collapse that
would leave a sliver (its "flipped" test rejects faces whose edges come out nearly parallel),
and on such a mesh every collapse does, so a 1,024,000-face cylinder of thin strips stays at
~300,000 faces. Whatever is still over budget then goes through vertex clustering
(Rossignac and Borrel, "Multi-resolution 3D approximations for rendering complex scenes",
1993): vertices merged per cell of a grid, the finest grid whose result fits the budget.
Hand-written in numpy: the libraries that have it (Open3D, PyVista's VTK) are far heavier
dependencies than this one ``np.unique``.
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


def quadric_reaches(vertices: np.ndarray, faces: np.ndarray, face_budget: int) -> int:
    """How many faces quadric decimation toward ``face_budget`` ends at (the C++ pass alone:
    :func:`simplify`'s replay of the collapses, in Python, is what takes minutes on a stalled
    million-face mesh, so a stall is found before it)."""
    import fast_simplification

    pts = np.ascontiguousarray(vertices, np.float32)
    tri = np.ascontiguousarray(faces, np.int64)
    return len(fast_simplification.simplify(pts, tri, target_count=int(face_budget))[1])


def cluster(vertices: np.ndarray, faces: np.ndarray, attrs: np.ndarray, labels: np.ndarray,
            face_budget: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Vertex clustering to at most ``face_budget`` faces, whatever the triangles' shape.

    Same arguments and results as :func:`simplify`. The grid is the finest of cubic cells
    (a power-of-two-ish search over cells per box diagonal) whose merged mesh fits the budget;
    a cluster's vertex is its members' mean position with the attribute of its lowest-index
    member. Faces that collapse (two corners in one cell) or repeat are dropped. Returns no
    faces when even a 2-cell grid does not fit (the caller skips the mesh)."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    lo = v.min(0)
    diag = float(np.linalg.norm(v.max(0) - lo)) or 1.0
    vlabel = np.zeros(len(v), bool)
    vlabel[f[np.asarray(labels, bool)].ravel()] = True

    def merged(cells_per_diag: int):
        cell = np.floor((v - lo) / (diag / cells_per_diag)).astype(np.int64)
        _, inverse = np.unique(cell, axis=0, return_inverse=True)
        inverse = inverse.reshape(-1)
        nf = inverse[f]
        nf = nf[(nf[:, 0] != nf[:, 1]) & (nf[:, 1] != nf[:, 2]) & (nf[:, 0] != nf[:, 2])]
        _, first_face = np.unique(np.sort(nf, axis=1), axis=0, return_index=True)
        return inverse, nf[np.sort(first_face)]

    best = None
    lo_r, hi_r = 2, 4096
    while lo_r <= hi_r:  # the largest cells-per-diagonal count that fits the budget
        mid = (lo_r + hi_r) // 2
        inverse, nf = merged(mid)
        if len(nf) <= face_budget:
            best, lo_r = (inverse, nf), mid + 1
        else:
            hi_r = mid - 1
    if best is None:
        return v[:0], f[:0], attrs[:0], np.zeros(0, bool)
    inverse, nf = best
    used, nf = np.unique(nf, return_inverse=True)
    nf = nf.reshape(-1, 3)
    k = int(inverse.max()) + 1
    counts = np.bincount(inverse, minlength=k).astype(np.float64)
    centre = np.stack([np.bincount(inverse, weights=v[:, a], minlength=k) for a in range(3)], 1) / counts[:, None]
    first = np.full(k, len(v), np.int64)
    np.minimum.at(first, inverse, np.arange(len(v)))
    src = first[used]
    flabel = vlabel[src][nf].sum(1) >= 2
    return centre[used], nf, attrs[src], flabel


def downscale_texture(image: Image.Image, max_px: int) -> Image.Image:
    """The image with its longer side at most ``max_px`` (Lanczos); UVs are unchanged."""
    w, h = image.size
    if max(w, h) <= max_px:
        return image
    f = max_px / max(w, h)
    return image.resize((max(1, round(w * f)), max(1, round(h * f))), Image.Resampling.LANCZOS)
