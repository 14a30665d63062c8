"""Label statistics of a dataset in the real layout: the checks a new dataset should pass.

`check_split(coco_set)` measures, from the files alone:
- image sizes;
- the share of visible body keypoints that sit on robot-coloured pixels (red/orange/yellow: the
  labels and the pixels agree);
- the head-body-tail polyline length in pixels (robot scale, ~95 px on the real platform), and the
  robot length by TAB's rule (head->body over the rigid head's share), what `--robot-length` takes;
- for videos with track ids: ids that persist and the largest body-point jump between frames.
"""

from __future__ import annotations

import numpy as np

from fishjax.data.coco import CocoSet, DatasetError, read_image, video_frames


def robot_coloured(bgr_pixels: np.ndarray) -> np.ndarray:
    """Whether pixels look like a robot: red, pink, orange or yellow, coloured and brightly lit.

    bgr_pixels: (..., 3) uint8 -> (...,) bool.  OpenCV hue 0..180: red wraps at 0/180 (pink-red hulls
    from 150), yellow ~30.  Saturation from 30: pale yellow hulls under glare keep little colour; the
    brightness floor (150) keeps out the pool floor's dull warm patches.
    """
    import cv2

    px = np.asarray(bgr_pixels, np.uint8).reshape(-1, 1, 3)
    hsv = cv2.cvtColor(px, cv2.COLOR_BGR2HSV).reshape(-1, 3).astype(int)
    h, s, v = hsv[:, 0], hsv[:, 1], hsv[:, 2]
    ok = ((h <= 40) | (h >= 150)) & (s >= 30) & (v >= 150)
    return ok.reshape(np.shape(bgr_pixels)[:-1])


def polyline_lengths(keypoints: np.ndarray) -> np.ndarray:
    """Head-body + body-tail length: (n, 3, 3) [x, y, v] -> (n,) pixels."""
    xy = keypoints[..., :2]
    return np.linalg.norm(xy[:, 1] - xy[:, 0], axis=-1) + np.linalg.norm(xy[:, 2] - xy[:, 1], axis=-1)


def check_split(coco: CocoSet, max_images: int | None = None) -> dict:
    """Statistics of one split (see module docstring).  Reads the images (up to max_images); one
    that cannot be decoded after all is listed in "unreadable" [[record, reason]] and left out."""
    sizes, on_colour, n_body, lengths, heads = set(), 0, 0, [], []
    samples = coco.samples[:max_images] if max_images else coco.samples
    unreadable, read = [], []
    for s in samples:
        try:
            img = read_image(s)
        except DatasetError as e:
            unreadable.append([e.record, e.reason])
            continue
        read.append(s)
        sizes.add((img.shape[1], img.shape[0]))
        if len(s.keypoints) == 0:
            continue
        body = s.keypoints[:, 1]
        vis = body[:, 2] > 0
        xy = np.round(body[vis, :2]).astype(int)
        inside = (xy[:, 0] >= 0) & (xy[:, 0] < img.shape[1]) & (xy[:, 1] >= 0) & (xy[:, 1] < img.shape[0])
        xy = xy[inside]
        if len(xy):
            on_colour += int(robot_coloured(img[xy[:, 1], xy[:, 0]]).sum())
            n_body += len(xy)
        all_vis = (s.keypoints[:, :, 2] > 0).all(axis=1)
        lengths.extend(polyline_lengths(s.keypoints[all_vis]).tolist())
        heads.append(s.keypoints[(s.keypoints[:, 0, 2] > 0) & (s.keypoints[:, 1, 2] > 0)])
    samples = read
    report = {
        "images": len(samples),
        "unreadable": unreadable,
        "robots": int(sum(len(s.keypoints) for s in samples)),
        "sizes": sorted(sizes),
        "body_on_robot_colour": on_colour / max(n_body, 1),
        "visible_body_points": n_body,
        "median_length_px": float(np.median(lengths)) if lengths else float("nan"),
        "robot_length_px": _robot_length(heads),
    }
    if any((s.track_ids >= 0).any() for s in samples):
        report.update(track_report(samples))
    return report


