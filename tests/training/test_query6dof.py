"""Query6DoF: structure (parameter counts of the paper's three variants), block shapes,
invariances, loss properties and learning, with small configs on CPU."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from pydantic import ValidationError
from scipy.spatial.transform import Rotation

from nocsforge_core.categories import BY_NAME
from nocsforge_core.geometry import rotation_y
from training.models.base import PoseModel
from training.models.query6dof import (
    Query6DoFConfig,
    Query6DoFModel,
    category_kernels,
    sigmoid_aggregate,
)

# A small model for behaviour tests: every block present, widths cut, 2 backbone levels.
TINY = {"queries": 8, "dim": 32, "hidden": 64, "coord_hidden": 8, "coord_dim": 16, "point_hidden": 16,
        "pose_dim": 64, "head_hidden": 64, "npoints": [32, 8], "radii": [[0.04, 0.08], [0.12, 0.24]],
        "nsamples": [[4, 8], [4, 8]], "sa_mlps": [[[16], [16]], [[32], [32]]], "fp_mlps": [[32], [32]]}
SYMMETRIC = [BY_NAME[n].cls_id for n in ("bottle", "bowl", "can")]


def make_batch(cls_ids: list[int], n: int = 64, n_model: int = 256, seed: int = 0) -> dict:
    """Label-consistent partial views of boxes: NOCS points on the three negative faces of a
    box of random extents (unit diagonal), ``points = ||size|| R nocs + t``; model points on
    all six faces; cameras 0.5-1 m away."""
    gen = np.random.default_rng(seed)
    B = len(cls_ids)
    ext = gen.uniform(0.4, 1.0, size=(B, 3))
    ext /= np.linalg.norm(ext, axis=1, keepdims=True)

    def on_faces(m: int, negative_only: bool) -> np.ndarray:
        u = gen.uniform(-0.5, 0.5, size=(B, m, 3))
        face = gen.integers(0, 3, size=(B, m))
        side = np.full((B, m), -0.5) if negative_only else np.where(gen.random((B, m)) < 0.5, -0.5, 0.5)
        np.put_along_axis(u, face[..., None], side[..., None], axis=2)
        return u * ext[:, None]

    nocs, model = on_faces(n, True), on_faces(n_model, False)
    scale = gen.uniform(0.12, 0.3, size=B)
    R = Rotation.random(B, random_state=seed).as_matrix()
    t = np.stack([gen.uniform(-0.1, 0.1, B), gen.uniform(-0.1, 0.1, B), gen.uniform(0.5, 1.0, B)], 1)
    points = scale[:, None, None] * np.einsum("bij,bnj->bni", R, nocs) + t[:, None]
    f = lambda a: torch.tensor(a, dtype=torch.float32)
    return {"points": f(points), "nocs": f(nocs), "model_points": f(model), "R": f(R), "t": f(t),
            "size": f(ext * scale[:, None]), "cls_id": torch.tensor(cls_ids, dtype=torch.long),
            "handle_visible": torch.ones(B, dtype=torch.bool)}


def tiny(seed: int = 0, **extra) -> Query6DoFModel:
    torch.manual_seed(seed)
    return Query6DoFModel(Query6DoFConfig(**{**TINY, **extra}))


def n_params(model: torch.nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


@pytest.mark.parametrize("queries,target_m", [(64, 19.71), (1024, 21.18), (0, 22.24)])
def test_parameter_counts_match_the_paper_variants(queries, target_m):
    """Default widths: the code-derived 19.71 M, and the paper's Table 5 1024-query (21.18 M)
    and w/o-Queries (22.24 M) variants, within 5 %. Built only, no forward pass."""
    n = n_params(Query6DoFModel(Query6DoFConfig(queries=queries)))
    assert abs(n / 1e6 - target_m) / target_m < 0.05, n


def test_declarations_and_config_validation():
    m = tiny()
    assert isinstance(m, PoseModel) and m.needs_model_points and not m.needs_rgb and not m.needs_prior
    assert m.symmetric_ids == frozenset(SYMMETRIC)
    assert m.faithful == "partial" and len(m.departures) >= 1 and "Query6DoF" in m.reference
    assert tiny(queries=0).needs_prior
    assert m.queries.shape == (6, 8, 32)
    assert float(m.queries.detach().abs().max()) <= 1 / 32
    with pytest.raises(ValidationError, match="fp_mlps"):
        Query6DoFConfig(**{**TINY, "dim": 48})
    with pytest.raises(ValidationError):
        Query6DoFConfig(nonsense=1)
    with pytest.raises(ValidationError):
        Query6DoFConfig(queries=-1)


def test_shapes_per_block_and_decoded_points_in_range_at_init():
    m = tiny().eval()
    batch = make_batch([1, 2, 3, 4, 5, 6], n=64)
    with torch.no_grad():
        f = m.backbone(batch["points"] - batch["points"].mean(1, keepdim=True))
        assert f.shape == (6, 32, 64)
        out = m.features(batch)
        pred = m(batch)
    assert out["f_pose"].shape == (6, 64) and m.encode(batch).shape == (6, 64)
    assert out["w_deform"].shape == (6, 64, 4 * 8)    # (B, N, heads * M)
    assert out["w_corr"].shape == (6, 8, 4 * 64)      # (B, M, heads * N)
    assert pred["R"].shape == (6, 3, 3) and pred["t"].shape == (6, 3) and pred["size"].shape == (6, 3)
    assert pred["nocs"].shape == (6, 64, 3) and pred["sparse_points"].shape == (6, 8, 3)
    eye = torch.eye(3).expand(6, 3, 3)
    torch.testing.assert_close(pred["R"].transpose(1, 2) @ pred["R"], eye, atol=1e-5, rtol=0)
    for key in ("sparse_points", "nocs"):
        assert bool((pred[key].abs() < 0.5).all())


@pytest.mark.slow
def test_default_width_block_shapes():
    """The paper's widths, block by block, on the meta device (shapes only, no compute; slow
    only because torch's meta kernels load lazily on first use)."""
    with torch.device("meta"):
        full = Query6DoFModel(Query6DoFConfig())
        cat = torch.tensor([0, 3])
        f = full.backbone(torch.randn(2, 1024, 3)).transpose(1, 2)
        q = full.geb_queries(full.queries[cat])
        deformed, w_deform = full.deform(q, full.geb_points(f), cat)
        sparse = full.sparse_decoder(deformed)
        corr, w_corr = full.correspond(deformed, f, cat)
        h = torch.cat([corr, full.coord_mlp(torch.randn(2, 1024, 3))], dim=-1)
        h = full.geb_nocs(h + full.res_p(h))
        pooled = full.to_pose(h).mean(dim=1)
    assert f.shape == (2, 1024, 256) and q.shape == (2, 64, 256)
    assert deformed.shape == (2, 64, 256) and w_deform.shape == (2, 1024, 4 * 64) and sparse.shape == (2, 64, 3)
    assert corr.shape == (2, 1024, 256) and w_corr.shape == (2, 64, 4 * 1024)
    assert h.shape == (2, 1024, 320) and full.nocs_decoder(h).shape == (2, 1024, 3)
    assert pooled.shape == (2, 512) and full.head_r(pooled).shape == (2, 6)
    assert full.head_t(pooled).shape == (2, 3) and full.head_s(pooled).shape == (2, 3)


