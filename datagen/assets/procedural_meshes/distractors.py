"""Built-in distractors (class 0): boxes, books, tori, cones, balls, teapots, remotes and
block stacks, each resembling real non-NOCS ShapeNet objects.

Same contract as :mod:`datagen.assets.procedural_meshes.containers`.
"""
from __future__ import annotations

import numpy as np

from datagen.assets import mesh_parts as mp
from datagen.assets.procedural_meshes.palettes import grey, vivid, pick, contrast, lathe, tag_grid, SECTIONS
from nocsforge_core.geometry import rotation_y


# --- distractors ------------------------------------------------------------------------


def make_distractor(rng, kind: str):
    u = rng.uniform
    c1, parts = vivid(rng), []
    c2 = contrast(rng, c1)
    if kind == "box":
        half = u(0.2, 0.6, 3)
        parts.append(mp.rounded_box((0, half[1], 0), half, u(0.005, 0.05), c1))
        panel_half = (half[0] * u(0.4, 0.8), half[1] * u(0.2, 0.5), 0.004)  # a printed panel on the front
        parts.append(mp.boxes([(0.0, half[1] * u(0.6, 1.2), -half[2])], [panel_half], c2, name="panel"))
    elif kind == "book":
        w, t, length, ct = u(0.6, 1.0), u(0.06, 0.3), u(0.8, 1.3), u(0.008, 0.02)
        cover = pick(rng, [vivid, lambda g: grey(g.uniform(0.05, 0.3))])(rng)
        # back cover, front cover, spine (at -x), pages
        centres = [(0.0, ct / 2, 0.0), (0.0, t - ct / 2, 0.0), (-w / 2 + ct / 2, t / 2, 0.0), (ct, t / 2, 0.0)]
        cover_half = (w / 2, ct / 2, length / 2)
        halves = [cover_half, cover_half, (ct / 2, t / 2, length / 2), (w / 2 - 1.6 * ct, t / 2 - ct * 0.9, length / 2 - ct)]
        cols = np.stack([cover, cover, mp.jitter(rng, cover, 0.1), mp.rgba((0.93, 0.9, 0.82))])
        book = mp.boxes(centres, halves, cols, name="book")
        upright = rng.random() < 0.4
        standing = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # on its edge, spine at -x
        parts.append(book.moved(R=standing) if upright else book)
    elif kind == "torus":
        rm, a, ay = u(0.5, 1.0), u(0.15, 0.4), u(0.6, 1.0)
        phi = np.linspace(0.0, 2 * np.pi, 22, endpoint=False)
        loop = np.stack([rm + a * np.cos(phi), a * ay * (1 + np.sin(phi))], 1)
        icing, waves = rng.random() < 0.5, int(rng.integers(3, 9))

        def paint(prof, tags, theta):
            grid = np.broadcast_to(c1, (len(prof), len(theta), 4)).copy()
            if icing:
                top = prof[:, 1][:, None] > a * ay * (1.0 + 0.25 * np.sin(waves * theta)[None, :])
                grid[top] = c2
            return grid

        parts.append(mp.revolve(loop, paint(loop, None, mp.section_angles(SECTIONS)), SECTIONS, loop=True))
    elif kind == "cone":
        rb, h, rt = u(0.3, 0.6), u(0.6, 1.5), u(0.0, 0.12)
        prof = [(0.0, 0.0), (rb, 0.0), (max(rt, 0.015), h), (0.0, h)]
        bands = np.sort(u(0.1, 0.9, 2 * int(rng.integers(1, 3)))) * h

        def paint(prof, tags, theta):
            grid = np.broadcast_to(c1, (len(prof), len(theta), 4)).copy()
            grid[np.searchsorted(bands, prof[:, 1]) % 2 == 1] = c2
            return grid

        cone, _ = lathe([(mp.resample(prof, h / 20), 0)], bands.tolist(), paint)
        parts.append(cone)
        if rng.random() < 0.5:
            parts.append(mp.boxes([(0.0, 0.02, 0.0)], [(rb * 1.25, 0.02, rb * 1.25)], c1, name="base"))
    elif kind == "ball":
        phi = np.linspace(-np.pi / 2, np.pi / 2, 25)
        prof = np.stack([np.cos(phi), np.sin(phi)], 1)
        prof[[0, -1], 0] = 0.0
        design = mp.label_design(rng, -1.0, 1.0)

        def paint(prof, tags, theta):
            grid = np.broadcast_to(c1, (len(prof), len(theta), 4)).copy()
            mp.paint_label(grid, design, prof[:, 1], theta, np.ones(len(prof), bool), (c1, c2, vivid(rng)))
            return grid

        ball, _ = lathe([(prof, 0)], design["levels"], paint)
        parts.append(ball.moved(scale=(u(1.0, 1.6), u(0.6, 1.0), 1.0)))
    elif kind == "teapot":
        parts += _teapot(rng, c1, c2)
    elif kind == "remote":
        w, t, length = u(0.12, 0.3), u(0.03, 0.07), 0.5
        shell = pick(rng, [vivid, lambda g: grey(g.uniform(0.05, 0.3))])(rng)
        parts.append(mp.rounded_box((0, t, 0), (w, t, length), (0.04, t * 0.6, 0.05), shell))
        nx, nz = int(rng.integers(2, 4)), int(rng.integers(3, 7))
        gx, gz = np.meshgrid(np.linspace(-0.6, 0.6, nx) * w, np.linspace(-0.1, 0.35, nz))
        centres = np.stack([gx.ravel(), np.full(gx.size, 2 * t), gz.ravel()], 1)
        button_c = np.stack([vivid(rng) for _ in centres])
        parts.append(mp.boxes(centres, (0.3 * w / nx, 0.006, 0.02), button_c, name="buttons"))
        parts.append(mp.cylinder((0.0, 2 * t - 0.005, -0.3), 0.4 * w, 0.012, c2, sections=20, name="pad"))
    else:  # blocks: a small stack of rounded blocks
        y = 0.0
        for _ in range(int(rng.integers(2, 5))):
            half = u(0.12, 0.4, 3)
            parts.append(mp.rounded_box((0.0, y + half[1], 0.0), half, 0.02, vivid(rng), R=rotation_y(u(0, np.pi))))
            y += 2 * half[1]
    return parts, {"kind": kind}


