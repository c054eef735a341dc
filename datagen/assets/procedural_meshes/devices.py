"""Built-in families of the boxy categories: laptop and camera (boxes, lenses, decals).

Same contract as :mod:`datagen.assets.procedural_meshes.containers`.
"""
from __future__ import annotations

import numpy as np

from datagen.assets import mesh_parts as mp
from datagen.assets.procedural_meshes.palettes import (
    grey, vivid, pastel, pick, from_table, contrast, lathe, tag_grid, METAL, DEVICE,
)


# --- laptop -----------------------------------------------------------------------------


def make_laptop(rng, style: str):
    u = rng.uniform
    W = 1.0
    D, tb, tl = {
        "ultrabook": (u(0.62, 0.7), u(0.014, 0.024), u(0.006, 0.011)),
        "classic": (u(0.66, 0.76), u(0.026, 0.045), u(0.01, 0.018)),
        "netbook": (u(0.66, 0.78), u(0.022, 0.038), u(0.01, 0.016)),
    }[style]
    L = D * u(0.9, 1.0)
    alpha = np.radians(u(70.0, 130.0))
    corner = u(0.01, 0.05)
    shell = from_table(rng, DEVICE) if rng.random() < 0.85 else pastel(rng)
    lid_c = shell if rng.random() < 0.8 else from_table(rng, DEVICE)
    key_c = from_table(rng, {k: DEVICE[k] for k in ("black", "grey", "white")})
    base = mp.rounded_box((0, tb / 2, 0), (W / 2, tb / 2, D / 2), (corner, 0.35 * tb, corner), shell, name="base")
    hinge = np.array([0.0, tb, D / 2 - 0.3 * tb])
    up = np.array([0.0, np.sin(alpha), -np.cos(alpha)])  # along the lid, from the hinge
    back = np.array([0.0, np.cos(alpha), np.sin(alpha)])  # lid thickness, away from the screen
    R = np.column_stack([[1.0, 0.0, 0.0], up, back])
    # Lid parts are built in the lid frame (x, along the lid, thickness) and turned about the hinge.
    lid = mp.rounded_box((0, L / 2, tl / 2), (W / 2, L / 2, tl / 2), (corner, corner, 0.35 * tl), lid_c, name="lid")
    lid = lid.moved(R=R, t=hinge)
    bez_x, bez_top, bez_bot = u(0.01, 0.05), u(0.01, 0.06), u(0.02, 0.08) * (2.0 if style == "netbook" else 1.0)
    if rng.random() < 0.6:  # off: dark glass with a reflection gradient
        c_top, c_bot = mp.hsv(u(0.55, 0.7), u(0.2, 0.5), u(0.12, 0.25)), grey(u(0.02, 0.06))
    else:  # a wallpaper
        c_top, c_bot = vivid(rng), vivid(rng)
    corner_cols = np.where((mp.BOX_SIGNS[:, 1] > 0)[:, None], c_top, c_bot)[None]  # top-to-bottom gradient
    screen_centre = (0.0, 0.5 * (bez_bot + L - bez_top), -0.001)  # proud of the lid's front face
    screen_half = (W / 2 - bez_x, 0.5 * (L - bez_top - bez_bot), 0.0014)
    screen = mp.boxes([screen_centre], [screen_half], corner_cols, name="screen").moved(R=R, t=hinge)
    parts = [base, lid, screen]

    # Keyboard at the back of the base, touchpad in front of it.
    z_back = D / 2 - u(0.03, 0.06)
    kd = D * u(0.35, 0.42)
    kw = W - 2 * u(0.04, 0.09)
    n_rows, n_cols = int(rng.integers(5, 7)), int(rng.integers(12, 16))
    pz, px = kd / n_rows, kw / n_cols
    centres, halves = [], []
    for row in range(n_rows):
        widths = [1.0] * n_cols if row < n_rows - 1 else [1.25, 1.0, 1.0, n_cols - 6.5, 1.0, 1.0, 1.25]
        x0 = -kw / 2
        for wk in widths:
            centres.append((x0 + 0.5 * wk * px, tb + 0.001, z_back - pz * (row + 0.5)))
            halves.append((0.5 * wk * px - 0.08 * px, 0.0015, 0.4 * pz))
            x0 += wk * px
    parts.append(mp.boxes(centres, halves, key_c, name="keys"))
    pad_depth = (z_back - kd + D / 2) * u(0.45, 0.7)
    pad_z = -D / 2 + 0.5 * (z_back - kd + D / 2)
    pad_c = mp.jitter(rng, shell, 0.08)
    parts.append(mp.boxes([(0.0, tb, pad_z)], [(W * u(0.12, 0.2), 0.0006, pad_depth / 2)], pad_c, name="touchpad"))
    if rng.random() < 0.6:
        barrel = (-0.35 * W, hinge[1] - 0.2 * tb, hinge[2])
        parts.append(mp.cylinder(barrel, 0.45 * tb, 0.7 * W, grey(0.15), axis="x", sections=16, name="hinge"))
    if rng.random() < 0.5:
        logo = mp.boxes([(0.0, 0.55 * L, tl + 0.0004)], [(0.04, 0.04, 0.0008)], contrast(rng, lid_c), name="logo")
        parts.append(logo.moved(R=R, t=hinge))
    params = {"lid_angle_deg": float(np.degrees(alpha)), "depth_over_width": D, "base_thickness": tb}
    return parts, {**params, "keys": len(centres)}


