"""LA-Net (training.models.lanet) and the 3D graph-conv ops it shares (training.models.gcn3d)."""
from __future__ import annotations

import pytest
import torch
from nocsforge_testing.pose_batches import make_batch, rotation_error_deg

from nocsforge_core.categories import BY_NAME
from nocsforge_core.geometry import rotation_y
from training.models import symmetric_mask
from training.models.gcn3d import GraphConv, GraphPool, knn_index, local_max
from training.models.lanet import LANet, LANetConfig, confident_orthogonal

TINY = {"n_points": 128, "widths": (16, 16, 32, 32, 64), "supports": 3, "neighbours": 8,
        "psa_neighbours": (1, 2, 4), "psa_reduction": 4, "head_hidden": (64, 32), "dropout": 0.0}


def tiny(seed: int = 0, **extra) -> LANet:
    torch.manual_seed(seed)
    return LANet(LANetConfig(**{**TINY, **extra}))


def test_shapes_and_loss_parts():
    batch = make_batch([1, 3, 5, 6], n=100)
    model = tiny()
    pred = model(batch)
    assert pred["R"].shape == (4, 3, 3) and pred["t"].shape == (4, 3) and pred["size"].shape == (4, 3)
    assert torch.allclose(pred["R"].transpose(1, 2) @ pred["R"], torch.eye(3).expand(4, 3, 3), atol=1e-5)
    assert torch.allclose(torch.linalg.det(pred["R"]), torch.ones(4), atol=1e-5)
    assert model.encode(batch).shape == (4, 64)
    total, parts = model.loss(pred, batch)
    assert set(parts) == {"rot_y", "rot_x", "rot_reg", "conf", "t", "size"} and torch.isfinite(total)
    total.backward()
    assert all(p.grad is not None for n, p in model.named_parameters() if not n.startswith("bn")), \
        [n for n, p in model.named_parameters() if p.grad is None]


def test_declarations():
    assert not (LANet.needs_rgb or LANet.needs_prior or LANet.needs_intrinsics or LANet.needs_model_points)
    assert LANet.faithful == "partial" and len(LANet.departures) >= 3 and "LA-Net" in LANet.reference


def test_parameter_count_against_hs_pose():
    """The paper gives no count. Deployed HS-Pose (encoder + 3 heads, without its
    training-only reconstruction heads) adds up to about 8.0 M from its code; LA-Net adds the
    LS-Layer (0.25 M) and PSA (0.30 M): 8.60 M measured. The full HS-Pose repo count, training
    heads included, is about 9.7 M: the measured total stays below it."""
    model = LANet()
    n = sum(p.numel() for p in model.parameters())
    ls = sum(p.numel() for p in model.ls.parameters())
    psa = sum(p.numel() for p in model.psa.parameters())
    assert 8.4e6 < n < 8.8e6, n
    assert 7.7e6 < n - ls - psa < 8.2e6 and n < 9.7e6


def test_translation_equivariance():
    batch = make_batch([1, 2, 5, 6], n=128, seed=2)
    model = tiny().eval()
    delta = torch.tensor([0.13, -0.07, 0.4])
    with torch.no_grad():
        a = model(batch)
        b = model(dict(batch, points=batch["points"] + delta))
    assert torch.allclose(b["t"], a["t"] + delta, atol=1e-5)
    assert torch.allclose(b["R"], a["R"], atol=1e-4) and torch.allclose(b["size"], a["size"], atol=1e-5)


def test_rotation_loss_zero_under_y_rotation_of_symmetric_ground_truth():
    sym_ids = [BY_NAME["bottle"].cls_id, BY_NAME["bowl"].cls_id, BY_NAME["can"].cls_id]
    batch = make_batch(sym_ids + [BY_NAME["camera"].cls_id], seed=3)
    model = tiny()
    spun = dict(batch, R=batch["R"] @ torch.tensor(rotation_y(1.1), dtype=torch.float32))
    with torch.no_grad():
        pred = model(batch)
    # A perfect prediction of the y and x axes (confidences at their targets) costs nothing ...
    exact = dict(pred, rot_y=batch["R"][..., 1], rot_x=batch["R"][..., 0], conf_y=torch.ones(4), conf_x=torch.ones(4))
    _, parts = model.loss(exact, batch)
    assert all(float(parts[k]) < 1e-6 for k in ("rot_y", "rot_x", "rot_reg", "conf"))
    # ... and the y-spun ground truth too for the symmetric three, but not for the camera.
    sym_only = {k: (v[:3] if torch.is_tensor(v) and v.shape[:1] == (4,) else v) for k, v in exact.items()}
    spun3 = {k: (v[:3] if torch.is_tensor(v) and v.shape[:1] == (4,) else v) for k, v in spun.items()}
    _, parts = model.loss(sym_only, spun3)
    assert all(float(parts[k]) < 1e-6 for k in ("rot_y", "rot_x", "rot_reg", "conf"))
    _, parts = model.loss(exact, spun)
    assert float(parts["rot_x"]) > 1e-2


