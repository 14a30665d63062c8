"""Depthwise convolution on XLA:CPU: grouped conv vs shifted multiply-adds, forward and forward+backward.

    python experiments/bench_depthwise.py [--reps 3] [--batch 8]

For the feature-map shapes of EfficientNet-B0 at 288x416 (batch 8), kernels 3x3 and 5x5, strides
1 and 2, times in one process (two rounds over the candidates, so machine drift hits them alike):

- grouped:  lax.conv_general_dilated(..., feature_group_count=C) (what nn.Conv does), autodiff;
- shifted:  sum of kh*kw strided slices times the tap weights, autodiff;
- phased:   stride 2 only: split the padded input into its 2x2 phases so every tap is a contiguous
            slice (same as shifted at stride 1), autodiff;
- einsum:   stack the kh*kw slices and contract them with the kernel (forward only);
- fishjax:  fishjax.models.depthwise.depthwise_conv: shifted forward, hand-written backward.

Medians (and minima) of 2 x `--reps` runs, each block after one warm-up, in ms; "fwd_bwd" is jax.grad of
sum(conv(x, w) * ct) with respect to x and w, forward included.  Takes ~8 min here.  Expected:
shifted/fishjax forward 10-60x faster than grouped; fishjax forward+backward several times faster
than grouped and than autodiff of the shifted form.  Writes experiments/results/bench_depthwise.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from fishjax.models.depthwise import depthwise_conv, same_padding

SHAPES = ((144, 208, 32), (72, 104, 96), (36, 52, 144), (18, 26, 240), (9, 13, 480))  # (H, W, C)
KERNELS_STRIDES = ((3, 1), (5, 1), (3, 2), (5, 2))


def grouped(x, w, s):
    return lax.conv_general_dilated(
        x, w, (s, s), "SAME", dimension_numbers=("NHWC", "HWIO", "NHWC"), feature_group_count=x.shape[-1]
    )


def _slices(x, k, s):
    b, h, w, c = x.shape
    ho, ph = same_padding(h, k, s)
    wo, pw = same_padding(w, k, s)
    xp = jnp.pad(x, ((0, 0), ph, pw, (0, 0)))
    return [
        ((i, j), lax.slice(xp, (0, i, j, 0), (b, i + (ho - 1) * s + 1, j + (wo - 1) * s + 1, c), (1, s, s, 1)))
        for i in range(k)
        for j in range(k)
    ]


def shifted(x, w, s):
    return sum(t * w[i, j, 0] for (i, j), t in _slices(x, w.shape[0], s))


def einsum(x, w, s):
    taps = jnp.stack([t for _, t in _slices(x, w.shape[0], s)], axis=3)
    return jnp.einsum("bhwkc,kc->bhwc", taps, w.reshape(-1, w.shape[-1]))


def phased(x, w, s):
    if s == 1:
        return shifted(x, w, 1)
    k = w.shape[0]
    b, h, wd, c = x.shape
    ho, ph = same_padding(h, k, 2)
    wo, pw = same_padding(wd, k, 2)
    hp, wp = 2 * (ho + (k - 1) // 2), 2 * (wo + (k - 1) // 2)
    xp = jnp.pad(x, ((0, 0), (ph[0], hp - h - ph[0]), (pw[0], wp - wd - pw[0]), (0, 0)))
    xp = xp.reshape(b, hp // 2, 2, wp // 2, 2, c)
    return sum(
        xp[:, i // 2 : i // 2 + ho, i % 2, j // 2 : j // 2 + wo, j % 2] * w[i, j, 0] for i in range(k) for j in range(k)
    )


CANDIDATES = {"grouped": grouped, "shifted": shifted, "phased": phased, "fishjax": depthwise_conv, "einsum": einsum}
FORWARD_ONLY = ("einsum",)  # 10-40x slower than shifted forward already; its backward only costs bench time


def time_rounds(fns: dict, args, reps: int, rounds: int = 2) -> dict:
    """{name: jitted fn} -> {name: (median ms, min ms)}.

    Each round runs every candidate in its own block (one untimed call, then `reps` timed ones):
    calls interleaved one by one would charge a candidate for the page faults of the buffers the
    previous candidate freed (measured: 2x on the next one after einsum).  Rounds spread slow
    machine drift over all candidates.
    """
    times = {n: [] for n in fns}
    for _ in range(rounds):
        for n, f in fns.items():
            jax.block_until_ready(f(*args))
            for _ in range(reps):
                t0 = time.perf_counter()
                jax.block_until_ready(f(*args))
                times[n].append((time.perf_counter() - t0) * 1e3)
    return {n: (round(float(np.median(t)), 3), round(float(np.min(t)), 3)) for n, t in times.items()}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--batch", type=int, default=8)
    args = ap.parse_args()
    rows, load_start = [], os.getloadavg()[0]
    for h, w, c in SHAPES:
        for k, s in KERNELS_STRIDES:
            key_x, key_w, key_g = jax.random.split(jax.random.key(h * 1000 + c * 10 + k + s), 3)
            x = jax.random.normal(key_x, (args.batch, h, w, c))
            kern = jax.random.normal(key_w, (k, k, 1, c)) / k
            ref = grouped(x, kern, s)
            ct = jax.random.normal(key_g, ref.shape)
            fwd = {n: jax.jit(lambda x, kern, f=f, s=s: f(x, kern, s)) for n, f in CANDIDATES.items()}
            # ct is an argument, not a closed-over constant XLA would try to fold
            grad = {
                n: jax.jit(jax.grad(lambda x, kern, ct, f=f, s=s: jnp.sum(f(x, kern, s) * ct), argnums=(0, 1)))
                for n, f in CANDIDATES.items()
                if n not in FORWARD_ONLY
            }
            ref_grad = grad["grouped"](x, kern, ct)
            grad_err = {
                n: max(float(jnp.max(jnp.abs(a - b)) / jnp.max(jnp.abs(b))) for a, b in zip(g(x, kern, ct), ref_grad))
                for n, g in grad.items()
            }
            tb = time_rounds(grad, (x, kern, ct), args.reps)
            # einsum goes last: whatever runs after it pays for the page faults of the huge buffers
            # it frees (the same forward HLO timed 1.3-2x slower right after it)
            err, tf = {}, {}
            for group in ([n for n in fwd if n != "einsum"], ["einsum"]):
                err.update({n: float(jnp.max(jnp.abs(fwd[n](x, kern) - ref))) for n in group})
                tf.update(time_rounds({n: fwd[n] for n in group}, (x, kern), args.reps))
            row = {
                "input": [args.batch, h, w, c],
                "kernel": k,
                "stride": s,
                "fwd_ms": {n: v[0] for n, v in tf.items()},
                "fwd_min_ms": {n: v[1] for n, v in tf.items()},
                "fwd_bwd_ms": {n: v[0] for n, v in tb.items()},
                "fwd_bwd_min_ms": {n: v[1] for n, v in tb.items()},
                "max_abs_err_fwd": {n: round(e, 7) for n, e in err.items()},
                "max_rel_err_grad": {n: round(e, 7) for n, e in grad_err.items()},
            }
            rows.append(row)
            print(json.dumps({k_: row[k_] for k_ in ("input", "kernel", "stride", "fwd_ms", "fwd_bwd_ms")}), flush=True)
    speedup = {
        phase: {
            n: round(float(np.median([r[phase]["grouped"] / r[phase][n] for r in rows])), 2) for n in rows[0][phase]
        }
        for phase in ("fwd_ms", "fwd_bwd_ms")
    }
    total = {
        phase: {n: round(sum(r[phase][n] for r in rows), 1) for n in rows[0][phase]}
        for phase in ("fwd_ms", "fwd_bwd_ms")
    }
    result = {
        "command": f"python experiments/bench_depthwise.py --reps {args.reps} --batch {args.batch}",
        "median_speedup_vs_grouped": speedup,
        "sum_over_shapes_ms": total,
        "rows": rows,
        "machine": {
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "jax": jax.__version__,
            "backend": jax.default_backend(),
            # the machine is shared: other jobs running during the bench show up here
            "load_avg_1min_start_end": [round(load_start, 2), round(os.getloadavg()[0], 2)],
        },
    }
    out = Path(__file__).parent / "results" / "bench_depthwise.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps({k_: result[k_] for k_ in ("median_speedup_vs_grouped", "sum_over_shapes_ms")}, indent=2))


if __name__ == "__main__":
    main()
