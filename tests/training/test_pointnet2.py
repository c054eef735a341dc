"""The pure-torch PointNet++ ops against brute-force references and their defining properties."""
from __future__ import annotations

from itertools import pairwise

import pytest
import torch

from training.models.pointnet2 import (
    Pointnet2MSG,
    PointnetFPModule,
    PointnetSAModuleMSG,
    ball_query,
    furthest_point_sample,
    gather_features,
    index_points,
    interpolation_weights,
    query_and_group,
    three_interpolate,
    three_nn,
)


def brute_force_ball_query(radius, nsample, xyz, new_xyz):
    """The CUDA kernel's loop, written out: scan points in order, keep those strictly inside,
    fill every slot with the first hit, stop at nsample."""
    B, S = new_xyz.shape[:2]
    out = torch.zeros(B, S, nsample, dtype=torch.long)
    for b in range(B):
        for s in range(S):
            cnt = 0
            for k in range(xyz.shape[1]):
                d2 = float(((xyz[b, k].double() - new_xyz[b, s].double()) ** 2).sum())
                if d2 < radius * radius:
                    if cnt == 0:
                        out[b, s, :] = k
                    out[b, s, cnt] = k
                    cnt += 1
                    if cnt >= nsample:
                        break
    return out


def test_fps_starts_at_zero_spreads_and_is_deterministic():
    gen = torch.Generator().manual_seed(0)
    # Two tight clusters far apart plus a lone far point: FPS must visit all three regions first.
    a = 0.01 * torch.randn(50, 3, generator=gen)
    b = 0.01 * torch.randn(50, 3, generator=gen) + torch.tensor([1.0, 0, 0])
    lone = torch.tensor([[0.0, 3.0, 0.0]])
    xyz = torch.cat([a, b, lone])[None]
    idx = furthest_point_sample(xyz, 3)
    assert idx[0, 0] == 0
    assert idx[0, 1] == 100  # the farthest from point 0 is the lone point
    assert 50 <= int(idx[0, 2]) < 100  # then the other cluster
    pts = torch.rand(2, 200, 3, generator=gen)
    i1, i2 = furthest_point_sample(pts, 32), furthest_point_sample(pts.clone(), 32)
    assert torch.equal(i1, i2) and len(set(i1[0].tolist())) == 32
    # Spread: the min pairwise distance among FPS picks beats that of the first 32 points.
    chosen = index_points(pts, i1)
    def min_gap(p):
        d = torch.cdist(p, p) + 10 * torch.eye(p.shape[1])
        return d.amin(dim=(1, 2))
    assert bool((min_gap(chosen) > min_gap(pts[:, :32])).all())


def test_fps_each_pick_is_the_farthest_from_the_chosen_set():
    pts = torch.rand(1, 60, 3, generator=torch.Generator().manual_seed(1))
    idx = furthest_point_sample(pts, 10)[0]
    for i in range(1, 10):
        d = torch.cdist(pts[0], pts[0, idx[:i]]).amin(dim=1)
        assert int(idx[i]) == int(d.argmax())


@pytest.mark.parametrize("radius,nsample", [(0.1, 4), (0.2, 8), (0.05, 16), (10.0, 5)])
def test_ball_query_matches_the_cuda_loop(radius, nsample):
    gen = torch.Generator().manual_seed(2)
    xyz = torch.rand(2, 80, 3, generator=gen) * 0.5
    new_xyz = torch.cat([index_points(xyz, torch.tensor([[0, 5, 17], [3, 40, 79]])),
                         torch.full((2, 1, 3), 50.0)], dim=1)  # last centre: nothing within reach
    got = ball_query(radius, nsample, xyz, new_xyz)
    ref = brute_force_ball_query(radius, nsample, xyz, new_xyz)
    assert got.dtype == torch.long and torch.equal(got, ref)
    assert bool((got[:, -1] == 0).all())  # no hit: the kernel's zeros


