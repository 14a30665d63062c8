"""TAB stage 10, the bundled weights in session 11 (stage 13 since session 12): stage 9 (estimator skips from the 1/16, 1/8
and 1/4 maps) trained on for stage 9's schedule once more, in a data order of its own.

Why: the skips were learned from zero in stage 9's 2000 steps at lr 5e-4; stage 6 measured that the
same schedule on the network without skips bought nothing (+0.005 / -0.004 touching AP), so what
this run gains is the skips' own learning going on.

    fishjax train tab --config experiments/tab/cpu_skips4_more.py --workdir experiments/tab/runs/cpu_skips4_more
    python experiments/tab/evaluate.py --weights experiments/tab/runs/cpu_skips4_more/tab_weights.msgpack --name cpu_skips4_more

Needs stage 9 (experiments/tab/cpu_skips4.py) and data/synth_tab_touch3.  29 min here.
Measured (session 11; AP all / touching / apart): seed 7 0.955 / 0.905 / 0.988 (AP50 0.990);
validation (seed 100) 0.939 / 0.889 / 0.983, against stage 9's 0.948 / 0.897 / 0.986 and 0.933 /
0.876 / 0.987.  Bundled:

    cp experiments/tab/runs/cpu_skips4_more/tab_weights.msgpack fishjax/weights/tab.msgpack
"""

from pathlib import Path

from fishjax.config import load_config


def get_config():  # stage 9's recipe from stage 9's weights
    base = load_config(Path(__file__).with_name("cpu_skips4.py"))
    return base.replace(init_from="experiments/tab/runs/cpu_skips4/tab_weights.msgpack", seed=10)
