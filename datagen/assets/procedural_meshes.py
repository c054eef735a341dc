"""Built-in procedural meshes: parametric families of the six NOCS categories and of
distractors (class 0), deterministic per (category, split, index), with disjoint train and
val instance pools as in CAMERA25 (Wang et al., "Normalized Object Coordinate Space for
Category-Level 6D Object Pose and Size Estimation", CVPR 2019).

Every mesh is in the NOCS frame: +y up with the object standing on its bottom at y = min,
front facing -z, tight box centred at the origin with space diagonal 1 (ShapeNetCore
alignment, Chang et al. 2015, and the NOCS normalisation). Conventions per category:
- bottle, can: closed solids; a label's logo (if any) faces -z.
- bowl, mug: open on top, walls with a thickness and an inside (closed as solids).
- mug: the handle is on the +x side, in the x-y plane; ``handle_faces`` marks its faces.
- laptop: keyboard base at the bottom, hinge at the back (+z), lid opened 70-130 degrees so
  the screen faces the front (-z-ish).
- camera: lens along -z; the grip (if any) on +x, the photographer's right hand.
Every part is a watertight shell with outward faces; parts may overlap (no boolean union).
Colours are RGBA vertex colours. Shapes are drawn from ranges of real objects (REAL275 and
ShapeNet proportions: bottle height/diameter 2-5, bowl depth/diameter 0.25-0.6, can
height/diameter 1.1-2.2, laptop lid 70-130 degrees, ...).

Run ``python -m datagen.assets.procedural_meshes sheet.png`` for a contact sheet.
"""
from __future__ import annotations

import hashlib
from typing import NamedTuple

import numpy as np

from datagen.assets import mesh_parts as mp
from datagen.assets.base import ObjectModel
from nocsforge.categories import BY_NAME, CATEGORY_NAMES, DISTRACTOR_ID, DISTRACTOR_NAME
from nocsforge.geometry import rotation_y

POOL_SIZES: dict[str, dict[str, int]] = {name: {"train": 400, "val": 60} for name in CATEGORY_NAMES}
POOL_SIZES[DISTRACTOR_NAME] = {"train": 480, "val": 80}
SPLITS = ("train", "val")
_SEED_TAG = "nocsforge/procedural_meshes/v1"  # change it and every instance changes
SECTIONS = 48  # angular steps of revolved parts
EPS = 2e-3  # build units: width of a sharp colour change on a revolved profile

STYLES: dict[str, tuple[str, ...]] = {
    "bottle": ("wine", "beer", "water", "soda", "shampoo"),
    "bowl": ("round", "conical", "straight", "flared"),
    "camera": ("compact", "dslr", "mirrorless", "instant"),
    "can": ("beverage", "food", "stubby"),
    "laptop": ("ultrabook", "classic", "netbook"),
    "mug": ("cylinder", "tapered", "barrel", "bell"),
    DISTRACTOR_NAME: ("box", "book", "torus", "cone", "ball", "teapot", "remote", "blocks"),
}
MUG_HANDLES = ("round", "D", "square", "ear")
# Real ShapeNetCore synsets of non-NOCS objects that each distractor kind resembles.
DISTRACTOR_SYNSETS: dict[str, tuple[str, ...]] = {
    "box": ("03691459", "04004475", "03761084"),  # loudspeaker, printer, microwave
    "book": ("02871439",),  # bookshelf
    "torus": ("03938244", "02773838"),  # pillow, bag
    "cone": ("03636649", "03991062"),  # lamp, pot
    "ball": ("03513137", "03046257"),  # helmet, clock
    "teapot": ("03593526", "03991062"),  # jar, pot
    "remote": ("04074963", "02992529", "04401088"),  # remote control, cellphone, telephone
    "blocks": ("04460130", "03337140"),  # tower, file cabinet
}


class BuiltInstance(NamedTuple):
    """An instance with its construction facts (for tests and debugging)."""

    model: ObjectModel
    face_part: np.ndarray  # (F,) index into part_names
    part_names: list[str]
    params: dict


# --- colours ----------------------------------------------------------------------------


def _grey(v: float) -> np.ndarray:
    return mp.rgba((v, v, v))


