"""Point-cloud augmentation: jitter, outliers, dropout, and resampling to N points.

All noise is drawn in metres and is independent of where the points are (GPV-Pose's
``defor_3D_pc`` scales the noise with the camera-frame coordinates, several cm at 0.7 m; not
here). Labels stay exact where the augmentation is a relabelling: outliers get the NOCS
coordinates their position implies through the pose; dropout and resampling index ``points``
and ``nocs`` with the same rows.

- ``jitter``: ``x + clip(sigma N(0, 1), -clip, clip)``, sigma 1 mm, clip 5 mm (SPD, Tian et al.,
  ECCV 2020; DPDN; Query6DoF). RBP-Pose uses sigma 2 mm.
- ``outliers`` (Query6DoF, Wang et al., ICCV 2023): with p = 0.1 replace 1-10 points (of 1024)
  by ``t + U(0, 1)^3 * 0.6 size`` (camera axes, the published recipe; ``centered: true`` draws
  ``t + (U - 0.5) * 0.6 size`` around the object instead).
- ``dropout`` (ours; no published default): drop about ``U(0, max_ratio)`` of the points —
  uniformly at random, or (``mode: occlusion``) those beyond a random plane, like a partial
  occluder — and refill their rows with copies of kept points, so the batch stays (B, N, 3).
"""
from __future__ import annotations

from typing import ClassVar, Literal

import numpy as np
import torch
from pydantic import Field, model_validator

from augment.draws import rand, randn, randn_quantized
from augment.step import check_rng, check_sample, PER_POINT_KEYS, Step, xp_of


class Jitter(Step):
    """Gaussian point noise in metres, clipped (SPD / DPDN / Query6DoF)."""

    name: Literal["jitter"] = "jitter"
    p: float = Field(1.0, ge=0.0, le=1.0)
    sigma_m: float = Field(0.001, ge=0.0)
    clip_m: float = Field(0.005, ge=0.0)
    needs: ClassVar[tuple[str, ...]] = ("points",)

    def _draw_numpy(self, rng, sample):
        noise = self.sigma_m * rng.standard_normal(np.shape(sample["points"]))
        return {"noise": np.clip(noise, -self.clip_m, self.clip_m)}

    def _draw_torch(self, generator, batch, B, N, device, dtype):
        # Drawn channel-first and handed out as the (B, N, 3) view, so the cf apply reads it
        # contiguously while the parameter keeps the numpy path's layout.
        noise = randn_quantized(generator, (B, 3, N), device, dtype, self.sigma_m, self.clip_m)
        return {"noise": noise.transpose(1, 2)}

    def _apply_numpy(self, sample, params):
        return {**sample, "points": sample["points"] + params["noise"]}

    def _apply_torch(self, cf, params):
        pts = cf["points"]  # owned by the run (to_cf): added to in place
        noise = params["noise"].transpose(1, 2).to(pts.dtype)
        idx = torch.nonzero(params["active"], as_tuple=False)[:, 0]
        if idx.numel() == len(pts):
            pts.add_(noise)
        elif idx.numel():
            pts.index_add_(0, idx, noise.index_select(0, idx))
        return {**cf, "points": pts}


