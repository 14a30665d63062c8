"""TAB stage 5 (a candidate for the bundled weights): stage 4's weights trained on, on a set with the
touching stills of one more unseen seed (105), the stage-4 loss (heatmap error weighted 1 + 4 x target).

Why: each stage that added fresh touching stills raised touching-frame AP (stage 2 -> 3: +0.019 on
seed 7), and the network's own peaks on parts over or under another robot are where the touching
gap is (experiments/tab/README.md).

    fishjax synth --out data/synth_tab105 --seed 105 --train-images 3000 --test-images 0 --train-frames 0 --test-frames 0
    python experiments/tab/touching_set.py --base data/synth_tab --extra data/synth_tab103 data/synth_tab104 data/synth_tab105 --out data/synth_tab_touch3
    fishjax train tab --config experiments/tab/cpu_touch3.py --workdir experiments/tab/runs/cpu_touch3
    python experiments/tab/evaluate.py --weights experiments/tab/runs/cpu_touch3/tab_weights.msgpack --name cpu_touch3

Needs stage 4 (experiments/tab/cpu_peak.py) in experiments/tab/runs/cpu_peak (its
tab_weights.msgpack is fishjax/weights/tab.msgpack as of session 5).  2500 steps at batch 8 on
256x192 windows, lr 8e-4 after 100 warm-up steps, cut 4x at 1700 and 2200; 46 min here (session 8).
Expected (experiments/tab/evaluate.py, 300 unseen stills of seed 7): AP 0.923, AP50 0.980, touching
frames 0.845, apart 0.982.  Bundled as fishjax/weights/tab.msgpack (session 8); in session 9
exported at 448x288 (experiments/tab/export_at_input.py: touching 0.865, apart 0.984); since
session 11 the bundled weights are stage 10 (cpu_skips4_more.py), since session 12 stage 13 (cpu_skips4_more4.py), which start from that file.  Scores:
experiments/tab/README.md.
"""

from pathlib import Path

from fishjax.config import load_config


def get_config():  # stage 4's recipe (its loss, windows, batch) on the new set, from its weights
    return load_config(Path(__file__).with_name("cpu_peak.py")).replace(
        data="data/synth_tab_touch3",
        init_from="experiments/tab/runs/cpu_peak/tab_weights.msgpack",
        steps=2500,
        lr=8e-4,
        warmup_steps=100,
        decay_steps=(1700, 2200),
        seed=5,  # a data order of its own
    )
