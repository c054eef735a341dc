"""Label-consistent synthetic batches for the estimator tests (a plain module next to the
tests: ``from nocsforge_testing.pose_batches import ...``).

Each instance: NOCS points on the three negative faces of a box of random extents (a single
view sees about half a box), ``points = ||size|| R nocs + t`` (the pose contract), a camera
0.5-1 m away; optionally the RGB side of the batch contract: intrinsics ``K``, a square crop
``crop_box`` (y1, x1, y2, x2) around the projected points resized to ``crop`` pixels, ``rgb``
(B, 3, crop, crop) in [0, 1] painted with the NOCS colour at the points' pixels, ``mask``,
``choose`` (the flattened crop pixel of each point), ``model_points`` and a ``prior``.
"""
from __future__ import annotations

import numpy as np
import torch


def random_rotations(n: int, gen: np.random.Generator) -> np.ndarray:
    q = gen.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], 1)


def box_faces(ext: np.ndarray, n: int, gen: np.random.Generator, full: bool = False) -> np.ndarray:
    """(B, n, 3) NOCS points on the faces of boxes of extents ext (B, 3): the three negative
    faces, or all six with ``full``."""
    B = len(ext)
    u = gen.uniform(-0.5, 0.5, size=(B, n, 3))
    face = gen.integers(0, 3, size=(B, n))
    side = gen.choice([-0.5, 0.5], size=(B, n)) if full else np.full((B, n), -0.5)
    np.put_along_axis(u, face[..., None], side[..., None], axis=2)
    return u * ext[:, None, :]


def make_batch(cls_ids: list[int], n: int = 96, seed: int = 0, handle_visible=None, rgb: bool = False,
               crop: int = 32, n_model: int = 64) -> dict:
    gen = np.random.default_rng(seed)
    B = len(cls_ids)
    ext = gen.uniform(0.4, 1.0, size=(B, 3))
    ext /= np.linalg.norm(ext, axis=1, keepdims=True)  # NOCS extents, unit diagonal
    nocs = box_faces(ext, n, gen)
    scale = gen.uniform(0.12, 0.3, size=B)
    R = random_rotations(B, gen)
    t = np.stack([gen.uniform(-0.1, 0.1, B), gen.uniform(-0.1, 0.1, B), gen.uniform(0.5, 1.0, B)], 1)
    points = scale[:, None, None] * np.einsum("bij,bnj->bni", R, nocs) + t[:, None, :]
    hv = np.ones(B, bool) if handle_visible is None else np.asarray(handle_visible, bool)
    batch = {
        "points": torch.tensor(points, dtype=torch.float32),
        "nocs": torch.tensor(nocs, dtype=torch.float32),
        "R": torch.tensor(R, dtype=torch.float32),
        "t": torch.tensor(t, dtype=torch.float32),
        "size": torch.tensor(ext * scale[:, None], dtype=torch.float32),
        "cls_id": torch.tensor(cls_ids, dtype=torch.long),
        "handle_visible": torch.tensor(hv),
        "model_points": torch.tensor(box_faces(ext, n_model, gen, full=True), dtype=torch.float32),
    }
    if rgb:
        batch.update(rgb_side(points, nocs, crop))
    return batch


def rgb_side(points: np.ndarray, nocs: np.ndarray, crop: int) -> dict:
    """The RGB keys of the batch contract for camera points (B, N, 3) and their NOCS."""
    B, _N, _ = points.shape
    K = np.array([[577.5, 0.0, 319.5], [0.0, 577.5, 239.5], [0.0, 0.0, 1.0]])
    uv = np.einsum("ij,bnj->bni", K, points)
    uv = uv[..., :2] / uv[..., 2:]  # (B, N, 2) pixel (x, y)
    lo, hi = uv.min(1), uv.max(1)
    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo).max(1) * 1.2 + 2.0
    boxes = np.stack([centre[:, 1] - half, centre[:, 0] - half, centre[:, 1] + half, centre[:, 0] + half], 1)
    rel = (uv - np.stack([boxes[:, 1], boxes[:, 0]], 1)[:, None]) / (2 * half)[:, None, None]
    pix = np.clip((rel * crop).astype(int), 0, crop - 1)
    choose = pix[..., 1] * crop + pix[..., 0]
    img = np.zeros((B, 3, crop * crop))
    mask = np.zeros((B, crop * crop))
    for b in range(B):
        img[b][:, choose[b]] = (nocs[b] + 0.5).T
        mask[b, choose[b]] = 1.0
    return {
        "rgb": torch.tensor(img.reshape(B, 3, crop, crop), dtype=torch.float32),
        "mask": torch.tensor(mask.reshape(B, crop, crop), dtype=torch.float32),
        "choose": torch.tensor(choose, dtype=torch.long),
        "crop_box": torch.tensor(boxes, dtype=torch.float32),
        "K": torch.tensor(K, dtype=torch.float32).expand(B, 3, 3).clone(),
    }


def rotation_error_deg(R_pred: torch.Tensor, R_gt: torch.Tensor, symmetric: torch.Tensor) -> torch.Tensor:
    """(B,) degrees: the geodesic angle, or the angle between the y axes when symmetric."""
    cos_full = (((R_pred.transpose(1, 2) @ R_gt).diagonal(dim1=1, dim2=2).sum(-1) - 1) / 2).clamp(-1, 1)
    cos_y = (R_pred[..., 1] * R_gt[..., 1]).sum(-1).clamp(-1, 1)
    return torch.rad2deg(torch.acos(torch.where(symmetric, cos_y, cos_full)))