def _vivid(rng) -> np.ndarray:
    return mp.hsv(rng.uniform(), rng.uniform(0.55, 0.95), rng.uniform(0.5, 0.95))


def _pastel(rng) -> np.ndarray:
    return mp.hsv(rng.uniform(), rng.uniform(0.15, 0.4), rng.uniform(0.85, 1.0))


def _any_grey(rng) -> np.ndarray:
    return _grey(rng.uniform(0.05, 0.97))


def _pick(rng, options):
    return options[int(rng.integers(len(options)))]


def _from(rng, table: dict) -> np.ndarray:
    """A jittered colour drawn from a {name: rgb} table."""
    return mp.jitter(rng, mp.rgba(_pick(rng, list(table.values()))), 0.04)


def _contrast(rng, c: np.ndarray) -> np.ndarray:
    """A colour that stands out on ``c``: light on dark, dark on light, or another hue."""
    lum = float(c[:3].astype(float) @ [0.3, 0.59, 0.11]) / 255.0
    choice = rng.integers(3)
    if choice == 0:
        return _grey(0.95 if lum < 0.5 else 0.08)
    h = rng.uniform(0.3, 0.7) + rng.uniform()
    return mp.hsv(h, rng.uniform(0.5, 0.9), 0.95 if lum < 0.55 else rng.uniform(0.2, 0.45))


GLASS = {"green": (0.13, 0.33, 0.16), "dark": (0.08, 0.13, 0.08), "brown": (0.36, 0.2, 0.07),
         "clear": (0.78, 0.86, 0.84), "blue": (0.2, 0.35, 0.62), "rose": (0.86, 0.62, 0.62)}
PET = {"clear": (0.8, 0.88, 0.92), "blue": (0.55, 0.72, 0.9), "green": (0.62, 0.85, 0.7)}
METAL = {"silver": (0.78, 0.79, 0.8), "steel": (0.6, 0.62, 0.64), "gold": (0.8, 0.66, 0.34),
         "dark": (0.3, 0.3, 0.32)}
CERAMIC = {"white": (0.95, 0.95, 0.93), "cream": (0.93, 0.88, 0.76), "blue": (0.2, 0.32, 0.6),
           "black": (0.08, 0.08, 0.09), "terracotta": (0.72, 0.38, 0.24), "sage": (0.6, 0.7, 0.58)}
DEVICE = {"silver": (0.8, 0.81, 0.82), "grey": (0.4, 0.41, 0.43), "black": (0.07, 0.07, 0.08),
          "white": (0.92, 0.92, 0.92)}
FOIL = {"burgundy": (0.45, 0.05, 0.1), "gold": (0.8, 0.65, 0.3), "black": (0.05, 0.05, 0.05),
        "silver": (0.75, 0.75, 0.78), "red": (0.75, 0.1, 0.1)}


def _lathe(pieces, levels, paint, sections: int = SECTIONS, name: str = "body", design: dict | None = None):
    """Revolve tagged profile pieces, colour switching sharply at tag changes and ``levels``.

    paint(profile (P, 2), tags (P,), theta (S,)) -> (P, S, 4) uint8 colours. A diagonal
    ``design`` gets extra rings over its height range (its colour changes along y).
    """
    if design is not None and design["kind"] == "diagonal":  # the printed (tag 0) pieces only
        lo, hi = design["lo"], design["hi"]
        pieces = [(mp.resample(q, (hi - lo) / 14, y_range=(lo, hi)) if tag == 0 else q, tag) for q, tag in pieces]
    prof, tags = mp.join(*pieces, eps=EPS)
    prof, tags = mp.add_levels(prof, tags, levels, EPS)
    theta = mp.section_angles(sections)
    return mp.revolve(prof, paint(prof, tags, theta), sections, name=name), prof


def _tag_grid(tags, colours: dict, sections: int) -> np.ndarray:
    grid = np.empty((len(tags), sections, 4), dtype=np.uint8)
    for tag, c in colours.items():
        grid[tags == tag] = c
    return grid


# --- bottle -----------------------------------------------------------------------------


