"""Diagnostics of augmentation: label consistency, synthetic instances, before / after pictures.

:func:`label_consistency_error` is the check that catches the label traps of the published
recipes (the flare of FS-Net, Chen et al., CVPR 2021, left out of the size label; the box cage of
GPV-Pose, Di et al., CVPR 2022, and HS-Pose, Zheng et al., CVPR 2023, mixing metric and NOCS
units; see :mod:`augment.shape`): after an augmentation, points mapped through
the new pose and size must land on their new NOCS coordinates and on the new model surface, the
size must be the extent of the model points, and the model must keep its centred unit-diagonal
box. :func:`audit_pipeline` runs it after every step of a pipeline. :func:`synthetic_mesh` /
:func:`synthetic_sample` give coarse, exactly labelled instances of the six categories for tests
and benchmarks; :func:`contact_sheet` and :func:`size_distributions` write PNGs.

The PNG writers use matplotlib's object API with the Agg canvas (no pyplot, no global backend).
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import torch
import trimesh
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from nocsforge_core.categories import BY_ID
from augment.points import resample_indices
from augment.step import check_rng, check_sample, from_batch

# Coarse stand-ins of the six categories (profiles of revolution and boxes, arbitrary units) for
# audits, tests and benchmarks: enough to show what a deformation does to a bowl or a mug (its
# handle moves the box centre) without reading a dataset.
_PROFILES = {  # (radius, height) polylines revolved about the up axis
    1: [(0, 0), (1, 0), (1, 1.4), (0.45, 1.9), (0.4, 2.5), (0, 2.5)],  # bottle
    2: [(0, 0), (0.55, 0), (1.0, 0.7)],  # bowl, open
    4: [(0, 0), (1, 0), (1, 2.2), (0, 2.2)],  # can
    6: [(0, 0), (1, 0), (1, 1.9)],  # mug body, open
}
_Z_TO_Y = np.array([[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1.0]])  # R_x(-90 deg): +z -> +y


@lru_cache(maxsize=None)
def _synthetic_mesh(cls_id: int) -> trimesh.Trimesh:
    if cls_id in _PROFILES:
        mesh = trimesh.creation.revolve(np.array(_PROFILES[cls_id], dtype=np.float64), sections=48)
        mesh.apply_transform(_Z_TO_Y)
        if cls_id == 6:  # handle: the outer half of a torus in the x-y plane, on +x
            torus = trimesh.creation.torus(0.55, 0.12, major_sections=32, minor_sections=12)
            torus.apply_translation([1.0, 0.95, 0.0])
            outside = torus.triangles_center[:, 0] > 1.0
            mesh = trimesh.util.concatenate([mesh, torus.submesh([np.nonzero(outside)[0]], append=True)])
    elif cls_id == 3:  # camera: body and a lens facing -z
        lens = trimesh.creation.cylinder(radius=0.32, height=0.5, sections=32)
        lens.apply_translation([0.2, 0.0, -0.6])
        mesh = trimesh.util.concatenate([trimesh.creation.box([1.4, 1.0, 0.7]), lens])
    elif cls_id == 5:  # laptop: base and an open screen hinged at the back edge
        base = trimesh.creation.box([1.0, 0.04, 0.7])
        screen = trimesh.creation.box([1.0, 0.7, 0.03])
        screen.apply_translation([0.0, 0.35, 0.0])
        screen.apply_transform(trimesh.transformations.rotation_matrix(np.deg2rad(-15), [1, 0, 0]))
        screen.apply_translation([0.0, 0.02, 0.35])
        mesh = trimesh.util.concatenate([base, screen])
    else:  # a distractor: a box
        mesh = trimesh.creation.box([1.0, 0.6, 0.8])
    lo, hi = mesh.bounds
    mesh.apply_translation(-(lo + hi) / 2.0)
    mesh.apply_scale(1.0 / np.linalg.norm(hi - lo))
    return mesh


def synthetic_mesh(cls_id: int) -> trimesh.Trimesh:
    """A coarse NOCS-normalised mesh of the category ``cls_id`` (0 or unknown: a box)."""
    return _synthetic_mesh(int(cls_id)).copy()


def synthetic_sample(
    rng: np.random.Generator,
    cls_id: int,
    n_points: int = 1024,
    n_model_points: int = 1024,
    handle_visible: bool = True,
    diagonal_m: float | None = None,
) -> dict[str, Any]:
    """An exactly labelled instance of :func:`synthetic_mesh` (float64 numpy sample).

    Model points are ``n_model_points`` surface samples; the observation is those of them facing
    the camera, resampled to ``n_points`` (so ``points = ||size|| R nocs + t`` holds to rounding
    and every point lies on a model point). Random rotation, ``t`` 0.5-1.0 m in front of the
    camera, the metric diagonal drawn from the category's range unless given.
    """
    check_rng(rng, "synthetic_sample")
    mesh = _synthetic_mesh(int(cls_id))
    model, faces = trimesh.sample.sample_surface(mesh, n_model_points, seed=rng)
    model, normals = np.asarray(model, dtype=np.float64), np.asarray(mesh.face_normals[faces], dtype=np.float64)
    lo, hi = model.min(0), model.max(0)
    model = (model - (lo + hi) / 2.0) / np.linalg.norm(hi - lo)  # the samples' own tight box
    extents = model.max(0) - model.min(0)
    cat = BY_ID.get(int(cls_id))
    d = float(diagonal_m) if diagonal_m is not None else float(rng.uniform(*(cat.diagonal_range_m if cat else (0.1, 0.3))))
    R = Rotation.random(random_state=rng).as_matrix()
    t = np.array([rng.uniform(-0.15, 0.15), rng.uniform(-0.1, 0.1), rng.uniform(0.5, 1.0)])
    cam = d * model @ R.T + t
    facing = np.einsum("ij,ij->i", normals @ R.T, cam) < 0.0
    seen = np.nonzero(facing)[0] if facing.any() else np.arange(len(model))
    nocs = model[seen[resample_indices(len(seen), n_points, rng)]]
    return {
        "points": d * nocs @ R.T + t,
        "nocs": nocs,
        "model_points": model,
        "R": R,
        "t": t,
        "size": extents * d,
        "cls_id": int(cls_id),
        "handle_visible": bool(handle_visible),
    }


def _samples(x: Mapping[str, Any] | Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """A numpy sample, a list of them, or a torch batch -> a list of numpy samples."""
    if isinstance(x, Mapping):
        if any(isinstance(v, torch.Tensor) for v in x.values()):
            return from_batch(x)
        return [dict(x)]
    return [dict(s) for s in x]


def label_consistency_error(sample: Mapping[str, Any] | Sequence[Mapping[str, Any]]) -> dict[str, float]:
    """The largest label errors of a sample (numpy), a list of samples or a torch batch.

    Returns, over all samples, the maxima of (only those whose keys are present):

    - ``points_m``: ``|points - (||size|| R nocs + t)|`` per point, metres;
    - ``surface_m``: distance from ``R^T (points - t) / ||size||`` to the nearest model point,
      times ``||size||``, metres (0 when the points are model points; else bounded by the model
      sampling density);
    - ``size_m``: ``|extents(model) ||size|| - size|`` per axis, metres;
    - ``unit_diagonal``: ``| ||extents(model)|| - 1 |``;
    - ``box_centre``: largest coordinate of the model's box centre, NOCS units;
    - ``rotation``: ``max |R^T R - I|`` and ``|det R - 1|``.
    """
    out: dict[str, float] = {}

    def put(key: str, value: float) -> None:
        out[key] = max(out.get(key, 0.0), float(value))

    for s in _samples(sample):
        check_sample(s, ("R", "t", "size"), "label_consistency_error")
        R, t, size = (np.asarray(s[k], dtype=np.float64) for k in ("R", "t", "size"))
        d = float(np.linalg.norm(size))
        put("rotation", max(np.abs(R.T @ R - np.eye(3)).max(), abs(np.linalg.det(R) - 1.0)))
        if "points" in s and "nocs" in s:
            pred = d * np.asarray(s["nocs"], dtype=np.float64) @ R.T + t
            put("points_m", np.linalg.norm(np.asarray(s["points"]) - pred, axis=1).max(initial=0.0))
        if "model_points" in s:
            m = np.asarray(s["model_points"], dtype=np.float64)
            lo, hi = m.min(0), m.max(0)
            put("size_m", np.abs((hi - lo) * d - size).max())
            put("unit_diagonal", abs(np.linalg.norm(hi - lo) - 1.0))
            put("box_centre", np.abs((lo + hi) / 2.0).max())
            if "points" in s and len(s["points"]):
                p = (np.asarray(s["points"], dtype=np.float64) - t) @ R / d
                dist, _ = cKDTree(m).query(p)
                put("surface_m", dist.max() * d)
    return out


def audit_pipeline(pipeline, samples: Sequence[Mapping[str, Any]], rng: np.random.Generator) -> list[dict[str, Any]]:
    """Run ``pipeline`` on each numpy sample and record the label errors after every step.

    Returns one row per step: ``{"step": name, "fired": count, **max errors over samples}``
    (errors taken over the samples where the step fired).
    """
    rows: dict[int, dict[str, Any]] = {}
    for s in samples:
        for i, (name, fired, after) in enumerate(pipeline.trace_numpy(s, rng)):
            row = rows.setdefault(i, {"step": name, "fired": 0})
            if fired:
                row["fired"] += 1
                for k, v in label_consistency_error(after).items():
                    row[k] = max(row.get(k, 0.0), v)
    return [rows[i] for i in sorted(rows)]


# ------------------------------------------------------------------------------------ pictures
def _object_frame(s: Mapping[str, Any]) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray]:
    """Observed points and model points in the metric object frame, and the metric size."""
    R, t, size = (np.asarray(s[k], dtype=np.float64) for k in ("R", "t", "size"))
    d = np.linalg.norm(size)
    pts = (np.asarray(s["points"], dtype=np.float64) - t) @ R if "points" in s else None
    model = np.asarray(s["model_points"], dtype=np.float64) * d if "model_points" in s else None
    return pts, model, size


def _colours(s: Mapping[str, Any], n: int) -> np.ndarray | str:
    if "nocs" in s and len(s["nocs"]) == n:
        return np.clip(np.asarray(s["nocs"], dtype=np.float64) + 0.5, 0.0, 1.0)
    return "tab:blue"


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=fig.dpi)
    return path


def contact_sheet(
    samples_before: Sequence[Mapping[str, Any]] | Mapping[str, Any],
    samples_after: Sequence[Mapping[str, Any]] | Mapping[str, Any],
    path: str | Path,
    max_instances: int = 8,
) -> Path:
    """PNG: one column per instance; rows show before / after in the metric object frame, side view
    (x right, y up) and top view (x right, z down): model points grey, observed points coloured by
    NOCS, the size box as a red rectangle. Lists of numpy samples or torch batches."""
    before, after = _samples(samples_before), _samples(samples_after)
    if len(before) != len(after) or not before:
        raise ValueError(f"contact_sheet needs as many samples before as after (> 0), got {len(before)} and {len(after)}")
    n = min(len(before), max_instances)
    views = (("side", 0, 1), ("top", 0, 2))
    fig = Figure(figsize=(2.2 * n, 2.2 * 2 * len(views)), dpi=100)
    axes = fig.subplots(2 * len(views), n, squeeze=False)
    for j in range(n):
        extent = 0.0
        panels = []
        for tag, s in (("before", before[j]), ("after", after[j])):
            pts, model, size = _object_frame(s)
            extent = max(extent, float(np.max(np.abs(size))) * 0.75)
            panels.append((tag, s, pts, model, size))
        for v, (vname, a, b) in enumerate(views):
            for r, (tag, s, pts, model, size) in enumerate(panels):
                ax = axes[2 * v + r, j]
                if model is not None:
                    ax.scatter(model[:, a], model[:, b], s=0.3, c="0.7", linewidths=0)
                if pts is not None:
                    ax.scatter(pts[:, a], pts[:, b], s=0.8, c=_colours(s, len(pts)), linewidths=0)
                ax.add_patch(Rectangle((-size[a] / 2, -size[b] / 2), size[a], size[b], fill=False, ec="tab:red", lw=0.8))
                ax.set_xlim(-extent, extent)
                ax.set_ylim(-extent, extent)
                if b == 2:
                    ax.invert_yaxis()  # top view: z (front is -z) pointing down the page
                ax.set_aspect("equal")
                ax.set_xticks([])
                ax.set_yticks([])
                cls = BY_ID.get(int(s.get("cls_id", 0)))
                ax.set_title(f"{cls.name if cls else 'obj'} {tag} {vname}\n{np.round(size * 100, 1).tolist()} cm", fontsize=6)
    fig.tight_layout()
    return _save(fig, path)


def _sizes(x) -> tuple[np.ndarray, np.ndarray]:
    samples = _samples(x)
    size = np.array([np.asarray(s["size"], dtype=np.float64) for s in samples]).reshape(-1, 3)
    cls = np.array([int(s.get("cls_id", 0)) for s in samples])
    return size, cls


def size_distributions(before, after, path: str | Path, bins: int = 30) -> Path:
    """PNG: histograms before vs after of the metric sizes (x, y, z, diagonal; cm) and the aspect
    ratios x/y, z/y, x/z. ``before`` / ``after``: lists of numpy samples or torch batches."""
    (sb, _), (sa, _) = _sizes(before), _sizes(after)
    if not len(sb) or not len(sa):
        raise ValueError("size_distributions needs at least one sample before and after")
    quantities = {
        "size x (cm)": (sb[:, 0] * 100, sa[:, 0] * 100),
        "size y (cm)": (sb[:, 1] * 100, sa[:, 1] * 100),
        "size z (cm)": (sb[:, 2] * 100, sa[:, 2] * 100),
        "diagonal (cm)": (np.linalg.norm(sb, axis=1) * 100, np.linalg.norm(sa, axis=1) * 100),
        "x / y": (sb[:, 0] / sb[:, 1], sa[:, 0] / sa[:, 1]),
        "z / y": (sb[:, 2] / sb[:, 1], sa[:, 2] / sa[:, 1]),
        "x / z": (sb[:, 0] / sb[:, 2], sa[:, 0] / sa[:, 2]),
    }
    fig = Figure(figsize=(14, 2.6), dpi=100)
    axes = fig.subplots(1, len(quantities))
    for ax, (title, (b, a)) in zip(axes, quantities.items()):
        lo, hi = float(min(b.min(), a.min())), float(max(b.max(), a.max()))
        edges = np.linspace(lo, hi if hi > lo else lo + 1e-6, bins + 1)
        ax.hist(b, bins=edges, alpha=0.5, label=f"before (n={len(b)})")
        ax.hist(a, bins=edges, alpha=0.5, label=f"after (n={len(a)})")
        ax.set_title(title, fontsize=8)
        ax.tick_params(labelsize=6)
    axes[0].legend(fontsize=6)
    fig.tight_layout()
    return _save(fig, path)