def test_normalised_aggregation_rows_sum_to_one():
    m = tiny().eval()
    batch = make_batch([1, 4, 6], n=64)
    with torch.no_grad():
        out = m.features(batch)
    # Deformation: each (query, head) column is a distribution over the N points.
    torch.testing.assert_close(out["w_deform"].sum(dim=1), torch.ones(3, 32))
    # Correspondence: each (point, head) column is a distribution over the M queries.
    torch.testing.assert_close(out["w_corr"].sum(dim=1), torch.ones(3, 4 * 64))
    assert bool((out["w_deform"] >= 0).all()) and bool((out["w_corr"] >= 0).all())
    agg, w = sigmoid_aggregate(torch.randn(2, 7, 5), torch.randn(2, 7, 3), torch.tensor([2.5]))
    torch.testing.assert_close(w.sum(1), torch.ones(2, 3))
    assert agg.shape == (2, 3, 5)


def test_category_kernels_select_the_instance_category():
    B, L, heads, d = 2, 3, 4, 5
    raw = torch.randn(B, L, 6 * heads * d)
    k = category_kernels(raw, torch.tensor([2, 5]), heads, d)
    assert k.shape == (B, d, heads * L)
    # The chosen kernels come only from the category's slice of the MLP output.
    for b, c in enumerate([2, 5]):
        block = raw[b, :, c * heads * d:(c + 1) * heads * d]          # (L, heads*d)
        assert torch.equal(torch.sort(k[b].flatten()).values, torch.sort(block.flatten()).values)
    # Column j is built from source j % L only.
    raw2 = raw.clone()
    raw2[:, 1] += 1.0
    k2 = category_kernels(raw2, torch.tensor([2, 5]), heads, d)
    changed = (k2 != k).any(dim=1)[0]
    assert changed.tolist() == [j % L == 1 for j in range(heads * L)]