def _bottle(rng, style: str):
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
        glass_c = _pick(rng, [_vivid, _pastel, _any_grey])(rng)
    else:
        glass_c = _from(rng, {"wine": GLASS, "water": PET}.get(style, {k: GLASS[k] for k in ("green", "brown", "clear")}))
    cap_c = _from(rng, FOIL) if style in ("wine", "beer") else _pick(rng, [_vivid, _any_grey])(rng)
    lab = _pick(rng, [_pastel, _vivid, lambda g: mp.rgba((0.93, 0.9, 0.8))])(rng)
    lab_colours = (lab, _contrast(rng, lab), _contrast(rng, lab))
    neck_c = _contrast(rng, glass_c)
    labelled = rng.random() < 0.9

    def paint(prof, tags, theta):
        grid = _tag_grid(tags, {0: glass_c, 1: cap_c}, len(theta))
        if labelled:
            mp.paint_label(grid, design, prof[:, 1], theta, tags == 0, lab_colours)
        if neck_band:
            grid[(tags == 0) & (prof[:, 1] >= nlo) & (prof[:, 1] <= nhi)] = neck_c
        return grid

    levels = design["levels"] + ([nlo, nhi] if neck_band else [])
    if not labelled:
        levels, design = [], None
    part, _ = _lathe([(glass, 0), (cap, 1)], levels, paint, design=design)
    squash = u(0.5, 0.85) if style == "shampoo" else 1.0  # flat shampoo bottles: elliptic section
    part = part.moved(scale=(1.0, 1.0, squash))
    label = design["kind"] if design else None
    return [part], {"height_over_diameter": ratio, "neck_radius": neck_r, "label": label, "squash": squash}


# --- bowl -------------------------------------------------------------------------------


def _bowl(rng, style: str):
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

    material = _pick(rng, ["ceramic", "ceramic", "plastic", "wood", "metal"])
    if material == "ceramic":
        out_c = _pick(rng, [lambda g: _from(g, CERAMIC), _pastel])(rng)
        in_c = _from(rng, CERAMIC) if rng.random() < 0.5 else mp.jitter(rng, out_c, 0.03)
    elif material == "plastic":
        out_c = _vivid(rng)
        in_c = mp.jitter(rng, out_c, 0.03)
    elif material == "wood":
        out_c = mp.jitter(rng, mp.rgba((0.55, 0.36, 0.2)), 0.08)
        in_c = mp.jitter(rng, out_c, 0.03)
    else:
        out_c = _from(rng, {k: METAL[k] for k in ("silver", "steel")})
        in_c = mp.jitter(rng, out_c, 0.03)
    rim_c = _contrast(rng, out_c) if rng.random() < 0.35 else out_c
    foot_c = mp.rgba((0.85, 0.78, 0.66)) if material == "ceramic" and foot else out_c
    decorated = material in ("ceramic", "plastic") and rng.random() < 0.6
    lo = hf + (H - hf) * u(0.15, 0.6)
    design = mp.label_design(rng, lo, min(H * 0.97, lo + (H - hf) * u(0.2, 0.5)))
    dec_colours = (out_c, _contrast(rng, out_c), _contrast(rng, out_c))

    def paint(prof, tags, theta):
        grid = _tag_grid(tags, {0: out_c, 1: rim_c, 2: in_c}, len(theta))
        grid[(tags == 0) & (prof[:, 1] < hf + 1e-9)] = foot_c
        if decorated:
            mp.paint_label(grid, design, prof[:, 1], theta, tags == 0, dec_colours)
        return grid

    levels = (design["levels"] if decorated else []) + ([hf + EPS] if foot else [])
    part, _ = _lathe([(outer, 0), (rim, 1), (inner, 2)], levels, paint, design=design if decorated else None)
    params = {"depth_over_diameter": depth, "shape_exponent": n, "flare": flare, "foot": foot, "wall": wall}
    return [part], {**params, "material": material}


def _rim_arc(outer_top, inner_top, n: int = 7) -> np.ndarray:
    """A rounded lip: the half circle over the top from a wall's outer to its inner edge."""
    c = 0.5 * (np.asarray(outer_top) + np.asarray(inner_top))
    d = np.asarray(outer_top) - c
    phi = np.arctan2(d[1], d[0]) + np.linspace(0.0, np.pi, n)
    return c + np.linalg.norm(d) * np.stack([np.cos(phi), np.sin(phi)], 1)


# --- can --------------------------------------------------------------------------------


