"""`fishjax eval track`: CLEAR-MOT and identity metrics of point tracks (DESIGN.md evaluation protocol).

Ground truth: a COCO video json with `track_id` per annotation (synthetic sets have them); a GT
robot counts in a frame when its body point is labelled.  Hypotheses: tracks.csv rows.  Frames
are matched by file name (by frame position when the csv's names are not the json's).  The
matching is py-motmetrics' on the body point with a 20 px radius (squared distances, max_d2 =
400).  Reported: MOTA, MOTP (px), IDF1, ID switches, misses, false positives, precision / recall,
per-keypoint RMSE and median error (px) over matched pairs (labelled parts only), and the share of frames served
by the ROI path (from `<stem>.summary.json`, when `fishjax track` wrote one).

Heading (`heading_swaps`): a matched row is swapped when its head is nearer the true tail than the
true head (both labelled).  Reported: swapped rows, their share, the longest run of consecutive
swapped frames of one track, and the swapped rows after a track's first second (25 frames), when
a flip has had the time to be seen and undone.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

KEYPOINTS = ("head", "body", "tail")


def read_tracks(path) -> list[dict]:
    """tracks.csv -> [{"frame", "file_name", "track_id", "kps" (3, 2), "score"}]."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no tracks file at {path}")
    rows = []
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        need = {"frame", "file_name", "track_id", "head_x", "head_y", "body_x", "body_y", "tail_x", "tail_y"}
        missing = need - set(reader.fieldnames or [])
        if missing:
            raise ValueError(f"{path}: not a tracks.csv (missing columns {sorted(missing)})")
        for i, r in enumerate(reader):
            try:
                kps = np.array([[float(r[f"{k}_x"]), float(r[f"{k}_y"])] for k in KEYPOINTS])
                rows.append(
                    {
                        "frame": int(r["frame"]),
                        "file_name": r["file_name"],
                        "track_id": int(r["track_id"]),
                        "kps": kps,
                        "score": float(r.get("score") or 0.0),
                    }
                )
            except (TypeError, ValueError) as e:
                raise ValueError(f"{path}: row {i + 2}: {e}") from None
    return rows


def heading_swaps(pairs, matched, first_frame: dict, settle_frames: int = 25) -> dict:
    """Rows whose head and tail are swapped (module docstring).

    pairs: [(gt kps (3, 3), hyp kps (3, 2))]; matched: [(frame, hyp track id)] of each pair;
    first_frame: hyp track id -> the first frame it was reported in.  Also returns swapped_runs:
    [[track id, first frame, last frame]] of each run of consecutive swapped frames of one track.
    """
    swapped = {}  # (hyp id, frame) -> swapped?
    for (g, h), key in zip(pairs, matched):
        if g[0, 2] > 0 and g[2, 2] > 0:
            swapped[key[1], key[0]] = bool(np.linalg.norm(h[0] - g[2, :2]) < np.linalg.norm(h[0] - g[0, :2]))
    runs = []
    for (tid, fid), sw in sorted(swapped.items()):
        if not sw:
            continue
        if runs and runs[-1][0] == tid and runs[-1][2] == fid - 1:
            runs[-1][2] = fid
        else:
            runs.append([tid, fid, fid])
    n_sw = sum(swapped.values())
    late = sum(sw for (tid, fid), sw in swapped.items() if fid >= first_frame.get(tid, 0) + settle_frames)
    return {
        "swapped_rows": int(n_sw),
        "swapped_share": n_sw / max(len(swapped), 1),
        "longest_swapped_run": max((b - a + 1 for _, a, b in runs), default=0),
        "swapped_rows_after_1s": int(late),
        "swapped_runs": runs,
    }


