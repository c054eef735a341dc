"""A BOP object model brought into its category's NOCS frame, and BOP poses made NOCS poses.

The model (``obj_%06d.ply``, ``u`` mm per file unit) is oriented with the code mesh folders use
(:func:`nocsforge_core.mesh_orient.orientation`: the map's ``up`` / ``front``, or ``auto`` from the
geometry), on the model centred and scaled to a unit diagonal, exactly as
``datagen.assets.mesh_clean.prepare_mesh`` does. With ``p = u X_file`` (mm) and ``R_o`` that
rotation, ``q = R_o p`` has a tight box of centre ``c`` and diagonal ``d`` (mm), and

    X_nocs = (R_o p - c) / d.

A BOP pose ``X_cam = R_m2c p + t_m2c`` (mm) is then exactly the NOCS pose
``X_cam = s R X_nocs + t`` (metres) with ``R = R_m2c R_o^T``, ``s = d / 1000``,
``t = (R c + t_m2c) / 1000`` (OpenCV camera frame).

BOP's symmetries are carried over into the NOCS frame: a continuous axis ``a`` becomes
``R_o a``; a discrete ``(R_s, t_s)`` (mm) becomes ``R' = R_o R_s R_o^T``, ``t' = (R' c + R_o t_s - c) / d``.
For a bottle, bowl or can whose model has a BOP continuous axis, the card records the angle between
it and the up found (a warning above ``AXIS_AGREE_DEG``: set ``up`` in the map); the found frame
is kept, so the ``bop`` mesh-folder layout orients the same models identically.
"""
from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial.distance import pdist

from nocsforge_core import mesh_orient
from nocsforge_core.files import atomic_write_bytes, content_key, file_stamp
from nocsforge_readers.bop_format import UNIT_MM, BopObject

log = logging.getLogger(__name__)
MODEL_VERSION = 2
AXIS_AGREE_DEG = 3.0  # the geometry's symmetry axis vs BOP's: within this, no override is needed
UNIT_TOL = 0.1  # model_unit auto: |ply diameter x unit / models_info diameter - 1| must be below this


