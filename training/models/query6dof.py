"""Query6DoF (Wang et al., "Query6DoF: Learning Sparse Queries as Implicit Shape Prior for
Category-Level 6DoF Pose Estimation", ICCV 2023; public code github hustvl/Query6DoF).

Depth points only. The points minus their mean (metres) go through a PointNet++ MSG
backbone (Qi et al., NeurIPS 2017; :mod:`training.models.pointnet2`) to 256-d per-point
features F_obj. Each category owns a set of learnable sparse queries Q_cat (64 x 256).

1. Global enhancement blocks (GEB) on Q_cat and F_obj.
2. Query deformation: an MLP maps each query to 4 (heads) x 6 (categories) kernels of 256;
   the instance's category's kernels dotted with F_obj give logits (B, N, 4M); sigmoid /
   learnable alpha, normalised by the sum over points; the 4 aggregated features per query
   -> fc -> added to the queries; residual MLP, GEB, residual MLP. Decoded sparse points
   P_i = sigmoid(MLP 256->128->3) - 0.5 (B, M, 3), supervised by Chamfer to the model points.
3. Query-to-point correspondence: the same sigmoid-normalised aggregation the other way
   (kernels from the point features, normalised over the queries) -> fc -> added to F_obj;
   concatenated with a coordinate MLP (3->32->64) of the centred points (320-d); residual
   MLP, GEB(320); NOCS head 320->128->3 (sigmoid - 0.5) supervised by the NOCS labels.
4. 320->1024->512, average pool -> f_pose (``encode``); MLP heads 512->256->6 (6D rotation,
   Zhou et al., CVPR 2019), ->3 (t residual to the points' mean), ->3 (size residual to the
   category mean ``mean_size``).

MLPs are Linear-GELU-Linear without normalisation; the backbone's shared MLPs keep their
BatchNorm. The kernel and aggregation reshapes follow the public code's memory layout (a
query's 4 aggregated rows are those at 4m..4m+3 of the (4M, D) result), so that a model here
has the published structure, not only its layer sizes.

GEB (code version, the paper says softmax): g = Conv1d(d, d, no bias)(avgpool f) (d-vector);
a = f g (one scalar per row); a = alpha (a - mean) / (std + 1e-5) + beta over the rows;
out = f + a g^T.

``queries: 0`` is the paper's "w/o Queries" ablation (its Table 5, 22.24 M parameters): the
queries are replaced by the category shape prior of SPD (Tian et al., ECCV 2020), batch
``prior`` (B, P, 3) NOCS points, through a second PointNet++ of the same configuration;
M = P then. The model then needs the prior (``needs_prior`` is set on the instance).

Losses (code ``config/run.py``, paper Sec. 3.5): smooth-L1 on the rotation's y column
(beta 0.001, mean over the batch) plus its x column averaged over the non-symmetric
instances (symmetric: bottle, bowl, can, whatever the mug's handle); t (beta 0.005) and the
size residual (beta 0.005) in metres, weight 1 each; Chamfer (squared distances, both ways)
of P_i to ``model_points`` x3; NOCS smooth-L1 (beta 0.1) x1 against the NOCS labels, those of
symmetric instances turned about y to the code's canonical pose (its dataset does this).

Frames: ``points`` (B, N, 3) metres in the OpenCV camera frame; outputs ``R`` (B, 3, 3) NOCS
-> camera, ``t`` (B, 3) m, ``size`` (B, 3) m metric extents, ``nocs`` (B, N, 3) and
``sparse_points`` (B, M, 3) in the NOCS frame (+y up, unit diagonal, centred).
"""
from __future__ import annotations

import torch
from pydantic import Field, model_validator
from torch import nn
from torch.nn import functional as F

from nocsforge_core.config import StrictModel
from nocsforge_core.categories import BY_NAME
from training.models.base import N_CLASSES, PoseModel
from training.models.layers import rotation_from_6d
from training.models.pointnet2 import NPOINTS, NSAMPLES, RADII, SA_MLPS, Pointnet2MSG

