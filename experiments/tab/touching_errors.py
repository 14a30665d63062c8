"""Where TAB's touching-frame AP goes: each label matched to the predicted robot whose body point is
nearest (within 8 px), and every visible head and tail more than 4 px off put in one category; the
parts with no heatmap peak of their kind within 4 px, in the network's heatmaps and in the targets
(so parsing apart); the error of the parts near another robot (within 14 px of its labelled midline)
against the rest, parsed from the network's heatmaps and from the targets; then the upper bound of rescoring (each prediction's score set to its true OKS).

    python experiments/tab/touching_errors.py [--weights W] [--data data/synth_tab] [--flip]

Printed on the validation stills (seed 100; 394 robots in 78 touching frames), for stage 5 at 448x288
(experiments/tab/bundled.py's stages): 8 robots missed, 41 heads > 4 px off (25 within 8 px), 19
tails; no peak within 4 px, network / target heatmaps: heads 14.8 % / 1.1 % (0.5 % / 0 in frames
without contact), bodies 4.1 % / 0, tails 4.7 % / 0; oracle rescoring: touching AP 0.854 -> 0.869;
keypoints 2-8 px off moved to 2 px: 0.908, to 1 px (1-8 px off): 0.930.  For stage 11: heads without
a peak 9.5 %; parts near another robot off by a median 2.62 / 1.71 / 2.58 px (head / body / tail;
61 / 36 / 70 % > 2 px), the rest 0.51 / 0.73 / 0.50 px; parsed from the targets, 0.00 px for both;
touching AP 0.898, oracle 0.908, 2-8 px moved to 2 px 0.937.  ~1 min here.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from evaluate import touching_images  # noqa: E402

OFF_PX, MATCH_PX, NEAR_PX = 4.0, 8.0, 8.0
CONTACT_PX = 14.0  # native px: a part this close to another robot's labelled midline is "near" it


def matched(pred, g):
    """The prediction of pred (P, 3, 3) whose body point is nearest label g's (3, 3), or None when
    there is none within MATCH_PX."""
    d = np.linalg.norm(pred[:, 1, :2] - g[1, :2], axis=1) if len(pred) else np.zeros(0)
    return pred[int(np.argmin(d))] if len(d) and d.min() <= MATCH_PX else None


def categories(samples, robots_per_image) -> Counter:
    """Counts of missed robots and of head / tail errors by kind, over the given samples."""
    out = Counter()
    for s, robots in zip(samples, robots_per_image):
        out["robots"] += len(s.keypoints)
        pred = np.array([r["keypoints"] for r in robots]).reshape(-1, 3, 3)
        for g in s.keypoints:
            p = matched(pred, g)
            if p is None:
                out["robot missed"] += 1
                continue
            for k, name in ((0, "head"), (2, "tail")):
                e = float(np.linalg.norm(p[k, :2] - g[k, :2]))
                if g[k, 2] == 0 or e <= OFF_PX:
                    continue
                if np.allclose(p[k, :2], p[1, :2]) and p[k, 2] == 0:
                    kind = "missing (reported at the body)"
                elif any(
                    np.linalg.norm(p[k, :2] - h[k, :2]) <= OFF_PX for h in s.keypoints if h is not g and h[k, 2] > 0
                ):
                    kind = "on another robot's part"
                else:
                    kind = f"within {NEAR_PX:.0f} px" if e <= NEAR_PX else "further off"
                out[f"{name}: {kind}"] += 1
    return out


def best_label(p, sample):
    """(label (3, 3), OKS) of the visible label of the image that prediction p (3, 3) matches best
    by the protocol's `eval.pose.oks`; (None, 0.0) when the image has none."""
    from fishjax.eval.pose import oks

    scored = [(g, oks(p, g, area)) for g, area in zip(sample.keypoints, sample.areas) if (g[:, 2] > 0).any()]
    return max(scored, key=lambda gs: gs[1], default=(None, 0.0))


