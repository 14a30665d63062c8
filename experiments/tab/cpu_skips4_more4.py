"""TAB stage 13: stage 12 trained on for the same schedule once more, in a data order of its own.

Why: stage 12 (stage 11 continued) still gained +0.008 / +0.006 touching AP (seed 7 / validation).

    fishjax train tab --config experiments/tab/cpu_skips4_more4.py --workdir experiments/tab/runs/cpu_skips4_more4
    python experiments/tab/evaluate.py --weights experiments/tab/runs/cpu_skips4_more4/tab_weights.msgpack --name cpu_skips4_more4

Needs stage 12 (experiments/tab/cpu_skips4_more3.py) and data/synth_tab_touch3.
28 min here.  Measured (session 12; AP all / touching / apart): seed 7 0.962 / 0.923 / 0.989
(AP50 0.990); validation (seed 100) 0.956 / 0.915 / 0.992, against stage 12's 0.959 / 0.916 /
0.989 and 0.946 / 0.904 / 0.990.  Bundled since session 12:

    cp experiments/tab/runs/cpu_skips4_more4/tab_weights.msgpack fishjax/weights/tab.msgpack
"""

from pathlib import Path

from fishjax.config import load_config


def get_config():  # stage 12's recipe from stage 12's weights
    base = load_config(Path(__file__).with_name("cpu_skips4_more.py"))
    return base.replace(init_from="experiments/tab/runs/cpu_skips4_more3/tab_weights.msgpack", seed=13)
