"""Built-in families of the round categories: bottle, bowl, can and mug (revolved profiles).

Each ``make_<category>(rng, style[, handle])`` returns ``(parts, params)``: watertight
:class:`~datagen.assets.mesh_parts.Part` shells in build units (body radius about 1, standing
on y = 0) and the sampled parameters; :func:`datagen.assets.procedural_meshes.build_instance`
assembles and normalises them.
"""
from __future__ import annotations

import numpy as np

from datagen.assets import mesh_parts as mp
from datagen.assets.procedural_meshes.palettes import (
    grey, vivid, pastel, any_grey, pick, from_table, contrast, lathe, tag_grid, GLASS, PET, METAL, CERAMIC, FOIL, EPS,
)
from nocsforge_core.geometry import rotation_y


# --- bottle -----------------------------------------------------------------------------


def make_bottle(rng, style: str):
    u = rng.uniform
    ranges = {"wine": (3.4, 5.0), "beer": (2.8, 3.9), "water": (2.4, 4.0), "soda": (2.5, 3.6), "shampoo": (2.0, 3.2)}
    ratio = u(*ranges[style])  # height / diameter
    H = 2.0 * ratio  # body radius 1
    body, shoulder, neck_r, cap_len, cap_scale, punt = {
        "wine": (u(0.5, 0.64), u(0.07, 0.15), u(0.25, 0.34), u(0.09, 0.15), u(1.02, 1.06), u(0.15, 0.35)),
        "beer": (u(0.45, 0.58), u(0.12, 0.2), u(0.32, 0.42), u(0.025, 0.04), u(1.08, 1.15), u(0.03, 0.1)),
        "water": (u(0.62, 0.8), u(0.08, 0.16), u(0.34, 0.46), u(0.04, 0.07), u(1.05, 1.15), u(0.02, 0.06)),
        "soda": (u(0.5, 0.65), u(0.15, 0.25), u(0.3, 0.4), u(0.035, 0.06), u(1.05, 1.12), u(0.03, 0.08)),
        "shampoo": (u(0.78, 0.88), u(0.03, 0.07), u(0.3, 0.5), u(0.07, 0.15), u(1.1, 1.6), u(0.0, 0.04)),
    }[style]
    hb = u(0.04, 0.1)
    y_body, y_cap = H * body, H * (1.0 - cap_len)
    y_sh = min(y_body + H * shoulder, y_cap - 0.04 * H)
    cap_r = min(neck_r * cap_scale, 0.85)
    ribs = style == "water" and rng.random() < 0.7
    n_ribs = int(rng.integers(3, 7))
    rib_lo, rib_hi = hb + (y_body - hb) * u(0.0, 0.3), y_body - (y_body - hb) * u(0.0, 0.3)
    shoulder_round = u(0.3, 0.9) if style != "shampoo" else u(0.1, 0.3)
    glass = mp.fillet(
        [(0.0, punt), (u(0.86, 0.95), 0.0), (1.0, hb), (1.0, y_body), (neck_r, y_sh), (neck_r, y_cap)],
        [0.0, 0.05, 0.06, shoulder_round, u(0.05, 0.4), 0.0],
        n_arc=[0, 3, 3, 9, 6, 0],
    )
    if ribs:
        glass = mp.resample(glass, (rib_hi - rib_lo) / (4 * n_ribs), y_range=(rib_lo, rib_hi))
    elif style == "soda":
        glass = mp.resample(glass, (y_body - hb) / 10, y_range=(hb, y_body))
    r, y = glass[:, 0], glass[:, 1]
    if style == "soda":  # a contoured waist
        t = np.clip((y - hb) / (y_body - hb), 0.0, 1.0)
        r *= 1.0 - u(0.05, 0.12) * np.sin(np.pi * t) ** 2 * ((y > hb) & (y < y_body))
    if ribs:
        t = (y - rib_lo) / (rib_hi - rib_lo)
        inside = (t > 0) & (t < 1)
        r *= 1.0 - u(0.02, 0.05) * 0.5 * (1 - np.cos(2 * np.pi * n_ribs * t)) * inside
    if style == "wine":  # a foil capsule over a lipped top
        lip = cap_r * 1.1
        top = [(neck_r, y_cap), (cap_r, y_cap + 0.02), (cap_r, H - 0.12), (lip, H - 0.08), (lip, H), (0.0, H)]
        cap = mp.fillet(top, [0, 0.01, 0.02, 0.02, 0.03, 0], n_arc=4)
    else:
        cap = mp.fillet([(neck_r, y_cap), (cap_r, y_cap), (cap_r, H), (0.0, H)], [0, 0.01, u(0.01, 0.08), 0], n_arc=4)

    lo = hb + (y_body - hb) * u(0.05, 0.3)
    hi = max(y_body - (y_body - hb) * u(0.0, 0.2), lo + 0.3 * (y_body - hb))
    design = mp.label_design(rng, lo, hi)
    neck_band = (style in ("wine", "beer") and rng.random() < 0.6) and y_cap - y_sh > 0.1 * H
    nlo = y_sh + (y_cap - y_sh) * u(0.15, 0.45)
    nhi = nlo + (y_cap - y_sh) * u(0.15, 0.3)
    if style == "shampoo":
        glass_c = pick(rng, [vivid, pastel, any_grey])(rng)
    else:
        glass_c = from_table(rng, {"wine": GLASS, "water": PET}.get(style, {k: GLASS[k] for k in ("green", "brown", "clear")}))
    cap_c = from_table(rng, FOIL) if style in ("wine", "beer") else pick(rng, [vivid, any_grey])(rng)
    lab = pick(rng, [pastel, vivid, lambda g: mp.rgba((0.93, 0.9, 0.8))])(rng)
    lab_colours = (lab, contrast(rng, lab), contrast(rng, lab))
    neck_c = contrast(rng, glass_c)
    labelled = rng.random() < 0.9

    def paint(prof, tags, theta):
        grid = tag_grid(tags, {0: glass_c, 1: cap_c}, len(theta))
        if labelled:
            mp.paint_label(grid, design, prof[:, 1], theta, tags == 0, lab_colours)
        if neck_band:
            grid[(tags == 0) & (prof[:, 1] >= nlo) & (prof[:, 1] <= nhi)] = neck_c
        return grid

    levels = design["levels"] + ([nlo, nhi] if neck_band else [])
    if not labelled:
        levels, design = [], None
    part, _ = lathe([(glass, 0), (cap, 1)], levels, paint, design=design)
    squash = u(0.5, 0.85) if style == "shampoo" else 1.0  # flat shampoo bottles: elliptic section
    part = part.moved(scale=(1.0, 1.0, squash))
    label = design["kind"] if design else None
    return [part], {"height_over_diameter": ratio, "neck_radius": neck_r, "label": label, "squash": squash}


