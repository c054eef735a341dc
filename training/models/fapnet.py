"""FAP-Net (Feature Auxiliary Perception Network: "Implicit Coarse-to-Fine 3D Perception for
Category-level Object Pose Estimation from Monocular RGB Image"): RGB only at test time. No
public code; implemented from the paper, with the choices it leaves open listed in
``FAPNet.departures``.

Inference (the paper's D-FAP + GFA + estimation):

- a dilated ResNet-18 + PSP CNN gives 128-d per-pixel features of the 256x256 crop; the N =
  1024 object pixels ``choose`` give ``F_r`` (B, N, 128);
- D-FAP: a per-pixel MLP on the feature map gives the rough depth ``D_r`` (metres); the
  global information ``GI = [fx/(r-l), fy/(b-t), (l-cx)/fx, (t-cy)/fy, (r-cx)/fx, (b-cy)/fy]``
  (Eq. 3, from ``crop_box`` and ``K``) attends to ``F_r`` (cross-attention, GI the query) and
  an MLP gives one depth offset ``D_g`` per instance; ``D_c = D_r + D_g`` (by default plus the
  box depth anchor ``a_c f / side``, a stated departure: see ``FAPNet.departures``);
- the chosen pixels are back-projected with ``K`` at depth ``D_c``: predicted camera points
  ``P_c`` (B, N, 3) metres, OpenCV camera frame;
- GFA: one graph layer whose receptive field joins the k/2 nearest points (point distance)
  and the k/2 nearest features (feature distance) ("RF-PF"); edge features
  ``[f_i, f_j - f_i, p_j - p_i]``, shared MLP, max over the neighbours, residual: ``F_c``;
- ``F_o = MLP(F_c)``; NOCS points ``P_o = MLP(F_o)`` (the ``nocs`` output);
- estimation: per point ``[F_c, F_o, MLP(P_c - mean P_c), MLP(P_o)]``, shared MLP, average
  pool, MLP heads: R (6D, y first), t (residual to the mean of ``P_c``), size (residual to the
  category mean).

Training-only teachers (they read the instance's depth points ``points``, aligned with
``choose``, and their NOCS; ``forward`` never reads them, ``loss`` runs them):

- S-FAP: a PointNet++ MSG autoencoder on the camera points ``P~_c`` -> per-point ``F~_r``
  (128-d) -> MLP -> ``P~_r``;
- P-FAP: one siamese PointNet++ MSG applied to ``P~_c`` and to the object-frame points
  ``P~_o`` -> ``F~_c``, ``F~_o``; an MLP position encoding ``F~_p`` of ``P~_c``; a pose head on
  ``[F~_c, F~_r, F~_p]`` (the ``L_pose`` term).

Loss (Eq. 9), switched by ``set_epoch``: epochs < 10: ``L_shape1`` (smooth-L1 P~_r vs P~_c) +
``L_depth`` (value + gradient + normal) + ``L_mse1`` (F_r vs F~_r); from epoch 10:
``10 (L_mse2 + L_mse3)`` (F_c vs F~_c, F_o vs F~_o) + ``L_shape2`` (smooth-L1 P_o vs NOCS)
+ ``L_pose`` (teacher head) + ``L_main`` (Eq. 8: L2 of R, t, s).

Parameters at the paper's widths: 19.8 M counted over everything built (CNN 14.4 M, the two
PointNet++ teachers 2.4 M each, the rest 0.5 M); the paper's 19 M (21 M without the siamese
weight sharing, i.e. one more PointNet++) reads as the full training model, teachers included.
"""
from __future__ import annotations

import itertools
from typing import Literal

import torch
from pydantic import Field, model_validator
from torch import nn
from torch.nn import functional as F

from nocsforge_core.config import StrictModel
from nocsforge_core.categories import SYMMETRIC_IDS
from training.boxes import box_depth, box_ray
from training.models.base import PoseModel
from training.models.gcn3d import gather_rows, knn_index
from training.models.layers import rotation_from_6d
from training.models.pointnet2 import (
    FP_MLPS,
    NPOINTS,
    NSAMPLES,
    RADII,
    SA_MLPS,
    Pointnet2MSG,
)
from training.models.resnet_psp import ResNetPSP


