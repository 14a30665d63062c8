"""PPO residual on the analytic baseline, started at exactly the baseline (the residual head's weights
are zero at init): each robot does baseline action + 0.3 x the shared policy's action; half the worlds
with full noise.  Small learning rate and few updates: the goal is "no worse than the baseline", with
whatever PPO finds on top.

    python -m fishjax.formation.cli formation train --config experiments/formation/ppo_residual0.py --workdir experiments/formation/runs/ppo_residual0

64 worlds x 128 steps per update, 60 updates = 0.49 M world steps (1.5 M robot steps).
Time here: 0.9 min (TAB training paused; 1 min 2 s with start-up).  Result (64 starts, README.md):
no worse than the baseline under full noise (2.66-2.85 cm / 3.64-3.71 deg vs 2.73-2.87 / 3.55-3.70),
noise-free 0.07-0.15 cm / 0.04-0.18 deg (targets 2 cm / 2 deg).  It barely moves from the baseline
(approx KL 3e-4 -> 1e-8 per update).  These are the bundled weights (fishjax/weights/formation_policy.*).
"""

from fishjax.formation.ppo import PPOConfig


def get_config() -> PPOConfig:
    return PPOConfig(name="ppo_residual0", noise="mix", num_envs=64, num_steps=128, num_updates=60,
                     residual_scale=0.3, init_log_std=-1.5, lr=1e-4, chunk_updates=10)
