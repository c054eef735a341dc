"""SGPA (training.models.sgpa): block shapes, the parameter count of the published code,
initialisation, attention normalisation, pose fitting, the symmetric correspondence target,
and overfitting a small synthetic set (RGB crop + points + prior + model points)."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from nocsforge_core.categories import BY_NAME
from nocsforge_core.geometry import rotation_y
from training.models.base import PoseModel
from training.models.pose_fit import (
    canonical_y_rotation,
    fit_poses,
    squared_chamfer,
    umeyama_batch,
)
from training.models.pspnet import PSPNet
from training.models.sgpa import PriorAdaptor, SGPAConfig, SGPAModel

CROP = 32
# A small SGPA for behaviour tests: two PointNet++ levels with radii for ~0.2 m objects seen
# through 64 points, 64 prior points, 16 key points.
TINY_SGPA = {
    "n_prior": 64, "n_keypoints": 16, "feat_dim": 16, "n_heads": 4, "keypoint_hidden": 32,
    "global_dim": 64, "global_hidden": 32, "head_hidden": (64, 32), "psp_width": 8, "psp_dim": 8,
    "pn_npoints": (32, 16), "pn_radii": ((0.03, 0.06), (0.08, 0.16)), "pn_nsamples": ((8, 16), (8, 16)),
    "pn_sa_mlps": (((8, 16), (8, 16)), ((16, 32), (16, 32))), "pn_fp_mlps": ((16, 16), (32, 32)),
}
SYMMETRIC = {BY_NAME[n].cls_id for n in ("bottle", "bowl", "can")}
K = np.array([[577.5, 0.0, 319.5], [0.0, 577.5, 239.5], [0.0, 0.0, 1.0]])


def random_rotation(gen: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(gen.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def surface(cls_id: int, ext: np.ndarray, n: int, gen: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(points (n, 3), outward normals (n, 3)) on a NOCS-frame shape of box extents ``ext``:
    a y-axis cylinder for the y-symmetric classes, else a box."""
    if cls_id in SYMMETRIC:
        r, h = ext[0] / 2, ext[1]
        side = gen.uniform(size=n) < h / (h + r)  # lateral area 2 pi r h against the caps' 2 pi r^2
        a = gen.uniform(0, 2 * np.pi, n)
        rad = np.where(side, r, r * np.sqrt(gen.uniform(size=n)))
        y = np.where(side, gen.uniform(-h / 2, h / 2, n), np.where(gen.uniform(size=n) < 0.5, -h / 2, h / 2))
        p = np.stack([rad * np.cos(a), y, rad * np.sin(a)], 1)
        nrm = np.where(side[:, None], np.stack([np.cos(a), 0 * a, np.sin(a)], 1),
                       np.stack([0 * a, np.sign(y), 0 * a], 1))
        return p, nrm
    face = gen.integers(0, 6, n)
    u = gen.uniform(-0.5, 0.5, (n, 3))
    axis, sign = face % 3, np.where(face < 3, -0.5, 0.5)
    u[np.arange(n), axis] = sign
    nrm = np.zeros((n, 3))
    nrm[np.arange(n), axis] = np.sign(sign)
    return u * ext, nrm


def unit_extents(cls_id: int, raw: np.ndarray) -> np.ndarray:
    """Box extents with a unit diagonal (NOCS); equal x and z for the cylinders."""
    ext = np.array([raw[0], raw[1], raw[0]]) if cls_id in SYMMETRIC else np.asarray(raw, float)
    return ext / np.linalg.norm(ext)


