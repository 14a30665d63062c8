"""Figs. 9 and 10 of the paper: TAB-IOL against template matching with a Kalman filter (5 robots, 200 frames).

    python -m fishjax synth --out data/paper/seed101 --seed 101 --train-images 0 --test-images 0 \\
        --train-frames 0 --test-frames 200 --robots 5 --quiet
    python experiments/paper/fig_9_10.py

On the synthetic test video of seed 101 (collisions: 63 frames have two bodies within 40 px, the
closest 14 px apart), it runs `fishjax track --robots 5` (bundled TAB and IOL T=30) and the
template baseline (fishjax.baselines.template, defaults from experiments/paper/template_tune.py),
scores both with `fishjax eval track` (fishjax.track.evaluate), and writes into results/:
fig_9.png (the body point's trajectories: ground truth, TAB-IOL, template + Kalman), fig_10.png
(the mean body-point error per frame), fig_9_10.json (the scores and the frames per second of
each system, measured in this one run; tracks in experiments/paper/runs/).

Fig. 10's error: each track is given the robot it is matched with most often (the one-to-one
assignment of IDF1: Hungarian on the counts of frames within 20 px), and its error in a frame is
its body point's distance to that robot's.  A track that moved onto another robot keeps its
growing error.  Rows written while a robot was not detected (score 0: coasting on a prediction)
are left out, as in the paper's Fig. 10.

About 20 s on this machine (2 cores); TAB-IOL's compile and run dominate.
Result (results/fig_9_10.json):

    system             MOTA   IDF1   ID sw  RMSE head/body/tail px  fps (median ms/frame)
    TAB-IOL            1.000  1.000  0      1.64 / 1.31 / 2.98      53 (18.7)
    template + Kalman  0.771  0.876  0      1.34 / 1.30 / 15.56     256 (3.9)

The template tracker loses robot 1 at the pool wall (misses from frame 49, lost at 61) and robot 0
in a collision (misses from frame 178, bodies 15-19 px apart, lost at 190); TAB-IOL keeps all five.
On the robots it still holds, its head and body are closer than TAB-IOL's; its tail is not tracked
(extrapolated along the rigid head), and Fig. 10's means (1.08 and 1.09 px) leave its lost robots out.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
SYSTEMS = ("TAB-IOL", "template + Kalman")
KEYS = ("mota", "idf1", "id_switches", "rmse_head", "rmse_body", "rmse_tail", "num_misses", "num_false_positives")


def run_tab_iol(gt: Path, out_csv: Path) -> dict:
    """`fishjax track GT --robots 5` in its own process -> its summary (median ms per frame, fps)."""
    cmd = [sys.executable, "-m", "fishjax", "track", str(gt), "--out", str(out_csv), "--robots", "5"]
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    subprocess.run(cmd + ["--quiet", "--json"], check=True, env=env, cwd=ROOT, stdout=subprocess.DEVNULL)
    s = json.loads(out_csv.with_name(out_csv.stem + ".summary.json").read_text())
    total = s["median_ms"]["total"]
    return {
        "median_ms": total,
        "fps": round(1e3 / total, 2),
        "fps_wall": s["fps_wall"],
        "lost_events": s["lost_events"],
    }


def run_template(gt: Path, out_csv: Path) -> dict:
    from fishjax.baselines.template import track_template

    s = track_template(gt, out_csv)
    return {
        "median_ms": s["median_ms"]["total"],
        "fps": s["fps"],
        "fps_wall": s["fps_wall"],
        "lost_at_frame": s["lost_at_frame"],
    }


def body_tracks(gt: Path, tracks_csv: Path):
    """GT bodies (T, G, 2) (NaN where unlabelled) with GT ids (G,), the tracks' detected bodies
    (T, H, 2) (NaN where no row, or a row with score 0), and each track's last frame with a row (H,)."""
    from fishjax.data.coco import load_coco, video_frames
    from fishjax.track.evaluate import read_tracks

    frames = video_frames(load_coco(gt))
    names = {s.file_name: i for i, s in enumerate(frames)}
    gt_ids = sorted({int(t) for s in frames for t in s.track_ids})
    g = np.full((len(frames), len(gt_ids), 2), np.nan)
    for i, s in enumerate(frames):
        for t, k in zip(s.track_ids, s.keypoints):
            if k[1, 2] > 0:
                g[i, gt_ids.index(int(t))] = k[1, :2]
    rows = read_tracks(tracks_csv)
    hyp_ids = sorted({r["track_id"] for r in rows})
    h = np.full((len(frames), len(hyp_ids), 2), np.nan)
    last = np.zeros(len(hyp_ids), int)
    for r in rows:
        i, a = names[r["file_name"]], hyp_ids.index(r["track_id"])
        last[a] = max(last[a], i)
        if r["score"] > 0:
            h[i, a] = r["kps"][1]
    return g, np.array(gt_ids), h, last


