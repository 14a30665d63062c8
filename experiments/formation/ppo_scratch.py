"""PPO from random weights (no residual: the policy acts alone), noise-free worlds, for the issue's
"a PPO run that reaches the noise-free targets in <= 15 minutes here".

    fishjax formation train --config experiments/formation/ppo_scratch.py --workdir experiments/formation/runs/ppo_scratch
    fishjax formation eval --controller policy --weights experiments/formation/runs/ppo_scratch --noise none --starts 64 --json

256 worlds x 64 steps per update (16 384 world steps), 800 updates = 13.1 M world steps (39 M robot
steps), ~13 times the experience of the earlier pure run (ppo_mix.py, stopped at 1.8 M).  The
observation holds the baseline's suggested action, as for every policy here; nothing makes the policy
use it.

Session 5 (nice 10, beside the TAB training on the same 2 cores): 800 updates, 13.1 M world steps in
18.7 min; not learned.  Rollout means fell from 26-42 cm / 47 deg to 15 cm / 31 deg by 2.2 M world steps
(~3 min), then the policy fell back to a plateau at 23-24 cm / 44-48 deg for the remaining 11 M.  The
noise-free targets (2 cm, 2 deg) are far off.  Curve: experiments/formation/curve_ppo_scratch.png.
Second try, alone on the machine, `--set lr=0.0001 num_minibatches=8 num_updates=1300 name=ppo_scratch_lr`
(workdir runs/ppo_scratch_lr): 21.3 M world steps in 14.6 min, rollout means still falling at the end
(13.0 cm / 35.5 deg; curve_ppo_scratch_lr.png), but `formation eval --controller policy --weights
experiments/formation/runs/ppo_scratch_lr --noise none --starts 16`: 23.3-23.5 cm / 33-78 deg over the
settled part of each phase, no phase converged, 0.62-0.88 contacts per start.  Not learned either.
"""

from fishjax.formation.ppo import PPOConfig


def get_config() -> PPOConfig:
    return PPOConfig(name="ppo_scratch", noise="none", num_envs=256, num_steps=64, num_updates=800,
                     num_minibatches=4, update_epochs=4, lr=3e-4, chunk_updates=20)
