"""Pose from predicted correspondences, for the estimators that predict NOCS coordinates of
their input points (SPD, Tian et al., ECCV 2020; SGPA, Chen & Dou, ICCV 2021): a batched
Umeyama fit in torch (cheap, used while training), SPD's RANSAC + Umeyama per instance (used
at prediction), a similarity ICP that refines such a fit against a reconstructed model, the
symmetric-ground-truth canonicalisation of SPD's data loader, and the
squared Chamfer distance of SPD's loss.

Frames: NOCS points (unit-diagonal box, +y up) and camera points (OpenCV, metres) with
``X_cam = s R X_nocs + t``.
"""
from __future__ import annotations


import numpy as np
import torch

from nocsforge_core.seeds import hash_int, stable_seed
from nocsforge_core.geometry import umeyama
from nocsforge_readers.pose_recovery import RANSAC, ransac_umeyama


@torch.no_grad()
def umeyama_batch(source: torch.Tensor, target: torch.Tensor,
                  weights: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Least-squares similarities ``target ~ s R source + t`` (Umeyama, TPAMI 1991), batched.

    source, target: (B, N, 3); weights: (B, N) >= 0 per point (None: all 1; each row needs a
    positive sum). Returns s (B,), R (B, 3, 3) (det +1: the reflection case flips the last
    singular direction, as :func:`nocsforge_core.geometry.umeyama`), t (B, 3), in the input dtype.
    Solved in float64; no gradient.
    """
    x, y = source.double(), target.double()
    w = torch.ones(x.shape[:2], dtype=x.dtype, device=x.device) if weights is None else weights.double()
    w = (w / w.sum(dim=1, keepdim=True).clamp_min(1e-12))[..., None]  # (B, N, 1), rows sum to 1
    mx, my = (w * x).sum(1, keepdim=True), (w * y).sum(1, keepdim=True)
    xc, yc = x - mx, y - my
    sigma = yc.transpose(1, 2) @ (w * xc)
    U, D, Vh = torch.linalg.svd(sigma)
    sign = torch.ones_like(D)
    sign[:, 2] = torch.sign(torch.linalg.det(U) * torch.linalg.det(Vh))
    sign[sign == 0] = 1.0
    R = U @ torch.diag_embed(sign) @ Vh
    var_x = (w * xc ** 2).sum(dim=(1, 2))
    s = (D * sign).sum(-1) / var_x.clamp_min(1e-12)
    t = my[:, 0] - s[:, None] * (R @ mx[:, 0, :, None])[..., 0]
    return s.to(source.dtype), R.to(source.dtype), t.to(source.dtype)


@torch.no_grad()
def refine_to_model(s: torch.Tensor, R: torch.Tensor, t: torch.Tensor, points: torch.Tensor, model: torch.Tensor,
                    iters: int, keep: float = 0.9) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Similarity ICP of observed points to a reconstructed model, batched: each iteration
    maps ``points`` (B, N, 3) camera m into NOCS with the current ``X_nocs = R^T (X - t) / s``,
    pairs each with its nearest point of ``model`` (B, P, 3) NOCS, drops the farthest
    ``1 - keep`` of the pairs (the mask's background and occluder points) and re-solves
    :func:`umeyama_batch` from model to points. s (B,), R (B, 3, 3), t (B, 3) as that returns.

    Why: a soft correspondence ``A M`` averages model points, so its NOCS cloud is shrunk
    towards the centre and Umeyama's scale comes out too large (GSNet, measured here: spread
    0.75 of the ground truth's, scale 1.33x); the model M itself keeps the full extent, and
    nearest-neighbour pairs to it carry that extent into the scale."""
    X, M = points.double(), model.double()
    s, R, t = s.double(), R.double(), t.double()
    s_start = s
    for _ in range(iters):
        nocs = (X - t[:, None]) @ R / s[:, None, None]
        dist, j = torch.cdist(nocs, M).min(dim=2)
        w = (dist <= torch.quantile(dist, keep, dim=1, keepdim=True)).double()
        s_new, R_new, t_new = umeyama_batch(torch.gather(M, 1, j[..., None].expand(-1, -1, 3)), X, w)
        # An instance keeps its last fit where the new one degenerates (all points paired with a
        # few model points: scale near 0 or non-finite). The bounds are wide on purpose: a 2x
        # region cost GSNet 7 IoU50 points, RANSAC's own scale being that far off at times.
        ok = (torch.isfinite(s_new) & (s_new > 0.1 * s_start) & (s_new < 10.0 * s_start)
              & torch.isfinite(R_new).all(dim=(1, 2)) & torch.isfinite(t_new).all(dim=1))
        s = torch.where(ok, s_new, s)
        R = torch.where(ok[:, None, None], R_new, R)
        t = torch.where(ok[:, None], t_new, t)
    return s.to(points.dtype), R.to(points.dtype), t.to(points.dtype)


def ransac_fit(nocs: np.ndarray, points: np.ndarray, seed: int) -> tuple[float, np.ndarray, np.ndarray]:
    """SPD's robust similarity (:func:`nocsforge_readers.pose_recovery.ransac_umeyama`, its
    5-point samples, 0.1-diameter threshold, 128 iterations) of NOCS (M, 3) to camera
    points (M, 3); a plain Umeyama fit on all points when RANSAC finds no hypothesis."""
    fit = None
    if len(nocs) >= RANSAC["sample_size"]:
        fit = ransac_umeyama(nocs, points, np.random.default_rng(seed), **RANSAC)
    if fit is None:
        return umeyama(nocs, points)
    s, R, t, _ = fit
    return s, R, t


@torch.no_grad()
def fit_poses(nocs: torch.Tensor, points: torch.Tensor, *, robust: bool, choose: torch.Tensor | None = None,
              keys: list | None = None, seed: int = 0,
              seeds: list[int] | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(s (B,), R (B, 3, 3), t (B, 3)) fitting ``points`` (B, N, 3) m to ``nocs`` (B, N, 3).

    ``robust``: SPD's RANSAC + Umeyama per instance on the points with distinct pixels
    (``choose`` (B, N); repeats come from padding a small mask, as SGPA's evaluation drops
    them), seeded by ``stable_seed(seed, keys[b])`` (or ``seeds[b]`` when given) so that an
    instance gets the same fit in any batch; otherwise the batched least-squares fit on all
    points.
    """
    if not robust:
        return umeyama_batch(nocs, points)
    src, dst = nocs.double().cpu().numpy(), points.double().cpu().numpy()
    sel = choose.cpu().numpy() if choose is not None else None
    out_s, out_R, out_t = [], [], []
    for b in range(len(src)):
        keep = np.unique(sel[b], return_index=True)[1] if sel is not None else slice(None)
        key = keys[b] if keys is not None else b
        rng_seed = seeds[b] if seeds is not None else stable_seed("sgpa-ransac", seed, key)
        s, R, t = ransac_fit(src[b][keep], dst[b][keep], rng_seed)
        out_s.append(s)
        out_R.append(R)
        out_t.append(t)
    as_t = lambda a: torch.as_tensor(np.asarray(a), dtype=nocs.dtype, device=nocs.device)
    return as_t(out_s), as_t(np.stack(out_R)), as_t(np.stack(out_t))


def points_seed(points: np.ndarray) -> int:
    """A 64-bit seed from an instance's input points (N, 3) (their float32 bytes): a fit seeded
    by it depends neither on the global RNG nor on the instance's place in a batch."""
    data = np.ascontiguousarray(points, np.float32).tobytes()
    return hash_int(data)


def canonical_y_rotation(R: torch.Tensor) -> torch.Tensor:
    """(B, 3, 3) rotations S about NOCS y such that ``R @ S`` is the same for every
    ``R @ R_y(a)``: SPD's map of an ambiguous rotation of a y-symmetric object to a canonical
    one (its data loader then uses ``R @ S`` and NOCS rows ``nocs @ S``). The identity where
    it is undefined (``R00 + R22 = R02 - R20 = 0``)."""
    cx = R[:, 0, 0] + R[:, 2, 2]
    sx = R[:, 0, 2] - R[:, 2, 0]
    r = torch.sqrt(cx * cx + sx * sx)
    ok = r > 1e-8
    c = torch.where(ok, cx / r.clamp_min(1e-8), torch.ones_like(cx))
    s = torch.where(ok, sx / r.clamp_min(1e-8), torch.zeros_like(sx))
    S = torch.zeros_like(R)
    S[:, 0, 0], S[:, 0, 2], S[:, 1, 1], S[:, 2, 0], S[:, 2, 2] = c, -s, 1.0, s, c
    return S


def squared_chamfer(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """SPD's Chamfer distance: mean over ``a`` (B, N, 3) of the squared distance to the
    nearest point of ``b`` (B, M, 3), plus the same from ``b`` to ``a``, averaged over the
    batch (units: the inputs' squared). Expanded as |a|^2 + |b|^2 - 2 a.b (smooth at zero
    distance, unlike the gradient of ``cdist``) after moving both sets to the mean of ``b``,
    which keeps float32 exact enough for camera-frame points a metre away."""
    centre = b.detach().mean(dim=1, keepdim=True)
    a, b = a - centre, b - centre
    d = (a.square().sum(-1)[:, :, None] + b.square().sum(-1)[:, None, :] - 2.0 * a @ b.transpose(1, 2)).clamp_min(0.0)
    return (d.min(dim=2).values.mean(dim=1) + d.min(dim=1).values.mean(dim=1)).mean()
