"""Ablation IL (no common LSTM: per-keypoint LSTM outputs straight into the output layer), T = 30.

    python -m fishjax.iol.train --config experiments/iol/il_t30.py --workdir experiments/iol/runs/il_t30
    (wired: fishjax train iol --config experiments/iol/il_t30.py --workdir experiments/iol/runs/il_t30)

Same data and recipe as IOL; 800 steps from scratch (a shorter budget than IOL's 1500 + 600: the
ablation shows the architecture's effect, read it with that in mind).  Time here: ~1.2 s/step idle,
~3 s/step with other jobs (~45 min).  Expected (paper): worse than IOL, mostly on the tail, since each
keypoint is predicted from its own history only.  Measured numbers: experiments/iol/README.md.
"""

from fishjax.iol.train import IOLConfig


def get_config() -> IOLConfig:
    return IOLConfig(name="il_t30", model="il", window=30, steps=800, plateau_accumulation=25)
