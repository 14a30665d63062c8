"""How well can anything predict the next frame of the simulator?  The irreducible error.

    python experiments/iol/noise_floor.py

The simulator adds white noise every step (speed 0.02 m/s and turn rate 0.08 rad/s per robot,
fishjax.sim.world.EnvParams), so even a predictor that knew the full hidden state (CPG phase,
speeds, current) could not know the next frame exactly.  This runs 32 worlds x 600 steps of the
scripted swimming and, at every step, advances the same state once with the noise and once
without (same policy action, same key): the distance between the two keypoint sets, in pixels of
the default camera (238 px/m), is the error of that all-knowing predictor.  ~30 s here.
Result (experiments/iol/results/noise_floor.json): ~0.28 / 0.24 / 0.27 px head / body / tail,
so no predictor gets below ~0.25 px, and a quarter of the Kalman filter's error on head and body
(0.56 / 0.38 px -> 0.14 / 0.10 px) is out of reach on this simulator.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from fishjax.render.camera import PX_PER_M
from fishjax.sim import behaviour, world


def main(n_worlds: int = 32, n_steps: int = 600, warmup: int = 100):
    params, bp = world.EnvParams(), behaviour.BehaviourParams()
    clean = params.replace(noise_speed_mps=0.0, noise_turn_radps=0.0, current_sigma_mps=0.0)
    policy = behaviour.make_scripted_policy(bp)

    def one(key):
        k_reset, k_beh, k_run = jax.random.split(key, 3)
        s = world.reset(k_reset, params, 7, 5)
        b = behaviour.init_behaviour(k_beh, s, bp)

        def body(carry, key_t):
            s, b = carry
            key_pol, key_env = jax.random.split(key_t)
            action, b = policy(key_pol, s, b, params)
            s_next = world.step(key_env, s, action, params)
            s_clean = world.step(key_env, s, action, clean)
            d = jnp.linalg.norm(world.keypoints(s_next, params) - world.keypoints(s_clean, params), axis=-1)
            return (s_next, b), d[:5]  # (5 alive robots, 3)

        return jax.lax.scan(body, (s, b), jax.random.split(k_run, n_steps))[1]

    d_m = np.asarray(jax.jit(jax.vmap(one))(jax.random.split(jax.random.key(0), n_worlds)))[:, warmup:]
    floor = (d_m * PX_PER_M).mean((0, 1, 2))
    out = {
        "worlds": n_worlds,
        "steps": n_steps - warmup,
        "floor_px": {k: round(float(v), 4) for k, v in zip(("head", "body", "tail"), floor)},
    }
    path = Path(__file__).parent / "results" / "noise_floor.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1))
    print(json.dumps(out))


if __name__ == "__main__":
    main()
