"""TAB losses (DESIGN.md): cross-entropy for box centre and objectness; squared error for box size,
keypoint heatmaps and vector maps (PAFs).  Heatmap and PAF targets are built inside the jitted
step from the batch's keypoints; YOLO targets (an anchor assignment) on the host.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from fishjax.ops import boxes as box_ops
from fishjax.ops import heatmaps as hm_ops


@dataclass(frozen=True)
class LossConfig:
    heatmap_sigma_px: float = 3.0  # input px; a robot is ~10 px wide and ~53 px long at 416x288
    paf_width_px: float = 4.0  # half-width of the vector field around each limb, input px
    w_xy: float = 1.0
    w_wh: float = 1.0
    w_obj: float = 1.0
    w_heatmap: float = 5.0
    # Heatmap squared error weighted by 1 + w_heatmap_peak * target: 0 is the paper's plain loss;
    # > 0 pushes harder on the few pixels at keypoints (parts the network fails to fire on).
    w_heatmap_peak: float = 0.0
    # ... and + w_heatmap_contact * (the target of only the keypoints within contact_px of another
    # robot's labelled midline): the parts over, under or against another robot, where the
    # touching-frame misses are (experiments/tab/README.md).  0: off.
    w_heatmap_contact: float = 0.0
    contact_px: float = 8.0  # input px; ~14 native px at 416x288
    w_paf: float = 1.0
    ignore_iou: float = 0.5  # YOLOv3: no objectness loss for negatives overlapping a GT this much
    # With TrainConfig.distill_from: the heatmaps' and PAFs' squared error to the teacher's
    # flip-averaged maps (weighted as the labels' error is), times w_distill, is added.  0: off.
    w_distill: float = 0.0


def _bce_logits(logits, targets):
    """Elementwise binary cross-entropy on logits (stable)."""
    return jnp.maximum(logits, 0) - logits * targets + jnp.log1p(jnp.exp(-jnp.abs(logits)))


def yolo_loss(raw_scales, targets, gt_xyxy, gt_mask, anchors, strides, cfg: LossConfig):
    """YOLOv3 loss summed over scales, mean over the batch.

    raw_scales: S arrays (B, H_s, W_s, 3, 5); targets: S arrays (B, H_s, W_s, 3, 6) from
    `boxes.yolo_targets_batch`; gt_xyxy (B, R, 4), gt_mask (B, R) for the ignore rule.
    Returns (loss, parts dict).
    """
    b = raw_scales[0].shape[0]
    anchors = jnp.asarray(anchors).reshape(len(strides), -1, 2)
    xy = wh = obj = 0.0
    for raw, t, anc, s in zip(raw_scales, targets, anchors, strides):
        pos, weight = t[..., 4], t[..., 5]
        xy += jnp.sum(pos[..., None] * weight[..., None] * _bce_logits(raw[..., 0:2], t[..., 0:2]))
        wh += jnp.sum(pos[..., None] * weight[..., None] * 0.5 * (raw[..., 2:4] - t[..., 2:4]) ** 2)
        pred = jax.lax.stop_gradient(box_ops.decode_yolo_scale(raw, anc, s))[..., :4]
        ignore = box_ops.yolo_ignore_mask(pred.reshape(b, -1, 4), gt_xyxy, gt_mask, cfg.ignore_iou)
        ignore = ignore.reshape(pos.shape)
        obj_w = jnp.where(pos > 0, 1.0, jnp.where(ignore, 0.0, 1.0))
        obj += jnp.sum(obj_w * _bce_logits(raw[..., 4], pos))
    parts = {"xy": xy / b, "wh": wh / b, "obj": obj / b}
    return cfg.w_xy * parts["xy"] + cfg.w_wh * parts["wh"] + cfg.w_obj * parts["obj"], parts


def estimator_loss(heatmaps, pafs, keypoints, mask, stride, cfg: LossConfig):
    """Squared error of heatmaps (B, H, W, 3) and PAFs (B, H, W, 4) against targets made from
    keypoints (B, R, 3, 3) [x, y, v] input px and mask (B, R).  Sum over the map, mean over the batch.
    """
    b, h, w = heatmaps.shape[:3]
    t_hm = hm_ops.keypoint_heatmaps_jnp(keypoints, mask, (h, w), stride, cfg.heatmap_sigma_px)
    t_paf = hm_ops.paf_targets_jnp(keypoints, mask, (h, w), stride, cfg.paf_width_px)
    weight = 1.0 + cfg.w_heatmap_peak * t_hm
    if cfg.w_heatmap_contact:
        near = hm_ops.near_other_robots(keypoints, mask, cfg.contact_px)  # (B, R, K)
        kps_near = jnp.asarray(keypoints).at[..., 2].set(jnp.where(near, keypoints[..., 2], 0.0))
        weight = weight + cfg.w_heatmap_contact * hm_ops.keypoint_heatmaps_jnp(
            kps_near, mask, (h, w), stride, cfg.heatmap_sigma_px
        )
    l_hm = jnp.sum(weight * (heatmaps - t_hm) ** 2) / b
    l_paf = jnp.sum((pafs - t_paf) ** 2) / b
    loss, parts = cfg.w_heatmap * l_hm + cfg.w_paf * l_paf, {"heatmap": l_hm, "paf": l_paf}
    return loss, parts


def distill_loss(heatmaps, pafs, teacher: dict, cfg: LossConfig):
    """Squared error of heatmaps (B, H, W, K) and PAFs to a teacher's maps of the same shapes (its
    "heatmaps", "pafs"), heatmaps weighted by 1 + w_heatmap_peak * the teacher's; sum over the map,
    mean over the batch, each term weighted as `estimator_loss` weighs the labels'.  (loss, parts)."""
    b = heatmaps.shape[0]
    t_hm, t_paf = teacher["heatmaps"], teacher["pafs"]
    l_hm = jnp.sum((1.0 + cfg.w_heatmap_peak * t_hm) * (heatmaps - t_hm) ** 2) / b
    l_paf = jnp.sum((pafs - t_paf) ** 2) / b
    return cfg.w_distill * (cfg.w_heatmap * l_hm + cfg.w_paf * l_paf), {"distill_heatmap": l_hm, "distill_paf": l_paf}


def tab_loss(outputs: dict, batch: dict, model_cfg, cfg: LossConfig):
    """Total loss over whatever parts the model has (ablations drop the missing terms).

    batch: keypoints (B, R, 3, 3), boxes (B, R, 4) xywh, mask (B, R), and "yolo" (S target arrays)
    when the model has a detector.  Returns (loss, parts dict of scalars).
    """
    loss, parts = 0.0, {}
    if "yolo" in outputs:
        gt = box_ops.xywh_to_xyxy(batch["boxes"])
        l_det, p = yolo_loss(outputs["yolo"], batch["yolo"], gt, batch["mask"], model_cfg.anchors, box_ops.STRIDES, cfg)
        loss, parts = loss + l_det, {**parts, **p}
    if "heatmaps" in outputs:
        l_est, p = estimator_loss(
            outputs["heatmaps"],
            outputs["pafs"],
            batch["keypoints"],
            batch["mask"],
            model_cfg.heatmap_stride,
            cfg,
        )
        loss, parts = loss + l_est, {**parts, **p}
        if "teacher" in batch:
            l_d, p = distill_loss(outputs["heatmaps"], outputs["pafs"], batch["teacher"], cfg)
            loss, parts = loss + l_d, {**parts, **p}
    return loss, parts
