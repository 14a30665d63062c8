"""TAB stage 19L: stage 13 (the bundled weights) trained on for three times its schedule in one run,
on stage 17n's larger touching set.

Why: every try at the touching gap since stage 13 has been a 2000-step run from stage 13 with one
change, and each continuation gained less (+0.008, +0.003, +0.008, +0.006, +0.005 touching AP on
seed 7 for stages 10-14). A run that long has not been tried: stage 17n (2000 steps on this set)
is its control for the length, stage 14 (2000 steps on stage 13's set) for the length and the data.

    for s in 103 104 105 106 107; do fishjax synth --out data/synth_tab$s --seed $s --train-images 3000 --test-images 0 --train-frames 0 --test-frames 0; done
    python experiments/tab/touching_set.py --base data/synth_tab --extra data/synth_tab103 data/synth_tab104 data/synth_tab105 data/synth_tab106 data/synth_tab107 --out data/synth_tab_touch5
    fishjax train tab --config experiments/tab/cpu_long.py --workdir experiments/tab/runs/cpu_long
    python experiments/tab/evaluate.py --weights experiments/tab/runs/cpu_long/tab_weights.msgpack --name cpu_long --no-real
    python experiments/tab/evaluate.py --weights experiments/tab/runs/cpu_long/tab_weights.msgpack --name val_cpu_long --data data/synth_tab --no-real

Needs data/synth_tab (seed 100, see cpu_synth.py).  6000 steps at batch 8, lr 5e-4 after 100
warm-up steps, halved on plateau, cut 4x at 4200 and 5400 (stage 13's schedule stretched 3x).
66 min here, alone.  Measured (session 19; AP all / touching / apart): seed 7 0.965 / 0.928 / 0.989,
with --flip 0.968 / 0.938 / 0.990 (gap 0.052); validation 0.957 / 0.922 / 0.992, with --flip 0.962 /
0.934 / 0.991, against stage 13's 0.962 / 0.923 / 0.989 (0.968 / 0.933 flipped) and 0.956 / 0.915 /
0.992 (0.958 / 0.927).  Not bundled: tracking mixed, sample3's headless false robot back
(experiments/tab/README.md, "Three times the steps, stage 19L").
"""

from pathlib import Path

from fishjax.config import load_config


def get_config():  # stage 17n's data from stage 13's weights, for 3x the steps
    base = load_config(Path(__file__).with_name("cpu_touch5.py"))
    return base.replace(steps=6000, decay_steps=(4200, 5400), seed=19)