QUERY6DOF_SYMMETRIC = frozenset(BY_NAME[n].cls_id for n in ("bottle", "bowl", "can"))


class Query6DoFConfig(StrictModel):
    """Hyper-parameters of :class:`Query6DoFModel`; the defaults are the paper's / code's.

    The width fields exist so that tests can build small models; ``fp_mlps[0][-1]`` must
    equal ``dim``.
    """

    queries: int = Field(64, ge=0, description="queries per category; 0 = the no-query ablation (SPD prior + PointNet++)")
    dim: int = Field(256, ge=4, description="feature and query width")
    hidden: int = Field(1024, ge=4, description="hidden width of the Linear-GELU-Linear MLPs")
    heads: int = Field(4, ge=1, description="kernels per query (the attention's heads)")
    coord_hidden: int = Field(32, ge=1)
    coord_dim: int = Field(64, ge=1, description="coordinate-MLP output, concatenated to the features")
    point_hidden: int = Field(128, ge=1, description="hidden width of the sparse-point and NOCS decoders")
    pose_dim: int = Field(512, ge=4, description="pooled feature width (encode)")
    head_hidden: int = Field(256, ge=4, description="hidden width of the R / t / size heads")
    npoints: list[int] = Field(default_factory=lambda: list(NPOINTS))
    radii: list[list[float]] = Field(default_factory=lambda: [list(r) for r in RADII])
    nsamples: list[list[int]] = Field(default_factory=lambda: [list(k) for k in NSAMPLES])
    sa_mlps: list[list[list[int]]] = Field(default_factory=lambda: [[list(m) for m in lvl] for lvl in SA_MLPS])
    fp_mlps: list[list[int]] = Field(default_factory=lambda: [[256, 256], [256, 256], [256, 256], [512, 512]])
    w_rot: float = Field(1.0, ge=0)
    w_t: float = Field(1.0, ge=0)
    w_size: float = Field(1.0, ge=0)
    w_chamfer: float = Field(3.0, ge=0)
    w_nocs: float = Field(1.0, ge=0)

    @model_validator(mode="after")
    def _widths_agree(self) -> Query6DoFConfig:
        n = len(self.npoints)
        if not n == len(self.radii) == len(self.nsamples) == len(self.sa_mlps) == len(self.fp_mlps):
            raise ValueError("npoints, radii, nsamples, sa_mlps and fp_mlps need one entry per backbone level")
        if self.fp_mlps[0][-1] != self.dim:
            raise ValueError(f"fp_mlps[0][-1] ({self.fp_mlps[0][-1]}) must equal dim ({self.dim})")
        return self


def ffn(a: int, hidden: int, b: int) -> nn.Sequential:
    """Linear-GELU-Linear on the last axis (the code's ``MLP``)."""
    return nn.Sequential(nn.Linear(a, hidden), nn.GELU(), nn.Linear(hidden, b))


class GlobalEnhancement(nn.Module):
    """The global enhancement block (code version). (B, L, d) -> (B, L, d)."""

    def __init__(self, d: int) -> None:
        super().__init__()
        self.proj = nn.Conv1d(d, d, 1, bias=False)
        self.alpha = nn.Parameter(torch.ones(1))
        self.beta = nn.Parameter(torch.zeros(1))

    def forward(self, f: torch.Tensor) -> torch.Tensor:
        g = self.proj(f.mean(dim=1)[..., None])           # (B, d, 1)
        a = torch.bmm(f, g)                                # (B, L, 1)
        mean = a.mean(dim=1, keepdim=True)
        std = a.std(dim=1, unbiased=False, keepdim=True)
        a = self.alpha * (a - mean) / (std + 1e-5) + self.beta
        return f + torch.bmm(a, g.transpose(1, 2))


