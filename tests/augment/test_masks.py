"""Mask noise and DZI box jitter."""
import cv2
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from augment.masks import jitter_box, perturb_mask

SETTINGS = settings(max_examples=30, deadline=None, database=None, derandomize=True)


def _disc(h=96, w=128, r=25):
    yy, xx = np.mgrid[:h, :w]
    return (yy - 48) ** 2 + (xx - 60) ** 2 <= r * r


def _ellipse(r):
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def test_zero_strength_is_identity():
    m = _disc()
    out = perturb_mask(m, np.random.default_rng(0), max_radius_px=0, border_drop=0.0)
    assert out.dtype == bool and np.array_equal(out, m)


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), radius=st.integers(1, 4), drop=st.floats(0.0, 1.0))
def test_changes_stay_within_the_radius_band(seed, radius, drop):
    m = _disc()
    out = perturb_mask(m, np.random.default_rng(seed), max_radius_px=radius, border_drop=drop)
    # Euclidean distances to the border, inside and outside (a digital ellipse of radius r lies
    # within r + 1 px): nothing appears beyond a dilation by the radius, and the interior beyond
    # an erosion plus a border band (2 r) is never touched.
    inside = cv2.distanceTransform(m.astype(np.uint8), cv2.DIST_L2, 5)
    outside = cv2.distanceTransform((~m).astype(np.uint8), cv2.DIST_L2, 5)
    assert not (out & (outside > radius + 1)).any()
    assert out[inside > 2 * radius + 2].all()


def test_border_drop_removes_about_the_share_asked():
    m = _disc(r=40)
    out = perturb_mask(m, np.random.default_rng(3), max_radius_px=0, border_drop=0.5)
    band = m & ~cv2.erode(m.astype(np.uint8), _ellipse(1)).astype(bool)
    assert not (out & ~m).any() and np.array_equal(out[~band], m[~band])
    assert (~out[band]).mean() == pytest.approx(0.5, abs=0.1)


def test_mask_noise_repeats_with_the_seed_and_rejects_bad_input():
    m = _disc()
    a = perturb_mask(m, np.random.default_rng(7))
    b = perturb_mask(m, np.random.default_rng(7))
    assert np.array_equal(a, b) and not np.array_equal(a, m)
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        perturb_mask(np.zeros((4, 4, 3)), np.random.default_rng(0))
    with pytest.raises(TypeError, match="numpy.random.Generator"):
        perturb_mask(m, 0)


def test_box_jitter_zero_strength_is_the_square_dzi_box():
    box = np.array([10, 20, 50, 100])  # h = 40, w = 80
    out = jitter_box(box, np.random.default_rng(0), scale=0.0, shift=0.0, pad=1.5)
    np.testing.assert_allclose(out, [30 - 60, 60 - 60, 30 + 60, 60 + 60])


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1))
def test_box_jitter_ranges(seed):
    box = np.array([100.0, 200.0, 160.0, 300.0])  # h 60, w 100, centre (130, 250)
    out = jitter_box(box, np.random.default_rng(seed), image_size=(480, 640))
    cy, cx = (out[0] + out[2]) / 2, (out[1] + out[3]) / 2
    side = out[2] - out[0]
    assert side == pytest.approx(out[3] - out[1])
    assert abs(cy - 130) <= 0.25 * 60 + 1e-9 and abs(cx - 250) <= 0.25 * 100 + 1e-9
    assert 100 * 0.75 * 1.5 - 1e-9 <= side <= 100 * 1.25 * 1.5 + 1e-9
    big = jitter_box(np.array([0, 0, 470, 630]), np.random.default_rng(seed), image_size=(480, 640))
    assert big[2] - big[0] <= 640 + 1e-9


def test_box_jitter_rejects_bad_boxes():
    with pytest.raises(ValueError, match="y2 > y1"):
        jitter_box(np.array([10, 10, 5, 20]), np.random.default_rng(0))