def _teapot(rng, c1, c2):
    u = rng.uniform
    R, Hb, rt = 1.0, u(0.7, 1.1), u(0.45, 0.65)
    ctrl = [(0.0, 0.0), (u(0.5, 0.7), 0.0), (R, Hb * u(0.35, 0.5)), (rt, Hb)]
    body = mp.resample(mp.fillet(ctrl, [0, 0.08, 0.5, 0], n_arc=10), 0.05)
    hk = u(0.12, 0.25)
    lid = [(rt, Hb), (rt * 0.92, Hb), (0.12, Hb + hk), (0.08, Hb + hk), (0.12, Hb + hk + 0.1), (0.0, Hb + hk + 0.12)]
    lid = mp.fillet(lid, 0.03, n_arc=4)  # a domed lid and its knob

    lid_c = c2 if rng.random() < 0.5 else c1

    def paint(prof, tags, theta):
        return tag_grid(tags, {0: c1, 1: lid_c}, len(theta))

    pot, _ = lathe([(body, 0), (lid, 1)], [], paint)
    # Spout at -x and handle at +x, both in the x-y plane, sunk into the body.
    s = np.linspace(0.0, 1.0, 16)[:, None]
    p0, p1, p2 = np.array([-0.75, Hb * 0.3]), np.array([-1.35, Hb * 0.4]), np.array([-1.6, Hb * u(0.9, 1.15)])
    spout2 = (1 - s) ** 2 * p0 + 2 * s * (1 - s) * p1 + s**2 * p2
    taper = np.linspace(0.16, 0.07, len(s))
    spout = mp.tube(np.column_stack([spout2, np.zeros(len(s))]), taper, taper, c1, 12, name="spout")
    y_top, y_bot = Hb * 0.85, Hb * 0.3
    xt, xb = np.interp([y_top, y_bot], body[:, 1], body[:, 0])
    ctrl = [(xt - 0.05, y_top), (xt + 0.5, y_top), (xb + 0.5, y_bot), (xb - 0.05, y_bot)]
    path = mp.resample(mp.fillet(ctrl, 0.3, n_arc=8), 0.05)
    grip = mp.tube(np.column_stack([path, np.zeros(len(path))]), 0.1, 0.06, c1, 12, name="grip")
    return [pot, spout, grip]
