"""Mug handles found from geometry: the faces outside the body's rotational hull (step 8 of
:mod:`datagen.assets.mesh_clean`, for meshes whose parts do not name the handle)."""
from __future__ import annotations

import logging

import numpy as np
import trimesh

log = logging.getLogger(__name__)

# A mug body counts as round when this fraction of its (height, angle) cells has its outermost
# point within this relative distance of the fitted circle (a 12-gon deviates 3.4 %).
ROUND_TOLERANCE, ROUND_FRACTION = 0.06, 0.6


def find_handle_faces(vertices: np.ndarray, faces: np.ndarray, topo_faces: np.ndarray | None,
                      rng: np.random.Generator, n_samples: int = 20000, n_bins: int = 16,
                      n_sectors: int = 36, margin: float = 0.04,
                      min_cluster_area: float = 0.002) -> np.ndarray:
    """Faces of a mug's handle, found as the part outside the body's rotational hull.

    vertices: (V, 3) in the NOCS frame (+y = the body's axis direction); faces, topo_faces:
    (F, 3), the latter with coincident vertices merged (connectivity). Returns (F,) bool.

    No library fits a "rotational hull", so this is hand-written: the surface is sampled by
    area; the body axis (vertical, through an unknown (x0, z0)) and a radius per height bin
    come from a circle fit shared across bins to the outermost sample of every angular
    sector, trimming sectors far from their bin's median radius (the handle's few sectors);
    the body radius per bin is the median over sectors of the outermost radius, robust to a
    handle covering less than half the circle. Faces whose centroid lies more than
    ``margin`` (relative) outside that radius are handle candidates. A connected component
    that is mostly outside (a separate handle shell) is taken whole, including the part
    buried in the body wall; otherwise only its outside faces; clusters smaller than
    ``min_cluster_area`` of the total area are dropped as noise.
    """
    F = len(faces)
    none = np.zeros(F, bool)
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    total = area.sum()
    if F < 4 or total <= 0:
        return none
    pts, _ = trimesh.sample.sample_surface(trimesh.Trimesh(vertices, faces, process=False),
                                           n_samples, seed=rng)
    y0, y1 = vertices[:, 1].min(), vertices[:, 1].max()
    edges = np.linspace(y0, y1, n_bins + 1)
    b = np.clip(np.searchsorted(edges, pts[:, 1], side="right") - 1, 0, n_bins - 1)
    xz = pts[:, [0, 2]]

    def outermost(centre):
        d = xz - centre
        r = np.hypot(d[:, 0], d[:, 1])
        s = ((np.arctan2(d[:, 1], d[:, 0]) + np.pi) / (2 * np.pi) * n_sectors).astype(int) % n_sectors
        cell = b * n_sectors + s
        order = np.lexsort((r, cell))
        last = np.r_[cell[order][1:] != cell[order][:-1], True]
        idx = order[last]  # the outermost sample of every occupied (bin, sector) cell
        radius_of_bin = np.full(n_bins, np.nan)
        for k in range(n_bins):
            rk = r[idx][b[idx] == k]
            if len(rk) >= n_sectors // 3:
                radius_of_bin[k] = np.median(rk)
        return idx, r[idx], radius_of_bin

    centre = np.median(xz, axis=0)
    for _ in range(4):
        idx, r_cell, r_bin = outermost(centre)
        ok = np.isfinite(r_bin[b[idx]]) & (np.abs(r_cell - r_bin[b[idx]]) <= 0.1 * r_bin[b[idx]])
        if ok.sum() < 8:
            return none
        p, bins = xz[idx[ok]], b[idx[ok]]
        used_bins, col = np.unique(bins, return_inverse=True)
        # x^2 + z^2 = 2 x0 x + 2 z0 z + c_bin: linear in (x0, z0, c_bin) -- a Kasa circle fit
        # with one centre shared by all heights.
        A = np.zeros((len(p), 2 + len(used_bins)))
        A[:, 0:2] = 2 * p
        A[np.arange(len(p)), 2 + col] = 1.0
        sol, *_ = np.linalg.lstsq(A, (p**2).sum(1), rcond=None)
        moved = np.linalg.norm(sol[:2] - centre)
        centre = sol[:2]
        if moved < 1e-6:
            break
    idx, r_cell, r_bin = outermost(centre)
    valid = np.isfinite(r_bin)
    if not valid.any():
        return none
    near = np.abs(r_cell - r_bin[b[idx]]) <= ROUND_TOLERANCE * r_bin[b[idx]]
    if np.nanmean(np.where(np.isfinite(r_bin[b[idx]]), near, np.nan)) < ROUND_FRACTION:
        log.debug("body is not a solid of revolution (%.0f%% of sectors on the fitted circle)",
                  100 * near.mean())
        return none
    mids = (edges[:-1] + edges[1:]) / 2
    g = tri.mean(1)
    body_r = np.interp(g[:, 1], mids[valid], r_bin[valid])
    outside = np.hypot(g[:, 0] - centre[0], g[:, 2] - centre[1]) > body_r * (1 + margin)
    if not outside.any():
        return none

    topo = faces if topo_faces is None else topo_faces
    adj = trimesh.graph.face_adjacency(faces=topo)
    comp = np.full(F, -1)
    for i, c in enumerate(trimesh.graph.connected_components(adj, nodes=np.arange(F))):
        comp[c] = i
    out_area = np.bincount(comp, weights=area * outside)
    comp_area = np.bincount(comp, weights=area)
    handle = outside | (out_area / np.maximum(comp_area, 1e-30) >= 0.5)[comp]
    # Drop small clusters (stray faces of an imperfect body) by connected area.
    sub = adj[handle[adj[:, 0]] & handle[adj[:, 1]]]
    for c in trimesh.graph.connected_components(sub, nodes=np.nonzero(handle)[0]):
        if area[c].sum() < min_cluster_area * total:
            handle[c] = False
    return handle
