"""Validation during training: mean losses, per-instance errors and the oracle-detection NOCS
AP of a validation loader."""
from __future__ import annotations

import numpy as np
import torch
from torch.utils.data import DataLoader

from nocsforge_core.categories import NOCS
from training.datasets import to_device
from training.inference import nocs_poses
from training.metrics import FrameResult, compute_ap_tables, iou_3d_batch, rot_trans_error_batch
from training.metrics.pose_errors import rot_trans_error_groups
from training.models import PoseModel, symmetric_mask


def _set_rule(model: PoseModel, batch: dict) -> torch.Tensor:
    """The symmetric mask of the model's category set's rule (NOCS: :func:`symmetric_mask`)."""
    cats = getattr(model, "categories", NOCS)
    if cats == NOCS:
        return symmetric_mask(batch["cls_id"], batch["handle_visible"])
    return model.symmetry_table[batch["handle_visible"].to(torch.bool).long(), batch["cls_id"].long()]


@torch.no_grad()
def validate(model: PoseModel, loader: DataLoader, device: torch.device, max_batches: int | None = None) -> dict:
    """Mean loss parts, per-instance errors and NOCS AP over a validation loader.

    Per instance (training.metrics): rotation error in degrees (y axis only for symmetric
    instances), translation error in cm, the corrected ("aligned") 3D IoU; ``acc_*`` are the
    fractions of instances within the thresholds. ``map_*`` is the NOCS AP of the kept
    instances, grouped by frame, with ground-truth masks as detections (score 1): the
    oracle-detection setting. The full evaluation of a split is ``nocsforge predict`` +
    ``nocsforge evaluate``.
    """
    was_training = model.training
    model.eval()
    sums: dict[str, float] = {}
    rows: list[dict] = []
    frame_ids: list[str] = []
    n = 0
    for i, batch in enumerate(loader):
        if max_batches is not None and i >= max_batches:
            break
        batch = to_device(batch, device)
        pred = model(batch)
        _, parts = model.loss(pred, batch)
        b = len(batch["cls_id"])
        for k, v in parts.items():
            sums[k] = sums.get(k, 0.0) + float(v) * b
        n += b
        pred_RTs, pred_scales = nocs_poses(pred["R"], pred["t"], pred["size"])
        gt_RTs, gt_scales = nocs_poses(batch["R"], batch["t"], batch["size"])
        rows.append({"class_ids": batch["cls_id"].cpu().numpy(), "handle_visible": batch["handle_visible"].cpu().numpy(),
                     "symmetric": _set_rule(model, batch).cpu().numpy(),
                     "pred_RTs": pred_RTs, "pred_scales": pred_scales, "gt_RTs": gt_RTs, "gt_scales": gt_scales})
        frame_ids += list(batch.get("frame_id", [f"batch{i}"] * b))
    model.train(was_training)
    out = {f"val_loss_{k}": v / max(n, 1) for k, v in sums.items()}
    if not rows:
        return out
    r = {k: np.concatenate([x[k] for x in rows]) for k in rows[0]}
    cats = getattr(model, "categories", NOCS)
    if cats == NOCS:
        deg, cm = rot_trans_error_batch(r["pred_RTs"], r["gt_RTs"], r["symmetric"])
    else:  # another set: the minimum over each category's symmetry group, as the evaluation
        deg, cm = rot_trans_error_groups(r["pred_RTs"], r["gt_RTs"], r["class_ids"], r["handle_visible"], cats)
    iou = iou_3d_batch(r["pred_RTs"], r["gt_RTs"], r["pred_scales"], r["gt_scales"], r["symmetric"], "aligned")
    out.update({"val_rot_deg_median": float(np.median(deg)), "val_t_cm_median": float(np.median(cm)),
                "val_iou_mean": float(np.nanmean(iou))})
    for d_, c_ in ((5, 2), (5, 5), (10, 5), (10, 10)):
        out[f"val_acc_{d_}deg{c_}cm"] = float(np.mean((deg <= d_) & (cm <= c_)))
    out["val_acc_iou50"] = float(np.mean(iou > 0.5))
    frames = []
    ids = np.array(frame_ids)
    for fid in dict.fromkeys(frame_ids):
        sel = ids == fid
        frames.append(FrameResult(
            gt_class_ids=r["class_ids"][sel], gt_RTs=r["gt_RTs"][sel], gt_scales=r["gt_scales"][sel],
            gt_handle_visibility=r["handle_visible"][sel], pred_class_ids=r["class_ids"][sel],
            pred_RTs=r["pred_RTs"][sel], pred_scales=r["pred_scales"][sel], pred_scores=np.ones(int(sel.sum())),
            source=str(fid), categories=None if getattr(model, "categories", NOCS) == NOCS else model.categories))
    table = compute_ap_tables(frames, "aligned").table()
    for name in ("IoU50", "IoU75", "5deg2cm", "5deg5cm", "10deg5cm"):
        out[f"val_map_{name}"] = table[name]["mean"]
    out["val_instances"] = int(n)
    return out
