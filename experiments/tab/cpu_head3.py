"""TAB stage 12h: stage 12 (`cpu_skips4_more3.py`: stage 11 trained on once more) with one change,
3x3 heatmap and PAF convs in place of the paper's 1x1 (`TABConfig.head_kernel = 3`; grown from
stage 11's 1x1 kernels, which start at the centre of zero kernels, so step 0 is stage 11 exactly).
Stage 12 is its control: same start, data, data order (seed 12) and schedule.

Why: on stage 11's validation touching frames the parts within 14 native px of another robot are
off by a median 2.6 px (heads; tails 2.6, bodies 1.7), where every other part is off by 0.5-0.7 px;
parsed from the target heatmaps the same parts are off by 0.0 px (median).  The network's heatmaps
smear where robots touch, and the 1x1 heads see one 1/4 cell (~7 native px) each.

    fishjax train tab --config experiments/tab/cpu_head3.py --workdir experiments/tab/runs/cpu_head3
    python experiments/tab/evaluate.py --weights experiments/tab/runs/cpu_head3/tab_weights.msgpack --name cpu_head3

Needs stage 11 (experiments/tab/cpu_skips4_more2.py) and data/synth_tab_touch3.
56 min wall beside stage 12.  Measured (session 12; AP all / touching / apart): seed 7 0.960 / 0.920
/ 0.989; validation 0.948 / 0.903 / 0.991, against its control stage 12's 0.959 / 0.916 / 0.989 and
0.946 / 0.904 / 0.990: +0.004 / -0.000 touching AP, no gain to speak of; the near parts' median
errors (touching_errors.py) 2.56 / 1.54 / 2.35 px against stage 12's 2.46 / 1.59 / 2.43.  Not
bundled; `head_kernel` stays 1.
"""

from dataclasses import replace
from pathlib import Path

from fishjax.config import load_config


def get_config():  # stage 12 with 3x3 heads
    base = load_config(Path(__file__).with_name("cpu_skips4_more3.py"))
    return base.replace(model=replace(base.model, head_kernel=3))