def test_translation_equivariance():
    m = tiny(seed=1).eval()
    batch = make_batch([1, 2, 3, 4, 5, 6], n=64, seed=2)
    delta = torch.tensor([0.05, -0.1, 0.2])
    moved = {**batch, "points": batch["points"] + delta}
    with torch.no_grad():
        a, b = m(batch), m(moved)
    torch.testing.assert_close(b["t"], a["t"] + delta, atol=1e-5, rtol=0)
    torch.testing.assert_close(b["R"], a["R"], atol=1e-4, rtol=0)
    torch.testing.assert_close(b["size"], a["size"], atol=1e-5, rtol=0)


def test_rotation_loss_ignores_y_rotation_only_for_symmetric_classes():
    m = tiny()
    gen = torch.Generator().manual_seed(0)
    R_gt = torch.tensor(Rotation.random(6, random_state=3).as_matrix(), dtype=torch.float32)
    R_pred = torch.tensor(Rotation.random(6, random_state=4).as_matrix(), dtype=torch.float32)
    spin = torch.tensor(np.stack([rotation_y(a) for a in torch.rand(6, generator=gen).numpy() * 6]),
                        dtype=torch.float32)
    sym = torch.tensor(SYMMETRIC * 2)
    asym = torch.tensor([3, 5, 6, 3, 5, 6])
    # Prediction = ground truth up to a rotation about its own y: zero loss for symmetric.
    assert float(m.rotation_loss(R_gt @ spin, R_gt, sym)) < 1e-6
    assert float(m.rotation_loss(R_gt @ spin, R_gt, asym)) > 1e-3
    torch.testing.assert_close(m.rotation_loss(R_pred, R_gt @ spin, sym), m.rotation_loss(R_pred, R_gt, sym))
    assert float(m.rotation_loss(R_gt, R_gt, asym)) == 0.0


def test_nocs_target_is_canonical_for_symmetric_classes_only():
    """Labels turned about y together (R -> R Ry, nocs -> nocs Ry: the same observed points)
    give the same NOCS target for symmetric classes, and the labels unchanged otherwise."""
    m = tiny()
    batch = make_batch([1, 2, 4, 3, 5, 6], n=16, seed=5)
    spin = torch.tensor(np.stack([rotation_y(a) for a in (0.3, 1.0, 2.0, 2.5, 4.0, 5.5)]), dtype=torch.float32)
    turned = {**batch, "R": batch["R"] @ spin, "nocs": batch["nocs"] @ spin}
    torch.testing.assert_close(torch.einsum("bij,bnj->bni", turned["R"], turned["nocs"]),
                               torch.einsum("bij,bnj->bni", batch["R"], batch["nocs"]), atol=1e-5, rtol=0)
    a, b = m.nocs_target(batch), m.nocs_target(turned)
    torch.testing.assert_close(a[:3], b[:3], atol=1e-5, rtol=0)
    torch.testing.assert_close(a[3:], batch["nocs"][3:])
    assert float((b[3:] - a[3:]).abs().max()) > 1e-2


