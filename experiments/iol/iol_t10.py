"""IOL with a window of T = 10 frames (the paper's second setting), trained from scratch.

    python -m fishjax.iol.train --config experiments/iol/iol_t10.py --workdir experiments/iol/runs/iol_t10
    (wired: fishjax train iol --config experiments/iol/iol_t10.py --workdir experiments/iol/runs/iol_t10)

Data: 512 simulated worlds x 1000 frames (1-7 robots each, a random camera per world: ~2000 robot
tracks, 2 M frames; simulated in ~1 min, cached in the workdir), far more than the paper's 300
labelled frames.  Batch 128 windows of 10 frames, Adam 4e-3 halved on plateau, 1500 steps.
Time here: ~0.8 s/step on an idle 2-core CPU, 2-2.5 s/step with other jobs running (~1 h).
Expected: validation next-frame error ~0.35 / 0.3 / 0.5 px (head / body / tail) on simulated tracks;
on synthetic test videos (unseen seeds) about 0.4 / 0.35 / 0.6 px against the Kalman filter's
0.6 / 0.43 / 1.9 px (see experiments/iol/README.md for the measured numbers).
"""

from fishjax.iol.train import IOLConfig


def get_config() -> IOLConfig:
    return IOLConfig(name="iol_t10", model="iol", window=10, steps=1500, plateau_accumulation=25)
