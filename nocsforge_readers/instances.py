"""Frame -> instances: the observed points, their NOCS coordinates and the labels of every
category instance that passes the field's filters, then one training sample per instance.

Filters (SPD, Tian et al., ECCV 2020, ``process_data``), with counts by reason:
- a frame is dropped when any labelled instance's mask box is wider than 600 px or taller than
  440 px (a CAMERA rendering error: an object filling the view) -> ``broken_box``;
- an instance is dropped with fewer than 64 pixels of valid depth inside its mask
  -> ``few_points``; absent from the mask -> ``not_in_mask``; reader skips keep their reason.

Extraction keeps the valid pixels of an instance (all, or a seeded subset of ``max_points``),
so the expensive part (decoding PNGs, recovering poses) is cached once and the N points are
re-drawn per (seed, epoch, index) by :func:`sample_indices` (SPD's rule: a random subset, or
the pixels repeated when short).

Sample dict (the instance contract shared with ``augment`` and ``training``): points (N, 3)
float32 camera frame metres; nocs (N, 3) float32; model_points (M, 3) float32 NOCS; R (3, 3);
t (3,) m; size (3,) metric extents m (``||size|| = s``); cls_id () int64 1-based;
handle_visible () bool; frame_id str; inst_id int; with RGB: rgb (3, Hc, Wc) float32 in
[0, 1], mask (Hc, Wc) bool, choose (N,) int64 flat crop-pixel index of each point, crop_box (4,)
float32 (y1, x1, y2, x2) of the square crop in image pixels.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import cv2
import numpy as np

from nocsforge_core.camera25 import mask_bbox
from nocsforge_core.seeds import stable_seed
from nocsforge_core.geometry import back_project
from nocsforge_readers import FrameRecord, GtInstance

MAX_BOX_WIDTH = 600  # px, SPD
MAX_BOX_HEIGHT = 440  # px, SPD
MIN_PIXELS = 64  # valid depth pixels per instance, SPD


@dataclass
class InstanceData:
    """One kept instance. pix (M, 2) int (row, col) of its valid pixels, row-major (None
    when read back from a cache made without RGB); points (M, 3) float32 camera frame m;
    nocs (M, 3) float32; optional square crop."""

    label: GtInstance
    pix: np.ndarray | None
    points: np.ndarray
    nocs: np.ndarray
    rgb_crop: np.ndarray | None = None  # (3, Hc, Wc) uint8
    mask_crop: np.ndarray | None = None  # (Hc, Wc) bool
    crop_box: np.ndarray | None = None  # (4,) float (y1, x1, y2, x2) image pixels


@dataclass
class FrameInstances:
    frame_id: str
    instances: list[InstanceData]
    frame_dropped: str | None = None  # reason, or None when the frame is kept
    dropped: Counter = field(default_factory=Counter)  # instance drop reason -> count
    n_labelled: int = 0  # category instances the frame names (labelled + reader skips)


def extract_instances(frame: FrameRecord, *, min_pixels: int = MIN_PIXELS, max_box_width: int = MAX_BOX_WIDTH,
                      max_box_height: int = MAX_BOX_HEIGHT, with_rgb: bool = False, crop_size: int = 192,
                      max_points: int | None = None) -> FrameInstances:
    """Back-project every labelled instance of ``frame`` and apply the filters above.
    max_points: keep at most this many of an instance's valid pixels (a subset seeded by
    frame and instance, in row-major order) -- bounds the cache at ~28 B per kept pixel;
    the filters count all pixels."""
    out = FrameInstances(frame.frame_id, [], n_labelled=len(frame.instances) + len(frame.skipped))
    out.dropped.update(reason for _, reason in frame.skipped)
    if with_rgb and frame.rgb is None:
        raise ValueError(f"{frame.frame_id}: with_rgb needs the frame read with its colour image")
    for lab in frame.instances:
        inst = frame.mask == lab.inst_id
        box = mask_bbox(inst)
        if box is None:
            out.dropped["not_in_mask"] += 1
            continue
        if box[3] - box[1] > max_box_width or box[2] - box[0] > max_box_height:
            # SPD drops the whole frame; its instances count as dropped with it.
            return FrameInstances(frame.frame_id, [], "broken_box", Counter(), out.n_labelled)
        points, pix = back_project(frame.depth_m, frame.K, inst)
        if len(points) < min_pixels:
            out.dropped["few_points"] += 1
            continue
        if max_points is not None and len(points) > max_points:
            rng = np.random.default_rng(stable_seed("cached_pixels", frame.frame_id, lab.inst_id))
            keep = np.sort(rng.choice(len(points), max_points, replace=False))
            points, pix = points[keep], pix[keep]
        if frame.nocs is not None:
            nocs = frame.nocs[pix[:, 0], pix[:, 1]]
        else:  # no NOCS map: the pose defines it
            nocs = (points - lab.t) @ lab.R / lab.s
        data = InstanceData(lab, pix.astype(np.int32), points.astype(np.float32), nocs.astype(np.float32))
        if with_rgb:
            data.rgb_crop, data.mask_crop, data.crop_box = crop_square(frame.rgb, inst, box, crop_size)
        out.instances.append(data)
    if not out.instances:
        out.frame_dropped = "no_instances"
    return out


def crop_square(rgb: np.ndarray, inst: np.ndarray, box: np.ndarray, size: int):
    """The square around ``box`` (side = its longer edge, same centre), resized to
    ``size`` x ``size``; outside the image is 0. Returns (3, size, size) uint8 RGB,
    (size, size) bool mask (nearest), crop_box (4,) float32 y1 x1 y2 x2 (pixel edges)."""
    y1, x1, y2, x2 = (float(v) for v in box)
    side = max(y2 - y1, x2 - x1)
    cy, cx = (y1 + y2) / 2.0, (x1 + x2) / 2.0
    y0, x0 = cy - side / 2.0, cx - side / 2.0
    a = size / side
    # Pixel-edge coordinates -> OpenCV's pixel-centre convention: dst = a (src + 0.5 - x0) - 0.5.
    M = np.array([[a, 0.0, a * (0.5 - x0) - 0.5], [0.0, a, a * (0.5 - y0) - 0.5]])
    img = cv2.warpAffine(np.ascontiguousarray(rgb), M, (size, size), flags=cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    m = cv2.warpAffine(inst.astype(np.uint8), M, (size, size), flags=cv2.INTER_NEAREST,
                       borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return img.transpose(2, 0, 1).copy(), m.astype(bool), np.array([y0, x0, y0 + side, x0 + side], np.float32)


def crop_choose(pix: np.ndarray, crop_box: np.ndarray, size: int) -> np.ndarray:
    """Flat index ``row * size + col`` in the crop of each (row, col) image pixel."""
    y0, x0, y1, _ = (float(v) for v in crop_box)
    a = size / (y1 - y0)
    r = np.clip(np.floor(a * (pix[:, 0] + 0.5 - y0)), 0, size - 1).astype(np.int64)
    c = np.clip(np.floor(a * (pix[:, 1] + 0.5 - x0)), 0, size - 1).astype(np.int64)
    return r * size + c


def sample_indices(m: int, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n,) int64 indices into ``m`` pixels: a random subset without replacement when
    ``m >= n``; otherwise all of them in random order, repeated to length n (SPD's wrap pad)."""
    if m <= 0:
        raise ValueError("cannot sample points from an instance with no pixels")
    if m >= n:
        return rng.choice(m, n, replace=False).astype(np.int64)
    return np.resize(rng.permutation(m), n).astype(np.int64)