def test_ball_query_isolated_centre_gets_itself_and_padding_repeats_the_first_hit():
    xyz = torch.tensor([[[0.0, 0, 0], [1.0, 0, 0], [1.01, 0, 0], [5.0, 0, 0]]])
    idx = ball_query(0.05, 4, xyz, xyz[:, [1, 3]])
    assert idx[0, 0].tolist() == [1, 2, 1, 1]
    assert idx[0, 1].tolist() == [3, 3, 3, 3]


def test_grouping_is_relative_to_the_centre_and_carries_features():
    gen = torch.Generator().manual_seed(3)
    xyz = torch.rand(1, 30, 3, generator=gen)
    feats = torch.rand(1, 5, 30, generator=gen)
    centres = xyz[:, :4]
    g = query_and_group(0.3, 6, xyz, centres, feats)
    idx = ball_query(0.3, 6, xyz, centres)
    assert g.shape == (1, 8, 4, 6)
    torch.testing.assert_close(g[0, :3], (xyz[0][idx[0]] - centres[0][:, None]).permute(2, 0, 1))
    torch.testing.assert_close(g[0, 3:], gather_features(feats, idx)[0])
    assert query_and_group(0.3, 6, xyz, centres).shape == (1, 3, 4, 6)


def test_interpolation_reproduces_coincident_points_and_weights_sum_to_one():
    gen = torch.Generator().manual_seed(4)
    known = torch.rand(2, 20, 3, generator=gen)
    feats = torch.rand(2, 7, 20, generator=gen)
    unknown = torch.cat([known[:, :5], torch.rand(2, 10, 3, generator=gen)], dim=1)
    dist, idx = three_nn(unknown, known)
    ref = torch.cdist(unknown, known).sort(dim=-1)
    torch.testing.assert_close(dist, ref.values[..., :3])
    w = interpolation_weights(dist)
    torch.testing.assert_close(w.sum(-1), torch.ones(2, 15))
    out = three_interpolate(feats, idx, w)
    assert out.shape == (2, 7, 15)
    torch.testing.assert_close(out[:, :, :5], feats[:, :, :5], atol=1e-5, rtol=1e-5)
    # Away from the known points: a convex combination of the 3 nearest features.
    manual = (gather_features(feats, idx) * w[:, None]).sum(-1)
    torch.testing.assert_close(out, manual)


def test_sa_fp_and_backbone_shapes():
    torch.manual_seed(0)
    xyz = torch.rand(2, 128, 3) * 0.2
    sa = PointnetSAModuleMSG(32, (0.02, 0.05), (4, 8), ((8, 16), (8, 12)), in_channels=0)
    centres, f = sa(xyz)
    assert centres.shape == (2, 32, 3) and f.shape == (2, 28, 32)
    fp = PointnetFPModule([28 + 0, 16])
    assert fp(xyz, centres, None, f).shape == (2, 16, 128)
    net = Pointnet2MSG(0, npoints=(32, 16), radii=((0.02, 0.04), (0.04, 0.08)), nsamples=((4, 8), (4, 8)),
                       sa_mlps=(((8,), (8,)), ((16,), (16,))), fp_mlps=((24,), (20,)))
    out = net(xyz)
    assert out.shape == (2, 24, 128) and net.out_channels == 24
    out.sum().backward()  # differentiable end to end
    assert all(p.grad is not None for p in net.parameters())


def test_reference_backbone_parameter_count():
    """The reference layer sizes (SPD / SGPA FP widths): counted by hand from the widths,
    Conv (no bias) + BatchNorm (2 per channel)."""
    def shared(dims):
        return sum(a * b + 2 * b for a, b in pairwise(dims))
    sa = [[[3, 16, 16, 32], [3, 32, 32, 64]], [[99, 64, 64, 128], [99, 64, 96, 128]],
          [[259, 128, 196, 256], [259, 128, 196, 256]], [[515, 256, 256, 512], [515, 256, 384, 512]]]
    fp = [[128, 128, 128], [256 + 96, 128, 128], [512 + 256, 256, 256], [1024 + 512, 512, 512]]
    expected = sum(shared(m) for lvl in sa for m in lvl) + sum(shared(m) for m in fp)
    assert sum(p.numel() for p in Pointnet2MSG(0).parameters()) == expected