@dataclass
class ModelFrame:
    """How one BOP model maps to NOCS (module docstring); ``card``: what was found and how."""

    obj_id: int
    category: str
    unit_mm: float  # mm per file unit
    R_o: np.ndarray  # (3, 3) model axes -> NOCS axes
    centre_mm: np.ndarray  # (3,) c
    diag_mm: float  # d
    nocs_extents: np.ndarray  # (3,) unit norm
    sym_axes: list = field(default_factory=list)  # continuous axes, NOCS frame (unit)
    sym_discrete: list = field(default_factory=list)  # (4, 4) NOCS frame
    card: dict = field(default_factory=dict)

    def to_nocs(self, points_file: np.ndarray) -> np.ndarray:
        """(N, 3) file-unit model points -> NOCS."""
        return ((np.asarray(points_file, np.float64) * self.unit_mm) @ self.R_o.T - self.centre_mm) / self.diag_mm

    def nocs_pose(self, R_m2c: np.ndarray, t_m2c_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """BOP pose (mm) -> NOCS (R (3, 3), t (3,) metres, s metres)."""
        R = np.asarray(R_m2c, np.float64) @ self.R_o.T
        t = (R @ self.centre_mm + np.asarray(t_m2c_mm, np.float64).reshape(3)) / 1000.0
        return R, t, self.diag_mm / 1000.0

    def as_json(self) -> dict:
        d = asdict(self)
        for k in ("R_o", "centre_mm", "nocs_extents"):
            d[k] = np.asarray(d[k]).tolist()
        d["sym_axes"] = [np.asarray(a).tolist() for a in self.sym_axes]
        d["sym_discrete"] = [np.asarray(a).tolist() for a in self.sym_discrete]
        return d

    @classmethod
    def from_json(cls, d: dict) -> "ModelFrame":
        d = dict(d)
        for k in ("R_o", "centre_mm", "nocs_extents"):
            d[k] = np.asarray(d[k], np.float64)
        d["sym_axes"] = [np.asarray(a, np.float64) for a in d["sym_axes"]]
        d["sym_discrete"] = [np.asarray(a, np.float64) for a in d["sym_discrete"]]
        return cls(**d)


def load_mesh(path: Path) -> trimesh.Trimesh:
    try:
        mesh = trimesh.load(path, force="mesh", process=False, skip_materials=True)
    except Exception as err:  # trimesh raises many types on a corrupt file
        raise ValueError(f"{path}: cannot be read as a mesh ({type(err).__name__}: {err})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0 or not np.isfinite(mesh.vertices).all():
        raise ValueError(f"{path}: not a triangle mesh with finite vertices")
    return mesh


def diameter(vertices: np.ndarray) -> float:
    """Largest distance between two vertices (BOP's ``diameter``), over the convex hull's."""
    v = np.asarray(vertices, np.float64)
    try:
        v = v[trimesh.convex.hull_points(v)] if len(v) > 2000 else v
    except Exception:  # a degenerate (flat) point set has no 3-D hull: use every vertex
        pass
    return float(pdist(v).max()) if len(v) > 1 else 0.0


def _unit(mesh: trimesh.Trimesh, given: str, info: dict | None, path: Path) -> tuple[float, str]:
    if given != "auto":
        return UNIT_MM[given], given
    if info is None:
        return 1.0, "mm (the format's unit; models_info.json has no entry to check it)"
    d = diameter(mesh.vertices)
    for name, u in UNIT_MM.items():
        if abs(d * u / info["diameter"] - 1) < UNIT_TOL:
            return u, f"{name} (ply diameter {d:.4g} x {u:g} = models_info diameter {info['diameter']:.4g} mm)"
    raise ValueError(f"{path}: its diameter {d:.4g} (file units) matches models_info.json's {info['diameter']:.4g} mm "
                     f"in none of mm, cm, m; set model_unit in the category map (nocsforge_bop.yaml)")


def canonical_frame(path: Path, obj_id: int, obj: BopObject, model_unit: str, info: dict | None) -> ModelFrame:
    """The :class:`ModelFrame` of model ``path`` (module docstring)."""
    mesh = load_mesh(path)
    u, unit_how = _unit(mesh, model_unit, info, path)
    p = np.asarray(mesh.vertices, np.float64)[np.unique(mesh.faces)] * u
    faces = np.searchsorted(np.unique(mesh.faces), mesh.faces)
    lo, hi = p.min(0), p.max(0)
    diag0 = float(np.linalg.norm(hi - lo))
    if not diag0 > 1e-9:
        raise ValueError(f"{path}: all vertices coincide")
    norm = (p - (lo + hi) / 2) / diag0
    o = mesh_orient.orientation(norm, faces, obj.up, obj.front, obj.category)
    R_o = np.asarray(o.R, np.float64)
    card = {"orientation": o.how, "orientation_detail": o.detail, "unit": unit_how}
    cont = info["symmetries_continuous"] if info else []
    if cont and obj.category in ("bottle", "bowl", "can") and obj.up == "auto":
        a = cont[0][0]
        a = a if a @ np.asarray(o.up) >= 0 else -a  # sign from the geometry (bowls open up ...)
        angle = float(np.degrees(np.arccos(np.clip(abs(R_o @ a @ np.array([0.0, 1.0, 0.0])), 0, 1))))
        card["bop_axis_vs_geometry_deg"] = round(angle, 3)
        if angle > AXIS_AGREE_DEG:  # kept as found, so mesh folders of these models agree; said loudly
            log.warning("%s: the up found from the geometry is %.1f deg from models_info.json's symmetry axis "
                        "%s; set up for object %d in the category map (nocsforge_bop.yaml) if BOP's axis is right",
                        path, angle, np.round(cont[0][0], 3).tolist(), obj_id)
    q = p @ R_o.T
    qlo, qhi = q.min(0), q.max(0)
    c, d = (qlo + qhi) / 2, float(np.linalg.norm(qhi - qlo))
    frame = ModelFrame(obj_id, obj.category, u, R_o, c, d, (qhi - qlo) / d, card=card)
    for a, _ in cont:
        frame.sym_axes.append(R_o @ a)
    for T in (info["symmetries_discrete"] if info else []):
        Rs = R_o @ T[:3, :3] @ R_o.T
        M = np.eye(4)
        M[:3, :3], M[:3, 3] = Rs, (Rs @ c + R_o @ T[:3, 3] - c) / d
        frame.sym_discrete.append(M)
    card["diagonal_mm"] = round(d, 4)
    return frame


def cached_frame(path: Path, obj_id: int, obj: BopObject, model_unit: str, info: dict | None,
                 cache_dir: Path | None) -> ModelFrame:
    """:func:`canonical_frame`, kept in ``cache_dir/bop_models`` keyed by the file, the map entry
    and the orientation code."""
    if cache_dir is None:
        return canonical_frame(path, obj_id, obj, model_unit, info)
    key = content_key("bop_model", MODEL_VERSION, obj_id, obj.model_dump(), model_unit,
                      json.dumps(info, default=lambda a: np.asarray(a).tolist(), sort_keys=True),
                      file_stamp(path), Path(mesh_orient.__file__).read_bytes())
    disk = Path(cache_dir) / "bop_models" / f"{key}.json"
    if disk.is_file():
        return ModelFrame.from_json(json.loads(disk.read_text()))
    frame = canonical_frame(path, obj_id, obj, model_unit, info)
    atomic_write_bytes(disk, json.dumps(frame.as_json()).encode())
    return frame