def assign_tracks(g: np.ndarray, h: np.ndarray, radius_px: float = 20.0) -> dict[int, int]:
    """Track column -> GT column, one to one, maximising the frames they are within radius_px."""
    from scipy.optimize import linear_sum_assignment

    d = np.linalg.norm(h[:, :, None] - g[:, None], axis=-1)  # (T, H, G), NaN where either is missing
    counts = np.nansum(d <= radius_px, axis=0)  # (H, G)
    rows, cols = linear_sum_assignment(-counts)
    return {int(a): int(b) for a, b in zip(rows, cols) if counts[a, b] > 0}


def frame_errors(g: np.ndarray, h: np.ndarray, assignment: dict[int, int]) -> np.ndarray:
    """(T,) mean body-point error (px) over the assigned tracks detected in each frame; NaN when none
    and in frame 0 (where the template tracker reports the labels it starts from)."""
    err = np.full((len(g), h.shape[1]), np.nan)
    for a, b in assignment.items():
        err[:, a] = np.linalg.norm(h[:, a] - g[:, b], axis=-1)
    out = np.full(len(g), np.nan)
    seen = ~np.isnan(err).all(axis=1)
    seen[0] = False
    out[seen] = np.nanmean(err[seen], axis=1)
    return out


def plot_fig_9(g, gt_ids, systems: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = plt.cm.tab10(np.arange(len(gt_ids)))
    fig, axes = plt.subplots(1, 3, figsize=(15, 3.9), constrained_layout=True)
    panels = [("ground truth", g, {i: i for i in range(len(gt_ids))})] + [
        (name, s["h"], s["assignment"], s["last"]) for name, s in systems.items()
    ]
    panels[0] += (np.full(len(gt_ids), len(g) - 1),)
    for ax, (title, pts, assignment, last_row) in zip(axes, panels):
        for a in range(pts.shape[1]):
            b = assignment.get(a)
            colour = colours[b] if b is not None else "grey"
            ax.plot(pts[:, a, 0], pts[:, a, 1], "-", lw=1.2, color=colour)
            seen = np.flatnonzero(~np.isnan(pts[:, a, 0]))
            if len(seen) and last_row[a] < len(pts) - 1:  # no rows before the video ends: lost
                ax.plot(*pts[seen[-1], a], "x", ms=9, mew=2, color=colour)
        for b in range(len(gt_ids)):
            first = np.flatnonzero(~np.isnan(g[:, b, 0]))[0]
            ax.plot(*g[first, b], "o", ms=5, color=colours[b])
        ax.set(title=title, xlim=(0, 752), ylim=(480, 0), xlabel="x (px)", ylabel="y (px)")
        ax.set_aspect("equal")
    fig.suptitle("Body-point trajectories, 5 robots, 200 frames (o: start, x: track lost; detected frames only)")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_fig_10(errors: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 3.6), constrained_layout=True)
    for name, e in errors.items():
        ax.plot(np.arange(len(e)), e, lw=1.2, label=f"{name} (mean {np.nanmean(e):.2f} px)")
    ax.set(xlabel="frame", ylabel="mean body-point error (px)", yscale="log")
    ax.set_title("Tracking error over time, from frame 1 (frames where a robot is not detected left out)")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--gt", default=str(ROOT / "data/paper/seed101/testing/testVideos.json"))
    args = ap.parse_args()
    from fishjax.track.evaluate import evaluate_tracks

    gt = Path(args.gt)
    runs, results = HERE / "runs", HERE / "results"
    results.mkdir(exist_ok=True)
    out = {"gt": os.path.relpath(gt, ROOT), "systems": {}}
    systems = {}
    for name, run, sub in zip(SYSTEMS, (run_tab_iol, run_template), ("tab_iol", "template")):
        csv_path = runs / sub / "tracks.csv"
        csv_path.parent.mkdir(parents=True, exist_ok=True)
        timing = run(gt, csv_path)
        report = evaluate_tracks(gt, csv_path)
        g, gt_ids, h, last = body_tracks(gt, csv_path)
        assignment = assign_tracks(g, h)
        e = frame_errors(g, h, assignment)
        detected = sum(int((~np.isnan(h[:, a, 0])).sum()) for a in assignment)
        systems[name] = {"h": h, "assignment": assignment, "errors": e, "last": last}
        out["systems"][name] = {
            **{k: report[k] for k in KEYS},
            "gt_robot_frames": report["num_objects"],
            "detected_robot_frames": detected,
            "mean_frame_error_px": round(float(np.nanmean(e)), 3),
            "frames_left_out_of_fig_10": int(np.isnan(e[1:]).sum()),
            **timing,
        }
        print(name, json.dumps(out["systems"][name]), flush=True)
    plot_fig_9(g, gt_ids, systems, results / "fig_9.png")
    plot_fig_10({n: s["errors"] for n, s in systems.items()}, results / "fig_10.png")
    (results / "fig_9_10.json").write_text(json.dumps(out, indent=1))
    print(f"-> {results / 'fig_9.png'}, {results / 'fig_10.png'}, {results / 'fig_9_10.json'}")


if __name__ == "__main__":
    main()
