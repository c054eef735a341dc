"""GSNet (training.models.gsnet): NOCS = A M, the Eq. 5 loss, the RANSAC-Umeyama pose."""
from __future__ import annotations

import pytest
import torch
from nocsforge_testing.pose_batches import make_batch

from nocsforge_core.categories import BY_NAME
from nocsforge_core.geometry import rotation_y
from training.models.gsnet import (
    GSNet,
    GSNetConfig,
    SphericalGridConv,
    chamfer,
)

TINY = {"n_prior": 32, "rgb_dim": 8, "cnn_base": 8, "psp_channels": 32, "gcn_dims": (8, 16), "supports": 3,
        "neighbours": 6, "sph_dim": 8, "sph_grid": (4, 8), "local_dim": 32, "global_dim": 64, "head_dims": (64, 32)}


def tiny(seed: int = 0, **extra) -> GSNet:
    torch.manual_seed(seed)
    return GSNet(GSNetConfig(**{**TINY, **extra}))


def with_prior(batch: dict, n_prior: int = 32) -> dict:
    """The prior: the mean of the batch's model points, subsampled (any NOCS point set works)."""
    prior = batch["model_points"][:, :n_prior].mean(0, keepdim=True).expand(len(batch["cls_id"]), -1, -1)
    return dict(batch, prior=prior.contiguous())


def test_shapes_nocs_is_A_times_M():
    batch = with_prior(make_batch([1, 3, 5, 6], n=48, rgb=True))
    model = tiny()
    pred = model(batch)
    assert pred["A"].shape == (4, 48, 32) and pred["M"].shape == (4, 32, 3) and pred["nocs"].shape == (4, 48, 3)
    assert torch.allclose(pred["A"].sum(-1), torch.ones(4, 48), atol=1e-5) and bool((pred["A"] >= 0).all())
    assert torch.allclose(pred["nocs"], pred["A"] @ pred["M"], atol=1e-6)
    # Deformation starts near zero (SPD's init): M starts at the prior.
    assert float((pred["M"] - batch["prior"]).detach().abs().max()) < 0.05
    assert pred["R"].shape == (4, 3, 3) and pred["t"].shape == (4, 3) and pred["size"].shape == (4, 3)
    assert not pred["R"].requires_grad and model.encode(batch).shape == (4, 64)
    total, parts = model.loss(pred, batch)
    assert set(parts) == {"chamfer", "corr"}
    assert torch.allclose(total, 5 * parts["chamfer"] + parts["corr"])
    assert GSNet.needs_rgb and GSNet.needs_prior and GSNet.needs_model_points and GSNet.faithful == "partial"
    with pytest.raises(ValueError, match="n_prior"):
        model(dict(batch, prior=batch["prior"][:, :10]))


def test_umeyama_pose_recovers_the_ground_truth():
    batch = make_batch([1, 4, 6], n=48, seed=1)
    model = tiny()
    R, t, size = model.fit_pose(batch["nocs"], batch["points"], batch["model_points"])
    assert torch.allclose(R, batch["R"], atol=1e-4) and torch.allclose(t, batch["t"], atol=1e-5)
    # size = s * 2 max|M|: the model points cover the box's faces, so 2 max|M| = NOCS extents.
    assert torch.allclose(size, batch["size"], atol=2e-3)


def test_ransac_fit_does_not_depend_on_the_batch():
    """Noisy NOCS (4 cm) with 16 of 48 points outliers: an instance's RANSAC fit is the same alone or batched with
    others in any order (seeded by its own points, not its batch position)."""
    batch = make_batch([1, 4, 6, 2], n=48, seed=3)
    g = torch.Generator().manual_seed(0)
    nocs = batch["nocs"] + 0.04 * torch.randn(batch["nocs"].shape, generator=g)
    nocs[:, :16] = torch.rand((4, 16, 3), generator=g) - 0.5  # outliers RANSAC must reject
    model = tiny().eval()
    R, t, size = model.fit_pose(nocs, batch["points"], batch["model_points"])
    order = torch.tensor([2, 0, 3, 1])
    R2, t2, size2 = model.fit_pose(nocs[order], batch["points"][order], batch["model_points"][order])
    assert torch.equal(R2, R[order]) and torch.equal(t2, t[order]) and torch.equal(size2, size[order])
    R1, t1, _ = model.fit_pose(nocs[3:], batch["points"][3:], batch["model_points"][3:])
    assert torch.equal(R1[0], R[3]) and torch.equal(t1[0], t[3])


def test_losses_hand_checked_and_symmetric():
    a = torch.tensor([[[0.0, 0, 0], [1, 0, 0]]])
    b = torch.tensor([[[0.0, 0, 0], [0, 2, 0], [1, 0, 0]]])
    # a -> b: 0, 0; b -> a: 0, min(4, 5) = 4, 0 -> mean 4/3.
    assert torch.allclose(chamfer(a, b), torch.tensor([4.0 / 3.0]))
    batch = with_prior(make_batch([BY_NAME["bottle"].cls_id, BY_NAME["camera"].cls_id], n=48, rgb=True, seed=2))
    model = tiny()
    pred = dict(model(batch), nocs=batch["nocs"])
    assert float(model.loss(pred, batch)[1]["corr"]) < 1e-9
    spun = batch["nocs"] @ torch.tensor(rotation_y(0.9), dtype=torch.float32).T
    per = [float(model.loss({k: v[i:i + 1] for k, v in pred.items()},
                            {k: v[i:i + 1] for k, v in dict(batch, nocs=spun).items()})[1]["corr"]) for i in (0, 1)]
    assert per[0] < 1e-6 and per[1] > 1e-3  # the bottle is symmetric, the camera is not
    # Rotating each point about y by its own angle is no rigid pose: it must cost (it did not,
    # when the term compared each point's radius and height alone).
    angles = torch.linspace(0, 3, batch["nocs"].shape[1])
    c, s = torch.cos(angles), torch.sin(angles)
    n = batch["nocs"][0:1]
    scattered = torch.stack([c * n[..., 0] + s * n[..., 2], n[..., 1], -s * n[..., 0] + c * n[..., 2]], dim=-1)
    one = {k: v[0:1] for k, v in dict(batch, nocs=scattered).items()}
    assert float(model.loss({k: v[0:1] for k, v in pred.items()}, one)[1]["corr"]) > 1e-3


