"""Contacts and settled errors of a controller over many random starts (the evaluation schedule), with
or without the safety layer: what 64 starts cannot show about a rare event.

    python experiments/formation/many_starts.py --controller baseline --noise none --starts 1024 --key 1000 [--safety] [--detail]
    python experiments/formation/many_starts.py --controller policy --weights fishjax/weights/formation_policy.msgpack --starts 1024 --key 1000 --safety

The starts are `split(key(KEY), STARTS)` (the keys 1000 and 2000 are held out from `formation eval`'s
seeds 0-15).  Prints one JSON object: onsets per start, starts that touch, and per formation the mean
and worst-start radius / gap RMSE, median / p90 convergence and the converged share.  ~1 s per 64
starts bare, ~10 s with --safety, after a ~30 s compile.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import numpy as np

from fishjax.formation import env as E
from fishjax.formation import evaluate as V


def run(act, ctrl, starts: int, key: int, noise: str, chunk: int = 64, detail: bool = False) -> dict:
    params = E.make_params(noise, eval_schedule=True)
    out = V.rollout_starts(jax.random.split(jax.random.key(key), starts), params, ctrl, act, chunk)
    c = out["contact"].astype(bool)
    onsets = c & ~np.concatenate([np.zeros_like(c[:, :1]), c[:, :-1]], 1)
    per = onsets.sum((1, 2))
    if detail:
        for w in np.nonzero(per)[0]:
            ts = np.nonzero(onsets[w].any(1))[0]
            print(f"start {w}: onsets at {[round(float(t) * params.world.dt_s, 2) for t in ts]} s")
    rows = V.phase_metrics(out, params)
    pick = lambda k, scale=1.0: [round(scale * r[k], 3) for r in rows]  # noqa: E731
    return dict(
        onsets_per_start=float(per.mean()),
        starts_touching=int((per > 0).sum()),
        starts=starts,
        radius_cm=pick("radius_rmse_m", 100),
        radius_cm_max=pick("radius_rmse_m_max", 100),
        gap_deg=pick("gap_rmse_deg"),
        gap_deg_max=pick("gap_rmse_deg_max"),
        converge_s=pick("converge_s"),
        converge_s_p90=pick("converge_s_p90"),
        converged=pick("converged_frac"),
    )


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--controller", default="baseline", choices=["baseline", "policy"])
    ap.add_argument("--weights", default=None, help="policy weights (default: bundled)")
    ap.add_argument("--noise", default="none", choices=["none", "full"])
    ap.add_argument("--starts", type=int, default=1024)
    ap.add_argument("--key", type=int, default=1000)
    ap.add_argument("--safety", action="store_true")
    ap.add_argument("--detail", action="store_true", help="list the starts that touch")
    args = ap.parse_args()
    from fishjax.formation.cli import controllers

    ((act, ctrl),) = controllers([args.controller], args.weights, args.safety).values()
    t0 = time.perf_counter()
    res = run(act, ctrl, args.starts, args.key, args.noise, detail=args.detail)
    print(
        json.dumps(
            dict(
                controller=args.controller,
                noise=args.noise,
                safety=args.safety,
                key=args.key,
                **res,
                wall_s=round(time.perf_counter() - t0, 1),
            )
        )
    )


if __name__ == "__main__":
    main()
