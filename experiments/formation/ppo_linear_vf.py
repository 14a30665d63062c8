"""ppo_linear.py with the critic's update not clipped (`clip_value=False`): does a critic that can
follow the returns reach the noise-free targets sooner?

    fishjax formation train --config experiments/formation/ppo_linear_vf.py --workdir experiments/formation/runs/ppo_linear_vf
    fishjax formation eval --controller policy --weights experiments/formation/runs/ppo_linear_vf --noise none --starts 64

Why: PPO2's value clipping holds each value within +-0.2 of the rollout's, and the scaled returns
here are in the tens: ppo_linear's log has vf_loss 33 at update 1 and still 26 at update 101.
Everything else as ppo_linear.py (1500 updates, 24.6 M world steps).

Measured (session 10): 12.4 min wall (`/usr/bin/time`), and no better. The clipped critic was not
stuck after all: its vf_loss falls below 1 by update 500 either way (0.91 clipped, 0.73 unclipped),
and the unclipped run's rollout errors trailed all along (update 151: 43 cm against 5.7 cm; update
851: 3.3 cm / 6.5 deg against 2.7 cm / 5.4 deg). `formation eval --noise none --starts 64`
(results/eval_ppo_linear_vf_seed0.json): one start of 64 never formed the first triangle (radius
RMSE 46 cm, gap 30 deg, a contact), where ppo_linear.py meets every target on all 64; the other two
formations are met (<= 0.31 cm, <= 0.42 deg).  So value clipping stays on (`clip_value=True`).
"""

from dataclasses import replace
from pathlib import Path

from fishjax.config import load_config


def get_config():
    return replace(load_config(Path(__file__).with_name("ppo_linear.py")), name="ppo_linear_vf", clip_value=False)