def make_sample(inst: InstanceData, frame_id: str, n_points: int, rng: np.random.Generator,
                model_points: np.ndarray | None = None) -> dict:
    """One contract sample from an extracted instance (points drawn with ``rng``)."""
    lab = inst.label
    idx = sample_indices(len(inst.points), n_points, rng)
    sample = {
        "points": np.array(inst.points[idx], np.float32),  # a copy, also off a memory map
        "nocs": np.array(inst.nocs[idx], np.float32),
        "R": np.asarray(lab.R, np.float32),
        "t": np.asarray(lab.t, np.float32),
        "size": np.asarray(lab.s * np.asarray(lab.nocs_extents), np.float32),
        "cls_id": np.asarray(lab.cls_id, np.int64),
        "handle_visible": np.asarray(bool(lab.handle_visible)),
        "frame_id": frame_id,
        "inst_id": int(lab.inst_id),
    }
    if model_points is not None:
        sample["model_points"] = np.asarray(model_points, np.float32)
    if inst.rgb_crop is not None:
        size = inst.rgb_crop.shape[-1]
        sample["rgb"] = np.asarray(inst.rgb_crop, np.float32) / np.float32(255.0)
        sample["mask"] = np.array(inst.mask_crop, bool)
        sample["choose"] = crop_choose(np.asarray(inst.pix[idx], np.int64), inst.crop_box, size)
        sample["crop_box"] = np.array(inst.crop_box, np.float32)
    return sample