# --- bowl -------------------------------------------------------------------------------


def make_bowl(rng, style: str):
    u = rng.uniform
    depth = u(0.25, 0.6)  # depth / rim diameter
    H = 2.0 * depth
    n = {"round": u(1.8, 2.4), "conical": u(1.05, 1.35), "straight": u(2.6, 3.4), "flared": u(1.4, 2.0)}[style]
    flare = u(0.06, 0.16) if style == "flared" else u(0.0, 0.03)
    r_b = {"round": u(0.3, 0.5), "conical": u(0.2, 0.4), "straight": u(0.5, 0.7), "flared": u(0.25, 0.45)}[style]
    wall = u(0.025, 0.06)
    foot = rng.random() < 0.7
    hf = H * u(0.04, 0.1) if foot else 0.0
    t = np.linspace(0.0, 1.0, 16)
    w = t * np.pi / 2
    # A quarter superellipse from the base to the rim (n = 2 round, ~1 conical, 3+ straight).
    curve_r = r_b + (1.0 - r_b - flare) * np.sin(w) ** (2 / n) + flare * t**4
    curve = np.stack([curve_r, hf + (H - hf) * (1 - np.cos(w) ** (2 / n))], 1)
    if foot:
        r_fo = r_b * u(0.85, 1.0)
        r_fi = max(r_fo - u(0.04, 0.08), 0.5 * r_fo)
        h_rec = hf * u(0.3, 0.7)
        foot_ring = [(0.0, h_rec), (r_fi, h_rec), (r_fi, 0.0), (r_fo, 0.0), (r_b, hf)]
        bottom = mp.fillet(foot_ring, [0, 0.005, 0.01, 0.01, 0], n_arc=3)
    else:
        bottom = np.array([[0.0, 0.0]])
    outer = np.vstack([bottom, curve[1:] if foot else curve])
    inner = mp.offset_left(curve, wall)
    rim = _rim_arc(curve[-1], inner[-1])
    inner = np.vstack([inner[::-1], [(0.0, hf + wall)]])

    material = pick(rng, ["ceramic", "ceramic", "plastic", "wood", "metal"])
    if material == "ceramic":
        out_c = pick(rng, [lambda g: from_table(g, CERAMIC), pastel])(rng)
        in_c = from_table(rng, CERAMIC) if rng.random() < 0.5 else mp.jitter(rng, out_c, 0.03)
    elif material == "plastic":
        out_c = vivid(rng)
        in_c = mp.jitter(rng, out_c, 0.03)
    elif material == "wood":
        out_c = mp.jitter(rng, mp.rgba((0.55, 0.36, 0.2)), 0.08)
        in_c = mp.jitter(rng, out_c, 0.03)
    else:
        out_c = from_table(rng, {k: METAL[k] for k in ("silver", "steel")})
        in_c = mp.jitter(rng, out_c, 0.03)
    rim_c = contrast(rng, out_c) if rng.random() < 0.35 else out_c
    foot_c = mp.rgba((0.85, 0.78, 0.66)) if material == "ceramic" and foot else out_c
    decorated = material in ("ceramic", "plastic") and rng.random() < 0.6
    lo = hf + (H - hf) * u(0.15, 0.6)
    design = mp.label_design(rng, lo, min(H * 0.97, lo + (H - hf) * u(0.2, 0.5)))
    dec_colours = (out_c, contrast(rng, out_c), contrast(rng, out_c))

    def paint(prof, tags, theta):
        grid = tag_grid(tags, {0: out_c, 1: rim_c, 2: in_c}, len(theta))
        grid[(tags == 0) & (prof[:, 1] < hf + 1e-9)] = foot_c
        if decorated:
            mp.paint_label(grid, design, prof[:, 1], theta, tags == 0, dec_colours)
        return grid

    levels = (design["levels"] if decorated else []) + ([hf + EPS] if foot else [])
    part, _ = lathe([(outer, 0), (rim, 1), (inner, 2)], levels, paint, design=design if decorated else None)
    params = {"depth_over_diameter": depth, "shape_exponent": n, "flare": flare, "foot": foot, "wall": wall}
    return [part], {**params, "material": material}