def _robot_length(keypoints: list) -> float:
    """The robot length by TAB's rule (median head->body over the rigid head's share): what
    `--robot-length` takes and what training measures; nan without a robot whose head and body show."""
    from fishjax.ops.grouping import fit_robot_length

    kp = np.concatenate(keypoints) if keypoints else np.zeros((0, 3, 3))
    if not len(kp):
        return float("nan")
    return fit_robot_length(kp[..., :2], kp[..., 2] > 0)


def track_report(samples) -> dict:
    """Identity statistics over consecutive frames of each video: persistence and body jumps (px)."""
    frames = video_frames(samples)
    last, max_jump, n_ids, births = {}, 0.0, set(), 0
    prev_video, prev_index = None, None
    for s in frames:
        if s.video != prev_video:
            last = {}
        consecutive = (
            s.video == prev_video
            and s.frame_index is not None
            and prev_index is not None
            and s.frame_index == prev_index + 1
        )
        seen = {}
        for tid, kp in zip(s.track_ids.tolist(), s.keypoints):
            n_ids.add((s.video, tid))
            seen[tid] = kp[1, :2]
            if tid in last and consecutive:
                max_jump = max(max_jump, float(np.linalg.norm(kp[1, :2] - last[tid])))
            elif consecutive:
                births += 1  # an id that was not in the previous frame
        last = seen
        prev_video, prev_index = s.video, s.frame_index
    return {"track_ids": len(n_ids), "track_births_after_first_frame": births, "max_body_jump_px": max_jump}


def check_dataset(root, max_images: int | None = None) -> dict:
    """Load every split present under a dataset root (skipping bad images) and measure each.

    Returns {split: {"summary": str, "skipped": [(record, reason)], **Skips.counts(), **check_split(...)}},
    or {split: {"error": str}} for a split whose file cannot be used at all (not JSON, bad
    categories, ...): every split is reported, whatever another one holds.
    Raises DatasetError when no split is found.
    """
    from fishjax.data.coco import SPLITS, find_split, load_coco

    out = {}
    for name in SPLITS:
        try:
            path = find_split(root, name)
        except DatasetError:
            continue
        try:
            coco = load_coco(path, on_error="skip")
        except DatasetError as e:
            out[name] = {"error": str(e), "images": 0}
            continue
        out[name] = {
            "summary": coco.summary(),
            "skipped": [list(map(str, s)) for s in coco.skipped],
            **coco.skips.counts(),
            **check_split(coco, max_images),
        }
    if not out:
        find_split(root, "trainImages")  # raises with what was looked for and what exists
    return out


def unusable_splits(report: dict) -> list[str]:
    """The splits of a `check_dataset` report with no usable image (a file refused, or every
    image skipped): what makes `fishjax check` exit 1."""
    return [name for name, r in report.items() if "error" in r or r["images"] == 0]


def format_check(report: dict, limit: int = 10) -> str:
    """The text `fishjax check` prints: per split its load summary, the first `limit` skipped
    records with why, and the label statistics."""
    lines = []
    for name, r in report.items():
        if "error" in r:
            lines.append(f"{name}: cannot be used: {r['error']}")
            continue
        lines.append(f"{name}: {r['summary']}")
        for record, reason in [*r["skipped"], *r["unreadable"]][:limit]:
            lines.append(f"    skipped {record}: {reason}")
        line = (
            f"    {r['images']} images read, {r['robots']} robots; sizes {r['sizes']}; body points on robot colour "
            f"{100 * r['body_on_robot_colour']:.1f} % of {r['visible_body_points']}; "
            f"median head-body-tail {r['median_length_px']:.1f} px; robot length {r['robot_length_px']:.1f} px "
            f"(for --robot-length)"
        )
        if "track_ids" in r:
            line += f"; {r['track_ids']} track ids, largest body jump {r['max_body_jump_px']:.1f} px"
        lines.append(line)
    return "\n".join(lines)