def make_instances(cls_ids: list[int], n: int = 64, n_prior: int = 64, n_model: int = 128, seed: int = 0,
                   crop: int = CROP) -> dict:
    """A batch of synthetic instances with labels: points on the camera-facing surface of a
    box / cylinder at a random pose 0.5-0.9 m away, their NOCS, a colour crop (``crop`` pixels
    square) textured by NOCS with each point's pixel (``choose``), the category's mean shape as prior and the
    instance's full surface as model points."""
    gen = np.random.default_rng(seed)
    keys = ["points", "nocs", "R", "t", "size", "rgb", "choose", "prior", "model_points"]
    out = {k: [] for k in keys}
    for c in cls_ids:
        mean_raw = np.array([0.5, 1.0, 0.5]) if c in SYMMETRIC else np.array([0.6, 0.8, 0.5])
        ext = unit_extents(c, mean_raw * gen.uniform(0.7, 1.3, 3))
        R, scale = random_rotation(gen), gen.uniform(0.12, 0.25)
        t = np.array([gen.uniform(-0.1, 0.1), gen.uniform(-0.1, 0.1), gen.uniform(0.5, 0.9)])
        pts, nrm = surface(c, ext, 4000, gen)
        cam = scale * pts @ R.T + t
        visible = np.einsum("ij,ij->i", nrm @ R.T, cam) < 0
        idx = gen.choice(np.flatnonzero(visible), n, replace=False)
        nocs, cam = pts[idx], cam[idx]
        uv = cam[:, :2] / cam[:, 2:] * K[[0, 1], [0, 1]] + K[[0, 1], [2, 2]]
        lo, hi = uv.min(0) - 2, uv.max(0) + 2
        pix = np.clip(((uv - lo) / (hi - lo).max() * crop).astype(int), 0, crop - 1)
        rgb = np.full((3, crop, crop), 0.3) + 0.05 * gen.normal(size=(3, crop, crop))
        rgb[:, pix[:, 1], pix[:, 0]] = (0.5 + 0.5 * np.sin(6.0 * nocs)).T
        prior, _ = surface(c, unit_extents(c, mean_raw), n_prior, np.random.default_rng(c))
        model, _ = surface(c, ext, n_model, gen)
        for k, v in zip(keys, [cam, nocs, R, t, scale * ext, np.clip(rgb, 0, 1), pix[:, 1] * crop + pix[:, 0],
                               prior, model]):
            out[k].append(v)
    batch = {k: torch.tensor(np.stack(v), dtype=torch.long if k == "choose" else torch.float32)
             for k, v in out.items()}
    batch["cls_id"] = torch.tensor(cls_ids, dtype=torch.long)
    batch["handle_visible"] = torch.ones(len(cls_ids), dtype=torch.bool)
    return batch


def tiny(seed: int = 0, **extra) -> SGPAModel:
    torch.manual_seed(seed)
    return SGPAModel(SGPAConfig(**{**TINY_SGPA, **extra}))


