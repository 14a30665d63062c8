"""TAB stage 4 (bundled in sessions 5-7): stage 3's weights trained on, on the same touching-rich set, with the
heatmap error weighted towards keypoint pixels (`LossConfig.w_heatmap_peak`).

Why: in touching frames 55 of the 87 wrong heads and tails of stage 3 have no heatmap maximum
near the true point (experiments/tab/README.md); with the plain squared error the few keypoint
pixels weigh little against the background.  Weight 1 + 4 * target.

    fishjax train tab --config experiments/tab/cpu_peak.py --workdir experiments/tab/runs/cpu_peak
    python experiments/tab/evaluate.py --weights experiments/tab/runs/cpu_peak/tab_weights.msgpack --name cpu_peak

Needs stage 3 (experiments/tab/cpu_touch2.py) in experiments/tab/runs/cpu_touch2 and
data/synth_tab_touch2.  3000 steps at batch 8, lr 1e-3 after 100 warm-up steps, cut 4x at 2000
and 2600; 1 h 15 min here.  Expected (experiments/tab/evaluate.py, 300 unseen stills of seed 7):
AP 0.915, AP50 0.980, touching frames 0.832, apart 0.980.  Bundled as fishjax/weights/tab.msgpack
(session 5).  Scores: experiments/tab/README.md.
"""

from dataclasses import replace
from pathlib import Path

from fishjax.config import load_config


def get_config():
    base = load_config(Path(__file__).with_name("cpu_synth.py"))
    return base.replace(
        data="data/synth_tab_touch2",
        init_from="experiments/tab/runs/cpu_touch2/tab_weights.msgpack",
        loss=replace(base.loss, w_heatmap_peak=4.0),
        steps=3000,
        lr=1e-3,
        warmup_steps=100,
        decay_steps=(2000, 2600),
        seed=3,  # a data order of its own
    )