def best_oks(result, sample) -> float:
    """The prediction's highest OKS with a label of its image."""
    return best_label(np.asarray(result["keypoints"], float).reshape(3, 3), sample)[1]


def forward_all(predictor, images) -> list:
    """[(network outputs of a batch of one, Letterbox)] per native image."""
    out = []
    for img in images:
        net, lb = predictor.preprocess(img)
        out.append((predictor.forward(net[None]), lb))
    return out


def peak_misses(predictor, samples, forwards) -> dict:
    """Fraction of visible labelled parts with no heatmap peak of their kind within OFF_PX native px,
    for the network's heatmaps and for the target heatmaps training regresses to (same peak finder).

    Returns {("network" | "target", part): fraction}.  Parsing plays no part: this is the heatmaps.
    """
    from fishjax.ops import heatmaps as hm_ops

    mc, pc = predictor.model_cfg, predictor.parse_cfg
    far = {(src, k): [] for src in ("network", "target") for k in range(3)}
    for s, (outputs, lb) in zip(samples, forwards):
        maps = {"network": outputs, "target": target_outputs(predictor, outputs, s, lb)}
        g = np.asarray(s.keypoints, float)
        for src, o in maps.items():
            m = o["heatmaps"][0]
            for k in range(3):
                peaks = hm_ops.find_peaks(m[..., k], pc.peak_threshold, 1, mc.heatmap_stride)
                xy = lb.to_native(peaks[:, :2]) if len(peaks) else np.zeros((0, 2))
                for r in g[g[:, k, 2] > 0]:
                    far[src, k].append(not len(xy) or np.linalg.norm(xy - r[k, :2], axis=1).min() > OFF_PX)
    return {(src, ("head", "body", "tail")[k]): float(np.mean(v)) for (src, k), v in far.items()}


def target_outputs(predictor, outputs, sample, lb) -> dict:
    """outputs with the heatmaps and PAFs replaced by the targets training regresses to (boxes kept)."""
    from fishjax.ops import heatmaps as hm_ops
    from fishjax.tab.loss import LossConfig

    lc, stride = LossConfig(), predictor.model_cfg.heatmap_stride
    g = np.asarray(sample.keypoints, float).copy()
    g[..., :2] = lb.to_net(g[..., :2])
    mask, hw = np.ones((1, len(g)), bool), outputs["heatmaps"].shape[1:3]
    return dict(
        outputs,
        heatmaps=hm_ops.keypoint_heatmaps(g[None], mask, hw, stride, lc.heatmap_sigma_px),
        pafs=hm_ops.paf_targets(g[None], mask, hw, stride, lc.paf_width_px),
    )


def part_errors(samples, robots_per_image) -> np.ndarray:
    """(N, 3) rows [near another robot (0/1), part (0 head, 1 body, 2 tail), error native px] of every
    visible labelled part of a robot matched by its body point (within MATCH_PX)."""
    from fishjax.ops import heatmaps as hm_ops

    rows = []
    for s, robots in zip(samples, robots_per_image):
        pred = np.array([r["keypoints"] for r in robots]).reshape(-1, 3, 3)
        g = np.asarray(s.keypoints, float)
        near = np.asarray(hm_ops.near_other_robots(g[None], np.ones((1, len(g)), bool), CONTACT_PX))[0]
        for gi, ni in zip(g, near):
            p = matched(pred, gi)
            if p is None:
                continue
            rows += [(float(ni[k]), k, float(np.linalg.norm(p[k, :2] - gi[k, :2]))) for k in range(3) if gi[k, 2] > 0]
    return np.array(rows, float).reshape(-1, 3)


