"""Procedural surface textures of the built-in backgrounds: tileable noise lattices and the
materials (wood grain, planks, tablecloth, marble, paint, carpet, tiles, speckle, stripes)
as linear albedo at plane coordinates."""
from __future__ import annotations

import cv2
import numpy as np


def _pad_wrap(lattice: np.ndarray) -> np.ndarray:
    return cv2.copyMakeBorder(lattice, 0, 1, 0, 1, cv2.BORDER_WRAP)


class Noise:
    """Tileable noise lattices (256 x 256, wrapping), sampled bilinearly by cv2.remap at
    (s, t) in lattice cells: ``noise`` is value noise (a lattice of uniforms, one feature per
    cell); ``fbm`` is fractal noise by spectral synthesis (random phases, amplitude 1/f^1.5,
    inverse FFT, which is periodic, so it tiles), in [0, 1]."""

    def __init__(self, rng: np.random.Generator):
        self.white = _pad_wrap(rng.random((256, 256), dtype=np.float32))
        fy = np.fft.fftfreq(256)[:, None]
        fx = np.fft.rfftfreq(256)[None, :]
        f = np.hypot(fx, fy)
        amp = np.where(f > 0, np.maximum(f, 1 / 16) ** -1.5, 0)
        spec = amp * np.exp(2j * np.pi * rng.random(f.shape))
        field = np.fft.irfft2(spec, s=(256, 256))
        field = (field - field.min()) / (field.max() - field.min())
        self.fractal = _pad_wrap(field.astype(np.float32))

    @staticmethod
    def _sample(lattice: np.ndarray, s: np.ndarray, t: np.ndarray) -> np.ndarray:
        n = s.size
        cols = 1024  # cv2.remap wants maps under 32767 per side: fold the points into rows
        rows = -(-n // cols)
        mx = np.zeros(rows * cols, np.float32)
        my = np.zeros(rows * cols, np.float32)
        # wrap into [0, 256) here: remap's border path is 10x slower than its inner loop, and
        # the lattices carry one wrapped extra row and column, so no tap leaves them
        mx[:n] = _wrap(s, 256.0)
        my[:n] = _wrap(t, 256.0)
        out = cv2.remap(lattice, mx.reshape(rows, cols), my.reshape(rows, cols), cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE)
        return out.ravel()[:n]

    def __call__(self, s: np.ndarray, t: np.ndarray) -> np.ndarray:
        return self._sample(self.white, s, t)

    def fbm(self, s: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Fractal noise with its largest features about one unit of (s, t) across."""
        return self._sample(self.fractal, s * 16.0, t * 16.0)


def _wrap(x: np.ndarray, period: float) -> np.ndarray:
    """``x mod period`` in [0, period); np.mod is ~20x slower (it handles signs of zero)."""
    p = np.float32(period)
    return x - np.floor(x * (np.float32(1) / p)) * p


def _mix(c0: np.ndarray, c1: np.ndarray, m: np.ndarray) -> np.ndarray:
    """(3, N) colours from c0 (m = 0) to c1 (m = 1)."""
    return c0[:, None] + (c1 - c0)[:, None] * m[None, :]


def surface_albedo(mat: dict, s: np.ndarray, t: np.ndarray, noise: Noise) -> np.ndarray:
    """Linear albedo (3, N) float32 of material ``mat`` at plane coordinates (s, t) metres."""
    kind = mat["kind"]
    c0, c1 = mat["c0"], mat["c1"]
    ox, oy = (np.float32(v) for v in mat["offset"])
    s, t = s + ox, t + oy
    if kind in ("wood", "planks"):
        if kind == "planks":  # boards of width pw along s, each with its own offset and tone
            board = np.floor(t / np.float32(mat["plank_w"])).astype(np.int64)
            b0 = board.min() if board.size else 0
            ids = np.arange(b0, b0 + (np.ptp(board) if board.size else 0) + 1, dtype=np.float32)
            board -= b0  # per-board values from a small table, not per pixel
            s = s + (noise(ids * 7.31, ids * 3.17) * 40.0)[board]
            tone = (0.8 + 0.4 * noise(ids * 11.7 + 3.0, ids * 5.3 + 9.0))[board]
        warp = noise.fbm(s * 1.5, t * 9.0)
        ring = 0.5 + 0.5 * np.sin(2 * np.pi * (t * mat["freq"] + warp * mat["warp"]))
        fibre = noise(s * 5.0, t * 180.0)
        col = _mix(c0, c1, ring ** np.float32(mat["sharp"]) * np.float32(0.75) + fibre * np.float32(0.25))
        if kind == "planks":
            seam = _wrap(t, mat["plank_w"]) < 0.004
            col *= tone * np.where(seam, np.float32(0.45), np.float32(1.0))
        return col
    if kind == "marble":
        turb = noise.fbm(s * 6.0, t * 6.0)
        v = np.abs(np.sin(2 * np.pi * (s * mat["freq"] + t * mat["freq"] * 0.6 + turb * mat["warp"])))
        return _mix(c1, c0, np.sqrt(np.sqrt(v)))
    if kind == "tablecloth":
        w = mat["cell"]
        a = (_wrap(s, w) < w * 0.5).astype(np.float32)
        b = (_wrap(t, w) < w * 0.5).astype(np.float32)
        weave = 0.9 + 0.2 * noise(s * 400.0, t * 400.0)
        if mat["checker"]:
            m = np.abs(a - b)
        else:  # plaid: overlapping stripes
            m = 0.5 * (a + b)
        return _mix(c0, c1, m) * weave
    if kind == "carpet":
        fine = noise(s * 350.0, t * 350.0)
        return _mix(c0, c1, noise.fbm(s * 3.0, t * 3.0)) * (0.7 + 0.6 * fine)
    if kind == "tiles":
        w = mat["cell"]
        i = np.floor(s / np.float32(w)).astype(np.int64)
        j = np.floor(t / np.float32(w)).astype(np.int64)
        grout = (_wrap(s, w) < 0.006) | (_wrap(t, w) < 0.006)
        i0, j0 = (i.min(), j.min()) if i.size else (0, 0)
        ii, jj = np.meshgrid(np.arange(i0, i.max() + 1 if i.size else 1, dtype=np.float32),
                             np.arange(j0, j.max() + 1 if j.size else 1, dtype=np.float32), indexing="ij")
        table = 0.85 + 0.3 * noise((ii * 9.1 + jj * 1.3).ravel(), (jj * 7.7 + 2.0).ravel()).reshape(ii.shape)
        tone = table[i - i0, j - j0]  # per tile, from a small table
        col = _mix(c0, c1, noise.fbm(s * 8.0, t * 8.0)) * tone
        col[:, grout] = (c1 * 0.5)[:, None]
        return col
    if kind == "speckle":
        speck = noise(s * 250.0, t * 250.0) > 0.78
        col = _mix(c0, c0 * 0.9, noise.fbm(s * 4.0, t * 4.0))
        col[:, speck] = c1[:, None]
        return col
    if kind == "stripes":
        m = (_wrap(s, mat["cell"]) < mat["cell"] * 0.5).astype(np.float32)
        return _mix(c0, c1, m * 0.6) * (0.95 + 0.1 * noise.fbm(s * 4.0, t * 4.0))
    # "paint", "painted", "concrete": a base colour with soft blotches
    strength = 0.35 if kind == "concrete" else 0.12
    return _mix(c0, c1, noise.fbm(s * mat["freq"], t * mat["freq"])) * (
        1 - strength / 2 + strength * noise(s * 60.0, t * 60.0)
    )


def random_colour(rng: np.random.Generator, hue_lo: float, hue_hi: float, sat: tuple, val: tuple) -> np.ndarray:
    """A linear RGB colour from HSV ranges (hue in degrees)."""
    hsv = np.array([[[rng.uniform(hue_lo, hue_hi) / 2, rng.uniform(*sat) * 255, rng.uniform(*val) * 255]]], np.float32)
    rgb = cv2.cvtColor(hsv.astype(np.uint8), cv2.COLOR_HSV2RGB)[0, 0].astype(np.float32) / 255
    return (rgb**2.2).astype(np.float32)


def make_material(kind: str, rng: np.random.Generator) -> dict:
    mat = {"kind": kind, "offset": rng.uniform(0, 8, 2), "gloss": 0.0, "freq": 1.0, "warp": 1.0}
    if kind in ("wood", "planks"):
        light = random_colour(rng, 18, 40, (0.35, 0.7), (0.45, 0.85))
        mat.update(c0=light * rng.uniform(0.45, 0.7), c1=light, freq=rng.uniform(25, 60), warp=rng.uniform(1.5, 4),
                   sharp=rng.uniform(0.6, 2.5), plank_w=rng.uniform(0.09, 0.2), gloss=rng.uniform(0.05, 0.3))
    elif kind == "marble":
        base = random_colour(rng, 0, 360, (0.0, 0.12), (0.75, 0.95))
        mat.update(c0=base, c1=base * rng.uniform(0.25, 0.55), freq=rng.uniform(2, 6), warp=rng.uniform(2, 5),
                   gloss=rng.uniform(0.3, 0.6))
    elif kind == "tablecloth":
        mat.update(c0=random_colour(rng, 0, 360, (0.0, 0.25), (0.8, 0.97)), c1=random_colour(rng, 0, 360, (0.4, 0.9), (0.35, 0.8)),
                   cell=rng.uniform(0.03, 0.12), checker=bool(rng.random() < 0.5))
    elif kind == "carpet":
        c = random_colour(rng, 0, 360, (0.1, 0.6), (0.25, 0.6))
        mat.update(c0=c, c1=c * rng.uniform(0.6, 0.9))
    elif kind == "tiles":
        c = random_colour(rng, 0, 360, (0.0, 0.3), (0.55, 0.9))
        mat.update(c0=c, c1=c * rng.uniform(0.7, 0.95), cell=rng.uniform(0.2, 0.5))
    elif kind == "speckle":  # laminate / terrazzo
        mat.update(c0=random_colour(rng, 0, 360, (0.0, 0.35), (0.55, 0.9)), c1=random_colour(rng, 0, 360, (0.0, 0.5), (0.1, 0.5)),
                   gloss=rng.uniform(0.1, 0.4))
    elif kind == "stripes":
        c = random_colour(rng, 0, 360, (0.05, 0.35), (0.6, 0.92))
        mat.update(c0=c, c1=c * rng.uniform(0.75, 0.92), cell=rng.uniform(0.05, 0.2))
    else:  # paint, painted, concrete
        sat = (0.0, 0.08) if kind == "concrete" else (0.05, 0.6)
        c = random_colour(rng, 0, 360, sat, (0.45, 0.92))
        mat.update(c0=c, c1=c * rng.uniform(0.8, 0.95), freq=rng.uniform(1, 4), gloss=rng.uniform(0, 0.25) if kind == "painted" else 0)
    return mat