def _can(rng, style: str):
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
    metal_c = _from(rng, {k: METAL[k] for k in metals})
    paint_c = _pick(rng, [_vivid, _vivid, _pastel, _any_grey])(rng)
    design = mp.label_design(rng, lo, hi)
    colours = (paint_c, _contrast(rng, paint_c), _contrast(rng, paint_c))

    def paint(prof, tags, theta):
        grid = _tag_grid(tags, {0: paint_c, 1: metal_c}, len(theta))
        mp.paint_label(grid, design, prof[:, 1], theta, tags == 0, colours)
        return grid

    can, _ = _lathe([(bottom, 1), (body, 0), (top, 1)], design["levels"], paint, design=design)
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


def _mug(rng, style: str, handle: str):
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

    glaze = _pick(rng, [lambda g: _from(g, CERAMIC), _pastel, _vivid])(rng)
    in_c = _grey(0.95) if rng.random() < 0.5 else mp.jitter(rng, glaze, 0.03)
    rim_c = _contrast(rng, glaze) if rng.random() < 0.25 else glaze
    handle_c = _contrast(rng, glaze) if rng.random() < 0.3 else glaze
    decorated = rng.random() < 0.6
    design = mp.label_design(rng, H * u(0.1, 0.35), H * u(0.65, 0.9))
    dec = (glaze, _contrast(rng, glaze), _contrast(rng, glaze))

    def paint(prof, tags, theta):
        grid = _tag_grid(tags, {0: glaze, 1: rim_c, 2: in_c}, len(theta))
        if design:
            mp.paint_label(grid, design, prof[:, 1], theta, tags == 0, dec)
        return grid

    if not decorated:
        design = None
    cup, _ = _lathe([(outer, 0), (rim, 1), (inner, 2)], design["levels"] if design else [], paint, design=design)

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


# --- laptop -----------------------------------------------------------------------------


def _laptop(rng, style: str):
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
    shell = _from(rng, DEVICE) if rng.random() < 0.85 else _pastel(rng)
    lid_c = shell if rng.random() < 0.8 else _from(rng, DEVICE)
    key_c = _from(rng, {k: DEVICE[k] for k in ("black", "grey", "white")})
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
        c_top, c_bot = mp.hsv(u(0.55, 0.7), u(0.2, 0.5), u(0.12, 0.25)), _grey(u(0.02, 0.06))
    else:  # a wallpaper
        c_top, c_bot = _vivid(rng), _vivid(rng)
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
        parts.append(mp.cylinder(barrel, 0.45 * tb, 0.7 * W, _grey(0.15), axis="x", sections=16, name="hinge"))
    if rng.random() < 0.5:
        logo = mp.boxes([(0.0, 0.55 * L, tl + 0.0004)], [(0.04, 0.04, 0.0008)], _contrast(rng, lid_c), name="logo")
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
        grid = _tag_grid(tags, {**tag_colours, 5: glass_c}, len(theta))
        if ridges:
            on = (np.arange(len(theta)) % 2 == 0)[None, :] & (tags == 2)[:, None]
            grid[on] = stripe
        glass = tags == 5  # brighter toward the centre, like a coated element's reflection
        glow = 1.6 - 0.6 * prof[glass, 0] / max(glass_r, 1e-9)
        rgb = np.clip(glass_c[None, :3].astype(np.float64) * glow[:, None], 0, 255)
        grid[glass] = np.column_stack([rgb, np.full(len(rgb), 255.0)]).astype(np.uint8)[:, None, :]
        return grid

    part, _ = _lathe(pieces, [], paint, sections=40, name="lens")
    return part, y


