"""TAB stage 2: cpu_synth's weights fine-tuned on a set where touching robots are oversampled (56 % of
the stills against 40 %), the frames the stage-1 model scored worst on.  The bundled weights are
stage 3 (cpu_touch2.py), trained on from these.

    fishjax synth --out data/synth_tab103 --seed 103 --train-images 3000 --test-images 0 --train-frames 0 --test-frames 0
    python experiments/tab/touching_set.py --base data/synth_tab --extra data/synth_tab103 --out data/synth_tab_touch
    fishjax train tab --config experiments/tab/cpu_touch.py --workdir experiments/tab/runs/cpu_touch

Needs stage 1 (experiments/tab/cpu_synth.py) in experiments/tab/runs/cpu_synth.  6000 steps at batch
8 on 256x192 windows, lr 3e-3 after a 200-step warm-up, cut 4x at 3800 and 5000; 96 min here (with other jobs running).
Expected (experiments/tab/evaluate.py, 300 unseen stills of seed 7): AP 0.896, AP50 0.970,
touching frames 0.792, apart 0.977.  Scores: experiments/tab/README.md.
"""

from pathlib import Path

from fishjax.config import load_config


def get_config():
    return load_config(Path(__file__).with_name("cpu_synth.py")).replace(
        data="data/synth_tab_touch",
        init_from="experiments/tab/runs/cpu_synth/tab_weights.msgpack",
        steps=6000,
        lr=3e-3,
        warmup_steps=200,
        decay_steps=(3800, 5000),
        seed=1,  # a different data order from stage 1
    )
