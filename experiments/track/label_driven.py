"""The tracker's association and identity logic alone: detections read from the labels of a
synthetic test video (seed 101, 200 frames, 5 robots, collisions), with noise, head/tail flips and
missed detections injected, through the same loop as `fishjax track` (ROI geometry included: a
crop sees only what lies in its 173-px window).

    python experiments/track/label_driven.py --gt data/track/seed101/testing/testVideos.json \
        --out experiments/track/results/label_driven.json

About 2.5 minutes on this machine.  Expected: 0 ID switches and MOTA >= 0.99 in every row; body
RMSE close to the injected noise (sqrt(2) x sigma per point); flips all corrected.  The rows with
merge_px > 0 imitate TAB on overlapping robots: two bodies within merge_px come back as one
detection, pulled half-way between them (LabelDetector); the merge rule of the tracker
(TrackerConfig.merge_px) must keep both identities through it, and with it off
(`tracker_merge_px` 0) the same rows show what it prevents.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--gt", required=True)
    ap.add_argument("--out", required=True)
    args = ap.parse_args()

    from fishjax.data.coco import load_coco
    from fishjax.runtime import enable_compilation_cache
    from fishjax.track.detector import LabelDetector
    from fishjax.track.evaluate import evaluate_tracks
    from fishjax.track.pipeline import build_tracker, track_source
    from fishjax.track.tracker import TrackerConfig

    enable_compilation_cache()
    coco = load_coco(args.gt)
    rows = []
    merge_on = TrackerConfig().merge_px
    cases = [  # (noise px, flip prob, miss prob, iol, robots, detector merge px, tracker merge px)
        (0.0, 0.0, 0.0, "iol_t30", 5, 0, merge_on),
        (1.0, 0.0, 0.0, "iol_t30", 5, 0, merge_on),
        (2.0, 0.0, 0.0, "iol_t30", 5, 0, merge_on),
        (1.0, 0.1, 0.1, "iol_t30", 5, 0, merge_on),
        (1.0, 0.1, 0.1, "iol_t30", None, 0, merge_on),
        (1.0, 0.1, 0.1, "kalman", 5, 0, merge_on),
        (2.0, 0.2, 0.2, "iol_t30", 5, 0, merge_on),
        (2.0, 0.2, 0.2, "kalman", 5, 0, merge_on),
        (1.0, 0.0, 0.0, "iol_t30", 5, 20, merge_on),
        (1.0, 0.0, 0.0, "iol_t30", None, 20, merge_on),
        (1.0, 0.1, 0.1, "iol_t30", 5, 20, merge_on),
        (1.0, 0.0, 0.0, "iol_t30", 5, 20, 0.0),
    ]
    with tempfile.TemporaryDirectory() as tmp:
        for noise, flip, miss, iol, robots, merge_px, tracker_merge_px in cases:
            det = LabelDetector(
                coco, noise_px=noise, flip_prob=flip, miss_prob=miss, seed=0, merge_px=merge_px, merge_pull=0.5
            )
            tracker = build_tracker(iol=iol, cfg=TrackerConfig(robots=robots, merge_px=tracker_merge_px), detector=det)
            t0 = time.perf_counter()
            s = track_source(args.gt, Path(tmp) / "t.csv", tracker, progress=False)
            r = evaluate_tracks(args.gt, Path(tmp) / "t.csv")
            row = {
                "noise_px": noise,
                "flip_prob": flip,
                "miss_prob": miss,
                "iol": iol,
                "mode": "exactly-N" if robots else "N unknown",
                "merge_px": merge_px,
                "tracker_merge_px": tracker_merge_px,
                "merged_frames": len(det.merged_frames),
                "merge_events": s["merge_events"],
                **{
                    k: r[k]
                    for k in (
                        "mota",
                        "idf1",
                        "id_switches",
                        "num_misses",
                        "num_false_positives",
                        "rmse_head",
                        "rmse_body",
                        "rmse_tail",
                    )
                },
                "roi_share": s["roi_share"],
                "flips_injected": det.flips_injected,
                "flips_corrected": s["flips_corrected"],
                "track_flips": s["track_flips"],
                "identities": s["identities"],
                "wall_s": round(time.perf_counter() - t0, 1),
            }
            print(json.dumps(row), flush=True)
            rows.append(row)
    Path(args.out).write_text(json.dumps({"gt": args.gt, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