def test_spherical_grid_wraps_in_longitude():
    torch.manual_seed(0)
    sph = SphericalGridConv(4, (4, 8))
    pts = torch.randn(1, 40, 3)
    out = sph(pts)
    # A rotation about y by exactly one longitude cell shifts the grid cyclically: same features.
    R = torch.tensor(rotation_y(-2 * torch.pi / 8), dtype=torch.float32)
    moved = pts @ R.T
    assert torch.equal(sph.cells(moved) // 8, sph.cells(pts) // 8)
    assert torch.allclose(sph(moved), out, atol=1e-4)


def test_heads_are_per_category_as_spd():
    one = with_prior(make_batch([2], n=48, rgb=True))
    # The same instance twice, labelled bowl and laptop: only the heads' category slice differs.
    batch = {k: torch.cat([v, v]) if torch.is_tensor(v) and v.shape[:1] == (1,) else v for k, v in one.items()}
    batch["cls_id"] = torch.tensor([2, 5])
    model = tiny()
    pred = model(batch)
    assert not torch.allclose(pred["A"][0], pred["A"][1])
    inst, inst_g, pri, pri_g = model._features(batch)
    a_in = torch.cat([inst, inst_g.expand(-1, -1, 48), pri_g.expand(-1, -1, 48)], dim=1)
    logits = model.assign(a_in).view(2, 6, 32, 48)  # six category slices of 32 prior points
    assert torch.allclose(pred["A"][1], torch.softmax(logits[1, 4].T, dim=-1), atol=1e-6)  # laptop: id 5
    shared = tiny(per_category_heads=False)(batch)
    assert torch.allclose(shared["A"][0], shared["A"][1], atol=1e-6)


@pytest.mark.slow
def test_overfits_8_instances():
    """8 instances, 48 points, prior of 32: 125 Adam steps (lr 4e-3) of the tiny config; the
    correspondence loss falls below 40 % of its start (measured 29 %; 150 steps of lr 2e-3 gave
    31 %). The Umeyama pose is not yet accurate at that point (measured 26 deg, 4.0 cm after
    those 150 steps): fitting NOCS well enough for Umeyama takes longer than a test can run on
    the shared CPU. The loss is read with batch statistics (train mode, no grad): the
    BatchNorm running means lag 125 fast steps, and how far they lag depends on the CPU's
    kernels and thread count (eval mode: 0.21 of 0.41 on this machine, under 0.16 on an earlier one)."""
    batch = with_prior(make_batch([1, 2, 3, 4, 5, 6, 4, 5], n=48, rgb=True, seed=6))
    model = tiny(seed=0, ransac=False)
    opt = torch.optim.Adam(model.parameters(), lr=4e-3)
    first = None
    for _ in range(125):
        total, parts = model.loss(model(batch), batch)
        first = float(parts["corr"].detach()) if first is None else first
        opt.zero_grad()
        total.backward()
        opt.step()
    with torch.no_grad():
        _, last = model.loss(model(batch), batch)
    assert float(last["corr"]) < 0.4 * first, (first, float(last["corr"]))
    model.eval()
    with torch.no_grad():
        pred = model(batch)
    assert torch.allclose(pred["nocs"], pred["A"] @ pred["M"], atol=1e-6)


def test_refinement_to_M_undoes_the_shrunk_soft_correspondences():
    """A M averages model points, so predicted NOCS are pulled towards the centre: with NOCS at
    0.75 of the truth (plus noise), RANSAC + Umeyama alone gives boxes 1.33x too large; the
    similarity ICP of the points to M (the model points here) brings the size back within 5 %
    and keeps the pose (measured: 2-4 deg against RANSAC's 0.1-0.8 deg, the points on a box's
    flat faces can slide; 1-3 mm)."""
    batch = make_batch([1, 4, 6, 2], n=96, n_model=256, seed=4)
    g = torch.Generator().manual_seed(1)
    shrunk = 0.75 * batch["nocs"] + 0.01 * torch.randn(batch["nocs"].shape, generator=g)
    plain = tiny(refine_iters=0).eval()
    refined = tiny().eval()
    _, _, size0 = plain.fit_pose(shrunk, batch["points"], batch["model_points"])
    R, t, size = refined.fit_pose(shrunk, batch["points"], batch["model_points"])
    ratio0, ratio = (size0 / batch["size"]).median(), (size / batch["size"]).median()
    assert 1.25 < float(ratio0) < 1.45, float(ratio0)
    assert abs(float(ratio) - 1.0) < 0.05, float(ratio)
    cos = ((R.transpose(1, 2) @ batch["R"]).diagonal(dim1=1, dim2=2).sum(-1) - 1) / 2
    assert float(torch.rad2deg(torch.arccos(cos.clamp(-1, 1))).max()) < 5.0
    assert float((t - batch["t"]).norm(dim=1).max()) < 0.01
