"""A contact sheet (PNG) of the built-in meshes: shaded, painter-sorted orthographic views
drawn with matplotlib, for looking at the families (``python -m datagen.assets.procedural_meshes``)."""
from __future__ import annotations

import numpy as np

from datagen.assets.procedural_meshes import build_instance
from nocsforge_core.categories import CATEGORY_NAMES, DISTRACTOR_NAME
from nocsforge_core.geometry import rotation_y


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
