"""TAB stage 6 (a candidate for the bundled weights): stage 5 trained on at the size it now runs at,
448x288, with its windows zoomed 0.85-1.2x about that scale (0.92-1.29x about 416x288, where
stages 1-5 trained).

Why: stage 5 run at 448x288 without retraining gained +0.019 touching AP on seed 7 and +0.045 on
validation (experiments/tab/README.md, "Inference input size"). The robots it sees there are at the
top of its training zoom.

    python experiments/tab/export_at_input.py --weights experiments/tab/runs/cpu_touch3/tab_weights.msgpack \
        --input-hw 288 448 --out experiments/tab/runs/cpu_touch3/tab_weights_448.msgpack
    fishjax train tab --config experiments/tab/cpu_448.py --workdir experiments/tab/runs/cpu_448
    python experiments/tab/evaluate.py --weights experiments/tab/runs/cpu_448/tab_weights.msgpack --name cpu_448

Needs stage 5 (experiments/tab/cpu_touch3.py) and data/synth_tab_touch3.  2000 steps at batch 8 on
256x192 windows, lr 5e-4 after 100 warm-up steps, cut 4x at 1400 and 1800; 32 min 49 s here.
Measured (session 9; AP all / touching / apart): seed 7 0.936 / 0.870 / 0.985; validation (seed 100)
0.918 / 0.849 / 0.986, against stage 5 at 448x288's 0.921 / 0.854 / 0.985.  Not bundled: the sets
disagree, and validation is the one we choose on.
"""

from dataclasses import replace
from pathlib import Path

from fishjax.config import load_config


def get_config():  # stage 5's recipe (loss, windows, data) at the new input size
    base = load_config(Path(__file__).with_name("cpu_touch3.py"))
    return base.replace(
        model=replace(base.model, input_hw=(288, 448)),
        init_from="experiments/tab/runs/cpu_touch3/tab_weights_448.msgpack",
        steps=2000,
        lr=5e-4,
        warmup_steps=100,
        decay_steps=(1400, 1800),
        seed=6,  # a data order of its own
    )