def _rim_arc(outer_top, inner_top, n: int = 7) -> np.ndarray:
    """A rounded lip: the half circle over the top from a wall's outer to its inner edge."""
    c = 0.5 * (np.asarray(outer_top) + np.asarray(inner_top))
    d = np.asarray(outer_top) - c
    phi = np.arctan2(d[1], d[0]) + np.linspace(0.0, np.pi, n)
    return c + np.linalg.norm(d) * np.stack([np.cos(phi), np.sin(phi)], 1)


# --- can --------------------------------------------------------------------------------


def make_can(rng, style: str):
    u = rng.uniform
    aspect = u(*{"beverage": (1.6, 2.2), "food": (1.1, 1.6), "stubby": (1.15, 1.5)}[style])
    H = 2.0 * aspect  # radius 1
    rec = u(0.04, 0.08)
    parts = []
    if style == "food":
        seam = u(0.02, 0.045)
        # seamed rims stand a little proud of the wall at both ends
        s1 = 1.0 + seam
        bottom = mp.fillet([(0.0, rec), (0.92, rec), (0.95, 0.0), (s1, 0.0), (s1, 0.07), (1.0, 0.09)], 0.012, n_arc=3)
        body = np.array([(1.0, 0.09), (1.0, H - 0.09)])
        top = [(1.0, H - 0.09), (s1, H - 0.07), (s1, H), (0.95, H), (0.92, H - rec), (0.0, H - rec)]
        top = mp.fillet(top, 0.012, n_arc=3)
        if rng.random() < 0.6:  # beads rolled into the wall
            beads = int(rng.integers(3, 8))
            body = mp.resample(body, (H - 0.18) / (5 * beads))
            t = (body[:, 1] - 0.09) / (H - 0.18)
            body[:, 0] -= u(0.01, 0.025) * 0.5 * (1 - np.cos(2 * np.pi * beads * t))
        lo, hi = 0.09, H - 0.09
    else:
        dome, rn = u(0.08, 0.16), u(0.82, 0.9)
        bt, nt = u(0.1, 0.2), u(0.15, 0.3)
        bottom = mp.fillet([(0.0, dome), (0.72, 0.0), (0.82, 0.0)], [0, 0.04, 0], n_arc=4)
        # a tapered foot and neck; the lid sits in a rolled rim
        body = [(0.82, 0.0), (1.0, bt), (1.0, H - nt), (rn, H - 0.05), (rn, H - 0.025)]
        body = mp.fillet(body, [0, 0.06, 0.1, 0.03, 0], n_arc=5)
        top = [(rn, H - 0.025), (rn + 0.02, H), (rn - 0.03, H), (rn - 0.045, H - rec), (0.0, H - rec)]
        top = mp.fillet(top, 0.01, n_arc=3)
        lo, hi = 0.0, H - 0.025
    metals = ("silver", "gold", "steel") if style == "food" else ("silver", "steel")
    metal_c = from_table(rng, {k: METAL[k] for k in metals})
    paint_c = pick(rng, [vivid, vivid, pastel, any_grey])(rng)
    design = mp.label_design(rng, lo, hi)
    colours = (paint_c, contrast(rng, paint_c), contrast(rng, paint_c))

    def paint(prof, tags, theta):
        grid = tag_grid(tags, {0: paint_c, 1: metal_c}, len(theta))
        mp.paint_label(grid, design, prof[:, 1], theta, tags == 0, colours)
        return grid

    can, _ = lathe([(bottom, 1), (body, 0), (top, 1)], design["levels"], paint, design=design)
    parts.append(can)
    if style != "food":  # pull tab: a flat oval ring and its rivet on the recessed lid
        yaw = u(0.0, 2 * np.pi)
        lid_y = H - rec
        section = [(0.1, 0.0), (0.17, 0.0), (0.17, 0.012), (0.1, 0.012)]
        ring = mp.revolve(section, mp.fill(mp.jitter(rng, metal_c, 0.06), 4), 20, loop=True, name="tab")
        R = rotation_y(yaw)
        parts.append(ring.moved(scale=(0.8, 1.0, 1.45), R=R, t=R @ np.array([0.0, lid_y, 0.14])))
        parts.append(mp.cylinder((0.0, lid_y - 0.005, 0.0), 0.045, 0.025, metal_c, sections=12, name="rivet"))
    return parts, {"height_over_diameter": aspect, "label": design["kind"], "tab": style != "food"}


