"""PPO residual on the analytic baseline, started at exactly the baseline (the residual head's weights
are zero at init): each robot does baseline action + 0.3 x the shared policy's action; half the worlds
with full noise.  Small learning rate and few updates: the goal is "no worse than the baseline", with
whatever PPO finds on top.

    python -m fishjax.formation.cli formation train --config experiments/formation/ppo_residual0.py --workdir experiments/formation/runs/ppo_residual0

64 worlds x 128 steps per update, 60 updates = 0.49 M world steps (1.5 M robot steps).
Time here: 0.9 min with nothing else running (1.3 min beside other jobs).  Result (`fishjax formation
eval --starts 64`, results/eval.json): under full noise 2.73-2.86 cm / 3.58-3.78 deg radius / gap RMSE
(the baseline 2.73-2.86 cm / 3.56-3.78 deg), noise-free <= 0.07 cm / 0.15 deg (targets 2 cm / 2 deg).
It barely moves from the baseline (approx KL 3e-4 -> 1e-8 per update).  These are the bundled weights
(fishjax/weights/formation_policy.*; experiments/formation/bundled.py rebuilds them).
"""

from fishjax.formation.ppo import PPOConfig


def get_config() -> PPOConfig:
    return PPOConfig(
        name="ppo_residual0",
        noise="mix",
        num_envs=64,
        num_steps=128,
        num_updates=60,
        residual_scale=0.3,
        init_log_std=-1.5,
        lr=1e-4,
        chunk_updates=10,
    )
