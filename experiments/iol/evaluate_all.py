"""The IOL tables on synthetic test videos: next-frame error (Table II), speed (Table IV), and more.

    python experiments/iol/evaluate_all.py [--seeds 101 102 103]

Draws one 200-frame, 5-robot test video per seed with `fishjax synth` (seeds the training data never
used: training tracks come from fishjax.iol.data.simulate_tracks, a different random stream), into
experiments/iol/runs/videos/ (not committed), then for IOL T=30, IOL T=10, IL, OL and the Kalman
filter measures:
  - `evaluate_iol` per video (windowed form, targets of frames 30..199 whose label is visible,
    ground-truth histories with hidden points passed as hidden), and the mean over videos;
  - the streaming form of every IOL (one LSTM step per frame, the carry kept over the whole video):
    its error, and how far its predictions are from the windowed ones (mean / max px);
  - k-step-ahead errors (k = 1, 2, 5, 10; nothing observed after frame t, means fed back);
  - speed: per-frame update + predict of the 5 robots, windowed and streaming, median ms.
Writes experiments/iol/results/eval_iol.json.  ~5 min here (with other jobs running).
Weights: the bundled fishjax/weights/iol_t{30,10}.msgpack when present (else the runs'), and
experiments/iol/runs/{il,ol}_t30/weights.msgpack.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
RUNS = HERE / "runs"


def video(seed: int) -> Path:
    from fishjax.data.synth import SynthConfig, write_dataset

    out = RUNS / "videos" / f"s{seed}"
    path = out / "testing" / "testVideos.json"
    if not path.is_file():
        write_dataset(
            out,
            seed,
            SynthConfig(train_images=0, test_images=0, train_frames=0, test_frames=200, robots=5),
            progress=False,
        )
    return path


def weights() -> dict:
    from fishjax.iol.predictor import WEIGHTS_DIR

    out = {}
    for name in ("iol_t30", "iol_t10"):
        bundled = WEIGHTS_DIR / f"{name}.msgpack"
        out[name] = bundled if bundled.is_file() else RUNS / name / "weights.msgpack"
    out["il"] = RUNS / "il_t30" / "weights.msgpack"
    out["ol"] = RUNS / "ol_t30" / "weights.msgpack"
    return {k: v for k, v in out.items() if v.is_file()}


def weighted_mean(rows: list[dict]) -> dict:
    n = np.array([r["n"] for r in rows], float)
    out = {k: float(np.sum([r[k] * w for r, w in zip(rows, n)]) / n.sum()) for k in ("head", "body", "tail")}
    out["mean"] = float(np.mean([out[k] for k in ("head", "body", "tail")]))
    out["n"] = int(n.sum())
    return out


def main(argv=None):
    from fishjax.iol.data import tracks_from_coco
    from fishjax.iol.evaluate import (
        KEYPOINTS,
        evaluate_iol,
        format_table,
        kstep_errors,
        make_predictors,
        run_predictor,
        time_predictor,
    )

    p = argparse.ArgumentParser()
    p.add_argument("--seeds", type=int, nargs="+", default=[101, 102, 103])
    args = p.parse_args(argv)
    w = weights()
    names = tuple(w) + ("kalman",)
    per_video = {}
    for seed in args.seeds:
        res = evaluate_iol(video(seed), weights=w, models=names, streaming=True, timing=False)
        per_video[seed] = res
        print(f"video seed {seed}\n{format_table(res)}")
    summary = {name: weighted_mean([per_video[s][name] for s in args.seeds]) for name in per_video[args.seeds[0]]}

    # Stream vs window predictions, k-step errors and speed on the first video.
    tr = tracks_from_coco(video(args.seeds[0]))
    xy, vis = tr["xy_px"], tr["visible"] & tr["present"][..., None]
    windowed = make_predictors(w, names, mode="window")
    diff, kstep = {}, {}
    for name, pred in windowed.items():
        if name != "kalman":
            m_w, ok_w = run_predictor(pred, xy, vis)
            m_s, ok_s = run_predictor(pred.replace(mode="stream"), xy, vis)
            mask = vis.copy()
            mask[:, :30] = False
            mask &= ok_w[..., None] & ok_s[..., None]
            d = np.linalg.norm(m_w - m_s, axis=-1)
            diff[name] = {
                k: {"mean_px": float(d[..., i][mask[..., i]].mean()), "max_px": float(d[..., i][mask[..., i]].max())}
                for i, k in enumerate(KEYPOINTS)
            }
            kstep[f"{name}_stream"] = kstep_errors(pred.replace(mode="stream"), xy, vis)
            summary[name].update(
                {f"{k}_stream": v for k, v in time_predictor(pred.replace(mode="stream"), xy, vis).items()}
            )
        kstep[name] = kstep_errors(pred, xy, vis)
        summary[name].update(time_predictor(pred, xy, vis))
    out = {
        "videos": {str(s): str(video(s)) for s in args.seeds},
        "weights": {k: str(v) for k, v in w.items()},
        "summary": summary,
        "per_video": {str(s): r for s, r in per_video.items()},
        "stream_vs_window": diff,
        "kstep": kstep,
    }
    path = HERE / "results" / "eval_iol.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1))
    print("mean over videos\n" + format_table(summary))
    print("stream vs window predictions (px):", json.dumps(diff))
    print(
        "k-step:",
        json.dumps(
            {k: {kk: {a: round(b, 2) for a, b in vv.items()} for kk, vv in v.items()} for k, v in kstep.items()}
        ),
    )
    return out


if __name__ == "__main__":
    main()