def moved_closer(result, sample, cap: float, within: float) -> dict:
    """The prediction with each keypoint that is cap..within px from the label it matches best
    (by OKS) moved along the error to cap px from it: what better precision would give (near an
    upper bound: COCO's greedy matching by score may pair the prediction with another label)."""
    p = np.asarray(result["keypoints"], float).reshape(3, 3).copy()
    g, _ = best_label(p, sample)
    if g is not None:
        for k in range(3):
            d = g[k, :2] - p[k, :2]
            e = float(np.linalg.norm(d))
            if g[k, 2] > 0 and cap < e <= within:
                p[k, :2] = g[k, :2] - d / e * cap
    return dict(result, keypoints=p.reshape(-1).tolist())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", default=None)
    ap.add_argument("--data", default="data/synth_tab")
    ap.add_argument("--flip", action="store_true", help="flip averaging (fishjax predict --flip)")
    args = ap.parse_args()
    from fishjax.data import load_split
    from fishjax.eval import evaluate_pose
    from fishjax.tab.predict import Predictor, to_coco_results

    coco = load_split(args.data, "testImages")
    touch = touching_images(coco)
    predictor = Predictor.from_file(args.weights, flip=args.flip)
    samples = [s for s in coco.samples if s.image_id in touch]
    forwards = forward_all(predictor, [cv2.imread(str(s.path)) for s in samples])  # one pass for both uses
    robots = [predictor.parse(outputs, 0, lb) for outputs, lb in forwards]
    print(f"{len(samples)} touching frames")
    apart = [s for s in coco.samples if s.image_id not in touch]
    misses = {
        "touching": peak_misses(predictor, samples, forwards),
        "apart": peak_misses(predictor, apart, forward_all(predictor, [cv2.imread(str(s.path)) for s in apart])),
    }
    for frames, m in misses.items():
        print(
            f"{frames} frames, parts with no peak within {OFF_PX:.0f} px, network / target heatmaps: "
            + ", ".join(
                f"{part} {m['network', part]:.3f} / {m['target', part]:.3f}" for part in ("head", "body", "tail")
            )
        )
    for k, v in sorted(categories(samples, robots).items()):
        print(f"{v:5d}  {k}")
    from_targets = [
        predictor.parse(target_outputs(predictor, o, s, lb), 0, lb) for s, (o, lb) in zip(samples, forwards)
    ]
    print(
        f"touching frames, error of the parts within {CONTACT_PX:.0f} px of another robot / the rest (native px, "
        "median and share > 2 px; parsed from the network's heatmaps, then from the targets):"
    )
    for src, rs in (("network", robots), ("target", from_targets)):
        e = part_errors(samples, rs)
        for k, part in enumerate(("head", "body", "tail")):
            near, rest = e[(e[:, 1] == k) & (e[:, 0] == 1), 2], e[(e[:, 1] == k) & (e[:, 0] == 0), 2]
            print(
                f"  {src:7s} {part}: near {np.median(near):.2f} px, {np.mean(near > 2):.3f} (n {len(near)}); "
                f"rest {np.median(rest):.2f} px, {np.mean(rest > 2):.3f} (n {len(rest)})"
            )
    results = [r for s, rs in zip(samples, robots) for r in to_coco_results(s.image_id, rs)]
    by_id = {s.image_id: s for s in samples}
    oracle = [dict(r, score=best_oks(r, by_id[r["image_id"]])) for r in results]
    ap_now = evaluate_pose(coco, results, image_ids=touch)["AP"]
    ap_oracle = evaluate_pose(coco, oracle, image_ids=touch)["AP"]
    print(f"touching AP {ap_now:.4f}; with every score its true OKS {ap_oracle:.4f}")
    for cap, within in ((2, 8), (1, 8), (2, 4)):
        closer = [moved_closer(r, by_id[r["image_id"]], cap, within) for r in results]
        ap = evaluate_pose(coco, closer, image_ids=touch)["AP"]
        print(f"touching AP with keypoints {cap}-{within} px off moved to {cap} px: {ap:.4f}")


if __name__ == "__main__":
    main()
