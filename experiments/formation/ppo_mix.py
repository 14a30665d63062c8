"""PPO for circle formation: one shared policy for the three robots, half the worlds with full noise.

    python -m fishjax.formation.cli train --config experiments/formation/ppo_mix.py --workdir experiments/formation/runs/ppo_mix
    (wired: fishjax formation train --config experiments/formation/ppo_mix.py --workdir experiments/formation/runs/ppo_mix)

64 worlds x 128 steps per update, 600 updates = 4.9 M world steps (14.7 M robot steps).
Time here: see experiments/formation/README.md (measured with the TAB run sharing the 2 cores).
Expected / measured result: experiments/formation/README.md and results/eval.json.
"""

from fishjax.formation.ppo import PPOConfig


def get_config() -> PPOConfig:
    return PPOConfig(name="ppo_mix", noise="mix", num_envs=64, num_steps=128, num_updates=600)
