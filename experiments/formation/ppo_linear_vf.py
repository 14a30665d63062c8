"""ppo_linear.py with the critic's update not clipped (`clip_value=False`): does a critic that can
follow the returns reach the noise-free targets sooner?

    fishjax formation train --config experiments/formation/ppo_linear_vf.py --workdir experiments/formation/runs/ppo_linear_vf
    fishjax formation eval --controller policy --weights experiments/formation/runs/ppo_linear_vf --noise none --starts 64

Why: PPO2's value clipping holds each value within +-0.2 of the rollout's, and the scaled returns
here are in the tens: ppo_linear's log has vf_loss 33 at update 1 and still 26 at update 101.
Everything else as ppo_linear.py (1500 updates, 24.6 M world steps).
"""

from dataclasses import replace
from pathlib import Path

from fishjax.config import load_config


def get_config():
    return replace(load_config(Path(__file__).with_name("ppo_linear.py")), name="ppo_linear_vf", clip_value=False)