def _camera(rng, style: str):
    u = rng.uniform
    # Body: width 1 along x, height H, depth Dz; rounding radii per axis.
    H, Dz, rad = {
        "compact": (u(0.55, 0.66), u(0.18, 0.32), (u(0.04, 0.12), u(0.04, 0.1), 0.08)),
        "dslr": (u(0.66, 0.8), u(0.38, 0.55), (0.06, 0.06, 0.06)),
        "mirrorless": (u(0.56, 0.7), u(0.25, 0.38), (u(0.03, 0.08), 0.04, 0.05)),
        "instant": (u(0.75, 1.0), u(0.5, 0.75), (u(0.1, 0.2), u(0.1, 0.2), u(0.1, 0.2))),
    }[style]
    palettes = {
        "compact": [lambda g: _from(g, DEVICE), _vivid],
        "dslr": [lambda g: _grey(g.uniform(0.04, 0.12))],
        "mirrorless": [lambda g: _from(g, DEVICE)],
        "instant": [_pastel, _vivid, lambda g: _grey(g.uniform(0.85, 0.95))],
    }
    body_c = _pick(rng, palettes[style])(rng)
    dark = _grey(u(0.04, 0.12))
    metal = _from(rng, {k: METAL[k] for k in ("silver", "steel")})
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
    accent = _pick(rng, [mp.rgba((0.8, 0.1, 0.1)), mp.rgba((0.85, 0.7, 0.3))])
    tag_colours = {
        0: metal,
        1: dark if style != "instant" else mp.jitter(rng, body_c, 0.1),
        2: _grey(u(0.08, 0.2)),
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
            parts.append(mp.boxes([(-0.33, H * 0.82, front)], [(0.06, 0.04, 0.006)], _grey(0.3), name="finder"))
        parts.append(mp.cylinder((0.35, H - 0.01, -0.05), 0.03, 0.03, metal, sections=16, name="shutter"))
    elif style == "compact":  # flash window, a thin grip strip, shutter button
        flash_x = _pick(rng, [-0.33, 0.3])
        parts.append(mp.boxes([(flash_x, H * 0.8, front)], [(0.07, 0.035, 0.005)], _grey(u(0.75, 0.95)), name="flash"))
        parts.append(mp.rounded_box((0.4, H * 0.5, front), (0.05, H * 0.3, u(0.01, 0.025)), 0.02, dark, name="grip"))
        parts.append(mp.cylinder((0.3, H - 0.01, 0.0), 0.035, 0.025, metal, sections=16, name="shutter"))
    else:  # instant: flash and viewfinder windows, print slot on top, shutter on the front
        windows = [(0.28, H * 0.83, front), (-0.33, H * 0.85, front)]
        sizes = [(0.14, 0.07, 0.008), (0.06, 0.05, 0.008)]
        parts.append(mp.boxes(windows, sizes, np.stack([_grey(0.92), _grey(0.1)]), name="windows"))
        parts.append(mp.boxes([(0.0, H, -Dz * 0.15)], [(0.35, 0.006, 0.025)], _grey(0.05), name="slot"))
        shutter = mp.cylinder((0.3, H * 0.35, front + 0.01), 0.05, 0.03, _vivid(rng), axis="-z", sections=16, name="shutter")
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


# --- distractors ------------------------------------------------------------------------


def _distractor(rng, kind: str):
    u = rng.uniform
    c1, parts = _vivid(rng), []
    c2 = _contrast(rng, c1)
    if kind == "box":
        half = u(0.2, 0.6, 3)
        parts.append(mp.rounded_box((0, half[1], 0), half, u(0.005, 0.05), c1))
        panel_half = (half[0] * u(0.4, 0.8), half[1] * u(0.2, 0.5), 0.004)  # a printed panel on the front
        parts.append(mp.boxes([(0.0, half[1] * u(0.6, 1.2), -half[2])], [panel_half], c2, name="panel"))
    elif kind == "book":
        w, t, length, ct = u(0.6, 1.0), u(0.06, 0.3), u(0.8, 1.3), u(0.008, 0.02)
        cover = _pick(rng, [_vivid, lambda g: _grey(g.uniform(0.05, 0.3))])(rng)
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

        cone, _ = _lathe([(mp.resample(prof, h / 20), 0)], bands.tolist(), paint)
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
            mp.paint_label(grid, design, prof[:, 1], theta, np.ones(len(prof), bool), (c1, c2, _vivid(rng)))
            return grid

        ball, _ = _lathe([(prof, 0)], design["levels"], paint)
        parts.append(ball.moved(scale=(u(1.0, 1.6), u(0.6, 1.0), 1.0)))
    elif kind == "teapot":
        parts += _teapot(rng, c1, c2)
    elif kind == "remote":
        w, t, length = u(0.12, 0.3), u(0.03, 0.07), 0.5
        shell = _pick(rng, [_vivid, lambda g: _grey(g.uniform(0.05, 0.3))])(rng)
        parts.append(mp.rounded_box((0, t, 0), (w, t, length), (0.04, t * 0.6, 0.05), shell))
        nx, nz = int(rng.integers(2, 4)), int(rng.integers(3, 7))
        gx, gz = np.meshgrid(np.linspace(-0.6, 0.6, nx) * w, np.linspace(-0.1, 0.35, nz))
        centres = np.stack([gx.ravel(), np.full(gx.size, 2 * t), gz.ravel()], 1)
        button_c = np.stack([_vivid(rng) for _ in centres])
        parts.append(mp.boxes(centres, (0.3 * w / nx, 0.006, 0.02), button_c, name="buttons"))
        parts.append(mp.cylinder((0.0, 2 * t - 0.005, -0.3), 0.4 * w, 0.012, c2, sections=20, name="pad"))
    else:  # blocks: a small stack of rounded blocks
        y = 0.0
        for _ in range(int(rng.integers(2, 5))):
            half = u(0.12, 0.4, 3)
            parts.append(mp.rounded_box((0.0, y + half[1], 0.0), half, 0.02, _vivid(rng), R=rotation_y(u(0, np.pi))))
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
        return _tag_grid(tags, {0: c1, 1: lid_c}, len(theta))

    pot, _ = _lathe([(body, 0), (lid, 1)], [], paint)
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


# --- the public API ---------------------------------------------------------------------


def _check(category: str, split: str, index=None) -> None:
    if category not in POOL_SIZES:
        raise ValueError(f"unknown category {category!r}; expected one of {list(POOL_SIZES)}")
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; expected one of {list(SPLITS)}")
    if index is None:
        return
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)):
        raise ValueError(f"index must be an int, got {index!r} ({type(index).__name__})")
    n = POOL_SIZES[category][split]
    if not 0 <= int(index) < n:
        raise ValueError(f"index {index} out of range for {category}/{split}: expected 0 <= index < {n}")