class FAPNetConfig(StrictModel):
    """Hyper-parameters of :class:`FAPNet`; defaults are the paper's where it gives them."""

    feature_dim: int = Field(128, ge=4, description="per-pixel / per-point feature width (paper: 128)")
    cnn_base: int = Field(64, ge=4, description="first ResNet-18 stage width (64 = ResNet-18)")
    psp_channels: int = Field(512, ge=16)
    gfa_neighbours: int = Field(16, ge=2, description="RF-PF: half by point, half by feature distance")
    attn_heads: int = Field(4, ge=1)
    head_dim: int = Field(256, ge=8, description="width of the estimation head")
    pn2_npoints: tuple[int, ...] = NPOINTS
    pn2_radii: tuple[tuple[float, ...], ...] = RADII
    pn2_nsamples: tuple[tuple[int, ...], ...] = NSAMPLES
    pn2_sa_mlps: tuple[tuple[tuple[int, ...], ...], ...] = SA_MLPS
    pn2_fp_mlps: tuple[tuple[int, ...], ...] = FP_MLPS
    siamese: bool = Field(True, description="one PointNet++ for camera and object points (False: two)")
    switch_epoch: int = Field(10, ge=0, description="first epoch of the second loss phase")
    feature_weight: float = Field(10.0, ge=0, description="lambda of Eq. 9")
    depth_anchor: bool = Field(True, description="D_r + D_g as a residual (m) to the box depth a_c f / side "
                                                 "(False: the paper's D_r + D_g alone)")
    box_ray: bool = Field(True, description="t as a residual to the box centre's ray at the points' mean depth "
                                            "(False: a residual to the points' mean)")
    test_pixels: Literal["mask", "depth"] = Field("mask", description="pixels read at evaluation: 'mask', N spread "
                                                  "over the crop's instance mask alone (RGB only); 'depth', the "
                                                  "batch's choose, mask pixels with valid depth (a depth signal)")

    @model_validator(mode="after")
    def _teacher_width(self) -> FAPNetConfig:
        if self.pn2_fp_mlps[0][-1] != self.feature_dim:
            raise ValueError(f"pn2_fp_mlps[0][-1] must equal feature_dim ({self.feature_dim}): the teachers' "
                             "features supervise the student's")
        if self.feature_dim % self.attn_heads:
            raise ValueError("feature_dim must be a multiple of attn_heads")
        return self


