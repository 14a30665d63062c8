"""PPO for circle formation: one shared policy for the three robots, half the worlds with full noise.

    python -m fishjax.formation.cli formation train --config experiments/formation/ppo_mix.py --workdir experiments/formation/runs/ppo_mix
    (wired: fishjax formation train --config experiments/formation/ppo_mix.py --workdir experiments/formation/runs/ppo_mix)

64 worlds x 128 steps per update, 600 updates = 4.9 M world steps (14.7 M robot steps).
Time here: ~1.2-5 s per update depending on the load (the TAB run shares the 2 cores): 12-50 min.
Result: never run to the end.  Stopped at 220 updates (1.8 M world steps) and, after the gradient-clip
fix, at 71 updates: the policy had not learnt to hold the circle (rollout radius error 0.35-0.4 m).
"""

from fishjax.formation.ppo import PPOConfig


def get_config() -> PPOConfig:
    return PPOConfig(name="ppo_mix", noise="mix", num_envs=64, num_steps=128, num_updates=600)