def _rng(category: str, split: str, index: int) -> np.random.Generator:
    """The instance's generator, from a stable digest (never Python's salted hash())."""
    digest = hashlib.sha256(f"{_SEED_TAG}/{category}/{split}".encode()).digest()
    return np.random.default_rng(np.random.SeedSequence([int.from_bytes(digest[:16], "little"), int(index)]))


def _model_id(category: str, split: str, index: int) -> str:
    return f"nf-{category}-{split}-{int(index):04d}"


def build_instance(category: str, split: str, index: int) -> BuiltInstance:
    """Like :func:`builtin_model`, with the parts and sampled parameters kept."""
    _check(category, split, index)
    rng = _rng(category, split, index)
    styles = STYLES[category]
    style = styles[int(index) % len(styles)]  # cycled, so every style is in every pool
    if category == "bottle":
        parts, params = _bottle(rng, style)
    elif category == "bowl":
        parts, params = _bowl(rng, style)
    elif category == "can":
        parts, params = _can(rng, style)
    elif category == "mug":
        parts, params = _mug(rng, style, MUG_HANDLES[(int(index) // len(styles)) % len(MUG_HANDLES)])
    elif category == "laptop":
        parts, params = _laptop(rng, style)
    elif category == "camera":
        parts, params = _camera(rng, style)
    else:
        parts, params = _distractor(rng, style)
    mesh, face_part = mp.assemble(parts)
    names = [p.name for p in parts]
    if category == DISTRACTOR_NAME:
        cls_id, synset = DISTRACTOR_ID, _pick(rng, DISTRACTOR_SYNSETS[style])
    else:
        cls_id, synset = BY_NAME[category].cls_id, BY_NAME[category].synset
    handle = np.isin(face_part, [i for i, n in enumerate(names) if n == "handle"]) if category == "mug" else None
    model = ObjectModel(
        model_id=_model_id(category, split, index),
        category=category,
        cls_id=cls_id,
        synset=synset,
        mesh=mesh,
        handle_faces=handle,
        source=f"builtin:{category}/{split}/{int(index)}",
    )
    return BuiltInstance(model, face_part, names, {"style": style, **params})


def builtin_model(category: str, split: str, index: int) -> ObjectModel:
    """Instance ``index`` of the built-in ``category`` pool of ``split``.

    category: one of nocsforge.categories.CATEGORY_NAMES or "distractor"; split: "train" or
    "val"; 0 <= index < POOL_SIZES[category][split]. Deterministic: the same arguments give
    byte-identical vertices, faces and colours; train and val instances are distinct shapes
    (their generators are seeded from (category, split, index)). ValueError on bad arguments.
    """
    return build_instance(category, split, index).model


def builtin_model_ids(category: str, split: str) -> list[str]:
    """The model ids of a pool, in index order ("nf-mug-train-0042", ...)."""
    _check(category, split)
    return [_model_id(category, split, i) for i in range(POOL_SIZES[category][split])]


# --- contact sheet ----------------------------------------------------------------------


_DECALS = ("screen", "keys", "touchpad", "logo", "panel", "flash", "windows", "finder", "slot", "buttons", "pad")


def contact_sheet(path: str, per_category: int = 4, split: str = "train", start: int = 0, names=None) -> None:
    """Write a PNG of ``per_category`` instances of every pool: shaded, painter-sorted
    orthographic views from the front (-z), a little from +x and above."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection

    names = list(names or list(CATEGORY_NAMES) + [DISTRACTOR_NAME])
    c, s = np.cos(0.45), np.sin(0.45)
    view = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]) @ rotation_y(np.pi + 0.6)  # front turned a bit, tilted
    light = np.array([0.3, 0.6, 0.75]) / np.linalg.norm([0.3, 0.6, 0.75])
    fig, axes = plt.subplots(len(names), per_category, figsize=(2.4 * per_category, 2.4 * len(names)), squeeze=False)
    for row, name in enumerate(names):
        for col in range(per_category):
            ax = axes[row, col]
            inst = build_instance(name, split, start + col)
            m = inst.model.mesh
            tri = (np.asarray(m.vertices) @ view.T)[m.faces]
            n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
            vis = n[:, 2] > 0
            # Painter's order; thin decals (screens, keys, windows) drawn after what they lie on.
            decal = np.isin(np.array(inst.part_names)[inst.face_part], _DECALS)
            order = np.argsort(tri[vis, :, 2].mean(axis=1) + 0.03 * decal[vis])
            shade = 0.35 + 0.65 * np.clip(n[vis] @ light, 0.0, 1.0)
            rgb = np.asarray(m.visual.vertex_colors)[m.faces[vis], :3].mean(axis=1) / 255.0 * shade[:, None]
            polys = PolyCollection(tri[vis][order][:, :, :2], facecolors=np.clip(rgb[order], 0, 1), edgecolors="none", antialiased=False)
            ax.add_collection(polys)
            ax.set_xlim(-0.6, 0.6)
            ax.set_ylim(-0.6, 0.6)
            ax.set_aspect("equal")
            ax.axis("off")
            ax.set_title(f"{inst.model.model_id}\n{inst.params['style']} {len(m.faces)}f", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


if __name__ == "__main__":
    import argparse
    import time

    ap = argparse.ArgumentParser(description="Contact sheet (PNG) of the built-in procedural meshes.")
    ap.add_argument("out", help="PNG path to write")
    ap.add_argument("--per-category", type=int, default=4)
    ap.add_argument("--split", default="train", choices=SPLITS)
    ap.add_argument("--start", type=int, default=0, help="first index shown")
    ap.add_argument("--only", nargs="*", default=None, help="pools to show (default: all)")
    ap.add_argument("--bench", type=int, default=0, help="also time N instances per pool")
    args = ap.parse_args()
    contact_sheet(args.out, args.per_category, args.split, args.start, args.only)
    print(f"wrote {args.out}")
    for name in list(CATEGORY_NAMES) + [DISTRACTOR_NAME] if args.bench else []:
        times, faces = [], []
        for i in range(args.bench):
            t0 = time.perf_counter()
            m = builtin_model(name, args.split, i)
            times.append(time.perf_counter() - t0)
            faces.append(len(m.mesh.faces))
        ms = 1e3 * np.asarray(times)
        print(f"{name:10s} ms/instance median {np.median(ms):5.1f} max {ms.max():5.1f}   faces {min(faces)}-{max(faces)}")
