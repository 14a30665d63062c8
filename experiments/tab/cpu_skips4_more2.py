"""TAB stage 11: stage 10 trained on for the same schedule once more, in a data order of its own.

Why: stage 10 (stage 9 continued) still gained +0.008 / +0.013 touching AP (seed 7 / validation),
where the same continuation of a network without skips (stage 6) gained nothing: the skips are
still learning.

    fishjax train tab --config experiments/tab/cpu_skips4_more2.py --workdir experiments/tab/runs/cpu_skips4_more2
    python experiments/tab/evaluate.py --weights experiments/tab/runs/cpu_skips4_more2/tab_weights.msgpack --name cpu_skips4_more2

Needs stage 10 (experiments/tab/cpu_skips4_more.py) and data/synth_tab_touch3.  ~28 min of
compute here (paused for other measurements).  Measured (session 11; AP all / touching / apart):
seed 7 0.957 / 0.908 / 0.988; validation (seed 100) 0.946 / 0.898 / 0.990, against stage 10's
0.955 / 0.905 / 0.988 and 0.939 / 0.889 / 0.983.  Not bundled; stages 12 and 13 continue it.
"""

from pathlib import Path

from fishjax.config import load_config


def get_config():  # stage 10's recipe from stage 10's weights
    base = load_config(Path(__file__).with_name("cpu_skips4_more.py"))
    return base.replace(init_from="experiments/tab/runs/cpu_skips4_more/tab_weights.msgpack", seed=11)
