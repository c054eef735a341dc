"""``preview.png``: a contact sheet of a dataset's first frames, read back from its files.

Per frame one row: colour, NOCS map, colour-mapped depth, and the masks with each label's
projected 3D box and axes (x red, y green, z blue). Drawn with OpenCV, so the sheet's bytes
are deterministic. Frames are read through :mod:`nocsforge_core.camera25`.
"""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from nocsforge_core.camera25 import (frame_done, frame_label_path, frame_prefix, read_color, read_depth_mm,
                                read_label_dict, read_mask)
from nocsforge_core.files import atomic_write_bytes
from nocsforge_core.geometry import box_corners, project

_EDGES = [(i, j) for i in range(8) for j in range(i + 1, 8) if bin(i ^ j).count("1") == 1]


def _palette(i: int) -> tuple[int, int, int]:
    rng = np.random.default_rng(i * 7919 + 1)
    c = rng.integers(60, 256, 3)
    return int(c[0]), int(c[1]), int(c[2])


def draw_labels(img_bgr: np.ndarray, labels: dict, K: np.ndarray, thickness: int = 2) -> np.ndarray:
    """Draw each label's 3D box (NOCS extents x s, posed) and its axes into ``img_bgr``."""
    out = img_bgr.copy()
    for k in range(len(labels["class_ids"])):
        R, t, s = np.asarray(labels["rotations"][k]), np.asarray(labels["translations"][k]), float(labels["scales"][k])
        ext = np.asarray(labels["size"][k])
        corners = box_corners(ext) * s @ R.T + t
        if np.any(corners[:, 2] <= 0.01):
            continue
        uv = project(corners, K)
        color = _palette(int(labels["instance_ids"][k]))
        for i, j in _EDGES:
            cv2.line(out, tuple(np.round(uv[i]).astype(int)), tuple(np.round(uv[j]).astype(int)), color, thickness, cv2.LINE_AA)
        axes = np.vstack([t, t + R[:, 0] * s * ext[0] / 2, t + R[:, 1] * s * ext[1] / 2, t + R[:, 2] * s * ext[2] / 2])
        a = np.round(project(axes, K)).astype(int)
        for n, col in enumerate([(0, 0, 255), (0, 255, 0), (255, 0, 0)]):
            cv2.line(out, tuple(a[0]), tuple(a[n + 1]), col, thickness, cv2.LINE_AA)
    return out


def _bgr(rgb: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(rgb[:, :, ::-1])


def frame_panels(prefix: Path, K: np.ndarray) -> list[np.ndarray]:
    """The four BGR panels of one frame."""
    color = _bgr(read_color(Path(f"{prefix}_color.png")))
    coord = _bgr(read_color(Path(f"{prefix}_coord.png")))  # the stored encoding, as an image
    depth = read_depth_mm(Path(f"{prefix}_depth.png")).astype(np.float32)
    mask = read_mask(Path(f"{prefix}_mask.png"))
    labels = read_label_dict(frame_label_path(prefix))
    valid = depth > 0
    lo, hi = (np.percentile(depth[valid], [1, 99]) if valid.any() else (0.0, 1.0))
    d8 = np.clip((depth - lo) / max(hi - lo, 1.0) * 255, 0, 255).astype(np.uint8)
    depth_vis = cv2.applyColorMap(d8, cv2.COLORMAP_TURBO)
    depth_vis[~valid] = 0
    mask_vis = (color * 0.35).astype(np.uint8)
    for v in np.unique(mask):
        if v != 255:
            mask_vis[mask == v] = _palette(int(v))
    mask_vis = draw_labels(mask_vis, labels, K)
    return [color, coord, depth_vis, mask_vis]


def write_preview(root: Path, path: Path, n_frames: int = 4, panel_width: int = 320) -> bool:
    """Write the contact sheet of the first ``n_frames`` finished train (then val) frames."""
    root = Path(root)
    manifest = json.loads((root / "manifest.json").read_text())
    k = manifest["intrinsics"]
    K = np.array([[k["fx"], 0, k["cx"]], [0, k["fy"], k["cy"]], [0, 0, 1.0]])
    layout = manifest.get("layout", "nocsforge")
    rows = []
    for split in ("train", "val"):
        for i in range(manifest["splits"][split]["frames_requested"]):
            if len(rows) >= n_frames:
                break
            if frame_done(root, split, i, layout):
                panels = frame_panels(frame_prefix(root, split, i, layout), K)
                scale = panel_width / panels[0].shape[1]
                size = (panel_width, int(round(panels[0].shape[0] * scale)))
                rows.append(np.hstack([cv2.resize(p, size, interpolation=cv2.INTER_AREA) for p in panels]))
    if not rows:
        return False
    sheet = np.vstack(rows)
    header = np.full((28, sheet.shape[1], 3), 255, np.uint8)
    for n, title in enumerate(["colour", "NOCS map", "depth", "masks + labels"]):
        cv2.putText(header, title, (n * panel_width + 8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
    atomic_write_bytes(Path(path), cv2.imencode(".png", np.vstack([header, sheet]))[1].tobytes())
    return True