def count(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def test_declarations():
    assert issubclass(SGPAModel, PoseModel)
    assert SGPAModel.needs_rgb and SGPAModel.needs_prior and SGPAModel.needs_model_points
    assert SGPAModel.symmetric_ids == frozenset(SYMMETRIC)
    assert SGPAModel.faithful == "partial" and SGPAModel.departures and "SGPA" in SGPAModel.reference
    with pytest.raises(ValueError, match="multiple of n_heads"):
        SGPAConfig(feat_dim=30)
    with pytest.raises(ValueError, match="feat_dim"):
        SGPAConfig(pn_fp_mlps=((32, 32), (128, 128), (256, 256), (512, 512)))
    with pytest.raises(ValueError):
        SGPAConfig(unknown_key=1)


def test_parameter_counts_match_the_public_code():
    """23.31 M in all and 13.98 M for the PSPNet (code-derived targets, +-5 %)."""
    model = SGPAModel()
    total, psp = count(model), count(model.psp)
    assert abs(total - 23.31e6) / 23.31e6 < 0.05, total
    assert abs(psp - 13.98e6) / 13.98e6 < 0.05, psp
    # The parts the count is made of, as the code's layer sizes give them.
    assert count(model.colour) == 32 * 64 + 64
    assert count(model.keypoints) == 128 * 256 + 256 + 256 * 256 + 256
    assert count(model.adaptor) == 4 * (64 * 64 + 64)
    assert count(model.assign_trunk) + count(model.assign_out) == (2176 * 512 + 512) + (512 * 256 + 256) + (256 * 6144 + 6144)
    assert count(model.deform_trunk) + count(model.deform_out) == (2176 * 512 + 512) + (512 * 256 + 256) + (256 * 18 + 18)


def test_pspnet_shapes():
    net = PSPNet(width=8, out_dim=8)
    assert net(torch.rand(2, 3, 32, 48)).shape == (2, 8, 32, 48)
    with pytest.raises(ValueError, match="multiples of 8"):
        net(torch.rand(1, 3, 30, 32))


def test_forward_shapes_and_block_outputs():
    batch = make_instances([1, 3, 5], seed=1)
    model = tiny().train()
    geo, col, g = model.instance_features(batch)
    assert geo.shape == (3, 16, 64) and col.shape == (3, 16, 64) and g.shape == (3, 64)
    assert model.encode(batch).shape == (3, 64)
    pred = model(batch)
    assert pred["nocs"].shape == (3, 64, 3)
    assert pred["assign"].shape == (3, 64, 64)
    assert pred["deform"].shape == pred["shape"].shape == (3, 64, 3)
    assert pred["keypoints"].shape == (3, 16, 3)
    assert pred["R"].shape == (3, 3, 3) and pred["t"].shape == (3, 3) and pred["size"].shape == (3, 3)
    eye = torch.eye(3).expand(3, 3, 3)
    assert torch.allclose(pred["R"] @ pred["R"].transpose(1, 2), eye, atol=1e-5)
    assert torch.allclose(torch.linalg.det(pred["R"]), torch.ones(3), atol=1e-5)
    total, parts = model.loss(pred, batch)
    assert set(parts) == {"corr", "cd", "entropy", "deform", "kp"} and torch.isfinite(total)
    total.backward()
    assert [n for n, p in model.named_parameters() if p.grad is None] == []
    with pytest.raises(ValueError, match="n_prior"):
        model({**batch, "prior": batch["prior"][:, :32]})
    with pytest.raises(ValueError, match="cls_id"):
        model({**batch, "cls_id": torch.tensor([0, 3, 5])})


def test_per_category_head_equals_full_layer_then_selection():
    model = tiny()
    head = model.assign_out
    x, cls = torch.randn(4, 32, 10), torch.tensor([1, 3, 6, 3])
    full = head.conv(x).view(4, 6, 64, 10)[torch.arange(4), cls - 1]
    assert torch.allclose(head(x, cls), full, atol=1e-5)


def test_deformation_is_near_zero_at_initialisation():
    """Last deformation layer ~ N(0, 1e-4): the reconstruction starts at the prior."""
    batch = make_instances([2, 5, 6], seed=2)
    pred = tiny().eval()(batch)
    assert pred["deform"].abs().max() < 0.05
    assert (pred["shape"] - batch["prior"]).norm(dim=-1).mean() < 0.01


def test_attention_rows_sum_to_one():
    adaptor = PriorAdaptor(16, 4)
    y, attn = adaptor(torch.randn(2, 16, 40), torch.randn(2, 16, 7), torch.randn(2, 16, 7), return_attention=True)
    assert y.shape == (2, 16, 40) and attn.shape == (2, 4, 40, 7)
    assert torch.allclose(attn.sum(-1), torch.ones(2, 4, 40), atol=1e-5) and bool((attn >= 0).all())
    # The key-point projection: softmax over the points, so each key point is a convex
    # combination of the input points (inside their bounding box).
    batch = make_instances([3, 4], seed=3)
    model = tiny()
    geo, col, _ = model.instance_features(batch)
    E = torch.softmax(model.keypoints(torch.cat([geo, col], 1)), dim=2)
    assert torch.allclose(E.sum(-1), torch.ones(2, 16), atol=1e-5)
    kp = model(batch)["keypoints"]
    assert bool((kp >= batch["points"].amin(1, keepdim=True) - 1e-6).all())
    assert bool((kp <= batch["points"].amax(1, keepdim=True) + 1e-6).all())


@pytest.mark.parametrize("robust", [False, True])
def test_fitted_pose_is_exact_for_exact_nocs(robust):
    """points = s R nocs + t exactly: both fits recover (s, R, t)."""
    batch = make_instances([1, 3, 6], seed=4)
    s_gt = batch["size"].norm(dim=-1)
    s, R, t = fit_poses(batch["nocs"], batch["points"], robust=robust, choose=batch["choose"])
    assert torch.allclose(s, s_gt, rtol=1e-4)
    assert torch.allclose(R, batch["R"], atol=1e-4)
    assert torch.allclose(t, batch["t"], atol=1e-5)


def test_umeyama_batch_matches_the_numpy_fit_and_fixes_reflections():
    from nocsforge_core.geometry import umeyama
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(3, 20, 3, generator=gen, dtype=torch.float64)
    y = torch.randn(3, 20, 3, generator=gen, dtype=torch.float64)  # no exact fit: reflections happen
    s, R, t = umeyama_batch(x, y)
    for b in range(3):
        s_np, R_np, t_np = umeyama(x[b].numpy(), y[b].numpy())
        assert abs(float(s[b]) - s_np) < 1e-9 and np.allclose(R[b].numpy(), R_np) and np.allclose(t[b].numpy(), t_np)
        assert abs(float(torch.linalg.det(R[b])) - 1.0) < 1e-9


@pytest.mark.parametrize("mode", ["train", "eval"])
def test_translation_equivariance(mode):
    """The PointNet++ features use coordinates relative to their centres and the key points
    are convex combinations: shifting the points by delta leaves the NOCS unchanged and moves
    the key points and the fitted t by delta."""
    batch = make_instances([1, 3, 6], seed=5)
    model = tiny(seed=1)
    model.train(mode == "train")
    model.psp.drop.p = 0.0  # dropout is the only randomness of a training-mode forward
    delta = torch.tensor([0.05, -0.03, 0.1])
    a = model(batch)
    b = model({**batch, "points": batch["points"] + delta})
    assert torch.allclose(a["nocs"], b["nocs"], atol=1e-5)
    assert torch.allclose(a["keypoints"] + delta, b["keypoints"], atol=1e-5)
    if mode == "train":  # least squares; an untrained model's NOCS are nearly degenerate, hence rtol
        assert torch.allclose(a["t"] + delta, b["t"], rtol=1e-3, atol=1e-4)
        assert torch.allclose(a["R"], b["R"], atol=1e-3)


def test_robust_fit_moves_with_the_points():
    """RANSAC + Umeyama on noisy NOCS with 20 % outliers: the same seed draws the same samples,
    so shifted points give t + delta and the same R, s; and the pose is close to the truth."""
    batch = make_instances([2, 5], seed=9)
    gen = torch.Generator().manual_seed(0)
    nocs = batch["nocs"] + 0.005 * torch.randn(batch["nocs"].shape, generator=gen)
    nocs[:, ::5] = torch.rand(nocs[:, ::5].shape, generator=gen) - 0.5
    delta = torch.tensor([0.05, -0.03, 0.1])
    s, R, t = fit_poses(nocs, batch["points"], robust=True, choose=batch["choose"], seed=3)
    s2, R2, t2 = fit_poses(nocs, batch["points"] + delta, robust=True, choose=batch["choose"], seed=3)
    assert torch.allclose(t + delta, t2, atol=1e-5) and torch.allclose(R, R2, atol=1e-5) and torch.allclose(s, s2)
    assert float(rotation_errors_deg(R, batch["R"], torch.tensor([3, 3])).max()) < 3.0
    assert float((t - batch["t"]).norm(dim=-1).max()) < 0.005


def test_canonical_rotation_is_invariant_to_y_rotations():
    gen = np.random.default_rng(6)
    for _ in range(5):
        R = random_rotation(gen)
        Ry = rotation_y(gen.uniform(0, 2 * np.pi))
        both = torch.tensor(np.stack([R, R @ Ry]), dtype=torch.float64)
        S = canonical_y_rotation(both)
        assert torch.allclose(S[0] @ S[0].T, torch.eye(3, dtype=torch.float64), atol=1e-12)
        assert torch.allclose(both[0] @ S[0], both[1] @ S[1], atol=1e-10)


def test_correspondence_loss_ignores_y_rotations_of_symmetric_labels():
    """The same instance labelled (R, nocs) or (R R_y(a), R_y(a)^T nocs): for the symmetric
    classes every loss part is the same; for a camera the correspondence term changes."""
    batch = make_instances([1, 2, 4, 3], seed=7)
    model = tiny(seed=2).eval()
    pred = model(batch)
    Ry = torch.tensor(rotation_y(1.1), dtype=torch.float32)
    relabelled = {**batch, "R": batch["R"] @ Ry, "nocs": batch["nocs"] @ Ry}  # rows: R_y^T x
    # Same camera points: s R nocs = s (R R_y)(R_y^T nocs).
    assert torch.allclose(torch.einsum("bij,bnj->bni", relabelled["R"], relabelled["nocs"]),
                          torch.einsum("bij,bnj->bni", batch["R"], batch["nocs"]), atol=1e-5)
    t0, t1 = model.target_nocs(batch), model.target_nocs(relabelled)
    assert torch.allclose(t0[:3], t1[:3], atol=1e-5)
    assert not torch.allclose(t0[3], t1[3], atol=1e-2)
    sym = {k: (v[:3] if torch.is_tensor(v) else v) for k, v in batch.items()}
    sym_r = {k: (v[:3] if torch.is_tensor(v) else v) for k, v in relabelled.items()}
    p3 = {k: v[:3] for k, v in pred.items()}
    assert torch.allclose(model.loss(p3, sym)[1]["corr"], model.loss(p3, sym_r)[1]["corr"], atol=1e-6)
    # And the loss is zero for a prediction equal to the canonical target.
    exact = {**p3, "nocs": model.target_nocs(sym_r)}
    assert float(model.loss(exact, sym)[1]["corr"]) < 1e-10


def test_chamfer_is_squared_symmetric_and_zero_on_equal_sets():
    a = torch.tensor([[[0.0, 0, 0], [1, 0, 0]]]) + 1.0
    b = torch.tensor([[[0.0, 0, 0], [0, 2, 0], [1, 0, 0]]]) + 1.0
    assert float(squared_chamfer(a, a)) < 1e-10
    # a -> b: 0, 0; b -> a: 0, min(5, 4) = 4, 0 -> 4 / 3.
    assert abs(float(squared_chamfer(a, b)) - 4.0 / 3.0) < 1e-5
    assert abs(float(squared_chamfer(b, a)) - 4.0 / 3.0) < 1e-5


def rotation_errors_deg(R: torch.Tensor, R_gt: torch.Tensor, cls: torch.Tensor) -> torch.Tensor:
    """Geodesic angle; the angle between the y axes for the symmetric classes."""
    cos = ((R.transpose(1, 2) @ R_gt).diagonal(dim1=1, dim2=2).sum(-1) - 1) / 2
    cos_y = (R[..., 1] * R_gt[..., 1]).sum(-1)
    sym = torch.tensor([int(c) in SYMMETRIC for c in cls])
    return torch.rad2deg(torch.arccos(torch.where(sym, cos_y, cos).clamp(-1, 1)))


@pytest.mark.slow
def test_overfits_8_instances():
    """A tiny SGPA fits 8 synthetic instances (all six classes): RANSAC + Umeyama poses within
    5 deg, 1 cm (mean). 16-pixel crops and lr 8e-3: 120 steps (measured: 1.6 deg, 0.48 cm;
    model seeds 0, 1, 2 gave 2.4 / 1.9 / 2.1 deg, 0.34 / 0.37 / 0.45 cm). A step of 8 instances
    costs ~75 ms against ~125 ms for 32; 32 instances needed 150 steps of lr 5e-3 for 3.0 deg,
    0.42 cm, and 8 instances at lr 1e-2 for 100 steps stopped at 5.5 deg, 1.0 cm."""
    cls_ids = [1 + i % 6 for i in range(8)]
    batch = make_instances(cls_ids, seed=8, crop=16)
    model = tiny(seed=3, psp_dropout=0.0).train()
    opt = torch.optim.Adam(model.parameters(), lr=8e-3)
    for _ in range(120):
        loss, _ = model.loss(model(batch), batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.eval()
    with torch.no_grad():
        pred = model(batch)
    rot = rotation_errors_deg(pred["R"], batch["R"], batch["cls_id"])
    trans = (pred["t"] - batch["t"]).norm(dim=-1)
    assert float(rot.mean()) < 5.0 and float(trans.mean()) < 0.01, (rot, trans)
