"""TAB stage 8 (a candidate for the bundled weights): stage 6's run (stage 5 trained on at 448x288,
same data, same data order, same schedule) with one change, the estimator reads the backbone's 1/16
and 1/8 maps as well as its 1/32 map (`TABConfig.estimator_skips`; the skip projections start at
zero, so step 0 is stage 5 exactly).

Why: on the validation stills' touching frames, 15 % of the visible heads have no heatmap peak
within 4 native px (0.5 % in frames without contact), while the same peak finder on the target
heatmaps misses none: the network's heatmaps, not their representation or the peak finder, lose
the parts (experiments/tab/README.md, "Stage 8").  The paper's estimator starts from the 1/32 map
alone, whose cells are ~54 native px wide at 448x288: two touching heads share one.

    python experiments/tab/export_at_input.py --weights experiments/tab/runs/cpu_touch3/tab_weights.msgpack \\
        --input-hw 288 448 --out experiments/tab/runs/cpu_touch3/tab_weights_448.msgpack
    fishjax train tab --config experiments/tab/cpu_skips.py --workdir experiments/tab/runs/cpu_skips
    python experiments/tab/evaluate.py --weights experiments/tab/runs/cpu_skips/tab_weights.msgpack --name cpu_skips

Needs stage 5 (experiments/tab/cpu_touch3.py) and data/synth_tab_touch3.  29 min 25 s here.
Measured (session 11; AP all / touching / apart): seed 7 0.944 / 0.888 / 0.987; validation (seed
100) 0.928 / 0.869 / 0.988, against its control stage 6's 0.936 / 0.870 / 0.985 and 0.918 / 0.849
/ 0.986.  Superseded by stage 9 (cpu_skips4.py), which adds the 1/4 map.
"""

from dataclasses import replace
from pathlib import Path

from fishjax.config import load_config


def get_config():  # stage 6 with the skips
    base = load_config(Path(__file__).with_name("cpu_448.py"))
    return base.replace(model=replace(base.model, estimator_skips=(16, 8)))
