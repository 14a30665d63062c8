"""PPO for circle formation, residual on the analytic baseline: each robot does the SPL baseline's action
plus 0.5 x the shared policy's action; half the worlds with full noise.

    python -m fishjax.formation.cli formation train --config experiments/formation/ppo_residual.py --workdir experiments/formation/runs/ppo_residual
    (wired: fishjax formation train --config experiments/formation/ppo_residual.py --workdir experiments/formation/runs/ppo_residual)

64 worlds x 128 steps per update, 300 updates = 2.46 M world steps.  Time here: 28.7 min (5.2 s per
update, with the TAB training holding ~140 % of the 2 cores).  Result (64 starts, README.md): worse than
the baseline it adds to, e.g. 1.7 cm / 0.16-2.3 deg noise-free after a switch (baseline 0.1 cm / 0.04 deg),
4.1-4.6 cm / 5.5-6.2 deg with full noise (baseline 2.7-2.9 cm / 3.5-3.7 deg).  No longer bundled (ppo_residual0.py is).
"""

from fishjax.formation.ppo import PPOConfig


def get_config() -> PPOConfig:
    return PPOConfig(name="ppo_residual", noise="mix", num_envs=64, num_steps=128, num_updates=300,
                     residual_scale=0.5, init_log_std=-1.2, lr=2e-4)
