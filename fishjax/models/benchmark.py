"""Inference speed of TAB variants on this machine: compile time apart from steady-state time.

    python -m fishjax.models.benchmark [--preset b0 cpu] [--frame-hw 288 416] [--reps 30] [--set FIELD=LITERAL ...]

For each preset (tab.PRESETS, with overrides): the whole frame (batch 1, 288x416) and a batch of 5
ROI crops (96x192), jitted `apply(..., train=False)`; prints one JSON line per case with the median
/ min ms per call after warm-up, the compile time, the float32 parameter count and size, and a
matmul rate that shows how much of the CPU the run had.  ~1 min per preset here.  Other jobs on the
machine stretch wall times unpredictably; `taskset -c 0 python -m fishjax.models.benchmark ...`
gives steadier single-core numbers (the matmul then shows ~42 GFLOP/s, ~84 on two idle cores).
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from fishjax.models.tab import PRESETS, TABConfig, make_tab


def benchmark_tab(config: TABConfig, batch: int, hw: tuple[int, int], reps: int = 30, seed: int = 0) -> dict:
    """Time jitted TAB inference on (batch, *hw, 3) -> {ms_median, ms_min, ms_per_image, compile_s, ...}."""
    tab = make_tab(config)
    key_init, key_x = jax.random.split(jax.random.key(seed))
    x = jax.random.uniform(key_x, (batch, *hw, 3))
    variables = jax.jit(tab.init)(key_init, x)
    fn = jax.jit(lambda v, x: tab.apply(v, x, train=False)[0])
    t0 = time.perf_counter()  # trace + compile: what the first call costs
    compiled = fn.lower(variables, x).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(variables, x))  # warm-up: first-call allocations
    times, cpu_times = [], []
    for _ in range(reps):
        t0, c0 = time.perf_counter(), time.process_time()
        jax.block_until_ready(compiled(variables, x))
        times.append((time.perf_counter() - t0) * 1e3)
        cpu_times.append((time.process_time() - c0) * 1e3)
    n_params = sum(int(np.prod(a.shape)) for a in jax.tree.leaves(variables["params"]))
    return {
        "backbone": config.backbone,
        "batch": batch,
        "input_hw": list(hw),
        "ms_median": round(float(np.median(times)), 2),
        "ms_min": round(float(np.min(times)), 2),
        "ms_per_image": round(float(np.median(times)) / batch, 2),
        "compile_s": round(compile_s, 2),
        # CPU time of all threads per call: other jobs on the cores stretch the wall time, much
        # less this; on an idle machine the wall time lies between cpu_ms / n_cores and cpu_ms
        "cpu_ms_median": round(float(np.median(cpu_times)), 2),
        "params_m": round(n_params / 1e6, 3),
        "params_mb_f32": round(n_params * 4 / 2**20, 2),
        "load_avg_1min": round(os.getloadavg()[0], 2),
        "matmul_gflops": matmul_gflops(),
    }


def matmul_gflops(reps: int = 20) -> float:
    """GFLOP/s of a jitted (4000 x 512) @ (512 x 512) matmul: how much of the CPU this run had.

    ~84 on this 2-core machine when nothing else runs; other jobs sharing the cores lower it.
    """
    a, b = jnp.ones((4000, 512)), jnp.ones((512, 512))
    f = jax.jit(jnp.dot)
    jax.block_until_ready(f(a, b))
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(f(a, b))
        times.append(time.perf_counter() - t0)
    return round(2 * 4000 * 512 * 512 / float(np.median(times)) / 1e9, 1)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", nargs="+", default=["b0", "cpu"], choices=sorted(PRESETS))
    ap.add_argument("--frame-hw", type=int, nargs=2, default=(288, 416), help="whole-frame input (H W)")
    ap.add_argument("--reps", type=int, default=30)
    ap.add_argument(
        "--set",
        nargs="*",
        default=[],
        metavar="FIELD=LITERAL",
        help="TABConfig overrides, e.g. detector_blocks=1 'estimator_features=(128, 64, 32)'",
    )
    args = ap.parse_args()
    overrides = {f: ast.literal_eval(v) for f, v in (item.split("=", 1) for item in args.set)}
    cases = (("frame", 1, tuple(args.frame_hw)), ("roi_crops", 5, (96, 192)))
    for name in args.preset:
        config = dataclasses.replace(PRESETS[name], **overrides)
        for case, batch, hw in cases:
            print(
                json.dumps(
                    {"preset": name, "overrides": args.set, "case": case, **benchmark_tab(config, batch, hw, args.reps)}
                ),
                flush=True,
            )


if __name__ == "__main__":
    main()
