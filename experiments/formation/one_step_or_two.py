"""Does the formation environment need its own physics step?  `formation bench`'s env_bench with
env.step_batch on physics.step_batch (as it is) and on vmap(the simulator's own step: integrate,
world._collide, settle, contacts by geometry.contacts) on the same noise, alternated in one process.

    python experiments/formation/one_step_or_two.py --worlds 4096 --rounds 4

~50 min here (each run compiles for ~2 min); prints one JSON object of env steps per second per
variant.  On this 2-core machine, shared with a training run: physics ~165k, world ~32k (5x), the
figures in fishjax/formation/physics.py's docstring.
"""

from __future__ import annotations

import argparse
import json

from fishjax.runtime import configure_cpu


def world_step_batch(z, state, action, params, params_axis=None, contact_chunk=None):
    """`physics.step_batch`'s signature on `world.step`'s own projection: (state, contact (W, R))."""
    import jax

    from fishjax.formation.geometry import contacts
    from fishjax.sim import world

    class _Params:  # what geometry.contacts reads of FormationParams
        def __init__(self, w):
            self.world = w

    def one(z, s, a, p):
        new, u = world.integrate(z, s, a, p)
        pos0, heading, q = world.pose(new, p)
        pos = world._collide(pos0, heading, q, s.alive, p)
        ws = world.settle(s, new, pos0, u, pos, p)
        return ws, contacts(ws, _Params(p))

    return jax.vmap(one, in_axes=(0, 0, 0, params_axis))(z, state, action, params)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--worlds", type=int, default=4096)
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--actions", default="baseline", choices=["baseline", "zero"])
    args = ap.parse_args()
    configure_cpu()
    import numpy as np

    from fishjax.formation import bench, physics

    variants = {"physics": physics.step_batch, "world": world_step_batch}
    rates = {k: [] for k in variants}
    for r in range(args.rounds):
        for name in ("physics", "world") if r % 2 == 0 else ("world", "physics"):
            physics.step_batch = variants[name]  # env.step_batch reads it from the module
            try:
                out = bench.env_bench(n_worlds=args.worlds, n_steps=100, repeats=3, actions=args.actions)
            finally:
                physics.step_batch = variants["physics"]
            rates[name].append(out["env_steps_per_s"])
    print(
        json.dumps(
            {
                k: {"median_env_steps_per_s": float(np.median(v)), "runs": [round(x) for x in v]}
                for k, v in rates.items()
            }
        )
    )


if __name__ == "__main__":
    main()