# --- mug --------------------------------------------------------------------------------


def make_mug(rng, style: str, handle: str):
    u = rng.uniform
    H = 2.0 * u(0.75, 1.45)  # height; top outer radius about 1
    wall = u(0.045, 0.085)
    if style == "cylinder":
        profile = lambda t: np.ones_like(t)  # noqa: E731
    elif style == "tapered":
        r0 = u(0.72, 0.9)
        profile = lambda t: r0 + (1 - r0) * t  # noqa: E731
    elif style == "barrel":
        re, bulge = u(0.85, 0.95), u(0.06, 0.14)
        profile = lambda t: re + bulge * np.sin(np.pi * t)  # noqa: E731
    else:  # bell: narrow foot flaring to the rim
        r0, p = u(0.7, 0.85), u(1.6, 3.0)
        profile = lambda t: r0 + (1 - r0) * t**p  # noqa: E731
    f = wall * u(1.3, 2.2)  # bottom edge radius (> wall, so the inside offset stays clean)
    ys = np.linspace(f, H, 2 if style in ("cylinder", "tapered") else 10)
    body = np.stack([profile(ys / H), ys], 1)
    r0 = body[0, 0]
    phi = np.linspace(0.0, np.pi / 2, 5)
    corner = np.stack([r0 - f + f * np.sin(phi), f - f * np.cos(phi)], 1)
    curve = np.vstack([corner, body[1:]])
    inner = mp.offset_left(curve, wall)
    rim = _rim_arc(curve[-1], inner[-1])
    outer = np.vstack([[(0.0, 0.0)], curve])
    inner = np.vstack([inner[::-1], [(0.0, wall)]])

    glaze = pick(rng, [lambda g: from_table(g, CERAMIC), pastel, vivid])(rng)
    in_c = grey(0.95) if rng.random() < 0.5 else mp.jitter(rng, glaze, 0.03)
    rim_c = contrast(rng, glaze) if rng.random() < 0.25 else glaze
    handle_c = contrast(rng, glaze) if rng.random() < 0.3 else glaze
    decorated = rng.random() < 0.6
    design = mp.label_design(rng, H * u(0.1, 0.35), H * u(0.65, 0.9))
    dec = (glaze, contrast(rng, glaze), contrast(rng, glaze))

    def paint(prof, tags, theta):
        grid = tag_grid(tags, {0: glaze, 1: rim_c, 2: in_c}, len(theta))
        if design:
            mp.paint_label(grid, design, prof[:, 1], theta, tags == 0, dec)
        return grid

    if not decorated:
        design = None
    cup, _ = lathe([(outer, 0), (rim, 1), (inner, 2)], design["levels"] if design else [], paint, design=design)

    # Handle on +x, in the x-y plane, its ends sunk half a wall into the body.
    y_top, y_bot = H * u(0.68, 0.88), H * u(0.12, 0.32)
    h = y_top - y_bot
    xt, xb = np.interp([y_top, y_bot], body[:, 1], body[:, 0])
    a = u(0.06, 0.11)  # half thickness, in the x-y plane
    # Half width along z, kept small enough that the flat end sunk in the wall stays inside it.
    b = min(u(0.11, 0.2), np.sqrt(2.0 * min(xt, xb) * (0.8 * wall - 0.01)))
    w = u(0.35, 0.7)  # reach beyond the body
    e = max(0.5 * wall, b * b / (2 * min(xt, xb)) + 0.01)  # depth of the ends in the wall
    if handle == "round":  # a half ellipse
        t = np.linspace(0.5 * np.pi, -0.5 * np.pi, 25)
        yy = 0.5 * (y_top + y_bot) + 0.5 * h * np.sin(t)
        arc = np.stack([np.interp(yy, [y_bot, y_top], [xb, xt]) + w * np.cos(t), yy], 1)
        path2 = np.vstack([[(xt - e, y_top)], arc, [(xb - e, y_bot)]])
    else:
        if handle == "ear":  # reaching out and up at the top, tucked in at the bottom
            ctrl = [(xt - e, y_top), (xt + w, y_top + 0.08 * h), (xb + 0.45 * w, y_bot), (xb - e, y_bot)]
            setbacks = [0, 0.6 * h, 0.25 * h, 0]
        else:
            ctrl = [(xt - e, y_top), (xt + w, y_top), (xb + w, y_bot), (xb - e, y_bot)]
            corner_r = 0.55 * min(w, h / 2) if handle == "D" else 2.0 * a
            setbacks = [0, corner_r, corner_r, 0]
        path2 = mp.resample(mp.fillet(ctrl, setbacks, n_arc=10), 0.05)
    path = np.column_stack([path2, np.zeros(len(path2))])
    grip = mp.tube(path, b, a, handle_c, sides=14, name="handle")
    return [cup, grip], {"height_over_diameter": H / 2.0, "wall": wall, "handle": handle, "handle_reach": w}
