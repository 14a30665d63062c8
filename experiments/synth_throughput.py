"""Measure `fishjax synth` as a whole command and check the labels it writes.

    python experiments/synth_throughput.py [--seed 1]

Runs `fishjax synth --out <tmp> --seed S` with the default sizes (800 + 300 stills, 300 + 200 video
frames of 5 robots) twice, in fresh processes: once with an empty XLA cache (what a new user
sees) and once with it warm; then runs the label checks of fishjax.data.check on every split.
Takes ~60 s here.  Expected: >= 50 frames/s warm; every body point on robot pixels; median length
~95 px; no identity births in the videos.  Writes experiments/results/synth_throughput.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def run_synth(out: Path, seed: int, cache: str) -> float:
    env = dict(os.environ, FISHJAX_CACHE=cache)
    t0 = time.perf_counter()
    subprocess.run(
        [sys.executable, "-m", "fishjax.cli", "synth", "--out", str(out), "--seed", str(seed), "--quiet"],
        check=True,
        env=env,
        stdout=subprocess.DEVNULL,
    )
    return time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    from fishjax.data import load_split
    from fishjax.data.check import check_split

    n_frames = 800 + 300 + 300 + 200
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cold = run_synth(tmp / "cold", args.seed, str(tmp / "xla"))
        warm = run_synth(tmp / "warm", args.seed, str(tmp / "xla"))
        checks = {
            n: check_split(load_split(tmp / "warm", n))
            for n in ("trainImages", "testImages", "trainVideos", "testVideos")
        }
        same = all(
            (tmp / "cold" / f / f"{n}.json").read_bytes() == (tmp / "warm" / f / f"{n}.json").read_bytes()
            for f, n in (
                ("training", "trainImages"),
                ("testing", "testImages"),
                ("training", "trainVideos"),
                ("testing", "testVideos"),
            )
        )
    result = {
        "command": f"fishjax synth --out DIR --seed {args.seed}",
        "frames": n_frames,
        "cold_cache_s": round(cold, 2),
        "cold_frames_per_s": round(n_frames / cold, 1),
        "warm_cache_s": round(warm, 2),
        "warm_frames_per_s": round(n_frames / warm, 1),
        "identical_labels_across_runs": same,
        "checks": {
            n: {k: (v if not isinstance(v, float) else round(v, 4)) for k, v in c.items() if k != "sizes"}
            for n, c in checks.items()
        },
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
    }
    out = Path(__file__).parent / "results" / "synth_throughput.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
