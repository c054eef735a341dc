"""The browser's frame pictures, drawn with OpenCV from a decoded :class:`FrameRecord` (any
layout): a thumbnail (colour with each instance's projected 3D box and axes) and the detail
view (colour with boxes, NOCS map, colour-mapped depth, masks with boxes, axes and category
names). Boxes and axes are those of ``nocsforge inspect``'s ``preview.png``
(:func:`datagen.preview.draw_labels`: box = NOCS extents x s, posed; axes x red, y green, z
blue), so the two pictures of a frame agree. Deterministic bytes for the same files."""
from __future__ import annotations

import cv2
import numpy as np

from datagen.preview import draw_labels
from nocsforge_core.categories import BY_ID
from nocsforge_readers import FrameRecord

PANEL_W = 320  # px, each detail panel
THUMB_W = 208  # px, a thumbnail (the tile's width)
TITLES = ("colour + labels", "NOCS map", "depth", "masks + labels")


def labels_dict(frame: FrameRecord) -> dict:
    """The frame's instances in the label-dict form :func:`draw_labels` reads."""
    ins = frame.instances
    return {"class_ids": [i.cls_id for i in ins], "instance_ids": [i.inst_id for i in ins],
            "rotations": [np.asarray(i.R) for i in ins], "translations": [np.asarray(i.t) for i in ins],
            "scales": [float(i.s) for i in ins], "size": [np.asarray(i.nocs_extents) for i in ins]}


def _colour_bgr(frame: FrameRecord) -> np.ndarray:
    if frame.rgb is None:
        return np.full((*frame.mask.shape, 3), 128, np.uint8)
    return np.ascontiguousarray(frame.rgb[:, :, ::-1])


def _label_names(img: np.ndarray, frame: FrameRecord) -> np.ndarray:
    for lab in frame.instances:
        ys, xs = np.nonzero(frame.mask == lab.inst_id)
        if len(ys):
            org = (int(xs.min()), max(int(ys.min()) - 4, 12))
            text = f"{lab.inst_id} {BY_ID[int(lab.cls_id)].name}"
            cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 3, cv2.LINE_AA)
            cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def _palette(i: int) -> tuple[int, int, int]:
    c = np.random.default_rng(i * 7919 + 1).integers(60, 256, 3)  # preview.png's colours per instance id
    return int(c[0]), int(c[1]), int(c[2])


def panels(frame: FrameRecord) -> list[np.ndarray]:
    """The four full-size BGR panels of :data:`TITLES`."""
    labels = labels_dict(frame)
    colour = _colour_bgr(frame)
    with_boxes = draw_labels(colour, labels, frame.K)
    if frame.nocs is not None:  # NOCS in [-0.5, 0.5] shown as (x, y, z) + 0.5 in R G B; background black
        nocs = np.clip((frame.nocs + 0.5) * 255, 0, 255).astype(np.uint8)[:, :, ::-1].copy()
        nocs[frame.mask == 255] = 0
    else:
        nocs = np.full_like(colour, 60)
        cv2.putText(nocs, "no NOCS map", (20, 40), cv2.FONT_HERSHEY_SIMPLEX, 1.0, (255, 255, 255), 2, cv2.LINE_AA)
    depth = frame.depth_m
    valid = depth > 0
    lo, hi = (np.percentile(depth[valid], [1, 99]) if valid.any() else (0.0, 1.0))
    d8 = np.clip((depth - lo) / max(hi - lo, 1e-3) * 255, 0, 255).astype(np.uint8)
    depth_vis = cv2.applyColorMap(d8, cv2.COLORMAP_TURBO)
    depth_vis[~valid] = 0
    masks = (colour * 0.35).astype(np.uint8)
    for v in np.unique(frame.mask):
        if v != 255:
            masks[frame.mask == v] = _palette(int(v))
    masks = _label_names(draw_labels(masks, labels, frame.K), frame)
    return [with_boxes, nocs, depth_vis, masks]


def _resize(img: np.ndarray, width: int) -> np.ndarray:
    h = int(round(img.shape[0] * width / img.shape[1]))
    return cv2.resize(img, (width, max(h, 1)), interpolation=cv2.INTER_AREA)


def _png(img: np.ndarray) -> bytes:
    return cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 6])[1].tobytes()


def detail_png(frame: FrameRecord) -> bytes:
    """The 2 x 2 sheet of :func:`panels`, each :data:`PANEL_W` px wide with its title."""
    tiles = []
    for title, p in zip(TITLES, panels(frame)):
        p = _resize(p, PANEL_W)
        head = np.full((22, PANEL_W, 3), 255, np.uint8)
        cv2.putText(head, title, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        tiles.append(np.vstack([head, p]))
    return _png(np.vstack([np.hstack(tiles[:2]), np.hstack(tiles[2:])]))


def thumb_png(frame: FrameRecord) -> bytes:
    """Colour with the projected boxes and axes, :data:`THUMB_W` px wide."""
    return _png(_resize(draw_labels(_colour_bgr(frame), labels_dict(frame), frame.K, thickness=3), THUMB_W))