class Outliers(Step):
    """Query6DoF's outliers: ``count`` distinct points replaced by points in a box of
    ``extent * size`` at ``t``; their NOCS become their object-frame position."""

    name: Literal["outliers"] = "outliers"
    p: float = Field(0.1, ge=0.0, le=1.0)
    min_count: int = Field(1, ge=0)
    max_count: int = Field(10, ge=0)
    extent: float = Field(0.6, ge=0.0)
    centered: bool = False
    needs: ClassVar[tuple[str, ...]] = ("points", "t", "size")

    @model_validator(mode="after")
    def _counts(self):
        if self.min_count > self.max_count:
            raise ValueError(f"outliers: min_count {self.min_count} > max_count {self.max_count}")
        return self

    # Which points: kmax distinct rows, one from each of kmax equal strata of the rows, the strata
    # rotated by a random base (each row equally likely). O(kmax) draws per sample instead of a
    # random key per point and a top-k, the bulk of the step's cost otherwise.
    def _draw_numpy(self, rng, sample):
        n = len(sample["points"])
        return {
            "count": np.int64(rng.integers(self.min_count, self.max_count + 1)),
            "base": np.int64(rng.integers(0, max(n, 1))),
            "slot": rng.random(self.max_count),
            "u": rng.random((self.max_count, 3)),
        }

    def _draw_torch(self, generator, batch, B, N, device, dtype):
        g = generator.device
        count = torch.randint(self.min_count, self.max_count + 1, (B,), generator=generator, device=g).to(device)
        base = torch.randint(0, max(N, 1), (B,), generator=generator, device=g).to(device)
        return {"count": count, "base": base, "slot": rand(generator, (B, self.max_count), device, dtype), "u": rand(generator, (B, self.max_count, 3), device, dtype)}

    def _offset(self, u):
        return (u - 0.5 if self.centered else u) * self.extent

    @staticmethod
    def _rows(base, slot, n: int, kmax: int):
        """(…, kmax) distinct rows: slot j falls in stratum j (width n // kmax), rotated by base."""
        xp = xp_of(slot)
        width = n // kmax
        j = np.arange(kmax) if xp is np else torch.arange(kmax, device=slot.device)
        within = xp.clip(xp.floor(slot[..., :kmax] * width), 0, width - 1)
        rows = (j * width + within + base[..., None]) % n
        return rows.astype(np.int64) if xp is np else rows.long()

    def _apply_numpy(self, sample, params):
        points = np.array(sample["points"], dtype=np.float64, copy=True)
        n = len(points)
        kmax = min(self.max_count, n)
        k = min(int(params["count"]), kmax)
        if k == 0:
            return dict(sample)
        idx = self._rows(np.float64(params["base"]), np.asarray(params["slot"], dtype=np.float64), n, kmax)[:k]
        new = sample["t"] + self._offset(params["u"][:k]) * sample["size"]
        points[idx] = new
        out = {**sample, "points": points}
        if "nocs" in sample:
            # The label of an outlier is where it is in the object frame, so the pose still holds.
            check_sample(sample, ("R",), self.name)
            nocs = np.array(sample["nocs"], dtype=np.float64, copy=True)
            nocs[idx] = (new - sample["t"]) @ sample["R"] / np.linalg.norm(sample["size"])
            out["nocs"] = nocs
        return out

    def _apply_torch(self, cf, params):
        pts = cf["points"]
        n = pts.shape[-1]
        kmax = min(self.max_count, n)
        if kmax == 0:
            return dict(cf)
        take = (torch.arange(kmax, device=pts.device)[None, :] < params["count"][:, None]) & params["active"][:, None]
        b, j = torch.nonzero(take, as_tuple=True)  # the (sample, slot) pairs that get an outlier
        if b.numel() == 0:
            return dict(cf)
        rows = self._rows(params["base"].to(torch.float64), params["slot"].to(torch.float64), n, kmax)[b, j]
        t, size = cf["t"].index_select(0, b), cf["size"].index_select(0, b)
        new = t + self._offset(params["u"][b, j].to(pts.dtype)) * size  # (m, 3) camera frame, metres
        xyz = torch.arange(3, device=pts.device)[None, :]
        where = (b[:, None], xyz, rows[:, None])
        out = dict(cf)
        out["points"] = pts.index_put_(where, new)  # in place: owned by the run; rows distinct per sample
        if "nocs" in cf:
            R = cf["R"].index_select(0, b)
            nocs_new = torch.bmm(R.transpose(1, 2), (new - t)[:, :, None])[:, :, 0] / torch.linalg.vector_norm(size, dim=-1, keepdim=True)
            out["nocs"] = cf["nocs"].index_put_(where, nocs_new.to(cf["nocs"].dtype))
        return out


