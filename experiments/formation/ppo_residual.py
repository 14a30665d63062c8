"""PPO for circle formation, residual on the analytic baseline: each robot does the SPL baseline's action
plus 0.5 x the shared policy's action; half the worlds with full noise.

    python -m fishjax.formation.cli formation train --config experiments/formation/ppo_residual.py --workdir experiments/formation/runs/ppo_residual
    (wired: fishjax formation train --config experiments/formation/ppo_residual.py --workdir experiments/formation/runs/ppo_residual)

64 worlds x 128 steps per update.  Time here and the result it reaches: experiments/formation/README.md
(measured with the TAB training sharing the 2 cores).
"""

from fishjax.formation.ppo import PPOConfig


def get_config() -> PPOConfig:
    return PPOConfig(name="ppo_residual", noise="mix", num_envs=64, num_steps=128, num_updates=300,
                     residual_scale=0.5, init_log_std=-1.2, lr=2e-4)