# --- camera -----------------------------------------------------------------------------


def _lens(rng, stages, front_r: float, glass_c, tag_colours: dict, ridges: bool):
    """A lens along +y from y = 0: stacked (radius, length, tag) rings, then a front rim and
    a recessed glass. Tags: 0 mount, 1 barrel, 2 focus ring, 3 accent ring, 4 rim, 5 glass."""
    pieces, y = [], 0.0
    for r, length, tag in stages:
        pieces.append((np.array([(r, y), (r, y + length)]), tag))
        y += length
    last_r = stages[-1][0]
    glass_r = front_r * rng.uniform(0.7, 0.85)
    rec = 0.15 * glass_r
    pieces.insert(0, (np.array([(0.0, 0.0), (stages[0][0], 0.0)]), stages[0][2]))
    pieces.append((np.array([(last_r, y), (front_r, y), (glass_r, y)]), 4))
    t = np.linspace(0.0, 1.0, 6)
    glass = np.stack([glass_r * (1 - t), y - rec + 0.08 * glass_r * np.sin(t * np.pi / 2)], 1)
    pieces.append((np.vstack([(glass_r, y), glass]), 5))
    stripe = mp.jitter(rng, tag_colours[2], 0.12)

    def paint(prof, tags, theta):
        grid = tag_grid(tags, {**tag_colours, 5: glass_c}, len(theta))
        if ridges:
            on = (np.arange(len(theta)) % 2 == 0)[None, :] & (tags == 2)[:, None]
            grid[on] = stripe
        glass = tags == 5  # brighter toward the centre, like a coated element's reflection
        glow = 1.6 - 0.6 * prof[glass, 0] / max(glass_r, 1e-9)
        rgb = np.clip(glass_c[None, :3].astype(np.float64) * glow[:, None], 0, 255)
        grid[glass] = np.column_stack([rgb, np.full(len(rgb), 255.0)]).astype(np.uint8)[:, None, :]
        return grid

    part, _ = lathe(pieces, [], paint, sections=40, name="lens")
    return part, y


