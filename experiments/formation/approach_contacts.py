"""Contact onsets of the analytic baseline in the approach (the first phase, from the random start),
noise-free, on the evaluation's starts: how many, when, and how the two robots met.

    nice -n 15 python experiments/formation/approach_contacts.py --starts 64 --seconds 20 [--set avoid_turn_radps=2.0 ...] [--env-set min_clearance_m=0.1]

Prints onsets per start, starts with an onset, and one line per onset (time, robots, each one's view of
the other: forward / left of its joint 1, and its distance off the circle).
"""

from __future__ import annotations

import argparse
import json

import jax
import numpy as np

from fishjax.formation import baseline as B
from fishjax.formation import env as E
from fishjax.formation import evaluate as V


def run(starts: int, seconds: float, bp: B.BaselineParams, seed: int = 0, noise: str = "none", verbose=True, **env_kw):
    params = E.make_params(noise, eval_schedule=True, **env_kw)
    keys = jax.random.split(jax.random.key(seed), starts)  # as evaluate(): the same starts
    n_steps = int(round(seconds / params.world.dt_s))
    out = V.rollout(keys, params, bp, V._baseline_act, n_steps, record_pose=True)
    contact = np.asarray(out["contact"]).astype(bool)  # (W, T, R)
    onsets = contact & ~np.concatenate([np.zeros_like(contact[:, :1]), contact[:, :-1]], 1)
    pos, head = np.asarray(out["pos"]), np.asarray(out["head"])
    n_on = onsets.sum((1, 2))
    if verbose:
        c = np.asarray(params.centre_m)
        for w, t in zip(*np.nonzero(onsets.any(2))):
            rs = np.nonzero(onsets[w, t])[0]
            desc = []
            for i in rs:
                d = pos[w, t, :, :] - pos[w, t, i]
                dist = np.linalg.norm(d, axis=-1)
                dist[i] = 1e9
                j = int(np.argmin(dist))
                ch, sh = np.cos(head[w, t, i]), np.sin(head[w, t, i])
                fwd, left = ch * d[j, 0] + sh * d[j, 1], -sh * d[j, 0] + ch * d[j, 1]
                off = np.linalg.norm(pos[w, t, i] - c) - params.radius_m
                desc.append(f"r{i}<-r{j} fwd {fwd:+.2f} left {left:+.2f} off-circle {off:+.2f}")
            print(f"start {w:2d} t {t * params.world.dt_s:5.2f} s: " + "; ".join(desc))
    res = dict(
        onsets_per_start=float(n_on.mean()),
        starts_with_onset=int((n_on > 0).sum()),
        starts=starts,
        onsets_at_t0=int(onsets[:, 0].any(1).sum()),
        seconds=seconds,
    )
    return res


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--starts", type=int, default=64)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--noise", default="none")
    ap.add_argument("--set", nargs="*", default=[], help="BaselineParams overrides k=v")
    ap.add_argument("--env-set", nargs="*", default=[], help="FormationParams overrides k=v (floats)")
    ap.add_argument("-q", action="store_true")
    args = ap.parse_args()
    kw = {k: float(v) for k, v in (s.split("=") for s in args.set)}
    bp = B.BaselineParams(**kw)
    env_kw = {k: float(v) for k, v in (s.split("=") for s in args.env_set)}
    print(
        json.dumps(
            dict(
                run(args.starts, args.seconds, bp, args.seed, args.noise, verbose=not args.q, **env_kw),
                set=kw,
                env_set=env_kw,
            )
        )
    )


if __name__ == "__main__":
    main()