def evaluate_tracks(gt_json, tracks_csv, radius_px: float = 20.0) -> dict:
    """Score tracks.csv against a COCO video json -> flat dict of metrics (module docstring)."""
    import motmetrics as mm

    from fishjax.data.coco import load_coco, video_frames

    coco = load_coco(gt_json, on_error="skip")
    frames = video_frames(coco)
    if not frames:
        raise ValueError(f"{gt_json}: no usable frames")
    if all((s.track_ids < 0).all() for s in frames):
        raise ValueError(f"{gt_json}: the labels have no track_id, so identities cannot be scored")
    rows = read_tracks(tracks_csv)
    names = {s.file_name: i for i, s in enumerate(frames)}
    by_name = all(r["file_name"] in names for r in rows) if rows else True
    hyp: dict[int, list[dict]] = {}
    unmatched_rows = 0
    for r in rows:
        i = names.get(r["file_name"]) if by_name else r["frame"]
        if i is None or not (0 <= i < len(frames)):
            unmatched_rows += 1
            continue
        hyp.setdefault(i, []).append(r)

    acc = mm.MOTAccumulator(auto_id=False)
    pairs = []  # (gt kps (3, 3), hyp kps (3, 2))
    for i, s in enumerate(frames):
        labelled = s.keypoints[:, 1, 2] > 0
        g_kps = s.keypoints[labelled]
        g_ids = s.track_ids[labelled].tolist()
        h = hyp.get(i, [])
        h_ids = [r["track_id"] for r in h]
        h_body = np.array([r["kps"][1] for r in h]).reshape(-1, 2)
        d2 = mm.distances.norm2squared_matrix(g_kps[:, 1, :2], h_body, max_d2=radius_px**2)
        acc.update(g_ids, h_ids, d2, frameid=i)
    ev = acc.mot_events
    gt_by = {(i, int(t)): s.keypoints[j] for i, s in enumerate(frames) for j, t in enumerate(s.track_ids)}
    hyp_by = {(i, r["track_id"]): r["kps"] for i, rs in hyp.items() for r in rs}
    matched = []  # (frame, hyp id) of each pair
    for (fid, _), e in ev[ev.Type.isin(["MATCH", "SWITCH"])].iterrows():
        pairs.append((gt_by[(fid, int(e.OId))], hyp_by[(fid, int(e.HId))]))
        matched.append((int(fid), int(e.HId)))

    mh = mm.metrics.create()
    names_m = [
        "mota",
        "motp",
        "idf1",
        "idp",
        "idr",
        "num_switches",
        "num_misses",
        "num_false_positives",
        "num_matches",
        "num_objects",
        "num_unique_objects",
        "mostly_tracked",
        "num_fragmentations",
        "precision",
        "recall",
    ]
    res = mh.compute(acc, metrics=names_m, name="tracks").iloc[0].to_dict()
    out = {k: (float(v) if not isinstance(v, (int, np.integer)) else int(v)) for k, v in res.items()}
    out["motp_px"] = float(np.sqrt(out.pop("motp"))) if np.isfinite(out.get("motp", np.nan)) else float("nan")
    out["id_switches"] = int(out.pop("num_switches"))
    for k in (
        "num_misses",
        "num_false_positives",
        "num_matches",
        "num_objects",
        "num_unique_objects",
        "mostly_tracked",
        "num_fragmentations",
    ):
        out[k] = int(out[k])
    for k, name in enumerate(KEYPOINTS):
        err = [np.sum((g[k, :2] - p[k]) ** 2) for g, p in pairs if g[k, 2] > 0]
        out[f"rmse_{name}"] = float(np.sqrt(np.mean(err))) if err else float("nan")
        # The median beside the RMSE: a few frames with a part far off dominate the RMSE.
        out[f"median_{name}"] = float(np.median(np.sqrt(err))) if err else float("nan")
    first = {}
    for i, rs in sorted(hyp.items()):
        for r in rs:
            first.setdefault(r["track_id"], i)
    out.update(heading_swaps(pairs, matched, first))
    out["frames"] = len(frames)
    out["hyp_ids"] = len({r["track_id"] for r in rows})
    out["rows_outside_gt"] = unmatched_rows
    out["radius_px"] = radius_px
    out["roi_share"] = None
    summary = Path(tracks_csv).with_name(Path(tracks_csv).stem + ".summary.json")
    if summary.is_file():
        paths = json.loads(summary.read_text()).get("paths", [])
        if paths:
            out["roi_share"] = sum(p == "roi" for _, p in paths) / len(paths)
    return out


def format_report(r: dict) -> str:
    roi = "n/a (no summary json)" if r.get("roi_share") is None else f"{100 * r['roi_share']:.1f} %"
    return "\n".join(
        [
            f"MOTA {r['mota']:.4f}   IDF1 {r['idf1']:.4f}   ID switches {r['id_switches']}   (body point, {r['radius_px']:.0f} px radius)",
            f"matches {r['num_matches']} of {r['num_objects']} GT, misses {r['num_misses']}, false positives "
            f"{r['num_false_positives']}, fragmentations {r['num_fragmentations']}; precision {r['precision']:.4f}, "
            f"recall {r['recall']:.4f}; {r['num_unique_objects']} GT robots, {r['hyp_ids']} track ids",
            f"RMSE of matched tracks: head {r['rmse_head']:.2f} px, body {r['rmse_body']:.2f} px, tail {r['rmse_tail']:.2f} px; "
            f"MOTP {r['motp_px']:.2f} px",
            f"median error: head {r['median_head']:.2f} px, body {r['median_body']:.2f} px, tail {r['median_tail']:.2f} px",
            f"reversed headings: {r['swapped_rows']} rows ({100 * r['swapped_share']:.2f} %), longest run "
            f"{r['longest_swapped_run']} frames, {r['swapped_rows_after_1s']} rows after a track's first second",
            f"frames served by the ROI path: {roi} of {r['frames']} frames",
        ]
    )
