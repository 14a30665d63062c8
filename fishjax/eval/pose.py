"""Pose evaluation exactly as DESIGN.md's "Evaluation protocol" says.

- OKS AP with pycocotools ``COCOeval(iouType="keypoints")``, ``kpt_oks_sigmas = [0.063] * 3`` and GT
  ``area`` = the robot's silhouette area, or 0.10 * L^2 when the file has none (the rule of
  :func:`fishjax.data.load_coco`, whose areas are used as they are). OKS of one prediction against one
  robot is ``mean_k exp(-d_k^2 / (2 * area * (2 * sigma)^2))`` over the robot's visible (v > 0)
  keypoints, so a robot of area 1000 px^2 is scored with a standard deviation of
  ``sqrt(1000) * 2 * 0.063 = 3.98 px``: 1 px of error gives OKS 0.969, 2 px 0.882, 4.7 px 0.5.
- PCK at 2 / 5 / 10 px and per-keypoint RMSE (px) over matched robots (see :func:`match_image`).

pycocotools settings (``_cocoeval``): one area range, "all" = [0, 1e10] px^2 (the robots, 800-1300 px^2,
straddle COCO's small/medium border at 32^2, and COCO's keypoint preset has no "small" range at all, so
per-size ranges would drop or split them), ``maxDets = [20]`` (up to 7 robots per image; COCO's keypoint
default, kept explicit) and the standard OKS thresholds 0.50:0.05:0.95 and 101 recall points. AP, AP50
and AP75 are read from ``COCOeval.eval["precision"]`` rather than from ``summarize()``, whose fixed
table assumes COCO's three area ranges. Both COCO objects are built in memory: image ids are mapped to
1..N in the GT file's order (pycocotools sorts ``np.unique`` of the ids, which turns a mix of int and
str ids into strings and then loses the int ones), and ``loadRes`` is not used (it crashes on an empty
list, mutates its input and switches to box evaluation when the first result has a ``bbox``).

Importing this module is cheap: pycocotools and scipy are imported when an evaluation runs.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
from collections import Counter
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fishjax.data.coco import KEYPOINT_NAMES, CocoSet, load_coco

__all__ = [
    "SIGMA",
    "PCK_PX",
    "MAX_DETS",
    "MATCH_PX",
    "evaluate_pose",
    "format_report",
    "load_predictions",
    "match_image",
    "oks",
]

SIGMA = 0.063  # DESIGN.md: kpt_oks_sigmas = [0.063] * 3 (head, body, tail)
PCK_PX = (2, 5, 10)
MAX_DETS = 20  # predictions per image scored, highest score first (AP and PCK alike)
AREA_ALL = (0.0, 1e5**2)  # COCO's "all" range, px^2
# A prediction further than this (mean over the robot's visible keypoints) from a robot is not of that
# robot: about half a robot's length (95-100 px, DESIGN.md). Neighbours touching side by side are
# ~20 px apart, well inside it; the assignment, not the gate, keeps them apart.
MATCH_PX = 50.0


# ----------------------------------------------------------------------------------------------
# Parameter-free helpers


def _sigmas(sigmas: float | Sequence[float]) -> np.ndarray:
    s = np.asarray(sigmas, np.float64)
    s = np.full(3, s) if s.ndim == 0 else s
    if s.shape != (3,) or not np.all(np.isfinite(s) & (s > 0)):
        raise ValueError(f"sigmas must be positive numbers (one, or one per head/body/tail), got {sigmas!r}")
    return s


def oks(pred_xy: np.ndarray, gt_kps: np.ndarray, area: float, sigmas: float | Sequence[float] = SIGMA) -> float:
    """OKS of one prediction against one robot, pycocotools' formula (visible GT keypoints only).

    Args:
      pred_xy: (3, 2+) predicted [x, y, ...] per head/body/tail, px.
      gt_kps: (3, 3) GT [x, y, v], px.
      area: GT area, px^2.
    Returns:
      OKS in [0, 1]; nan when the robot has no visible keypoint.
    """
    pred_xy = np.asarray(pred_xy, np.float64)[:, :2]
    gt_kps = np.asarray(gt_kps, np.float64)
    vis = gt_kps[:, 2] > 0
    if not vis.any():
        return float("nan")
    var = (2 * _sigmas(sigmas)) ** 2
    e = np.sum((pred_xy - gt_kps[:, :2]) ** 2, axis=-1) / var / (area + np.spacing(1)) / 2
    return float(np.mean(np.exp(-e[vis])))


def match_image(pred_xy: np.ndarray, gt_kps: np.ndarray, match_px: float = MATCH_PX) -> tuple[np.ndarray, np.ndarray]:
    """One image's predictions assigned to its robots for PCK and RMSE.

    Hungarian assignment (``scipy.optimize.linear_sum_assignment``) on the mean distance over each
    robot's visible keypoints; pairs further apart than ``match_px`` are not matched (and the
    assignment first maximises the number of pairs within it). Robots without a visible keypoint
    take part in nothing.

    Args:
      pred_xy: (m, 3, 2+) predicted keypoints, px.
      gt_kps: (n, 3, 3) GT [x, y, v], px.
    Returns:
      (gt_index, pred_index) int arrays of the matched pairs, shape (k,) each.
    """
    pred_xy = np.asarray(pred_xy, np.float64)[..., :2].reshape(-1, 3, 2)
    gt_kps = np.asarray(gt_kps, np.float64).reshape(-1, 3, 3)
    vis = gt_kps[..., 2] > 0  # (n, 3)
    empty = np.zeros(0, np.int64)
    if len(pred_xy) == 0 or not vis.any():
        return empty, empty
    from scipy.optimize import linear_sum_assignment  # lazy: keeps importing fishjax.eval cheap

    d = np.linalg.norm(gt_kps[:, None, :, :2] - pred_xy[None, :, :, :2], axis=-1)  # (n, m, 3) px
    n_vis = vis.sum(-1)  # (n,)
    cost = np.where(vis[:, None], d, 0.0).sum(-1) / np.maximum(n_vis, 1)[:, None]  # (n, m) mean px
    ok = (cost <= match_px) & (n_vis > 0)[:, None]
    # One more pair within the gate gains more than the in-gate pairs (<= match_px each) can lose.
    big = match_px * (min(cost.shape) + 1) + 1.0
    gi, pi = linear_sum_assignment(np.where(ok, cost, big))
    keep = ok[gi, pi]
    return gi[keep].astype(np.int64), pi[keep].astype(np.int64)


# ----------------------------------------------------------------------------------------------
# Predictions


def _bad(source: str, index: int, record: Any, reason: str) -> ValueError:
    iid = record.get("image_id") if isinstance(record, dict) else None
    return ValueError(f"{source}: prediction #{index} (image_id={iid!r}): {reason}")


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def load_predictions(pred: str | Path | Iterable[dict]) -> tuple[list, str]:
    """The raw prediction records and the name to use in messages.

    Args:
      pred: a COCO keypoint results json (a list of records, or an object with an ``annotations``
        list), or the records themselves.
    Returns:
      (records, source), source = the file's path or ``"<predictions>"``.
    Raises:
      ValueError: naming the file when it is missing, not JSON or not a list.
    """
    if isinstance(pred, (str, Path)):
        path = Path(pred).expanduser().resolve()
        source = str(path)
        if not path.is_file():
            raise ValueError(f"{source}: " + ("is a folder, not a file" if path.is_dir() else "missing file"))
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except json.JSONDecodeError as e:
            raise ValueError(f"{source}: invalid JSON: {e.msg} at line {e.lineno} column {e.colno}") from None
        except UnicodeDecodeError as e:
            raise ValueError(f"{source}: invalid JSON: not UTF-8 text ({e.reason})") from None
        if isinstance(data, dict) and isinstance(data.get("annotations"), list):
            data = data["annotations"]
        if not isinstance(data, list):
            raise ValueError(
                f"{source}: top level is a {type(data).__name__}, expected a list of COCO keypoint "
                "results [{image_id, category_id, keypoints: [x, y, score] * 3, score}]"
            )
        return data, source
    if isinstance(pred, dict):
        raise ValueError("<predictions>: got one dict, expected a list of COCO keypoint results")
    return list(pred), "<predictions>"


def _check_prediction(source: str, i: int, rec: Any, cat_ids: set) -> tuple[Any, np.ndarray, float]:
    """(image_id as given, (3, 3) keypoints, score) of one result record, or a ValueError."""
    if not isinstance(rec, dict):
        raise _bad(source, i, rec, f"expected an object, got {type(rec).__name__}")
    for k in ("image_id", "keypoints", "score"):
        if k not in rec:
            raise _bad(source, i, rec, f"no {k!r}")
    kps = rec["keypoints"]
    if not isinstance(kps, (list, tuple)) or len(kps) != 9:
        n = len(kps) if isinstance(kps, (list, tuple)) else type(kps).__name__
        raise _bad(source, i, rec, f"keypoints must be 9 numbers [x, y, score] * 3 (head, body, tail), got {n}")
    if not all(_is_number(v) for v in kps):
        raise _bad(source, i, rec, f"non-numeric keypoint value in {list(kps)!r}")
    kps = np.asarray(kps, np.float64).reshape(3, 3)
    if not np.all(np.isfinite(kps)):
        raise _bad(source, i, rec, f"NaN or inf in keypoints {kps.ravel().tolist()}")
    score = rec["score"]
    if not _is_number(score) or not math.isfinite(score):
        raise _bad(source, i, rec, f"score {score!r} is not a finite number")
    if "category_id" in rec and rec["category_id"] not in cat_ids:
        cats = sorted(cat_ids, key=str)
        raise _bad(source, i, rec, f"category_id {rec['category_id']!r} is not a GT category {cats}")
    iid = rec["image_id"]
    if not isinstance(iid, (str, int)) or isinstance(iid, bool):
        raise _bad(source, i, rec, f"image_id {iid!r} is neither a string nor an integer")
    return iid, kps, float(score)


# ----------------------------------------------------------------------------------------------
# Evaluation


def _cocoeval(gt_anns: list, dt_anns: list, img_ids: list, sigmas: np.ndarray, verbose: bool):
    """Accumulated ``COCOeval`` over images ``img_ids`` (ints), one category (id 1)."""
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    images = [{"id": i} for i in img_ids]
    cats = [{"id": 1, "name": "fish", "keypoints": list(KEYPOINT_NAMES), "skeleton": [[1, 2], [2, 3]]}]
    out = None if verbose else io.StringIO()
    with contextlib.redirect_stdout(out) if out is not None else contextlib.nullcontext():
        coco_gt, coco_dt = COCO(), COCO()
        coco_gt.dataset = {"images": images, "annotations": gt_anns, "categories": cats}
        coco_dt.dataset = {"images": images, "annotations": dt_anns, "categories": cats}
        coco_gt.createIndex()
        coco_dt.createIndex()
        ev = COCOeval(coco_gt, coco_dt, iouType="keypoints")
        ev.params.kpt_oks_sigmas = sigmas
        ev.params.imgIds = list(img_ids)
        ev.params.catIds = [1]
        ev.params.maxDets = [MAX_DETS]
        ev.params.areaRng = [list(AREA_ALL)]
        ev.params.areaRngLbl = ["all"]
        ev.evaluate()
        ev.accumulate()
    return ev


def _ap(precision: np.ndarray, t: slice | int) -> float | None:
    """Mean precision over OKS thresholds ``t`` (pycocotools' summarize for area "all")."""
    p = precision[t, :, 0, 0, -1]  # (T, R) or (R,)
    p = p[p > -1]
    return float(np.mean(p)) if p.size else None


def _file_name_index(coco: CocoSet) -> dict:
    """{file stem: sample index} of the GT images whose stems are unique (what `fishjax predict
    FOLDER` uses as image_id)."""
    stems = [Path(s.file_name.replace("\\", "/")).stem for s in coco.samples]
    counts = Counter(stems)
    return {k: j for j, k in enumerate(stems) if counts[k] == 1}


def evaluate_pose(
    gt: str | Path | CocoSet,
    pred: str | Path | Iterable[dict],
    *,
    sigmas: float | Sequence[float] = SIGMA,
    image_ids: Iterable[str | int] | None = None,
    image_dir: str | Path | None = None,
    match_px: float = MATCH_PX,
    verbose: bool = False,
) -> dict:
    """Score keypoint predictions against a COCO keypoint file (DESIGN.md, "Evaluation protocol").

    Args:
      gt: the GT json (loaded with :func:`fishjax.data.load_coco`, so its image files must be there,
        see ``image_dir``), or an already loaded :class:`CocoSet`. GT areas are the loader's: the
        file's silhouette ``area`` when > 0 (and not just the box's w*h), else 0.10 * L^2.
      pred: COCO keypoint results ``[{image_id, category_id: 1, keypoints: [x, y, score] * 3, score,
        (bbox)}]``, as a json path or as the records. ``image_id`` as in the GT file (an int id also
        matches the GT's string of it and vice versa, as in the loader); the per-keypoint scores and
        any ``bbox`` are not used (OKS uses coordinates only). An empty list is valid: AP = PCK = 0.
      sigmas: OKS sigma, one for all keypoints or one per head/body/tail.
      image_ids: score only these GT images (e.g. frames with touching robots); predictions on other
        images are left out. Default: all images of the GT file.
      image_dir: the GT's image folder, passed to ``load_coco`` (default: beside the json).
      match_px: PCK/RMSE matching gate, mean px over a robot's visible keypoints (:func:`match_image`).
      verbose: let pycocotools print its progress.
    Returns:
      dict with AP (OKS 0.50:0.95), AP50, AP75, PCK2, PCK5, PCK10 (share of visible GT keypoints
      with a matched prediction within 2 / 5 / 10 px), rmse_head, rmse_body, rmse_tail (px, over
      matched robots whose keypoint is visible), n_images, n_gt (robots), n_pred (predictions on the
      scored images), n_matched (matched robots), n_visible (visible GT keypoints) and the settings
      (sigmas, max_dets, match_px, gt, pred), and matched_by: "image_id", or "file_name" when the
      predictions' ids are not the GT's but each is the stem of a GT file name (as `fishjax predict
      FOLDER` writes them), unambiguously. A value with nothing to average is None: AP when no
      scored robot has a visible keypoint, PCK likewise, RMSE when no robot is matched.
    Raises:
      ValueError (``fishjax.data.DatasetError`` for the GT file): naming the file and the problem:
      a prediction on an image not in the GT, keypoints not 9 finite numbers, NaN score, ...
    """
    sig = _sigmas(sigmas)
    coco = gt if isinstance(gt, CocoSet) else load_coco(gt, image_dir, check_images=False)
    gt_source = str(coco.json_path)
    records, source = load_predictions(pred)
    cat_ids = {c.get("id") for c in coco.categories if isinstance(c, dict)}

    # Image ids as in the file -> 1..N; a str/int mismatch is forgiven the way the loader forgives it.
    index = {s.image_id: i for i, s in enumerate(coco.samples)}
    by_str = {str(k): v for k, v in index.items()}

    def lookup(iid) -> int | None:
        return index.get(iid, by_str.get(str(iid)))

    checked = [_check_prediction(source, i, rec, cat_ids) for i, rec in enumerate(records)]
    by_name = _file_name_index(coco)
    match_by = "image_id"
    if any(lookup(iid) is None for iid, _, _ in checked) and all(str(iid) in by_name for iid, _, _ in checked):
        # `fishjax predict FOLDER` names its images by file stem, the json numbers them: the same images
        match_by = "file_name"
        lookup = by_name.get  # noqa: F811

    if image_ids is None:
        chosen = list(range(len(coco.samples)))
    else:
        chosen = []
        for iid in image_ids:
            j = lookup(iid) if isinstance(iid, (str, int)) and not isinstance(iid, bool) else None
            if j is None:
                raise ValueError(f"{gt_source}: image_ids: no image with id {iid!r} in the GT file")
            chosen.append(j)
        chosen = sorted(set(chosen))
    scored = set(chosen)

    preds: dict[int, list[tuple[float, np.ndarray]]] = {j: [] for j in chosen}
    for i, (rec, (iid, kps, score)) in enumerate(zip(records, checked)):
        j = lookup(str(iid)) if match_by == "file_name" else lookup(iid)
        if j is None:
            some = ", ".join(repr(s.image_id) for s in coco.samples[:3])
            raise _bad(
                source,
                i,
                rec,
                f"image_id {iid!r} is not in the GT file {gt_source} ({len(coco.samples)} images, ids like {some}), "
                "nor the stem of one of its file names",
            )
        if j in scored:
            preds[j].append((score, kps))

    gt_anns, dt_anns = [], []
    n_vis = 0
    hits = np.zeros(len(PCK_PX), np.int64)
    sq_sum, sq_n = np.zeros(3), np.zeros(3, np.int64)  # per head/body/tail
    n_matched = 0
    for j in chosen:
        s = coco.samples[j]
        kps_gt = s.keypoints.astype(np.float64)  # (n, 3, 3) px
        for r in range(s.num_robots):
            n_kp = int(np.count_nonzero(kps_gt[r, :, 2] > 0))  # 0: COCOeval ignores the robot
            x, y, w, h = (float(v) for v in s.boxes[r])
            gt_anns.append(
                {
                    "id": len(gt_anns) + 1,
                    "image_id": j + 1,
                    "category_id": 1,
                    "iscrowd": 0,
                    "keypoints": kps_gt[r].ravel().tolist(),
                    "num_keypoints": n_kp,
                    "area": float(s.areas[r]),
                    "bbox": [x, y, w, h],
                }
            )
        # Highest score first, at most MAX_DETS: the predictions COCOeval scores.
        ranked = sorted(preds[j], key=lambda p: -p[0])[:MAX_DETS]
        for score, kps in ranked:
            xy = kps[:, :2]
            ext = xy.max(0) - xy.min(0)
            dt_anns.append(
                {
                    "id": len(dt_anns) + 1,
                    "image_id": j + 1,
                    "category_id": 1,
                    "score": score,
                    "keypoints": kps.ravel().tolist(),
                    "area": float(ext[0] * ext[1]),
                }
            )
        pred_xy = np.array([k[:, :2] for _, k in ranked], np.float64).reshape(-1, 3, 2)
        vis = kps_gt[..., 2] > 0  # (n, 3)
        n_vis += int(vis.sum())
        gi, pi = match_image(pred_xy, kps_gt, match_px)
        n_matched += len(gi)
        d = np.linalg.norm(pred_xy[pi] - kps_gt[gi, :, :2], axis=-1)  # (k, 3) px
        v = vis[gi]
        hits += np.array([np.count_nonzero(v & (d <= t)) for t in PCK_PX])
        sq_sum += np.where(v, d**2, 0.0).sum(0)
        sq_n += v.sum(0)

    n_pred = sum(len(p) for p in preds.values())
    ap = {"AP": None, "AP50": None, "AP75": None}
    if any(a["num_keypoints"] > 0 for a in gt_anns):
        ev = _cocoeval(gt_anns, dt_anns, [j + 1 for j in chosen], sig, verbose)
        precision = ev.eval["precision"]
        thr = ev.params.iouThrs
        ap = {
            "AP": _ap(precision, slice(None)),
            "AP50": _ap(precision, int(np.argmin(np.abs(thr - 0.5)))),
            "AP75": _ap(precision, int(np.argmin(np.abs(thr - 0.75)))),
        }
    out = dict(ap)
    for t, h in zip(PCK_PX, hits):
        out[f"PCK{t}"] = float(h / n_vis) if n_vis else None
    for k, name in enumerate(KEYPOINT_NAMES):
        out[f"rmse_{name}"] = float(math.sqrt(sq_sum[k] / sq_n[k])) if sq_n[k] else None
    out.update(
        n_images=len(chosen),
        n_gt=len(gt_anns),
        n_pred=n_pred,
        n_matched=n_matched,
        n_visible=n_vis,
        sigmas=sig.tolist(),
        max_dets=MAX_DETS,
        match_px=float(match_px),
        gt=gt_source,
        pred=source,
        matched_by=match_by,
    )
    return out


def format_report(result: dict) -> str:
    """A few lines for people from :func:`evaluate_pose`'s dict."""

    def f(x, spec=".3f"):
        return "n/a" if x is None else format(x, spec)

    sig = result.get("sigmas", [SIGMA] * 3)
    sig_text = f"{sig[0]:g}" if len(set(sig)) == 1 else "/".join(f"{s:g}" for s in sig)
    lines = [
        f"pose: {result['n_images']} images, {result['n_gt']} GT robots, {result['n_pred']} predictions"
        + ("  (no predictions: AP = 0)" if result["n_pred"] == 0 and result["n_gt"] else "")
        + ("  (matched by file name: the ids differ)" if result.get("matched_by") == "file_name" else ""),
        f"  OKS AP {f(result['AP'])}   AP50 {f(result['AP50'])}   AP75 {f(result['AP75'])}"
        f"   (sigma {sig_text}, area range all, maxDets {result.get('max_dets', MAX_DETS)})",
        "  PCK "
        + "   ".join(f"@{t}px {f(result[f'PCK{t}'])}" for t in PCK_PX)
        + f"   ({result.get('n_visible', '?')} visible GT keypoints, {result.get('n_matched', '?')} robots matched)",
        "  RMSE px " + "   ".join(f"{n} {f(result[f'rmse_{n}'], '.2f')}" for n in KEYPOINT_NAMES),
    ]
    return "\n".join(lines)
