"""PPO from random weights with a linear policy mean: the issue's "a PPO run that reaches the
noise-free targets in <= 15 minutes here".

    fishjax formation train --config experiments/formation/ppo_linear.py --workdir experiments/formation/runs/ppo_linear
    fishjax formation eval --controller policy --weights experiments/formation/runs/ppo_linear --noise none --starts 64

Noise-free worlds, 256 worlds x 64 steps per update, random initial weights, no residual (the policy
acts alone), and three settings that made it learn where a tanh-MLP policy mean had not in 21 M world
steps (experiments/formation/README.md, "What was tried"):
- the policy mean is linear in the observation (`actor_hidden=()`; the value keeps its 64-64 tanh MLP):
  the observation is already scaled to O(1) units;
- log std starts at -1.5 (std 0.22 of the action range) instead of -0.7, lr 1e-3 (annealed to 0);
- the contact penalty is 10 per robot-step in contact instead of 2 (`w_collision`): with 2, a 1500-update
  run reached the radius and gap targets but touched in 3 of 64 starts (0.22 onsets per start).
1500 updates = 24.6 M world steps (74 M robot steps).

Time here: 12.3 min wall with nothing else running (`/usr/bin/time`: 12:16 including start-up and
compile); a rerun took 11.9 min and wrote weights byte-identical to the shipped
fishjax/weights/formation_policy_linear.msgpack (commit 5c01fce).  `formation eval --noise none --starts 64`
(the evaluation's starts, seed 0; results/eval_ppo_linear_seed0.json): every formation met, on every
start: radius RMSE <= 0.23 cm, gap RMSE <= 0.39 deg, converged 64/64 (median 9.3 s, max 16.4 s from the
random start; 2.9 s and 1.8 s after the switches), 0 contacts.  On two other sets of 64 starts (`--seed
1`, `--seed 2`), one start each touches (97 % touch-free) and in one (seed 1) the first formation
settles after 32.6 s (> 30 s) with 4.6 cm radius RMSE.  Under full noise this policy, trained without
noise, is worse than the baseline on the radius (4.3-4.4 cm vs 2.7-2.9; results/eval_ppo_linear_full.json).
The weights ship as fishjax/weights/formation_policy_linear.msgpack (experiments/formation/bundled.py
rebuilds them). Curve: experiments/formation/curve_ppo_linear.png.
"""

from fishjax.formation.ppo import PPOConfig


def get_config() -> PPOConfig:
    return PPOConfig(
        name="ppo_linear",
        noise="none",
        num_envs=256,
        num_steps=64,
        num_updates=1500,
        num_minibatches=4,
        update_epochs=4,
        lr=1e-3,
        init_log_std=-1.5,
        actor_hidden=(),
        w_collision=10.0,
        chunk_updates=20,
    )
