"""The small scene and the RGB-D target folders of the `nocsforge fit` tests."""
from __future__ import annotations

from pathlib import Path

import cv2
import yaml

from datagen.config import load_scene, scene_to_dict

W, H = 160, 120  # the fit tests' image size: big enough for the depth curves, quick to compose


def small_scene(**output) -> dict:
    """The default scene at W x H (fx = fy = 144 px, principal point at the centre), ``output``
    keys (a depth sensor, ...) updated."""
    d = scene_to_dict(load_scene())
    d["camera"] = {"width": W, "height": H, "intrinsics": {"fx": 144.0, "fy": 144.0, "cx": 80.0, "cy": 60.0}}
    d["output"].update(output)
    return d


def write_rgbd_target(cache, scene, root: Path) -> str:
    """``cache`` (rendered frames, ``studies.fit.search.render_frames``) composed with ``scene``
    and written as an RGB-D folder (``%04d_color.png``, ``%04d_depth.png`` in mm,
    ``intrinsics.yaml``): a target fit reads without labels. Returns the folder."""
    from studies.fit.search import compose_one

    root.mkdir()
    K = None
    for i, item in enumerate(cache):
        f = compose_one(item, scene)
        cv2.imwrite(str(root / f"{i:04d}_color.png"), f.rgb[:, :, ::-1])
        cv2.imwrite(str(root / f"{i:04d}_depth.png"), f.depth_mm)
        K = f.K
    (root / "intrinsics.yaml").write_text(yaml.safe_dump({"fx": float(K[0, 0]), "fy": float(K[1, 1]),
                                                          "cx": float(K[0, 2]), "cy": float(K[1, 2])}))
    return str(root)