# -- packing for the cache ------------------------------------------------------------------
# Several frames' instances in a few flat arrays (one .npy file each on disk, memory-mapped
# when read, so a sample touches only its own rows). Row k of the per-instance arrays is
# instance k; its pixels are rows offsets[k]:offsets[k + 1] of "pn" (and "pix").
#   pn (P, 6) float32 points | nocs; offsets (K + 1,) int64; frame_of (K,) int32 frame slot;
#   ids (K, 7) int64 inst_id cls_id handle_visible y1 x1 y2 x2;
#   pose (K, 16) float64 R (9, row-major) t (3) s (1) nocs_extents (3);
#   with RGB: pix (P, 2) uint16 (row, col), rgb (K, 3, C, C) uint8, mask (K, C, C) bool,
#   crop_box (K, 4) float32.
# The header (JSON) holds per-frame summaries and the per-instance strings.


def pack_frames(frames: list[FrameInstances]) -> tuple[dict[str, np.ndarray], dict]:
    """(arrays, header) of the kept instances of ``frames``; the header's ``frames`` list
    has per frame: frame_id, frame_dropped, dropped, n_labelled, first (instance row), n."""
    ins, fr_head, frame_of = [], [], []
    for slot, fi in enumerate(frames):
        fr_head.append({"frame_id": fi.frame_id, "frame_dropped": fi.frame_dropped, "dropped": dict(fi.dropped),
                        "n_labelled": fi.n_labelled, "first": len(ins), "n": len(fi.instances)})
        ins.extend(fi.instances)
        frame_of.extend([slot] * len(fi.instances))
    k = len(ins)
    header = {"frames": fr_head, "model_ids": [i.label.model_id for i in ins], "sources": [i.label.source for i in ins],
              "cls_ids": [int(i.label.cls_id) for i in ins]}
    arrays = {
        "pn": np.concatenate([np.hstack([i.points, i.nocs]) for i in ins] or [np.zeros((0, 6))]).astype(np.float32),
        "offsets": np.cumsum([0] + [len(i.points) for i in ins]).astype(np.int64),
        "frame_of": np.array(frame_of, np.int32),
        "ids": np.array([[i.label.inst_id, i.label.cls_id, int(i.label.handle_visible), *i.label.bbox] for i in ins],
                        np.int64).reshape(k, 7),
        "pose": np.array([np.concatenate([np.ravel(i.label.R), i.label.t, [i.label.s], i.label.nocs_extents])
                          for i in ins], np.float64).reshape(k, 16),
    }
    if k and ins[0].rgb_crop is not None:
        arrays["pix"] = np.concatenate([i.pix for i in ins]).astype(np.uint16)  # images < 65536 px a side
        arrays["rgb"] = np.stack([i.rgb_crop for i in ins])
        arrays["mask"] = np.stack([i.mask_crop for i in ins])
        arrays["crop_box"] = np.stack([i.crop_box for i in ins]).astype(np.float32)
    return arrays, header


def packed_label(arrays, header, k: int) -> GtInstance:
    ids, p = arrays["ids"][k], np.asarray(arrays["pose"][k])
    return GtInstance(int(ids[0]), int(ids[1]), header["model_ids"][k], p[:9].reshape(3, 3), p[9:12], float(p[12]),
                         p[13:16], bool(ids[2]), np.asarray(ids[3:7]), header["sources"][k])


def packed_instance(arrays, header, k: int) -> InstanceData:
    """Instance row ``k`` of a pack; its pixel arrays are views (of a memory map on disk)."""
    a, b = int(arrays["offsets"][k]), int(arrays["offsets"][k + 1])
    pn = arrays["pn"]
    inst = InstanceData(packed_label(arrays, header, k), None, pn[a:b, :3], pn[a:b, 3:])
    if "rgb" in arrays:
        inst.pix = arrays["pix"][a:b]
        inst.rgb_crop, inst.mask_crop, inst.crop_box = arrays["rgb"][k], arrays["mask"][k], arrays["crop_box"][k]
    return inst


def unpack_frame(arrays, header, slot: int) -> FrameInstances:
    """The :class:`FrameInstances` of frame ``slot`` of a pack (inverse of :func:`pack_frames`)."""
    f = header["frames"][slot]
    ins = [packed_instance(arrays, header, k) for k in range(f["first"], f["first"] + f["n"])]
    return FrameInstances(f["frame_id"], ins, f["frame_dropped"], Counter(f["dropped"]), f["n_labelled"])
