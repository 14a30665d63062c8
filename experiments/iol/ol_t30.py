"""Ablation OL (no per-keypoint LSTMs: the FC features go straight into the common LSTM), T = 30.

    python -m fishjax.iol.train --config experiments/iol/ol_t30.py --workdir experiments/iol/runs/ol_t30
    (wired: fishjax train iol --config experiments/iol/ol_t30.py --workdir experiments/iol/runs/ol_t30)

Same data and recipe as IOL; 800 steps from scratch (a shorter budget than IOL's 1500 + 600).
Time here: ~1.7 s/step idle, ~4 s/step with other jobs (~1 h).  Expected (paper): worse than IOL,
better than IL.  Measured numbers: experiments/iol/README.md.
"""

from fishjax.iol.train import IOLConfig


def get_config() -> IOLConfig:
    return IOLConfig(name="ol_t30", model="ol", window=30, steps=800, plateau_accumulation=25)
