"""Fit the Kalman baseline's noise levels (q, r) per keypoint by grid search on simulated tracks.

    python experiments/iol/kalman_fit.py

Simulates 64 worlds x 300 frames (the training simulator, seed 0: not the test videos), runs the
constant-velocity filter with every (q, r) of a grid and keeps, per keypoint, the pair with the lowest
mean next-frame error (frames >= 30).  ~1 min here.  Result (experiments/iol/results/kalman_fit.json):
head q=3 r=0.1, body q=0.03 r=0.01, tail q=10 r=1e-4 (only q/r matters much; the tail's best is to
trust each measurement: two-point extrapolation); 0.558 / 0.383 / 1.575 px.  These are
`KalmanPredictor`'s defaults: the baseline is as good as a first-order filter gets on this motion.
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from fishjax.iol.data import simulate_tracks
from fishjax.iol.kalman import KalmanPredictor

Q_GRID = (0.003, 0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0)
R_GRID = (1e-4, 1e-3, 1e-2, 1e-1)


def errors(tracks, q, r, start=30):
    kf = KalmanPredictor(q_px2=q, r_px2=r)

    @jax.jit
    def run(xy):
        def body(s, z):
            mean, _ = kf.predict(s)
            return kf.update(s, z, jnp.ones(z.shape[:2], bool)), mean

        return jax.lax.scan(body, kf.init(xy.shape[0]), jnp.swapaxes(xy, 0, 1))[1]

    mean = np.swapaxes(np.asarray(run(jnp.asarray(tracks))), 0, 1)
    return np.linalg.norm(mean - tracks, axis=-1)[:, start:].mean((0, 1))  # (3,)


def main():
    tracks = simulate_tracks(0, 64, 300)
    table = {(q, r): errors(tracks, q, r) for q, r in itertools.product(Q_GRID, R_GRID)}
    best = {}
    for k, name in enumerate(("head", "body", "tail")):
        (q, r), e = min(table.items(), key=lambda kv: kv[1][k])
        best[name] = {"q_px2": q, "r_px2": r, "error_px": round(float(e[k]), 4)}
    out = {
        "tracks": list(tracks.shape),
        "grid": {"q_px2": Q_GRID, "r_px2": R_GRID},
        "best": best,
        "default_error_px": [
            round(float(v), 4) for v in errors(tracks, KalmanPredictor().q_px2, KalmanPredictor().r_px2)
        ],
    }
    path = Path(__file__).parent / "results" / "kalman_fit.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1))
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