def test_loss_parts_and_gradients():
    m = tiny()
    batch = make_batch([1, 2, 3, 4, 5, 6], n=64)
    total, parts = m.loss(m(batch), batch)
    assert set(parts) == {"rot", "t", "size", "chamfer", "nocs"}
    expected = parts["rot"] + parts["t"] + parts["size"] + 3 * parts["chamfer"] + parts["nocs"]
    torch.testing.assert_close(total, expected)
    total.backward()
    assert m.queries.grad is not None and float(m.queries.grad.abs().sum()) > 0
    with pytest.raises(KeyError, match="model_points"):
        m.loss(m(batch), {k: v for k, v in batch.items() if k != "model_points"})


def test_no_query_variant_reads_the_prior():
    m = tiny(queries=0).eval()
    batch = make_batch([1, 5], n=64)
    prior = torch.tensor(np.random.default_rng(0).uniform(-0.3, 0.3, (2, 40, 3)), dtype=torch.float32)
    with torch.no_grad():
        pred = m({**batch, "prior": prior})
    assert pred["sparse_points"].shape == (2, 40, 3)
    with pytest.raises(KeyError, match="prior"):
        m(batch)


def rotation_errors_deg(R_pred: torch.Tensor, R_gt: torch.Tensor, cls_id: torch.Tensor) -> torch.Tensor:
    """Geodesic angle; for symmetric classes the angle between the y axes (NOCS metric)."""
    full = torch.acos(((torch.einsum("bij,bij->b", R_pred, R_gt) - 1) / 2).clamp(-1, 1))
    y = torch.acos((R_pred[:, :, 1] * R_gt[:, :, 1]).sum(-1).clamp(-1, 1))
    sym = torch.isin(cls_id, torch.tensor(SYMMETRIC))
    return torch.rad2deg(torch.where(sym, y, full))


@pytest.mark.slow
def test_overfits_16_instances():
    """A tiny model fits 16 fixed instances of all six classes: median rotation error < 5
    degrees (a box seen at one corner is hard to orient for a tiny model: one or two instances
    stay flipped, so the median, not the mean) and mean translation error < 1 cm; the losses
    fall below half. 64 model points, lr 4e-3, 120 steps (measured: median 2.9 deg, 0.80 cm,
    every loss below 0.18 of its start; model seeds 1 and 2 gave 2.0 / 2.1 deg, 0.46 / 0.47 cm).
    A step of 16 instances costs ~35 ms against ~50 ms for 32, which needed 150 steps of lr
    3e-3 (median 2.4 deg, 0.60 cm) and at lr 5e-3 for 100 steps stopped at 5.1 deg, 1.4 cm."""
    batch = make_batch([1, 2, 3, 4, 5, 6] * 2 + [1, 2, 3, 5], n=64, n_model=64, seed=0)
    model = tiny(seed=0)
    opt = torch.optim.AdamW(model.parameters(), lr=4e-3, weight_decay=1e-4)
    first = None
    for _ in range(120):
        total, parts = model.loss(model(batch), batch)
        first = {k: float(v.detach()) for k, v in parts.items()} if first is None else first
        opt.zero_grad()
        total.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 4.0)  # the code's gradient clip
        opt.step()
    model.eval()
    with torch.no_grad():
        pred = model(batch)
        _, last = model.loss(pred, batch)
    rot = rotation_errors_deg(pred["R"], batch["R"], batch["cls_id"])
    t_err = (pred["t"] - batch["t"]).norm(dim=-1)
    assert float(rot.median()) < 5.0, rot
    assert float(t_err.mean()) < 0.01, t_err
    for key in ("rot", "t", "size", "chamfer", "nocs"):
        assert float(last[key]) < 0.5 * first[key], (key, first[key], float(last[key]))