class Dropout(Step):
    """Drop about ``ratio ~ U(0, max_ratio)`` of the points and put copies of random kept points in
    their rows, so N stays. ``random``: each point with probability ``ratio``; ``occlusion``: the
    points beyond a plane normal to a random direction, placed at ``1 - ratio`` of the points'
    projected extent. At least one point is always kept."""

    name: Literal["dropout"] = "dropout"
    p: float = Field(0.5, ge=0.0, le=1.0)
    max_ratio: float = Field(0.2, ge=0.0, lt=1.0)
    mode: Literal["random", "occlusion"] = "random"
    needs: ClassVar[tuple[str, ...]] = ("points",)

    def _draw_numpy(self, rng, sample):
        n = len(sample["points"])
        return {
            "ratio": np.float64(self.max_ratio * rng.random()),
            "scores": rng.random(n),
            "direction": rng.standard_normal(3),
            "fill": rng.random(n),
        }

    def _draw_torch(self, generator, batch, B, N, device, dtype):
        return {
            "ratio": self.max_ratio * rand(generator, (B,), device, dtype),
            "scores": rand(generator, (B, N), device, dtype),
            "direction": randn(generator, (B, 3), device, dtype),
            "fill": rand(generator, (B, N), device, dtype),
        }

    def _apply_numpy(self, sample, params):
        pts = np.asarray(sample["points"])
        n = len(pts)
        if self.mode == "occlusion":
            proj = pts @ params["direction"]
            lo, hi = proj.min(), proj.max()
            kept = proj <= lo + (1.0 - params["ratio"]) * (hi - lo)
        else:
            kept = params["scores"] >= params["ratio"]
        if not kept.any():
            kept[0] = True
        kept_rows = np.nonzero(kept)[0]
        pick = np.minimum((params["fill"] * len(kept_rows)).astype(np.int64), len(kept_rows) - 1)
        idx = np.where(kept, np.arange(n), kept_rows[pick])
        return {**sample, **{k: np.asarray(sample[k])[idx] for k in PER_POINT_KEYS if k in sample}}

    def _apply_torch(self, cf, params):
        pts = cf["points"]
        B, _, n = pts.shape
        ratio = params["ratio"].to(pts.dtype)[:, None]
        if self.mode == "occlusion":
            proj = (params["direction"].to(pts.dtype)[:, None, :] @ pts)[:, 0, :]  # (B, N)
            lo, hi = proj.amin(1, keepdim=True), proj.amax(1, keepdim=True)
            kept = proj <= lo + (1.0 - ratio) * (hi - lo)
        else:
            kept = params["scores"].to(pts.dtype) >= ratio
        kept[:, 0] |= ~kept.any(1)
        # Kept rows of all samples, row-major: sample b's kept rows start at offset[b] (this
        # replaces a per-sample sort or searchsorted, both far slower on CPU).
        rows = torch.nonzero(kept, as_tuple=True)[1]
        count = kept.sum(1)
        offset = torch.cumsum(count, 0) - count
        pick = torch.minimum((params["fill"].to(torch.float64) * count[:, None]).long(), count[:, None] - 1)
        j = torch.arange(n, device=pts.device)[None, :]
        idx = torch.where(kept | ~params["active"][:, None], j, rows[offset[:, None] + pick])
        idx3 = idx[:, None, :].expand(B, 3, n)
        out = {**cf, "points": pts.gather(2, idx3)}
        if "nocs" in cf:
            out["nocs"] = cf["nocs"].gather(2, idx3)
        if isinstance(cf.get("choose"), torch.Tensor) and cf["choose"].shape == (B, n):
            out["choose"] = cf["choose"].gather(1, idx.to(cf["choose"].device))
        return out


def resample_indices(num_points: int, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n,) int64 row indices: n distinct rows when ``num_points >= n``; otherwise every row
    once (shuffled) plus ``n - num_points`` rows drawn with replacement."""
    check_rng(rng, "resample")
    if num_points < 1:
        raise ValueError(f"resample: need at least one point to resample to {n}, got {num_points}")
    if n < 1:
        raise ValueError(f"resample: n must be >= 1, got {n}")
    if num_points >= n:
        return rng.choice(num_points, n, replace=False).astype(np.int64)
    return np.concatenate([rng.permutation(num_points), rng.integers(0, num_points, n - num_points)]).astype(np.int64)


def resample(points: np.ndarray, n: int, rng: np.random.Generator, *aligned: np.ndarray) -> tuple[np.ndarray, ...]:
    """Resample ``points (N, 3)`` to ``(n, 3)``; every array in ``aligned`` (e.g. NOCS ``(N, 3)``)
    is indexed with the same rows, so labels stay aligned. Returns ``(points, *aligned)``."""
    points = np.asarray(points)
    for i, a in enumerate(aligned):
        if len(a) != len(points):
            raise ValueError(f"resample: aligned array {i} has {len(a)} rows, points have {len(points)}")
    idx = resample_indices(len(points), n, rng)
    return (points[idx], *(np.asarray(a)[idx] for a in aligned))


def resample_sample(sample: dict, n: int, rng: np.random.Generator) -> dict:
    """A sample with ``points`` and its per-point arrays (``nocs``, ``choose``) resampled to n
    rows together."""
    if "points" not in sample:
        raise KeyError(f"resample_sample needs sample['points']; the sample has keys {sorted(sample)}")
    keys = [k for k in PER_POINT_KEYS if k in sample]
    arrays = resample(sample["points"], n, rng, *(sample[k] for k in keys[1:]))
    return {**sample, **dict(zip(keys, arrays))}