def pmlp(dims: list[int], last_act: bool = False) -> nn.Sequential:
    """Point-wise MLP on the last axis (Linear + ReLU)."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(itertools.pairwise(dims)):
        layers.append(nn.Linear(a, b))
        if i < len(dims) - 2 or last_act:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def global_information(K: torch.Tensor, crop_box: torch.Tensor) -> torch.Tensor:
    """(B, 6) GI of Eq. 3 from K (B, 3, 3) and crop_box (B, 4) (y1, x1, y2, x2) pixels."""
    fx, fy, cx, cy = K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2]
    t, l, b, r = crop_box.unbind(-1)
    return torch.stack([fx / (r - l), fy / (b - t), (l - cx) / fx, (t - cy) / fy, (r - cx) / fx, (b - cy) / fy], -1)


def back_project(choose: torch.Tensor, depth: torch.Tensor, K: torch.Tensor, crop_box: torch.Tensor,
                 hw: tuple[int, int]) -> torch.Tensor:
    """(B, N, 3) camera points (m) of crop pixels ``choose`` (B, N) at ``depth`` (B, N) m.
    Pixel centres of the resized crop are mapped back to image pixels through ``crop_box``
    (pixel edges), then to OpenCV's pixel-centre coordinates (the centre of pixel c is at c)."""
    H, W = hw
    row, col = (choose // W).to(depth.dtype), (choose % W).to(depth.dtype)
    y1, x1, y2, x2 = crop_box.unbind(-1)
    u = x1[:, None] + (col + 0.5) * ((x2 - x1) / W)[:, None] - 0.5
    v = y1[:, None] + (row + 0.5) * ((y2 - y1) / H)[:, None] - 0.5
    x = (u - K[:, None, 0, 2]) / K[:, None, 0, 0] * depth
    y = (v - K[:, None, 1, 2]) / K[:, None, 1, 1] * depth
    return torch.stack([x, y, depth], dim=-1)


def mask_pixels(mask: torch.Tensor, fallback: torch.Tensor) -> torch.Tensor:
    """(B, N) int64 flat crop indices: N pixels evenly spaced (row-major) over each instance's
    crop mask (B, H, W) bool, repeated when it has fewer than N; deterministic, so a prediction
    does not depend on an RNG. An empty mask keeps that row of ``fallback`` (B, N)."""
    B, N = fallback.shape
    out = fallback.clone()
    flat = mask.flatten(1)
    for b in range(B):
        idx = flat[b].nonzero()[:, 0]
        if len(idx):
            out[b] = idx[torch.linspace(0, len(idx) - 1, N, device=idx.device).round().long()]
    return out


def gather_pixels(fmap: torch.Tensor, choose: torch.Tensor) -> torch.Tensor:
    """fmap (B, C, H, W) at flat pixel indices choose (B, N) -> (B, N, C)."""
    flat = fmap.flatten(2)
    return torch.gather(flat, 2, choose[:, None].expand(-1, flat.shape[1], -1)).transpose(1, 2)


class GeometryFeatureAugmentation(nn.Module):
    """GFA: graph layer over the RF-PF receptive field (point and feature neighbours)."""

    def __init__(self, dim: int, neighbours: int) -> None:
        super().__init__()
        self.k = neighbours
        self.edge = pmlp([2 * dim + 3, dim, dim], last_act=True)

    def forward(self, pts: torch.Tensor, feat: torch.Tensor) -> torch.Tensor:
        half = max(self.k // 2, 1)
        idx = torch.cat([knn_index(pts, half), knn_index(feat, half)], dim=-1)
        nf, npts = gather_rows(feat, idx), gather_rows(pts, idx)
        centre = feat[:, :, None].expand_as(nf)
        edge = torch.cat([centre, nf - centre, npts - pts[:, :, None]], dim=-1)
        return feat + self.edge(edge).amax(dim=2)


class PoseHead(nn.Module):
    """Per-point features -> shared MLP -> average pool -> R (6D), t residual, size residual."""

    def __init__(self, c_in: int, dim: int) -> None:
        super().__init__()
        self.point = pmlp([c_in, dim, dim], last_act=True)
        self.rot, self.t, self.s = (pmlp([dim, dim // 2, k]) for k in (6, 3, 3))

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        g = self.point(x).mean(dim=1)
        r = self.rot(g)
        return rotation_from_6d(r[:, :3], r[:, 3:]), self.t(g), self.s(g)


class FAPNet(PoseModel):
    """FAP-Net: RGB crop + box + intrinsics -> depth, camera points, NOCS, pose and size."""

    Config = FAPNetConfig
    sees_depth = False  # points supervise training only: a study's floor is the RGB-only trivial predictor
    needs_rgb = True
    needs_intrinsics = True
    symmetric_ids = SYMMETRIC_IDS
    reference = "FAP-Net: Implicit Coarse-to-Fine 3D Perception for Category-level Object Pose Estimation from " \
                "Monocular RGB Image (no public code)"
    faithful = "partial"
    departures = (
        ("CNN: a dilated ResNet-18 + PSP head trained from scratch (the paper cites a multi-scale network [27] "
        "without widths); PSP bottleneck 512"),
        ("D-FAP cross-attention: GI embedded to one query token attending over the N pixel features (4 heads); "
        "the offset MLP reads the attended token (the paper points to a video for the structure)"),
        ("depth loss: L1 of depth + L1 of horizontal/vertical depth differences + (1 - cos) of normals from those "
        "differences, all on crop pixels that hold a depth point (the paper's details are in a video)"),
        "GFA: one EdgeConv-style layer over 8 point + 8 feature neighbours, residual",
        ("teacher features are detached where they supervise the student (MSE terms); teachers learn from their "
        "own terms (L_shape1 in phase 1, L_pose in phase 2)"),
        ("P-FAP's object-frame points are the NOCS scaled by the ground-truth size diagonal (metric object frame) "
        "so that one PointNet++ (radii in metres) serves both inputs"),
        "size is a residual to the category mean",
        ("box_ray (default on): t is a residual (m) to the ray through the box centre at the mean depth of P_c; "
         "the mean of P_c sits on the visible surface and its ray on the mask centroid, both offset from the "
         "object centre (False: a residual to the mean of P_c)"),
        ("depth_anchor (default on): D_c = z_box + D_r + D_g, with z_box = a_c f / side the depth at which the "
         "category's apparent size a_c (m; 0.75 |mean size| times a learnt per-category gain) spans the box's longer "
         "edge (pixels), f = (fx + fy) / 2. The paper's GI carries f / side, but an MLP learns the product with a "
         "per-category size slowly; the anchor starts the model near the RGB-only trivial predictor's depth"),
        ("cpu recipe: phase two from epoch 4 and feature-mimicry weight 1 (the paper: epoch 10 and 10; the gpu recipe "
        "keeps those: model.params.switch_epoch, feature_weight), chosen on the quick dataset's val split"),
        ("both recipes canonicalise the ground truth of y-symmetric instances about y (SPD's rule; the augment "
        "step canonicalize_symmetric): the paper's L2 rotation loss would ask for an arbitrary spin"),
        ("gpu recipe: 20 passes over the training instances (the paper gives epochs, no iteration count)"),
        ("at evaluation the N pixels are spread evenly over the crop's instance mask (test_pixels: mask; the paper "
        "samples N mask pixels at random); in training they are the depth points' pixels, which the depth "
        "terms need (test_pixels: depth keeps those at evaluation too)"),
    )

    def __init__(self, config: FAPNetConfig | None = None, **params) -> None:
        super().__init__()
        self.config = cfg = config if config is not None else FAPNetConfig(**params)
        d = cfg.feature_dim
        self.epoch = 0
        self.cnn = ResNetPSP(d, cfg.cnn_base, cfg.psp_channels)
        self.depth_head = nn.Sequential(nn.Conv2d(d, d // 2, 1), nn.ReLU(), nn.Conv2d(d // 2, 1, 1))
        self.gi_embed = pmlp([6, d, d])
        self.attn = nn.MultiheadAttention(d, cfg.attn_heads, batch_first=True)
        self.offset = pmlp([d, d // 2, 1])
        # log of the per-category gain on 0.75 |mean size|: the apparent size of the depth anchor.
        self.log_apparent_gain = nn.Parameter(torch.zeros(self.mean_size.shape[0])) if cfg.depth_anchor else None
        self.gfa = GeometryFeatureAugmentation(d, cfg.gfa_neighbours)
        self.to_object = pmlp([d, d, d], last_act=True)
        self.nocs_head = pmlp([d, d // 2, 3])
        self.enc_c, self.enc_o = pmlp([3, d // 2, d // 2], True), pmlp([3, d // 2, d // 2], True)
        self.head = PoseHead(3 * d, cfg.head_dim)
        self.feature_dim = cfg.head_dim
        # Teachers (training only).
        pn2 = {"npoints": cfg.pn2_npoints, "radii": cfg.pn2_radii, "nsamples": cfg.pn2_nsamples, "sa_mlps": cfg.pn2_sa_mlps,
                   "fp_mlps": cfg.pn2_fp_mlps}
        self.shape_ae = Pointnet2MSG(**pn2)
        self.shape_decoder = pmlp([d, d, 3])
        self.siamese_c = Pointnet2MSG(**pn2)
        self.siamese_o = self.siamese_c if cfg.siamese else Pointnet2MSG(**pn2)
        self.pos_enc = pmlp([3, d // 2, d], True)
        self.teacher_head = PoseHead(3 * d, cfg.head_dim)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    # -- student (inference) ------------------------------------------------------------------
    def _student(self, batch: dict) -> dict:
        rgb, choose, K, box = batch["rgb"], batch["choose"], batch["K"], batch["crop_box"]
        fmap = self.cnn(rgb)
        H, W = fmap.shape[-2:]
        f_r = gather_pixels(fmap, choose)
        d_r = self.depth_head(fmap)[:, 0]  # (B, H, W) rough depth
        q = self.gi_embed(global_information(K, box))[:, None]
        fused, _ = self.attn(q, f_r, f_r, need_weights=False)
        d_g = self.offset(fused[:, 0])  # (B, 1)
        depth_map = d_r + d_g[:, :, None]
        if self.log_apparent_gain is not None:
            depth_map = depth_map + self.box_depth(batch["cls_id"], K, box)[:, None, None]
        z = torch.gather(depth_map.flatten(1), 1, choose)
        p_c = back_project(choose, z, K, box, (H, W))
        f_c = self.gfa(p_c, f_r)
        f_o = self.to_object(f_c)
        p_o = self.nocs_head(f_o)
        centre = p_c.mean(dim=1)
        g_in = torch.cat([f_c, f_o, self.enc_c(p_c - centre[:, None]), self.enc_o(p_o)], dim=-1)
        R, t_res, s_res = self.head(g_in)
        t_base = box_ray(box, K) * centre[:, 2:] if self.config.box_ray else centre
        return {"R": R, "t": t_base + t_res, "size": (self.mean_size[batch["cls_id"]] + s_res).clamp_min(1e-4),
                "nocs": p_o, "depth_map": depth_map, "f_r": f_r, "f_c": f_c, "f_o": f_o, "pooled": g_in.mean(dim=1)}

    def box_depth(self, cls_id: torch.Tensor, K: torch.Tensor, crop_box: torch.Tensor) -> torch.Tensor:
        """(B,) metres: ``a_c f / side``, the depth anchor (see ``departures``); crop_box (B, 4)
        y1 x1 y2 x2 pixels, the square around the mask's box, so side is its longer edge."""
        apparent = 0.75 * self.mean_size[cls_id].norm(dim=1) * self.log_apparent_gain[cls_id].exp()
        return box_depth(crop_box, K, apparent)

    def encode(self, batch: dict) -> torch.Tensor:
        """(B, 3 * feature_dim): the estimation head's input, averaged over the points."""
        return self._student(batch)["pooled"]

    def forward(self, batch: dict) -> dict:
        """Reads ``rgb``, ``choose``, ``K``, ``crop_box``, ``cls_id`` only (never ``points``); at
        evaluation with ``test_pixels: mask`` (the default) also ``mask`` and not ``choose``: the
        pixels come from the crop's instance mask alone, since ``choose`` holds only pixels with
        valid depth, which an RGB-only model must not be told."""
        if self.training or self.config.test_pixels == "depth":
            return self._student(batch)
        pred = self._student({**batch, "choose": mask_pixels(batch["mask"], batch["choose"])})
        return {**pred, "mask_pixels": True}

    # -- teachers and loss ----------------------------------------------------------------------
    def _teachers(self, batch: dict) -> dict:
        p_c = batch["points"]
        f_r = self.shape_ae(p_c).transpose(1, 2)  # (B, N, d)
        p_obj = batch["nocs"] * batch["size"].norm(dim=-1)[:, None, None]
        f_c = self.siamese_c(p_c).transpose(1, 2)
        f_o = self.siamese_o(p_obj).transpose(1, 2)
        centre = p_c.mean(dim=1)
        R, t_res, s_res = self.teacher_head(torch.cat([f_c, f_r, self.pos_enc(p_c - centre[:, None])], dim=-1))
        return {"f_r": f_r, "p_r": self.shape_decoder(f_r), "f_c": f_c, "f_o": f_o, "R": R, "t": centre + t_res,
                "size": (self.mean_size[batch["cls_id"]] + s_res).clamp_min(1e-4)}

    def depth_loss(self, depth_map: torch.Tensor, batch: dict) -> dict[str, torch.Tensor]:
        """Value, gradient and normal terms on the crop pixels holding a depth point."""
        B, H, W = depth_map.shape
        gt = torch.zeros(B, H * W, device=depth_map.device, dtype=depth_map.dtype)
        valid = torch.zeros(B, H * W, device=depth_map.device, dtype=torch.bool)
        gt.scatter_(1, batch["choose"], batch["points"][..., 2])
        valid.scatter_(1, batch["choose"], True)
        gt, valid = gt.view(B, H, W), valid.view(B, H, W)
        value = (depth_map - gt).abs()[valid].mean()
        dx, dx_gt = depth_map[..., 1:] - depth_map[..., :-1], gt[..., 1:] - gt[..., :-1]
        dy, dy_gt = depth_map[:, 1:] - depth_map[:, :-1], gt[:, 1:] - gt[:, :-1]
        vx, vy = valid[..., 1:] & valid[..., :-1], valid[:, 1:] & valid[:, :-1]
        zero = depth_map.sum() * 0
        grad = ((dx - dx_gt).abs()[vx].mean() if vx.any() else zero) + ((dy - dy_gt).abs()[vy].mean() if vy.any() else zero)
        both = vx[:, :-1] & vy[..., :-1]
        if both.any():
            n = F.normalize(torch.stack([-dx[:, :-1], -dy[..., :-1], torch.ones_like(dx[:, :-1])], -1), dim=-1)
            n_gt = F.normalize(torch.stack([-dx_gt[:, :-1], -dy_gt[..., :-1], torch.ones_like(dx[:, :-1])], -1), dim=-1)
            normal = (1 - (n * n_gt).sum(-1))[both].mean()
        else:
            normal = zero
        return {"depth": value, "depth_grad": grad, "depth_normal": normal}

    @staticmethod
    def pose_l2(pred: dict, batch: dict) -> torch.Tensor:
        """Eq. 8: ||R - R_gt||_F + ||t - t_gt|| + ||s - s_gt||, averaged over the batch."""
        return ((pred["R"] - batch["R"]).flatten(1).norm(dim=-1) + (pred["t"] - batch["t"]).norm(dim=-1)
                + (pred["size"] - batch["size"]).norm(dim=-1)).mean()

    def loss(self, pred: dict, batch: dict) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Eq. 9, phase by ``set_epoch`` (see the module docstring); parts are unweighted."""
        cfg = self.config
        if pred.get("mask_pixels"):  # the mimicry terms pair pixel i with point i: the batch's own pixels
            pred = self._student(batch)
        teach = self._teachers(batch)
        if self.epoch < cfg.switch_epoch:
            parts = {"shape1": F.smooth_l1_loss(teach["p_r"], batch["points"]),
                     **self.depth_loss(pred["depth_map"], batch),
                     "mse1": F.mse_loss(pred["f_r"], teach["f_r"].detach())}
            return sum(parts.values()), parts
        parts = {"mse2": F.mse_loss(pred["f_c"], teach["f_c"].detach()),
                 "mse3": F.mse_loss(pred["f_o"], teach["f_o"].detach()),
                 "shape2": F.smooth_l1_loss(pred["nocs"], batch["nocs"]),
                 "pose": self.pose_l2(teach, batch),
                 "main": self.pose_l2(pred, batch)}
        total = cfg.feature_weight * (parts["mse2"] + parts["mse3"]) + parts["shape2"] + parts["pose"] + parts["main"]
        return total, parts
