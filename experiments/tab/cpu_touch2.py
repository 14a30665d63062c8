"""TAB stage 3 (a candidate for the bundled weights): stage 2's weights trained on, on a set where two
thirds of the stills have touching robots, the frames the bundled model still scores worst on.

    fishjax synth --out data/synth_tab104 --seed 104 --train-images 3000 --test-images 0 --train-frames 0 --test-frames 0
    python experiments/tab/touching_set.py --base data/synth_tab --extra data/synth_tab103 data/synth_tab104 --out data/synth_tab_touch2
    fishjax train tab --config experiments/tab/cpu_touch2.py --workdir experiments/tab/runs/cpu_touch2
    cp experiments/tab/runs/cpu_touch2/tab_weights.msgpack fishjax/weights/tab.msgpack

Needs stage 2 (experiments/tab/cpu_touch.py) in experiments/tab/runs/cpu_touch.  The set: the 3000
stills of seed 100 plus the touching stills of seeds 103 and 104, 3584 of 5395 (66 %) touching.
4000 steps at batch 8 on 256x192 windows, lr 1.5e-3 after a 150-step warm-up (stage 2 ended at
~1e-4), cut 4x at 2600 and 3500; 1 h 14 min here (with other jobs running).
Expected (experiments/tab/evaluate.py, 300 unseen stills of seed 7): AP 0.905, AP50 0.980,
touching frames 0.811, apart 0.977.  Bundled in session 4; stage 4 (cpu_peak.py) goes on from it.  Scores: experiments/tab/README.md.
"""

from pathlib import Path

from fishjax.config import load_config


def get_config():
    return load_config(Path(__file__).with_name("cpu_synth.py")).replace(
        data="data/synth_tab_touch2",
        init_from="experiments/tab/runs/cpu_touch/tab_weights.msgpack",
        steps=4000,
        lr=1.5e-3,
        warmup_steps=150,
        decay_steps=(2600, 3500),
        seed=2,  # a data order of its own
    )
