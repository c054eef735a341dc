"""Colours, material palettes and the lathe helper shared by the built-in mesh families.

Colours are RGBA uint8 (see :mod:`datagen.assets.mesh_parts`); the palettes are linear RGB
ranges of real materials (glass, PET, metal, ceramic, device plastics, foil).
"""
from __future__ import annotations

import numpy as np

from datagen.assets import mesh_parts as mp

SECTIONS = 48  # angular steps of revolved parts
EPS = 2e-3  # build units: width of a sharp colour change on a revolved profile


def grey(v: float) -> np.ndarray:
    return mp.rgba((v, v, v))


def vivid(rng) -> np.ndarray:
    return mp.hsv(rng.uniform(), rng.uniform(0.55, 0.95), rng.uniform(0.5, 0.95))


def pastel(rng) -> np.ndarray:
    return mp.hsv(rng.uniform(), rng.uniform(0.15, 0.4), rng.uniform(0.85, 1.0))


def any_grey(rng) -> np.ndarray:
    return grey(rng.uniform(0.05, 0.97))


def pick(rng, options):
    return options[int(rng.integers(len(options)))]


def from_table(rng, table: dict) -> np.ndarray:
    """A jittered colour drawn from a {name: rgb} table."""
    return mp.jitter(rng, mp.rgba(pick(rng, list(table.values()))), 0.04)


def contrast(rng, c: np.ndarray) -> np.ndarray:
    """A colour that stands out on ``c``: light on dark, dark on light, or another hue."""
    lum = float(c[:3].astype(float) @ [0.3, 0.59, 0.11]) / 255.0
    choice = rng.integers(3)
    if choice == 0:
        return grey(0.95 if lum < 0.5 else 0.08)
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


def lathe(pieces, levels, paint, sections: int = SECTIONS, name: str = "body", design: dict | None = None):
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


def tag_grid(tags, colours: dict, sections: int) -> np.ndarray:
    grid = np.empty((len(tags), sections, 4), dtype=np.uint8)
    for tag, c in colours.items():
        grid[tags == tag] = c
    return grid