def category_kernels(raw: torch.Tensor, cat: torch.Tensor, heads: int, d: int) -> torch.Tensor:
    """The instance's category's kernels, in the code's layout.

    raw (B, L, C*heads*d) from the kernel MLP of L sources, ``cat`` (B,) 0-based category
    -> (B, d, heads*L): column j holds a kernel of source j % L (head j // L).
    """
    B, L, _ = raw.shape
    per_cat = raw.transpose(1, 2).reshape(B, -1, heads * d, L)        # (B, C, heads*d, L)
    chosen = per_cat[torch.arange(B, device=raw.device), cat]           # (B, heads*d, L)
    return chosen.reshape(B, d, heads * L)


def sigmoid_aggregate(values: torch.Tensor, logits: torch.Tensor, alpha: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The paper's sigmoid-normalised attention (eq. 4-5).

    values (B, L, d), logits (B, L, K) -> aggregated (B, K, d) and the weights (B, L, K)
    (sigmoid / alpha, each column normalised to sum 1 over the L values; alpha cancels but is
    kept, as in the code, for its effect on the clamps).
    """
    p = torch.sigmoid(logits) / alpha.clamp(min=1e-5)
    norm = p.sum(dim=1, keepdim=True).clamp(min=1e-6)                  # (B, 1, K)
    w = p / norm
    return torch.bmm(w.transpose(1, 2), values), w


def canonical_y_map(R: torch.Tensor) -> torch.Tensor:
    """(B, 3, 3) rotation S about NOCS y such that R S is the code's canonical pose of a
    y-symmetric object (its dataset maps R -> R S and NOCS rows n -> n S, which leaves the
    points unchanged since S is orthogonal)."""
    c = R[:, 0, 0] + R[:, 2, 2]
    s = R[:, 0, 2] - R[:, 2, 0]
    r = torch.sqrt(c ** 2 + s ** 2).clamp(min=1e-12)
    c, s = c / r, s / r
    S = torch.zeros_like(R)
    S[:, 1, 1] = 1
    S[:, 0, 0], S[:, 0, 2], S[:, 2, 0], S[:, 2, 2] = c, -s, s, c
    return S


class Query6DoFModel(PoseModel):
    """Query6DoF: learnable sparse category queries deformed by and matched to the instance's
    PointNet++ features, direct R / t / size regression (see the module docstring)."""

    Config = Query6DoFConfig
    needs_model_points = True
    symmetric_ids = QUERY6DOF_SYMMETRIC
    reference = ("Wang et al., Query6DoF: Learning Sparse Queries as Implicit Shape Prior for Category-Level "
                 "6DoF Pose Estimation, ICCV 2023; code github hustvl/Query6DoF")
    faithful = "partial"
    departures = (
        "PointNet++ ops in pure torch (no CUDA kernels); same semantics (FPS from index 0, first-K ball query)",
        "sparse points P_i decoded as sigmoid(MLP) - 0.5 as the paper's eq. 8; the code's P_i has no sigmoid",
        ("the rotation's x-column loss is averaged over the batch's non-symmetric instances, "
         "without the code's distributed all-reduce of that count"),
        ("queries: 0 (w/o Queries) reads nocsforge's category prior batch['prior'] and feeds it un-centred "
         "to a second PointNet++; the paper gives no more detail"),
        ("the size residual is to the training data's category means (mean_size, set by training); "
         "the code uses fixed per-category mean sizes"),
        ("prediction returns metric size and skips the code's test-time y-rotation of symmetric classes "
         "(a no-op for the NOCS metrics); the code returns a 4x4 with the scale split out"),
    )

    def __init__(self, cfg: Query6DoFConfig | None = None) -> None:
        super().__init__()
        cfg = cfg or Query6DoFConfig()
        self.cfg = cfg
        d, h, G = cfg.dim, cfg.hidden, cfg.heads

        def backbone() -> Pointnet2MSG:
            return Pointnet2MSG(0, cfg.npoints, cfg.radii, cfg.nsamples, cfg.sa_mlps, cfg.fp_mlps)

        self.backbone = backbone()
        if cfg.queries > 0:
            self.queries = nn.Parameter((2 * torch.rand(N_CLASSES, cfg.queries, d) - 1) / d)
            self.prior_backbone = None
        else:
            self.queries = None
            self.prior_backbone = backbone()
            self.needs_prior = True  # instance attribute: this variant reads batch["prior"]
        self.geb_queries, self.geb_points, self.geb_deformed = (GlobalEnhancement(d) for _ in range(3))
        self.kernels_q = ffn(d, h, G * d * N_CLASSES)   # Psi_1: kernels from the queries
        self.fc_q = nn.Linear(G * d, d)
        self.res_q1, self.res_q2 = ffn(d, h, d), ffn(d, h, d)
        self.sparse_decoder = ffn(d, cfg.point_hidden, 3)
        self.kernels_p = ffn(d, h, G * d * N_CLASSES)   # Psi_2: kernels from the points
        self.fc_p = nn.Linear(G * d, d)
        self.coord_mlp = ffn(3, cfg.coord_hidden, cfg.coord_dim)
        e = d + cfg.coord_dim
        self.res_p = ffn(e, h, e)
        self.geb_nocs = GlobalEnhancement(e)
        self.nocs_decoder = ffn(e, cfg.point_hidden, 3)
        self.to_pose = ffn(e, h, cfg.pose_dim)
        self.head_r = ffn(cfg.pose_dim, cfg.head_hidden, 6)
        self.head_t = ffn(cfg.pose_dim, cfg.head_hidden, 3)
        self.head_s = ffn(cfg.pose_dim, cfg.head_hidden, 3)
        self.alpha_q = nn.Parameter(torch.ones(1))
        self.alpha_p = nn.Parameter(torch.ones(1))

    # -- blocks ---------------------------------------------------------------------------
    def category_queries(self, batch: dict) -> torch.Tensor:
        """(B, M, d): the instance's category's queries, or the prior's PointNet++ features."""
        if self.queries is not None:
            return self.queries[batch["cls_id"] - 1]
        if "prior" not in batch:
            raise KeyError("batch['prior']: the queries: 0 variant of query6dof needs the category prior (B, P, 3)")
        return self.prior_backbone(batch["prior"].float()).transpose(1, 2)

    def deform(self, q: torch.Tensor, f: torch.Tensor, cat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Query deformation: q (B, M, d), f (B, N, d) -> deformed q (B, M, d), weights (B, N, 4M)."""
        B, M, d = q.shape
        k = category_kernels(self.kernels_q(q), cat, self.cfg.heads, d)       # (B, d, 4M)
        agg, w = sigmoid_aggregate(f, torch.bmm(f, k), self.alpha_q)           # (B, 4M, d)
        q = q + self.fc_q(agg.reshape(B, M, -1))
        q = q + self.res_q1(q)
        q = self.geb_deformed(q)
        return q + self.res_q2(q), w

    def correspond(self, q: torch.Tensor, f: torch.Tensor, cat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Query-to-point: q (B, M, d), f (B, N, d) -> f + sampled query features (B, N, d),
        weights (B, M, 4N) normalised over the queries."""
        B, N, d = f.shape
        k = category_kernels(self.kernels_p(f), cat, self.cfg.heads, d)       # (B, d, 4N)
        agg, w = sigmoid_aggregate(q, torch.bmm(q, k), self.alpha_p)           # (B, 4N, d)
        return f + self.fc_p(agg.reshape(B, N, -1)), w

    def features(self, batch: dict) -> dict:
        """Everything up to the pooled feature: ``f_pose`` (B, pose_dim), ``nocs`` (B, N, 3),
        ``sparse_points`` (B, M, 3), ``centre`` (B, 3) m, and the two weight maps."""
        points = batch["points"].float()
        centre = points.mean(dim=1)
        local = points - centre[:, None]
        cat = batch["cls_id"] - 1
        f = self.geb_points(self.backbone(local).transpose(1, 2))             # (B, N, d)
        q = self.geb_queries(self.category_queries(batch))                    # (B, M, d)
        q, w_deform = self.deform(q, f, cat)
        sparse = torch.sigmoid(self.sparse_decoder(q)) - 0.5
        f, w_corr = self.correspond(q, f, cat)
        h = torch.cat([f, self.coord_mlp(local)], dim=-1)                      # (B, N, d + 64)
        h = self.geb_nocs(h + self.res_p(h))
        nocs = torch.sigmoid(self.nocs_decoder(h)) - 0.5
        return {"f_pose": self.to_pose(h).mean(dim=1), "nocs": nocs, "sparse_points": sparse, "centre": centre,
                "w_deform": w_deform, "w_corr": w_corr}

    # -- the interface --------------------------------------------------------------------
    def forward(self, batch: dict) -> dict:
        out = self.features(batch)
        f = out["f_pose"]
        r6 = self.head_r(f)
        R = rotation_from_6d(r6[:, 3:], r6[:, :3])  # the code's layout: x raw first, y raw second
        t = self.head_t(f) + out["centre"]
        ds = self.head_s(f)
        size = ds + self.mean_size[batch["cls_id"]]
        return {"R": R, "t": t, "size": size, "size_residual": ds, "nocs": out["nocs"],
                "sparse_points": out["sparse_points"], "w_deform": out["w_deform"], "w_corr": out["w_corr"]}

    @staticmethod
    def symmetric_classes(cls_id: torch.Tensor) -> torch.Tensor:
        """(B,) bool: bottle, bowl, can (the code's rule; the mug never, handle or not)."""
        return torch.isin(cls_id, torch.tensor(sorted(QUERY6DOF_SYMMETRIC), device=cls_id.device))

    def nocs_target(self, batch: dict) -> torch.Tensor:
        """(B, N, 3) NOCS labels; for symmetric classes turned about y into the canonical pose
        (as the code's dataset does), so that the NOCS head is not asked for an unobservable
        rotation."""
        nocs = batch["nocs"].float()
        canon = torch.bmm(nocs, canonical_y_map(batch["R"].float()))
        return torch.where(self.symmetric_classes(batch["cls_id"])[:, None, None], canon, nocs)

    def rotation_loss(self, R_pred: torch.Tensor, R_gt: torch.Tensor, cls_id: torch.Tensor) -> torch.Tensor:
        """Smooth-L1 (beta 0.001) on the y column, plus on the x column for non-symmetric ones."""
        y = F.smooth_l1_loss(R_pred[:, :, 1], R_gt[:, :, 1], beta=0.001)
        sym = self.symmetric_classes(cls_id)
        x = F.smooth_l1_loss(R_pred[:, :, 0], R_gt[:, :, 0], beta=0.001, reduction="none").mean(-1)
        n = (~sym).sum()
        x = (x * (~sym)).sum() / n.clamp(min=1)
        return y + x

    def loss(self, pred: dict, batch: dict) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        cfg = self.cfg
        if "model_points" not in batch:
            raise KeyError("batch['model_points']: query6dof's Chamfer loss needs the NOCS model points (B, M, 3)")
        size_target = batch["size"] - self.mean_size[batch["cls_id"]]
        d2 = torch.cdist(pred["sparse_points"], batch["model_points"].float()) ** 2
        parts = {
            "rot": self.rotation_loss(pred["R"], batch["R"], batch["cls_id"]),
            "t": F.smooth_l1_loss(pred["t"], batch["t"], beta=0.005),
            "size": F.smooth_l1_loss(pred["size_residual"], size_target, beta=0.005),
            "chamfer": d2.amin(dim=2).mean() + d2.amin(dim=1).mean(),
            "nocs": F.smooth_l1_loss(pred["nocs"], self.nocs_target(batch), beta=0.1),
        }
        total = (cfg.w_rot * parts["rot"] + cfg.w_t * parts["t"] + cfg.w_size * parts["size"]
                 + cfg.w_chamfer * parts["chamfer"] + cfg.w_nocs * parts["nocs"])
        return total, parts

    def encode(self, batch: dict) -> torch.Tensor:
        """(B, pose_dim): the average-pooled feature the pose heads read."""
        return self.features(batch)["f_pose"]