def make_camera(rng, style: str):
    u = rng.uniform
    # Body: width 1 along x, height H, depth Dz; rounding radii per axis.
    H, Dz, rad = {
        "compact": (u(0.55, 0.66), u(0.18, 0.32), (u(0.04, 0.12), u(0.04, 0.1), 0.08)),
        "dslr": (u(0.66, 0.8), u(0.38, 0.55), (0.06, 0.06, 0.06)),
        "mirrorless": (u(0.56, 0.7), u(0.25, 0.38), (u(0.03, 0.08), 0.04, 0.05)),
        "instant": (u(0.75, 1.0), u(0.5, 0.75), (u(0.1, 0.2), u(0.1, 0.2), u(0.1, 0.2))),
    }[style]
    palettes = {
        "compact": [lambda g: from_table(g, DEVICE), vivid],
        "dslr": [lambda g: grey(g.uniform(0.04, 0.12))],
        "mirrorless": [lambda g: from_table(g, DEVICE)],
        "instant": [pastel, vivid, lambda g: grey(g.uniform(0.85, 0.95))],
    }
    body_c = pick(rng, palettes[style])(rng)
    dark = grey(u(0.04, 0.12))
    metal = from_table(rng, {k: METAL[k] for k in ("silver", "steel")})
    parts = [mp.rounded_box((0.0, H / 2, 0.0), (0.5, H / 2, Dz / 2), rad, body_c, name="body")]

    # Lens on the front face (-z) at (x_l, y_l), its first `embed` inside the body.
    x_l = {"compact": u(-0.15, 0.1), "dslr": u(-0.1, -0.02), "mirrorless": u(-0.15, 0.05), "instant": u(-0.05, 0.05)}[style]
    y_l = H * {"compact": u(0.45, 0.55), "dslr": u(0.4, 0.5), "mirrorless": u(0.42, 0.52), "instant": u(0.4, 0.55)}[style]
    r_max = min(y_l - 0.03, H - y_l - 0.03, 0.47 - abs(x_l))
    embed = 0.03
    if style == "compact":  # a telescoping zoom of 1-3 tubes
        r = min(u(0.16, 0.26), r_max)
        lengths = u(0.04, 0.1, int(rng.integers(1, 4)))
        stages = [(r * (1 - 0.1 * i), float(ln) + (embed if i == 0 else 0.0), 1) for i, ln in enumerate(lengths)]
        front_r, ridges = stages[-1][0] * 0.95, False
    elif style == "instant":  # a wide, short barrel with a stepped bezel
        r = min(u(0.2, 0.3), r_max)
        stages = [(r, embed + u(0.05, 0.15), 1), (r * 0.75, u(0.02, 0.06), 4)]
        front_r, ridges = r * 0.7, False
    else:  # mount, barrel, ridged focus ring, optional accent ring, flared front
        r = min(u(0.24, 0.34) if style == "dslr" else u(0.2, 0.3), r_max)
        length = u(0.3, 0.9) if style == "dslr" else u(0.15, 0.6)
        stages = [(r, embed + 0.04, 0), (r * 0.97, length * 0.25, 1), (r * u(1.03, 1.08), length * 0.35, 2), (r, length * 0.3, 1)]
        if rng.random() < 0.4:
            stages.append((r, 0.02, 3))
        stages.append((r * u(1.0, 1.1), length * 0.1, 1))
        front_r, ridges = stages[-1][0], True
    accent = pick(rng, [mp.rgba((0.8, 0.1, 0.1)), mp.rgba((0.85, 0.7, 0.3))])
    tag_colours = {
        0: metal,
        1: dark if style != "instant" else mp.jitter(rng, body_c, 0.1),
        2: grey(u(0.08, 0.2)),
        3: accent,
        4: dark if style != "compact" else metal,
    }
    glass_c = mp.hsv(u(0.55, 0.8), u(0.3, 0.7), u(0.12, 0.3))
    lens, length = _lens(rng, stages, front_r, glass_c, tag_colours, ridges)
    parts.append(mp.along("-z", lens, (x_l, y_l, -Dz / 2 + embed)))

    front = -Dz / 2
    if style == "dslr":  # a deep grip on +x reaching forward, prism hump, dial, shutter
        gw, gd, hg = u(0.18, 0.26), u(0.1, 0.2), H * u(0.85, 0.97)
        grip_half = (gw / 2, hg / 2, Dz / 2 + gd / 2 - 0.02)
        parts.append(mp.rounded_box((0.51 - gw / 2, hg / 2, -gd / 2), grip_half, (0.4 * gw, 0.08, 0.7 * gd), dark, name="grip"))
        parts.append(_hump(x_l, H, Dz, u(0.26, 0.36), u(0.12, 0.2), body_c))
        parts.append(mp.cylinder((0.5 - gw / 2, hg - 0.01, front - 0.4 * gd), 0.035, 0.03, metal, sections=16, name="shutter"))
        parts.append(mp.cylinder((-0.32, H - 0.01, 0.0), 0.07, 0.05, dark, sections=20, name="dial"))
    elif style == "mirrorless":  # a shallow grip; an EVF hump or a rangefinder window
        gd = u(0.03, 0.1)
        parts.append(mp.rounded_box((0.4, H * 0.45, front), (0.09, H * 0.44, gd + 0.02), (0.08, 0.06, gd), dark, name="grip"))
        if rng.random() < 0.6:
            parts.append(_hump(x_l, H, Dz, u(0.2, 0.3), u(0.08, 0.14), body_c))
        else:
            parts.append(mp.boxes([(-0.33, H * 0.82, front)], [(0.06, 0.04, 0.006)], grey(0.3), name="finder"))
        parts.append(mp.cylinder((0.35, H - 0.01, -0.05), 0.03, 0.03, metal, sections=16, name="shutter"))
    elif style == "compact":  # flash window, a thin grip strip, shutter button
        flash_x = pick(rng, [-0.33, 0.3])
        parts.append(mp.boxes([(flash_x, H * 0.8, front)], [(0.07, 0.035, 0.005)], grey(u(0.75, 0.95)), name="flash"))
        parts.append(mp.rounded_box((0.4, H * 0.5, front), (0.05, H * 0.3, u(0.01, 0.025)), 0.02, dark, name="grip"))
        parts.append(mp.cylinder((0.3, H - 0.01, 0.0), 0.035, 0.025, metal, sections=16, name="shutter"))
    else:  # instant: flash and viewfinder windows, print slot on top, shutter on the front
        windows = [(0.28, H * 0.83, front), (-0.33, H * 0.85, front)]
        sizes = [(0.14, 0.07, 0.008), (0.06, 0.05, 0.008)]
        parts.append(mp.boxes(windows, sizes, np.stack([grey(0.92), grey(0.1)]), name="windows"))
        parts.append(mp.boxes([(0.0, H, -Dz * 0.15)], [(0.35, 0.006, 0.025)], grey(0.05), name="slot"))
        shutter = mp.cylinder((0.3, H * 0.35, front + 0.01), 0.05, 0.03, vivid(rng), axis="-z", sections=16, name="shutter")
        parts.append(shutter)
    return parts, {"lens_radius": r, "lens_length": length, "height_over_width": H, "depth_over_width": Dz}


def _hump(x: float, H: float, Dz: float, width: float, height: float, colour) -> mp.Part:
    """A viewfinder prism housing on the body's top: a rounded trapezoid prism."""
    z0, z1 = -Dz / 2 + 0.03, Dz / 2 - 0.06
    low = [(x + sx * width / 2, H - 0.03, z) for sx in (-1, 1) for z in (z0, z1)]
    high = [(x + sx * width * 0.3, H + height, z) for sx in (-1, 1) for z in (z0 + 0.4 * height, z1)]
    pts = np.asarray(low + high)
    ball = mp.unit_sphere_points(2) * 0.02
    return mp.hull((pts[:, None, :] + ball[None]).reshape(-1, 3), colour, name="prism")