def test_confident_orthogonal():
    y = torch.tensor([[0.0, 1.0, 0.0]] * 3)
    x = torch.nn.functional.normalize(torch.tensor([[1.0, 0.3, 0.0]] * 3), dim=-1)
    R = confident_orthogonal(y, x, torch.tensor([1.0, 1e-6, 0.5]), torch.tensor([1e-6, 1.0, 0.5]),
                             torch.tensor([False, False, True]))
    assert torch.allclose(R.transpose(1, 2) @ R, torch.eye(3).expand(3, 3, 3), atol=1e-5)
    # Confident y stays; confident x stays; symmetric keeps y whatever the confidences.
    assert torch.allclose(R[0, :, 1], y[0], atol=1e-4)
    assert torch.allclose(R[1, :, 0], x[1], atol=1e-4)
    assert torch.allclose(R[2, :, 1], y[2], atol=1e-6)
    # Equal confidences split the correction: y and x both moved, symmetrically about their bisector.
    R3 = confident_orthogonal(y[:1], x[:1], torch.tensor([0.5]), torch.tensor([0.5]), torch.tensor([False]))
    bis = torch.nn.functional.normalize(y[0] + x[0], dim=-1)
    assert torch.allclose((R3[0, :, 1] * bis).sum(), (R3[0, :, 0] * bis).sum(), atol=1e-5)
    assert float((R3[0, :, 1] * y[0]).sum()) < 0.999


def test_graph_ops():
    v = torch.tensor([[[0.0, 0, 0], [1, 0, 0], [3, 0, 0], [7, 0, 0]]])
    assert knn_index(v, 1)[0, :, 0].tolist() == [1, 0, 1, 2]
    f = torch.tensor([[[1.0], [5.0], [2.0], [0.0]]])
    assert local_max(f, v, 2)[0, :, 0].tolist() == [5.0, 5.0, 5.0, 2.0]
    pool = GraphPool(rate=2, neighbours=1).eval()
    pv, pf = pool(v, f)
    assert pv[0].tolist() == [[0.0, 0, 0], [3, 0, 0]] and pf[0, :, 0].tolist() == [5.0, 5.0]
    # A graph conv is invariant to translating the vertices (directions only) and to
    # permuting the points (equivariant).
    torch.manual_seed(0)
    conv = GraphConv(4, 8, 3)
    pts, feat = torch.randn(2, 30, 3), torch.randn(2, 30, 4)
    out = conv(pts, feat, 6)
    assert torch.allclose(conv(pts + 5.0, feat, 6), out, atol=1e-5)
    perm = torch.randperm(30)
    assert torch.allclose(conv(pts[:, perm], feat[:, perm], 6), out[:, perm], atol=1e-5)


@pytest.mark.slow
def test_overfits_16_instances():
    """16 instances of 64 points, one batch, 300 Adam steps of the tiny config, lr 1e-2 on a
    cosine decay to 0: rotation < 2.5 deg and translation < 0.6 cm mean in eval mode (measured
    1.9 deg / 0.46 cm; 150 steps reached only 8.4 deg / 1.2 cm, 400 steps 1.4 deg / 0.41 cm,
    25 % more suite time for a margin the test does not need)."""
    cls = [1, 2, 3, 4, 5, 6, 4, 5, 6, 4, 5, 6, 1, 3, 5, 6]
    batch = make_batch(cls, n=64, seed=6)
    model = tiny(seed=0, n_points=64)
    steps = 300
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    decay = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    for _ in range(steps):
        total, _ = model.loss(model(batch), batch)
        opt.zero_grad()
        total.backward()
        opt.step()
        decay.step()
    model.eval()
    with torch.no_grad():
        pred = model(batch)
    sym = symmetric_mask(batch["cls_id"], batch["handle_visible"])
    rot = rotation_error_deg(pred["R"], batch["R"], sym)
    t_err = (pred["t"] - batch["t"]).norm(dim=-1)
    centroid_err = (batch["points"].mean(1) - batch["t"]).norm(dim=-1)
    assert float(rot.mean()) < 2.5 and float(t_err.mean()) < 0.006, (rot.mean(), t_err.mean())
    assert float(t_err.mean()) < 0.5 * float(centroid_err.mean())
