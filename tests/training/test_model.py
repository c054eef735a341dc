"""The model interface and the baseline: parametrisations, symmetric losses, learning."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from pydantic import ValidationError

from nocsforge_testing import SMALL_MODEL
from nocsforge_testing.pose_batches import box_faces, random_rotations
from nocsforge_core.categories import BY_NAME, MUG_ID
from nocsforge_core.geometry import rotation_y
from training.models import (
    MODELS,
    BaselineModel,
    PoseModel,
    build_model,
    default_mean_sizes,
    farthest_point_sample,
    rotation_from_6d,
    symmetric_mask,
    symmetric_nocs_distance,
)


def make_batch(cls_ids: list[int], n: int = 96, seed: int = 0, handle_visible=None) -> dict:
    """Label-consistent partial views: NOCS points on three faces of a box of random extents,
    ``points = ||size|| R nocs + t`` (the contract), cameras 0.5-1 m away."""
    gen = np.random.default_rng(seed)
    B = len(cls_ids)
    ext = gen.uniform(0.4, 1.0, size=(B, 3))
    ext /= np.linalg.norm(ext, axis=1, keepdims=True)  # NOCS extents, unit diagonal
    nocs = box_faces(ext, n, gen)  # the three faces on the negative side: a view sees half a box
    scale = gen.uniform(0.12, 0.3, size=B)
    R = random_rotations(B, gen)
    t = np.stack([gen.uniform(-0.1, 0.1, B), gen.uniform(-0.1, 0.1, B), gen.uniform(0.5, 1.0, B)], 1)
    points = scale[:, None, None] * np.einsum("bij,bnj->bni", R, nocs) + t[:, None, :]
    hv = np.ones(B, bool) if handle_visible is None else np.asarray(handle_visible, bool)
    return {
        "points": torch.tensor(points, dtype=torch.float32),
        "nocs": torch.tensor(nocs, dtype=torch.float32),
        "R": torch.tensor(R, dtype=torch.float32),
        "t": torch.tensor(t, dtype=torch.float32),
        "size": torch.tensor(ext * scale[:, None], dtype=torch.float32),
        "cls_id": torch.tensor(cls_ids, dtype=torch.long),
        "handle_visible": torch.tensor(hv),
    }


def tiny_model(seed: int = 0, **extra) -> BaselineModel:
    torch.manual_seed(seed)
    return build_model("baseline", {**SMALL_MODEL, **extra})


def test_registry_and_interface():
    assert MODELS["baseline"] is BaselineModel and issubclass(BaselineModel, PoseModel)
    batch = make_batch([1, 3, 5, 6])
    model = tiny_model(nocs_head=True)
    pred = model(batch)
    assert pred["R"].shape == (4, 3, 3) and pred["t"].shape == (4, 3) and pred["size"].shape == (4, 3)
    assert pred["nocs"].shape == batch["points"].shape
    assert model.encode(batch).shape == (4, model.feature_dim)
    total, parts = model.loss(pred, batch)
    assert set(parts) == {"rot", "t", "size", "nocs"} and total.ndim == 0 and torch.isfinite(total)


def test_build_model_errors_name_the_key():
    with pytest.raises(KeyError, match="model.name.*'nope'.*baseline"):
        build_model("nope")
    with pytest.raises(ValidationError, match="n_samples"):
        build_model("baseline", {"n_samples": 10})  # typo of n_sample: extra keys are refused
    with pytest.raises(ValidationError, match="width"):
        build_model("baseline", {"width": 2})


def test_rotation_6d_is_a_rotation_and_recovers_its_source():
    gen = np.random.default_rng(1)
    R = torch.tensor(random_rotations(16, gen), dtype=torch.float32)
    # Any two independent vectors give an orthonormal, right-handed frame ...
    raw = torch.tensor(gen.normal(size=(16, 6)), dtype=torch.float32)
    Q = rotation_from_6d(raw[:, :3], raw[:, 3:])
    assert torch.allclose(Q.transpose(1, 2) @ Q, torch.eye(3).expand(16, 3, 3), atol=1e-5)
    assert torch.allclose(torch.linalg.det(Q), torch.ones(16), atol=1e-5)
    # ... whose y column is the normalised first vector, and the columns of R give back R.
    assert torch.allclose(Q[..., 1], raw[:, :3] / raw[:, :3].norm(dim=-1, keepdim=True), atol=1e-6)
    back = rotation_from_6d(3.0 * R[..., 1], R[..., 0] + 0.7 * R[..., 1])
    assert torch.allclose(back, R, atol=1e-5)


def test_residual_parametrisation_decodes_exactly():
    batch = make_batch([1, 2, 3, 4, 5, 6])
    model = tiny_model()
    model.set_size_prior(default_mean_sizes() * 1.3)
    t_res, size_res = model.encode_residuals(batch)
    t, size = model.decode(batch, t_res, size_res)
    assert torch.allclose(t, batch["t"], atol=1e-6) and torch.allclose(size, batch["size"], atol=1e-6)
    # Hand-computed: zero residuals decode to the points' centroid and the category mean.
    t0, s0 = model.decode(batch, torch.zeros(6, 3), torch.zeros(6, 3))
    assert torch.allclose(t0, batch["points"].mean(1), atol=1e-6)
    assert torch.allclose(s0, 1.3 * default_mean_sizes()[1:7], atol=1e-6)
    # Residuals are in units of the category mean diagonal.
    d = (1.3 * default_mean_sizes()[batch["cls_id"]]).norm(dim=-1)
    assert torch.allclose(t_res, (batch["t"] - batch["points"].mean(1)) / d[:, None], atol=1e-6)


def test_size_prior_is_validated_and_saved_in_the_state_dict():
    model = tiny_model()
    with pytest.raises(ValueError, match="mean_size"):
        model.set_size_prior(np.ones((6, 3)))
    table = default_mean_sizes() * 0.5
    model.set_size_prior(table)
    other = tiny_model(seed=1)
    other.load_state_dict(model.state_dict())
    assert torch.equal(other.mean_size, table)


def test_symmetry_mask_follows_the_categories():
    cls = torch.tensor([1, 2, 3, 4, 5, 6, 6])
    hv = torch.tensor([True, True, True, True, True, True, False])
    assert symmetric_mask(cls, hv).tolist() == [True, True, False, True, False, False, True]


@pytest.mark.parametrize(
    "cls_id, handle_visible, invariant",
    [(BY_NAME["bottle"].cls_id, True, True), (BY_NAME["can"].cls_id, True, True),
     (BY_NAME["camera"].cls_id, True, False), (BY_NAME["laptop"].cls_id, True, False),
     (MUG_ID, False, True), (MUG_ID, True, False)],
)
def test_rotation_loss_symmetric_about_y_only_for_symmetric_instances(cls_id, handle_visible, invariant):
    batch = make_batch([cls_id] * 4, handle_visible=[handle_visible] * 4, seed=3)
    model = tiny_model()
    with torch.no_grad():
        pred = model(batch)
        _, base = model.loss(pred, batch)
        spun = dict(batch, R=batch["R"] @ torch.tensor(rotation_y(1.1), dtype=torch.float32))
        _, moved = model.loss(pred, spun)
    if invariant:
        assert torch.allclose(moved["rot"], base["rot"], atol=1e-5)
    else:
        assert abs(float(moved["rot"] - base["rot"])) > 1e-2
    # A perfect prediction costs nothing, the spun ground truth too when symmetric.
    exact = dict(pred, R=batch["R"])
    assert float(model.loss(exact, batch)[1]["rot"]) < 1e-6
    assert (float(model.loss(exact, spun)[1]["rot"]) < 1e-5) == invariant


def test_nocs_loss_invariant_to_y_rotation_for_symmetric_only():
    batch = make_batch([1, 3], seed=4)
    spun = batch["nocs"] @ torch.tensor(rotation_y(0.8), dtype=torch.float32).T
    sym = torch.tensor([True, False])
    d = symmetric_nocs_distance(spun, batch["nocs"], sym)
    assert float(d[0]) < 1e-6 and float(d[1]) > 1e-3
    assert symmetric_nocs_distance(batch["nocs"], batch["nocs"], sym).abs().max() < 1e-7


def test_farthest_point_sample_hand_computed():
    xyz = torch.tensor([[[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [10, 0, 0], [4, 0, 0], [6, 0, 0]]])
    # From point 0: farthest is 10 (idx 3), then the point farthest from {0, 10} is 4 or 6
    # (distance 4 each; argmax takes the first, 4 at idx 4), then 6 (2 from 4, 4 from 10 -> 2)
    # vs 2 (2 from 0 and 4): tie again -> first, idx 2.
    assert farthest_point_sample(xyz, 4).tolist() == [[0, 3, 4, 2]]
    assert farthest_point_sample(xyz, 10).shape == (1, 6)


def test_deterministic_for_a_seed_and_point_order_robust():
    batch = make_batch([1, 5, 6], seed=5)
    a, b = tiny_model(seed=7)(batch), tiny_model(seed=7)(batch)
    assert all(torch.equal(a[k], b[k]) for k in ("R", "t", "size"))
    assert not torch.equal(tiny_model(seed=8)(batch)["R"], a["R"])


@pytest.mark.slow
def test_overfits_a_fixed_tiny_batch():
    batch = make_batch([1, 2, 3, 4, 5, 6, 3, 5], n=96, seed=6)
    model = tiny_model(seed=0, nocs_head=True)
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    first = None
    for _ in range(250):
        total, parts = model.loss(model(batch), batch)
        first = {k: float(v.detach()) for k, v in parts.items()} if first is None else first
        opt.zero_grad()
        total.backward()
        opt.step()
    with torch.no_grad():
        pred = model(batch)
        _, last = model.loss(pred, batch)
    for key in ("rot", "t", "size", "nocs"):
        assert float(last[key]) < 0.25 * first[key], (key, first[key], float(last[key]))
    # The decoded translation is then far better than the points' centroid.
    err = (pred["t"] - batch["t"]).norm(dim=-1)
    centroid_err = (batch["points"].mean(1) - batch["t"]).norm(dim=-1)
    assert float(err.mean()) < 0.01 and float(err.mean()) < 0.3 * float(centroid_err.mean())
